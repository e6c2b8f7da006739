"""ct_mesh.pads input checks."""
from __future__ import annotations

import pytest

from ct_mesh.pads import waypoint


def test_waypoint_axis_is_a_3_vector():
    assert waypoint(0.5, 3, 0.01, 0.005, [1, 0, 0]).axis == (1.0, 0.0, 0.0)
    assert waypoint(0.5, 3, 0.01).axis is None
    with pytest.raises(ValueError, match="3-vector"):
        waypoint(0.5, 3, 0.01, 0.005, (1.0, 0.0))



def test_a_truth_pad_is_one_piece(monkeypatch):
    """Issue 11: the blended distance field dipped below 1 on a stray vertex (ellipses on the bull),
    and the truth keyframe's patch then had two components, which every method refuses."""
    import numpy as np

    from ct_mesh import pads
    from ct_mesh.graph import connected_components
    from ct_mesh.objects import make_object

    mesh = make_object("sphere", edge_length=0.004)
    x = mesh.vertices
    centre = int(np.argmax(x[:, 0]))
    stray = int(np.argmin(x[:, 0]))  # the far side of the sphere
    real = pads._normalised_distance

    def with_stray(fields, state):
        rho, c = real(fields, state)
        rho = rho.copy()
        rho[stray] = 0.5
        return rho, c

    monkeypatch.setattr(pads, "_normalised_distance", with_stray)
    motion = pads.PadMotion(mesh, [pads.PadTrajectory("index", [waypoint(0.0, centre, 0.01)])], 0.0, [0.0])
    inside = motion.truth_labels(0.0) == 0
    assert inside[centre] and not inside[stray] and inside.sum() > 5
    assert len(connected_components(mesh, inside)) == 1


def test_a_truth_pad_wider_than_a_thin_part_touches_its_near_side_not_a_band():
    """Issue 11: a 20 mm pad on a 5 mm-radius cylinder (31 mm round) would ring it as a geodesic disk."""
    import numpy as np

    from ct_mesh.graph import connected_components
    from ct_mesh.objects import cylinder
    from ct_mesh.pads import PadMotion, PadTrajectory, SurfaceFields, _normalised_distance, _pad_state

    mesh = cylinder(radius=0.005, height=0.08, edge_length=0.002)
    side = int(np.argmin(np.linalg.norm(mesh.vertices - [0.005, 0.0, 0.0], axis=1)))
    motion = PadMotion(mesh, [PadTrajectory("palm", [waypoint(0.0, side, 0.02)])], 0.0, [0.0])
    # The geodesic disk itself is a band (the case is a real one) ...
    fields = SurfaceFields(mesh)
    rho, _ = _normalised_distance(fields, _pad_state(fields, motion.pads[0], 0.0))
    assert len(connected_components(mesh, rho > 1.0)) == 2
    # ... the pad is the near side of it: one disk.
    inside = motion.truth_labels(0.0) == 0
    assert inside[side] and inside.sum() > 20
    assert np.all(mesh.vertex_normals[inside] @ mesh.vertex_normals[side] > 0)
    assert len(connected_components(mesh, inside)) == 1
    assert len(connected_components(mesh, ~inside)) == 1
