"""The mesh and keyframe readers on hostile files: one error class, and never the file's text in it.

A node reads files a remote caller names (under its data roots, but possibly not the caller's): a
parse error may say where (line, column), never what the file holds. Each file here hides a
secret token; whatever the reader says about it must not contain the token.
"""
from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ct_mesh import fileio
from ct_mesh.keyframe import KeyframeError, load_keyframe
from ct_mesh.mesh import MeshError, load_mesh

SECRET = "SECRET-TOKEN-7f3a"
FUZZ = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

words = st.sampled_from(["v", "f", "vn", "#", "1", "2", "3", "-1", "0", "0.5", "1e30", "nan", SECRET, "1/2/3",
                         "ply", "format", "ascii", "binary_little_endian", "1.0", "element", "vertex", "face",
                         "property", "float", "list", "uchar", "int", "x", "y", "z", "label", "comment",
                         "ct_time", "ct_names", "end_header", "solid", "facet", "vertex", "endloop", "[", "]"])
lines = st.lists(st.lists(words, min_size=1, max_size=7).map(" ".join), min_size=1, max_size=12).map("\n".join)


def assert_no_secret(exc: BaseException) -> None:
    assert SECRET not in str(exc), str(exc)


@pytest.mark.parametrize("suffix,text,where", [
    (".obj", f"v 0 0 0\nv 1 {SECRET} 0\n", ":2: bad vertex line (column 5)"),
    (".obj", f"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 {SECRET}\n", ":4: bad face line (column 7)"),
    (".obj", "v 0 0 0\nf 1 2 9\n", ": a face refers to vertex 9, the file has 1 vertices"),
    (".obj", "v 0 0 0\nf 1 -2 1\n", ":2: face refers to vertex -2"),
    (".ply", f"ply\nformat ascii 1.0\nelement vertex {SECRET}\nend_header\n", ":3: malformed PLY header line"),
    (".ply", f"ply\nformat ascii 1.0\nelement vertex 1\nproperty {SECRET} x\nend_header\n",
     ":4: unknown PLY type in the header"),
    (".ply", f"ply\nformat {SECRET} 1.0\nend_header\n", "unsupported PLY format"),
    (".ply", f"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
             f"end_header\n0 {SECRET} 0\n", "malformed ASCII PLY data"),
    (".stl", f"solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 {SECRET} 0\n"
             "endloop\nendfacet\nendsolid\n", "non-number coordinate"),
])
def test_mesh_parse_errors_say_where_not_what(tmp_path, suffix, text, where):
    path = tmp_path / f"m{suffix}"
    path.write_text(text)
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    assert where in str(info.value)
    assert_no_secret(info.value)


@FUZZ
@given(text=lines, suffix=st.sampled_from([".obj", ".ply", ".stl"]))
def test_fuzzed_mesh_files_give_a_mesh_or_a_mesh_error_without_their_text(tmp_path, text, suffix):
    path = tmp_path / f"fuzz{suffix}"
    path.write_text(text)
    try:
        load_mesh(path)
    except MeshError as exc:  # MeshFormatError is one
        assert_no_secret(exc)


@FUZZ
@given(header=lines, body=st.binary(max_size=64))
def test_fuzzed_ply_headers_with_binary_bodies(tmp_path, header, body):
    path = tmp_path / "fuzz.ply"
    path.write_bytes(b"ply\n" + header.encode() + b"\nend_header\n" + body)
    try:
        fileio.read_ply(path)
    except fileio.MeshFormatError as exc:
        assert_no_secret(exc)


def _npz(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


values = st.sampled_from([SECRET, [SECRET], [SECRET, "a"], 1.5, float("nan"), [0, 1, 2], [0, 9],
                          json.dumps({SECRET: 1}), json.dumps({"a": SECRET}), json.dumps({"a": [SECRET, 1]}),
                          json.dumps([SECRET]), "[", "",
                          "ct_keyframe", 99, [-2, 0], [[0, 1]]])


@FUZZ
@given(arrays=st.dictionaries(st.sampled_from(["labels", "names", "time", "mesh_hash", "roots", "starts", "format",
                                               "version", SECRET]), values, max_size=8))
def test_fuzzed_npz_keyframes_give_a_keyframe_error_without_their_content(tmp_path, arrays):
    path = tmp_path / "kf.npz"
    try:
        path.write_bytes(_npz({k: np.asarray(v) for k, v in arrays.items()}))
    except ValueError:  # numpy cannot build that array at all (ragged): nothing to read
        return
    try:
        load_keyframe(path)
    except KeyframeError as exc:
        assert_no_secret(exc)


@FUZZ
@given(comments=st.lists(st.sampled_from([f"ct_time {SECRET}", "ct_time 1.0", f"ct_names [\"{SECRET} \"]",
                                          f'ct_names ["{SECRET}", "{SECRET}"]', "ct_names [\"a\"]", "ct_names {}",
                                          f'ct_roots {{"{SECRET}": 0}}', f'ct_roots {{"a": "{SECRET}"}}',
                                          f'ct_starts {{"a": "{SECRET}"}}', "ct_starts [", "ct_mesh_hash x"]),
                         max_size=5),
       label=st.sampled_from(["label", "lbl"]), value=st.sampled_from(["0", "-1", "5"]))
def test_fuzzed_ply_keyframes_give_a_keyframe_error_without_their_content(tmp_path, comments, label, value):
    header = ["ply", "format ascii 1.0", *(f"comment {c}" for c in comments), "element vertex 3",
              "property float x", "property float y", "property float z", f"property int {label}",
              "element face 1", "property list uchar int vertex_indices", "end_header"]
    body = [f"0 0 0 {value}", f"1 0 0 {value}", f"0 1 0 {value}", "3 0 1 2"]
    path = tmp_path / "kf.ply"
    path.write_text("\n".join(header + body) + "\n")
    try:
        load_keyframe(path)
    except KeyframeError as exc:
        assert_no_secret(exc)


def test_a_zip_that_is_not_a_keyframe_is_named_by_type_only(tmp_path):
    path = tmp_path / "kf.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("labels.npy", SECRET)
    with pytest.raises(KeyframeError, match="kf.npz") as info:
        load_keyframe(path)
    assert_no_secret(info.value)
