"""The registration prior from a rig parameter file (launch/config/rig_*.yaml, documented there).

Reads only what registration and segmentation need: the camera's pose to the turntable axis
(distance, tilt, azimuth, look-at height), the object's placement rotation and the turntable top's
height. The world frame: turntable axis = +z, table top at z = 0.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ct_mesh.render import look_at

from .patches import read_yaml
from .register import RigPrior
from .segment import ReconstructionError


def camera_pose(distance: float, tilt_deg: float, azimuth_deg: float, target_height: float) -> np.ndarray:
    """world_from_camera (OpenCV axes) of a camera `distance` m from the look-at point on the axis."""
    t, a = np.radians(tilt_deg), np.radians(azimuth_deg)
    target = np.array([0.0, 0.0, target_height])
    eye = target + distance * np.array([np.cos(t) * np.cos(a), np.cos(t) * np.sin(a), np.sin(t)])
    return np.asarray(look_at(eye, target, np.array([0.0, 0.0, 1.0])), dtype=np.float64)


def load_rig_prior(path: str | os.PathLike) -> RigPrior:
    """RigPrior (camera pose, placement rotation, turntable height) from a rig yaml file."""
    path = Path(path)
    data = read_yaml(path, "rig file") or {}
    try:
        cam = data.get("camera") or {}
        pose = None
        if all(k in cam for k in ("distance", "tilt_deg", "azimuth_deg")):
            pose = camera_pose(float(cam["distance"]), float(cam["tilt_deg"]), float(cam["azimuth_deg"]),
                               float(cam.get("target_height", 0.0)))
        obj = data.get("object") or {}
        rot = Rotation.from_euler("xyz", [float(x) for x in obj.get("rotation_deg", [0, 0, 0])], degrees=True)
        tt = data.get("turntable") or {}
        height = float(tt["height"]) if tt.get("height") is not None else None
    except (TypeError, ValueError, AttributeError, KeyError) as exc:  # messages quote values: type only
        raise ReconstructionError(f"rig file {path}: camera, object or turntable entry is not a number where "
                                  f"one is expected ({type(exc).__name__})") from None
    return RigPrior(placement_rotation=rot.as_matrix(), world_from_camera=pose, turntable_height=height)
