"""Each validation problem is detected on a purposely broken mesh and repaired explicitly."""

import numpy as np
import pytest

from ct_mesh.mesh import (
    MeshError,
    ObjectMesh,
    check_mesh,
    flip_to_delaunay,
    load_mesh,
    main,
    remesh,
    repair_mesh,
    save_mesh,
    split_long_edges,
    subdivide_midpoint,
    validate_mesh,
)
from ct_mesh.objects import box, sphere


@pytest.fixture(scope="module")
def good():
    return sphere(0.03, 0.008)


def tetra(offset=(0, 0, 0), s=0.02):
    v = np.array([[0, 0, 0], [s, 0, 0], [0, s, 0], [0, 0, s]], dtype=float) + offset
    return v, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def only(problems, word):
    hits = [p for p in problems if word in p]
    assert hits, f"no problem mentioning {word!r} in {problems}"
    return hits[0]


def test_good_meshes_have_no_problems(good):
    assert validate_mesh(good) == []
    assert validate_mesh(box(edge_length=0.006)) == []
    check_mesh(good)


def test_non_manifold_edge(good):
    v, f = tetra()
    v = np.vstack([v, [[0.01, -0.01, -0.01]]])
    f = np.vstack([f, [[0, 1, 4]]])  # a fin on edge (0, 1)
    msg = only(validate_mesh(ObjectMesh(v, f)), "non-manifold edges")
    assert msg.startswith("1 non-manifold") and "(0, 1)" in msg


def test_non_manifold_vertex_and_repair():
    v1, f1 = tetra()
    v2, f2 = tetra(offset=(0, 0, 0), s=-0.02)  # a second tetrahedron touching at vertex 0
    v = np.vstack([v1, v2[1:]])
    f2 = np.where(f2 == 0, 0, f2 + 3)
    m = ObjectMesh(v, np.vstack([f1, f2[:, ::-1]]))
    probs = validate_mesh(m)
    msg = only(probs, "non-manifold vertices")
    assert msg.startswith("1 non-manifold vertices") and "vertices 0" in msg
    fixed = repair_mesh(m)
    assert validate_mesh(fixed) == [] and fixed.face_count == 4


def test_several_components_and_repair_keeps_largest():
    a, b = sphere(0.02, 0.006), sphere(0.01, 0.006)
    m = ObjectMesh(np.vstack([a.vertices, b.vertices + [0.1, 0, 0]]),
                   np.vstack([a.faces, b.faces + a.vertex_count]))
    msg = only(validate_mesh(m), "connected components")
    assert msg.startswith("2 connected") and str(a.vertex_count) in msg and str(b.vertex_count) in msg
    fixed = repair_mesh(m)
    assert validate_mesh(fixed) == [] and fixed.vertex_count == a.vertex_count


def test_degenerate_duplicate_unreferenced_and_repair(good):
    v = np.vstack([good.vertices, good.vertices[[0]] , [[1e-3, 2e-3, 3e-3]]])
    n = good.vertex_count
    f = np.vstack([good.faces, [[0, 0, 1]], good.faces[[5]][:, [1, 2, 0]]])
    m = ObjectMesh(v, f)
    probs = validate_mesh(m)
    assert f"faces {good.face_count}" in only(probs, "degenerate faces")
    assert f"faces {good.face_count + 1}" in only(probs, "duplicate faces")
    assert f"vertices {n}, {n + 1}" in only(probs, "unreferenced vertices")
    fixed = repair_mesh(m)
    assert validate_mesh(fixed) == []
    assert fixed.face_count == good.face_count and fixed.vertex_count == good.vertex_count
    assert m.face_count == good.face_count + 2  # the input is untouched


def test_collinear_face_is_degenerate(good):
    v = np.vstack([good.vertices, [[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]]])
    n = good.vertex_count
    m = ObjectMesh(v, np.vstack([good.faces, [[n, n + 1, n + 2]]]))
    assert f"faces {good.face_count}" in only(validate_mesh(m), "degenerate")


def test_inconsistent_orientation_and_repair(good):
    f = good.faces.copy()
    f[[3, 10, 20]] = f[[3, 10, 20]][:, ::-1]
    m = ObjectMesh(good.vertices, f)
    msg = only(validate_mesh(m), "inconsistent orientation")
    assert "edges" in msg
    fixed = repair_mesh(m)
    assert validate_mesh(fixed) == [] and np.isclose(fixed.signed_volume, good.signed_volume)


def test_inward_orientation_and_repair(good):
    m = ObjectMesh(good.vertices, good.faces[:, ::-1])
    probs = validate_mesh(m)
    assert len(probs) == 1 and "inward" in probs[0]
    assert repair_mesh(m).signed_volume > 0


