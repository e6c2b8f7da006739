"""Real-mesh preparation (ct_eval.real_meshes) on generated meshes: no network, no cache needed."""
from __future__ import annotations

import numpy as np
import pytest

from ct_eval import bench_interpolate as bench
from ct_eval import metrics, real_meshes
from ct_mesh.mesh import MeshError, ObjectMesh, validate_mesh
from ct_mesh.objects import make_object


def _off_text(mesh: ObjectMesh, quads: bool = False) -> bytes:
    lines = ["OFF", "# a comment", f"{len(mesh.vertices)} {len(mesh.faces) + int(quads)} 0"]
    lines += [" ".join(f"{c:.9g}" for c in v) for v in mesh.vertices]
    lines += [f"3 {a} {b} {c}" for a, b, c in mesh.faces]
    if quads:
        lines.append("4 0 1 2 3")
    return ("\n".join(lines) + "\n").encode()


def test_read_off_round_trips_and_fans_polygons():
    m = make_object("sphere", edge_length=0.01)
    v, f = real_meshes.read_off(_off_text(m))
    assert np.allclose(v, m.vertices, atol=1e-8) and np.array_equal(f, m.faces)
    _, f4 = real_meshes.read_off(_off_text(m, quads=True))
    assert np.array_equal(f4[-2:], [[0, 1, 2], [0, 2, 3]])
    with pytest.raises(MeshError, match="not an OFF file"):
        real_meshes.read_off(b"PLY\n1 2 3")
    with pytest.raises(MeshError, match="malformed OFF"):
        real_meshes.read_off(b"OFF\n4 1 0\n0 0 0\n")


def test_normalise_scales_repairs_refines_and_records():
    good = make_object("sphere", edge_length=0.004)
    # Millimetres, shifted, with a hole (faces of one vertex removed) and a stray duplicate vertex:
    # what a scanned sample mesh looks like before repair.
    v = good.vertices * 1000.0 + [50.0, -20.0, 7.0]
    f = good.faces[~np.any(good.faces == 0, axis=1)]
    raw = ObjectMesh(np.vstack([v, v[:1]]), f, "raw.off")
    assert validate_mesh(raw)  # not usable as it is
    out, rec = real_meshes.normalise_mesh(raw)
    assert validate_mesh(out) == []
    assert out.bbox_diagonal == pytest.approx(real_meshes.DIAGONAL_M, rel=0.02)
    assert np.allclose((out.vertices.min(0) + out.vertices.max(0)) / 2, 0, atol=1e-3)
    assert out.mean_edge_length <= real_meshes.MAX_EDGE_M
    assert rec["genus"] == 0 and rec["input_vertices"] == len(raw.vertices)
    assert rec["vertices"] == len(out.vertices) > len(good.vertices)  # refined to <= 2 mm edges


def test_genus_counts_handles():
    assert real_meshes.genus(make_object("sphere", edge_length=0.01)) == 0
    n, m = 24, 12
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    a, b = 2 * np.pi * i / n, 2 * np.pi * j / m
    v = np.stack([(0.05 + 0.02 * np.cos(b)) * np.cos(a), (0.05 + 0.02 * np.cos(b)) * np.sin(a),
                  0.02 * np.sin(b)], -1).reshape(-1, 3)
    idx = lambda p, q: (p % n) * m + (q % m)  # noqa: E731
    faces = [[idx(p, q), idx(p + 1, q), idx(p + 1, q + 1)] for p in range(n) for q in range(m)]
    faces += [[idx(p, q), idx(p + 1, q + 1), idx(p, q + 1)] for p in range(n) for q in range(m)]
    assert real_meshes.genus(ObjectMesh(v, np.array(faces))) == 1


def test_every_source_names_a_registry_client_and_a_mesh_file():
    names = [s.name for s in real_meshes.SOURCES]
    assert len(names) == len(set(names)) >= 8
    for s in real_meshes.SOURCES:
        assert s.client in ("apt", "pip") and s.kind
        assert s.member.rsplit(".", 1)[-1].lower() in ("off", "obj", "ply", "stl")
    kinds = " ".join(s.kind for s in real_meshes.SOURCES)
    for word in ("scanned", "genus", "CAD", "thin"):
        assert word in kinds


def test_per_scenario_summary_takes_mean_worst_mesh_and_worst_frame():
    def score(mean, worst):
        return metrics.MethodScore("s", "ours", 3, 3, mean, worst, 0, 0, 0, 0, 0, {}, [mean] * 3)

    rows = []
    for mesh, mean, worst in (("a", 0.9, 0.5), ("b", 0.7, 0.3)):
        r = bench.AccuracyRow(f"sliding_disks/{mesh}", 10, 3)
        r.scores["ours"] = score(mean, worst)
        rows.append(r)
    failed = bench.AccuracyRow("sliding_disks/c", 10, 0)
    failed.errors["ours"] = "RuntimeError: x"
    text = bench.per_scenario_summary(rows + [failed], ["ours"])
    assert "sliding_disks (3)" in text and "0.800/0.700/0.300 (1 failed)" in text
