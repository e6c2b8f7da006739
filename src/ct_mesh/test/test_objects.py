"""Generated objects: valid closed manifolds that potpourri3d accepts, at the requested scale."""

import numpy as np
import potpourri3d as pp3d
import pytest

from ct_mesh.mesh import load_mesh, validate_mesh
from ct_mesh.objects import OBJECT_NAMES, example_mesh_path, main, make_object

EXTENTS_MM = {"box": (60, 40, 100), "lemon": (55, 55, 70), "flashlight": (40, 40, 150),
              "sphere": (60, 60, 60), "ellipsoid": (60, 40, 80), "cylinder": (40, 40, 80)}


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_object_valid_and_solvable(name):
    m = make_object(name, edge_length=0.005)
    assert validate_mesh(m) == []
    assert m.signed_volume > 0
    ext = (m.bounds[1] - m.bounds[0]) * 1000
    assert np.allclose(ext, EXTENTS_MM[name], atol=0.5)
    assert abs(m.mean_edge_length - 0.005) < 0.0006
    solver = pp3d.EdgeFlipGeodesicSolver(m.vertices, m.faces)
    far = int(np.argmax(np.linalg.norm(m.vertices - m.vertices[0], axis=1)))
    path = solver.find_geodesic_path(0, far)
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert length >= np.linalg.norm(m.vertices[far] - m.vertices[0]) - 1e-9


def test_edge_length_scales_counts():
    a, b = make_object("sphere", 0.006), make_object("sphere", 0.003)
    assert 3.2 < b.vertex_count / a.vertex_count < 4.8


def test_unknown_name():
    with pytest.raises(ValueError, match="unknown object"):
        make_object("teapot")


def test_example_cache_and_cli(tmp_path, monkeypatch):
    monkeypatch.setenv("CT_CACHE_DIR", str(tmp_path / "cache"))
    p = example_mesh_path("lemon", edge_length=0.006)
    assert p.parent == tmp_path / "cache" and p.exists()
    mtime = p.stat().st_mtime_ns
    assert example_mesh_path("lemon", edge_length=0.006) == p and p.stat().st_mtime_ns == mtime
    assert load_mesh(p).content_hash == make_object("lemon", 0.006).content_hash
    assert main([str(tmp_path / "out"), "--edge-length", "0.008", "--names", "box", "cylinder"]) == 0
    assert load_mesh(tmp_path / "out" / "box.ply").vertex_count > 0
    assert (tmp_path / "out" / "cylinder.ply").exists()


@pytest.mark.parametrize("name", ["box", "lemon", "flashlight"])
def test_shipped_examples_at_default_edge_length(name):
    m = make_object(name)
    assert validate_mesh(m) == []
    assert 0.0014 < m.mean_edge_length < 0.0016 and m.edge_lengths.max() < 0.0026
    assert m.vertex_count > 5000
    pp3d.EdgeFlipGeodesicSolver(m.vertices, m.faces).find_geodesic_path(0, m.vertex_count // 2)


def test_box_has_sharp_edges_and_flat_sides():
    m = make_object("box", 0.005)
    half = np.array([0.03, 0.02, 0.05])
    on_side = np.isclose(np.abs(m.vertices), half, atol=1e-12)
    assert np.all(on_side.any(axis=1))  # every vertex lies on a side plane
    # Every face lies in one side plane: its three vertices share a coordinate at +-half.
    t = m.vertices[m.faces]
    assert np.all([np.any([np.allclose(t[i, :, d], t[i, 0, d]) and np.isclose(abs(t[i, 0, d]), half[d])
                           for d in range(3)]) for i in range(0, m.face_count, 7)])
    # Corners exist exactly (sharp, not rounded).
    assert np.isclose(np.abs(m.vertices), half).all(axis=1).sum() == 8


def test_flashlight_body_and_head_radii_and_lemon_tips():
    m = make_object("flashlight", 0.004)
    r = np.hypot(m.vertices[:, 0], m.vertices[:, 1])
    z = m.vertices[:, 2]
    body = (z > -0.07) & (z < 0.02)
    head = z > 0.05
    assert np.isclose(r[body].max(), 0.015, atol=1e-9) and np.isclose(r[head].max(), 0.020, atol=1e-9)
    lemon = make_object("lemon", 0.003)
    v = lemon.vertices
    # Tips: the profile near the pole is much narrower than the ellipsoid with the same axes.
    near_tip = v[:, 2] > 0.035 - 0.004
    ellipse_r = 0.0275 * np.sqrt(1 - (0.031 / 0.035) ** 2)  # plain 55 x 70 mm ellipsoid, 4 mm below the tip
    assert np.hypot(v[near_tip, 0], v[near_tip, 1]).max() < 0.65 * ellipse_r
