"""ObjectMesh properties, file round trips and content identity."""

import numpy as np
import pytest

from ct_mesh.mesh import MeshError, ObjectMesh, load_mesh, load_vertex_colors, save_mesh
from ct_mesh.objects import box, sphere


def tetra() -> ObjectMesh:
    v = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]], dtype=float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return ObjectMesh(v, f)


def test_cached_properties_of_tetrahedron():
    m = tetra()
    assert m.edges.shape == (6, 2) and np.all(m.edges[:, 0] < m.edges[:, 1])
    assert np.isclose(m.face_areas[0], 0.5 * 0.01 ** 2)
    assert np.isclose(m.vertex_areas.sum(), m.face_areas.sum())
    assert np.isclose(m.signed_volume, 0.01 ** 3 / 6)
    # Outward normal of the face on the z=0 plane points down.
    assert np.allclose(m.face_normals[0], [0, 0, -1])
    assert np.allclose(np.linalg.norm(m.vertex_normals, axis=1), 1)
    assert np.isclose(m.mean_edge_length, m.edge_lengths.mean())
    assert m.closest_vertices(np.array([[0.0099, 0, 0]]))[0] == 1


def test_arrays_are_read_only_and_copied():
    v = np.zeros((3, 3))
    v[1, 0] = v[2, 1] = 1
    m = ObjectMesh(v, [[0, 1, 2]])
    v[0, 0] = 5  # caller's array is not aliased
    assert m.vertices[0, 0] == 0
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 1


def test_bad_shapes_and_indices_raise():
    with pytest.raises(MeshError, match="shape"):
        ObjectMesh(np.zeros((3, 2)), [[0, 1, 2]])
    with pytest.raises(MeshError, match="face indices"):
        ObjectMesh(np.zeros((3, 3)), [[0, 1, 3]])


def test_content_hash_stable_and_sensitive():
    a, b = sphere(0.02, 0.006), sphere(0.02, 0.006)
    assert a.content_hash == b.content_hash and a.content_hash.startswith("sha256:")
    v = a.vertices.copy()
    v[5, 0] += 1e-12
    assert ObjectMesh(v, a.faces).content_hash != a.content_hash
    f = a.faces.copy()
    f[0] = f[0, [1, 2, 0]]
    assert ObjectMesh(a.vertices, f).content_hash != a.content_hash


@pytest.mark.parametrize("ext", [".ply", ".obj", ".stl"])
def test_file_round_trip(tmp_path, ext):
    m = box(edge_length=0.006)
    p = tmp_path / f"m{ext}"
    save_mesh(m, p)
    back = load_mesh(p)
    assert back.uri == str(p.resolve())
    if ext == ".stl":  # float32 triangle soup: geometry equal to float32 precision
        assert back.vertex_count == m.vertex_count and back.face_count == m.face_count
        assert np.isclose(back.surface_area, m.surface_area, rtol=1e-5)
    else:
        assert back.content_hash == m.content_hash


def test_colours_round_trip(tmp_path):
    m = box(edge_length=0.006)
    c = np.random.default_rng(0).integers(0, 256, (m.vertex_count, 3)).astype(np.uint8)
    for ext in (".ply", ".obj"):
        save_mesh(m, tmp_path / f"c{ext}", vertex_colors=c)
        assert np.array_equal(load_vertex_colors(tmp_path / f"c{ext}"), c)
    assert load_vertex_colors(tmp_path / "c.ply") is not None
    save_mesh(m, tmp_path / "n.ply")
    assert load_vertex_colors(tmp_path / "n.ply") is None


def test_reads_ascii_ply_with_quads(tmp_path):
    p = tmp_path / "cube.ply"
    verts = [[x, y, z] for x in (0, .02) for y in (0, .02) for z in (0, .02)]
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    lines = ["ply", "format ascii 1.0", "element vertex 8", "property float x", "property float y",
             "property float z", "element face 6", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(map(str, v)) for v in verts] + ["4 " + " ".join(map(str, q)) for q in quads]
    p.write_text("\n".join(lines) + "\n")
    m = load_mesh(p)
    assert m.face_count == 12 and m.signed_volume > 0


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(MeshError, match="does not exist"):
        load_mesh(tmp_path / "nope.ply")
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"hello")
    with pytest.raises(MeshError, match="bad.ply"):
        load_mesh(bad)
    with pytest.raises(MeshError, match="unsupported"):
        load_mesh(bad.with_suffix(".xyz").write_text("1") and bad.with_suffix(".xyz"))


def test_open3d_round_trip_and_transform():
    m = box(edge_length=0.01)
    o = m.to_open3d()
    assert len(o.triangles) == m.face_count
    assert ObjectMesh.from_open3d(o).content_hash == m.content_hash
    mirror = np.diag([-1.0, 1, 1, 1])
    t = m.transformed(mirror)
    assert t.signed_volume > 0 and np.isclose(t.signed_volume, m.signed_volume)
