"""ct-repair-mesh on every problem validate_mesh reports: a repaired file or one error line, never a traceback."""
from __future__ import annotations

import numpy as np
import pytest

from ct_mesh.mesh import ObjectMesh, load_mesh, main, save_mesh, validate_mesh
from ct_mesh.objects import make_object


def _sphere():
    m = make_object("sphere", edge_length=0.01)
    return m.vertices.copy(), m.faces.copy()


def fin():
    v, f = _sphere()
    a, b = f[0, 0], f[0, 1]  # a third face on an existing edge, its tip off the surface
    return np.vstack([v, v[a] + [0, 0, 0.05]]), np.vstack([f, [[a, b, len(v)]]])


def far_vertex():
    v, f = _sphere()
    v[5] = [1e30, 0.0, 0.0]
    return v, f


def nan_vertex():
    v, f = _sphere()
    v[5] = [np.nan, 0.0, 0.0]
    return v, f


def unreferenced():
    v, f = _sphere()
    return np.vstack([v, [[1.0, 1.0, 1.0]]]), f


def degenerate():
    v, f = _sphere()
    return v, np.vstack([f, [[0, 0, 1]]])


def duplicate():
    v, f = _sphere()
    return v, np.vstack([f, f[:1]])


def hole():
    v, f = _sphere()
    return v, f[1:]


def flipped():
    v, f = _sphere()
    f[3] = f[3, ::-1]
    return v, f


def inward():
    v, f = _sphere()
    return v, f[:, ::-1]


def two_components():
    v, f = _sphere()
    return np.vstack([v, v + 1.0]), np.vstack([f, f + len(v)])


def touching_at_a_vertex():
    v, f = _sphere()
    w = v + [2 * np.abs(v[:, 0]).max(), 0, 0]
    w[np.argmin(w[:, 0])] = v[np.argmax(v[:, 0])]  # the two spheres share one position: one vertex after merging
    return np.vstack([v, w]), np.vstack([f, f + len(v)])


def millimetres():
    v, f = _sphere()
    return v * 1000.0, f


CASES = [fin, far_vertex, nan_vertex, unreferenced, degenerate, duplicate, hole, flipped, inward, two_components,
         touching_at_a_vertex, millimetres]


@pytest.mark.parametrize("make", CASES, ids=[c.__name__ for c in CASES])
def test_repair_mesh_handles_every_problem_it_checks(tmp_path, capsys, make):
    v, f = make()
    src, dst = tmp_path / "in.ply", tmp_path / "out.ply"
    save_mesh(ObjectMesh(v, f), src)
    assert validate_mesh(load_mesh(src, validate=False)), "the case must have a problem to repair"
    code = main([str(src), str(dst)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if code == 2:
        assert err.startswith("ct-repair-mesh: error: ") and err.strip().count("\n") == 0, err
    else:
        assert code in (0, 1) and dst.is_file()
    if make in (fin, nan_vertex, unreferenced, degenerate, duplicate, hole, flipped, inward, two_components):
        assert code == 0 and validate_mesh(load_mesh(dst)) == [], err


def test_repair_mesh_refuses_to_overwrite_in_one_error_line(tmp_path, capsys):
    v, f = _sphere()
    src = tmp_path / "in.ply"
    save_mesh(ObjectMesh(v, f), src)
    assert main([str(src), str(src)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ct-repair-mesh: error: refusing to overwrite") and err.count("\n") == 1
