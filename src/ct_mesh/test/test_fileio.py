"""Readers for the PLY/OBJ/STL variants other tools write, and hand-written keyframes as documented."""

import json

import numpy as np
import pytest

from ct_mesh.fileio import MeshFormatError, read_ply, read_stl
from ct_mesh.keyframe import load_keyframe, load_keyframe_with_mesh
from ct_mesh.mesh import load_mesh, save_mesh
from ct_mesh.objects import box

CUBE_V = [[x, y, z] for x in (0, .02) for y in (0, .02) for z in (0, .02)]
CUBE_Q = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]


def test_big_endian_ply_with_extra_face_property(tmp_path):
    header = ["ply", "format binary_big_endian 1.0", "comment made by hand", "element vertex 8",
              "property float x", "property float y", "property float z", "property uchar alpha",
              "element face 6", "property list uchar int vertex_indices", "property float quality",
              "end_header"]
    body = b"".join(np.array(v, ">f4").tobytes() + b"\x07" for v in CUBE_V)
    body += b"".join(b"\x04" + np.array(q, ">i4").tobytes() + np.array([0.5], ">f4").tobytes() for q in CUBE_Q)
    p = tmp_path / "be.ply"
    p.write_bytes(("\n".join(header) + "\n").encode() + body)
    ply = read_ply(p)
    assert ply.comments == ["made by hand"] and ply.faces.shape == (12, 3)
    assert np.allclose(np.stack([ply.vertex[c] for c in "xyz"], 1), CUBE_V)
    m = load_mesh(p)
    assert m.signed_volume > 0 and np.isclose(m.surface_area, 6 * 0.02 ** 2)


def test_truncated_and_malformed_ply(tmp_path):
    m = box(edge_length=0.01)
    save_mesh(m, tmp_path / "ok.ply")
    data = (tmp_path / "ok.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[: len(data) // 2])
    with pytest.raises(MeshFormatError, match="truncated"):
        read_ply(tmp_path / "cut.ply")
    (tmp_path / "noz.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                                      "property float y\nend_header\n0 0\n")
    with pytest.raises(MeshFormatError, match="'z'"):
        read_ply(tmp_path / "noz.ply")


def test_obj_with_slashes_negative_indices_and_quads(tmp_path):
    lines = [f"v {x} {y} {z}" for x, y, z in CUBE_V] + ["vt 0 0", "vn 0 0 1"]
    lines += ["f " + " ".join(f"{i - 8}/1/1" for i in q) for q in CUBE_Q]  # negative = relative
    (tmp_path / "c.obj").write_text("\n".join(lines) + "\n")
    m = load_mesh(tmp_path / "c.obj")
    assert m.face_count == 12 and m.signed_volume > 0


def test_ascii_stl(tmp_path):
    m = box(edge_length=0.01)
    t = m.vertices[m.faces]
    text = "solid cube\n" + "".join(
        "facet normal 0 0 0\n outer loop\n" + "".join(f"  vertex {a} {b} {c}\n" for a, b, c in tri)
        + " endloop\nendfacet\n" for tri in t.tolist()) + "endsolid cube\n"
    (tmp_path / "a.stl").write_text(text)
    v, f = read_stl(tmp_path / "a.stl")
    assert len(v) == m.vertex_count and len(f) == m.face_count
    assert load_mesh(tmp_path / "a.stl").signed_volume > 0


def test_hand_written_ascii_ply_keyframe_as_documented(tmp_path):
    names = ["thumb", "palm"]
    labels = [0, 0, 0, -1, -1, 1, 1, -1]
    lines = ["ply", "format ascii 1.0", "comment ct-keyframe 1", "comment ct_time 2.5",
             f"comment ct_names {json.dumps(names)}", 'comment ct_roots {"thumb": 1}',
             'comment ct_starts {"palm": [5, 6]}', "element vertex 8", "property float x",
             "property float y", "property float z", "property short label", "element face 6",
             "property list uchar int vertex_indices", "end_header"]
    lines += [f"{x} {y} {z} {lab}" for (x, y, z), lab in zip(CUBE_V, labels)]
    lines += ["4 " + " ".join(map(str, q)) for q in CUBE_Q]
    (tmp_path / "k.ply").write_text("\n".join(lines) + "\n")
    kf, mesh = load_keyframe_with_mesh(tmp_path / "k.ply")
    assert kf.names == names and kf.time == 2.5 and kf.labels.tolist() == labels
    assert kf.roots == {"thumb": 1} and kf.starts == {"palm": (5, 6)}
    assert kf.mesh_hash == mesh.content_hash  # no ct_mesh_hash comment: hash of the stored geometry
    bad = "\n".join(lines).replace("comment ct_time 2.5\n", "")
    (tmp_path / "bad.ply").write_text(bad + "\n")
    with pytest.raises(Exception, match="ct_time"):
        load_keyframe(tmp_path / "bad.ply")


def test_hand_written_npz_keyframe_as_documented(tmp_path):
    mesh = box(edge_length=0.01)
    labels = np.full(mesh.vertex_count, -1, np.int32)
    labels[:4], labels[10:12] = 0, 1
    np.savez(tmp_path / "grasp_t0.npz", labels=labels, names=np.array(["thumb", "index"]),
             time=np.float64(0.0), mesh_hash=np.array(mesh.content_hash),
             roots=np.array(json.dumps({})), starts=np.array(json.dumps({"thumb": [12, 13]})))
    kf = load_keyframe(tmp_path / "grasp_t0.npz")
    assert kf.names == ["thumb", "index"] and kf.starts == {"thumb": (12, 13)}
    kf.check_mesh(mesh)
    # Minimal file: only the three required arrays; int64 labels are accepted.
    np.savez(tmp_path / "min.npz", labels=labels.astype(np.int64), names=np.array(["a", "b"]), time=1.5)
    kf = load_keyframe(tmp_path / "min.npz")
    assert kf.labels.dtype == np.int32 and kf.mesh_hash == "" and kf.roots == {}


def test_malformed_ascii_ply_names_file(tmp_path):
    (tmp_path / "m.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                                    "property float y\nproperty float z\nend_header\n0 zero 0\n")
    with pytest.raises(MeshFormatError, match=r"m\.ply: malformed ASCII"):
        read_ply(tmp_path / "m.ply")