def test_millimetre_scale_and_repair(good):
    m = ObjectMesh(good.vertices * 1000, good.faces)
    probs = validate_mesh(m)
    assert len(probs) == 1 and "looks like millimetres, scale by 0.001?" in probs[0]
    tiny = ObjectMesh(good.vertices * 0.01, good.faces)
    assert "metres" in only(validate_mesh(tiny), "scale")
    assert validate_mesh(repair_mesh(m, scale=0.001)) == []


def test_open_mesh_and_hole_filling(good):
    m = ObjectMesh(good.vertices, np.delete(good.faces, [0, 1, 2, 40], axis=0))
    assert "boundary edges" in only(validate_mesh(m), "not closed")
    fixed = repair_mesh(m)
    assert validate_mesh(fixed) == []
    assert "not closed" in validate_mesh(repair_mesh(m, fill_holes=False))[0]


def test_nan_vertices_reported(good):
    v = good.vertices.copy()
    v[7] = np.nan
    assert "vertices 7" in only(validate_mesh(ObjectMesh(v, good.faces)), "NaN")


def test_subdivision_to_target_edge_length(good):
    target = good.mean_edge_length / 3
    fine = repair_mesh(good, target_edge_length=target)
    assert 0.6 * target < fine.mean_edge_length <= 1.1 * target
    assert fine.edge_lengths.max() <= target * 4 / 3 + 1e-12
    assert validate_mesh(fine) == []
    s = subdivide_midpoint(good)
    assert s.face_count == 4 * good.face_count and np.isclose(s.surface_area, good.surface_area)


def cad_cylinder(n=24, r=0.02, h=0.06):
    """A CAD-style export: one long sliver pair per side facet and fan caps."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    v = np.concatenate([np.c_[r * np.cos(a), r * np.sin(a), np.zeros(n)],
                        np.c_[r * np.cos(a), r * np.sin(a), np.full(n, h)], [[0, 0, 0], [0, 0, h]]])
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
    return ObjectMesh(v, f)


def min_angles(m):
    t = m.vertices[m.faces]
    out = []
    for i in range(3):
        a, b = t[:, (i + 1) % 3] - t[:, i], t[:, (i + 2) % 3] - t[:, i]
        out.append(np.degrees(np.arccos(np.clip(np.sum(a * b, 1) / np.linalg.norm(a, axis=1)
                                                / np.linalg.norm(b, axis=1), -1, 1))))
    return np.min(out, axis=0)


def test_remesh_of_cad_slivers_keeps_shape_and_improves_triangles():
    cad = cad_cylinder()
    assert validate_mesh(cad) == [] and min_angles(cad).min() < 10
    target = 0.004
    split = split_long_edges(cad, target * 4 / 3)
    out = remesh(cad, target)
    assert validate_mesh(out) == []
    assert out.edge_lengths.max() <= target * 4 / 3 + 1e-12
    # Shape unchanged: same area, volume and bounding box (only flat regions were touched).
    assert np.isclose(out.surface_area, cad.surface_area, rtol=1e-9)
    assert np.isclose(out.signed_volume, cad.signed_volume, rtol=1e-9)
    assert np.allclose(out.bounds, cad.bounds)
    # Triangles: far better than bisection alone.
    assert np.median(min_angles(out)) > 35 > np.median(min_angles(split))
    assert np.percentile(min_angles(out), 5) > 15
    import potpourri3d as pp3d
    pp3d.EdgeFlipGeodesicSolver(out.vertices, out.faces)


def test_flips_only_inside_flat_regions():
    m = sphere(0.03, 0.008)  # no two faces are coplanar: nothing may change
    assert np.array_equal(flip_to_delaunay(m).faces, m.faces)
    assert split_long_edges(m, 1.0).face_count == m.face_count


def test_check_and_load_name_file_and_every_problem(tmp_path, good):
    f = good.faces.copy()
    f[0] = f[0, ::-1]
    bad = ObjectMesh(good.vertices * 1000, f)
    p = tmp_path / "scan_mm.ply"
    save_mesh(bad, p)
    with pytest.raises(MeshError) as e:
        load_mesh(p)
    text = str(e.value)
    assert str(p.resolve()) in text and "millimetres" in text and "orientation" in text
    assert "repair_mesh" in text and "ct-repair-mesh" in text
    assert load_mesh(p, validate=False).content_hash == bad.content_hash  # loads unchanged on request


def test_repair_cli(tmp_path, good, capsys):
    src = tmp_path / "in.ply"
    save_mesh(ObjectMesh(good.vertices * 1000, good.faces[:, ::-1]), src)
    before = src.read_bytes()
    assert main([str(src), str(src)]) == 2  # never overwrites the input
    assert main([str(src), str(tmp_path / "out.ply"), "--scale", "0.001"]) == 0
    assert src.read_bytes() == before
    assert validate_mesh(load_mesh(tmp_path / "out.ply")) == []
    assert main([str(src), str(tmp_path / "out.ply"), "--scale", "0.001"]) == 2  # exists
    assert "0 problem(s) remaining" in capsys.readouterr().out
