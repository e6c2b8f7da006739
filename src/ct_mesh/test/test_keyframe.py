"""Keyframe validation and .npz / .ply round trips."""

import numpy as np
import pytest

from ct_mesh.keyframe import (
    HAND_PART_COLORS,
    NO_CONTACT_COLOR,
    Keyframe,
    KeyframeError,
    label_color,
    label_colors,
    label_rgb8,
    load_keyframe,
    load_keyframe_with_mesh,
    save_keyframe,
)
from ct_mesh.mesh import ObjectMesh
from ct_mesh.objects import box


@pytest.fixture(scope="module")
def mesh():
    return box(edge_length=0.006)


def make_kf(mesh, **kw):
    labels = np.full(mesh.vertex_count, -1, np.int32)
    labels[:10] = 0
    labels[20:40] = 2
    return Keyframe(labels, ["thumb", "index", "palm"], 1.25, mesh.content_hash,
                    roots={"thumb": 3}, starts={"palm": (21, 22)}, **kw)


@pytest.mark.parametrize("ext", [".npz", ".ply"])
def test_round_trip(tmp_path, mesh, ext):
    kf = make_kf(mesh)
    p = tmp_path / f"k{ext}"
    save_keyframe(kf, p, mesh=mesh)
    back, stored_mesh = load_keyframe_with_mesh(p)
    assert back.labels.dtype == np.int32 and np.array_equal(back.labels, kf.labels)
    assert back.names == kf.names and back.time == kf.time
    assert back.mesh_hash == mesh.content_hash
    assert back.roots == {"thumb": 3} and back.starts == {"palm": (21, 22)}
    if ext == ".ply":
        assert stored_mesh.content_hash == mesh.content_hash
    else:
        assert stored_mesh is None
    assert load_keyframe(p).names == kf.names
    assert back == kf and not (back != kf)
    back.labels[0] = 1
    assert back != kf


def test_npz_without_mesh_and_hash_filled_from_mesh(tmp_path, mesh):
    kf = make_kf(mesh)
    kf.mesh_hash = ""
    save_keyframe(kf, tmp_path / "a.npz")
    assert load_keyframe(tmp_path / "a.npz").mesh_hash == ""
    save_keyframe(kf, tmp_path / "b.npz", mesh=mesh)
    assert load_keyframe(tmp_path / "b.npz").mesh_hash == mesh.content_hash
    with pytest.raises(KeyframeError, match="pass mesh"):
        save_keyframe(kf, tmp_path / "c.ply")


def test_helpers(mesh):
    kf = make_kf(mesh)
    assert kf.present_names() == ["thumb", "palm"]
    assert np.array_equal(kf.vertices_of("palm"), np.arange(20, 40))
    assert kf.colors().shape == (mesh.vertex_count, 3)
    with pytest.raises(KeyframeError, match="no label 'ring'"):
        kf.mask("ring")
    kf2 = Keyframe.from_masks({"a": kf.labels == 0, "b": kf.labels == 2}, 0.5)
    assert kf2.names == ["a", "b"] and np.array_equal(kf2.vertices_of("b"), np.arange(20, 40))
    with pytest.raises(KeyframeError, match="overlaps"):
        Keyframe.from_masks({"a": np.arange(5), "b": np.arange(3, 8)}, 0, vertex_count=10)


def test_invalid_keyframes_raise(mesh):
    with pytest.raises(KeyframeError, match="labels must be -1 or in"):
        Keyframe(np.array([0, 3]), ["a"], 0.0)
    with pytest.raises(KeyframeError, match="unique"):
        Keyframe(np.array([0]), ["a", "a"], 0.0)
    with pytest.raises(KeyframeError, match="not in the label names"):
        Keyframe(np.array([0]), ["a"], 0.0, roots={"b": 0})
    with pytest.raises(KeyframeError, match="vertex index"):
        Keyframe(np.array([0]), ["a"], 0.0, roots={"a": 5})
    with pytest.raises(KeyframeError, match="finite"):
        Keyframe(np.array([0]), ["a"], float("nan"))
    other = box(edge_length=0.007)
    with pytest.raises(KeyframeError, match="labels but mesh"):
        make_kf(mesh).check_mesh(other)


def test_bad_files_name_the_file(tmp_path, mesh):
    p = tmp_path / "x.npz"
    np.savez(p, labels=np.zeros(3, np.int32))
    with pytest.raises(KeyframeError, match=r"x\.npz.*missing"):
        load_keyframe(p)
    from ct_mesh.mesh import save_mesh
    save_mesh(mesh, tmp_path / "plain.ply")
    with pytest.raises(KeyframeError, match=r"plain\.ply.*label"):
        load_keyframe(tmp_path / "plain.ply")
    with pytest.raises(KeyframeError, match="does not exist"):
        load_keyframe(tmp_path / "none.npz")


def test_hash_mismatch_and_format_checks(tmp_path, mesh):
    kf = make_kf(mesh)
    moved = ObjectMesh(mesh.vertices + 1e-6, mesh.faces, "moved.ply")
    with pytest.raises(KeyframeError, match="annotated on mesh sha256:"):
        kf.check_mesh(moved)
    with pytest.raises(KeyframeError, match="annotated on mesh"):
        save_keyframe(kf, tmp_path / "x.npz", mesh=moved)
    p = tmp_path / "future.npz"
    np.savez(p, labels=kf.labels, names=np.array(kf.names), time=1.0, version=np.int32(99))
    with pytest.raises(KeyframeError, match="newer"):
        load_keyframe(p)
    np.savez(p, labels=kf.labels, names=np.array(kf.names), time=1.0, roots=np.array("{not json"))
    with pytest.raises(KeyframeError, match=r"future\.npz: roots is not valid JSON"):
        load_keyframe(p)
    with pytest.raises(KeyframeError, match="unsupported keyframe format"):
        save_keyframe(kf, tmp_path / "k.json")


def test_label_colours_are_stable():
    # (moved from ct_interpolate's test_convert: the palette is ct_mesh's now)
    assert label_color("thumb") == HAND_PART_COLORS["thumb"]
    assert label_color("left_knuckle") == label_color("left_knuckle")
    colours = {label_color(n) for n in HAND_PART_COLORS}
    assert len(colours) == len(HAND_PART_COLORS)
    assert all(0.0 <= c <= 1.0 for c in label_color("user label"))


def test_a_label_has_one_colour_whatever_its_index(mesh):
    labels = np.array([0, 1, -1, 1])
    a = label_colors(labels, ["thumb", "index"])
    b = label_colors(1 - np.maximum(labels, 0), ["index", "thumb"])  # same patches, names swapped
    assert np.array_equal(a[[0, 1, 3]], b[[0, 1, 3]])
    assert np.array_equal(a[0], label_rgb8("thumb")) and np.array_equal(a[2], NO_CONTACT_COLOR)
    assert np.array_equal(label_rgb8("thumb"), np.round(np.array(HAND_PART_COLORS["thumb"]) * 255))
    with pytest.raises(KeyframeError, match="label 2 but only 2 names"):
        label_colors(np.array([2]), ["thumb", "index"])
    kf = make_kf(mesh)
    assert np.array_equal(kf.colors()[0], label_rgb8(kf.names[0]))

