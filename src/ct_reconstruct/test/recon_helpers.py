"""Test helpers for ct_reconstruct (imported by the tests; fixtures live in conftest.py)."""
from __future__ import annotations

import numpy as np

from ct_reconstruct.register import invert


def true_camera_from_object(rig, angle: float) -> np.ndarray:
    """The sim's truth for a view at turntable angle `angle` (radians)."""
    return invert(np.asarray(rig.world_from_camera)) @ rig.object_pose(angle)


def depth_m(frame) -> np.ndarray:
    return frame.depth.astype(np.float32) * np.float32(0.001)
