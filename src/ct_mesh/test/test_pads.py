"""ct_mesh.pads input checks."""
from __future__ import annotations

import pytest

from ct_mesh.pads import waypoint


def test_waypoint_axis_is_a_3_vector():
    assert waypoint(0.5, 3, 0.01, 0.005, [1, 0, 0]).axis == (1.0, 0.0, 0.0)
    assert waypoint(0.5, 3, 0.01).axis is None
    with pytest.raises(ValueError, match="3-vector"):
        waypoint(0.5, 3, 0.01, 0.005, (1.0, 0.0))
