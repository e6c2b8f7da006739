"""Closing the loop: what the simulated hand actually touches, as mesh vertices, against the served patch.

For each followed fingertip, the distance from each of its collision geoms to the object
(mj_geomDistance, against the geoms MuJoCo collides the object as: scene.collision_pieces) counts as touch
below TOUCH_DISTANCE; the nearest point on the object, in the object frame, is that label's
contact point, and the mesh vertices within FOOTPRINT_RADIUS of it are its achieved contact patch:
a rigid contact is a point, and the footprint stands for the pad area a soft fingertip (8 mm
radius, ~2 mm compression: sqrt(2 * 8 * 2) ~ 6 mm) covers around it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FOOTPRINT_RADIUS = 0.006  # m
TOUCH_DISTANCE = 0.002  # m: a pad this close to the object (or in it) touches


@dataclass
class AchievedContact:
    """One label's achieved contact at an instant (object frame)."""

    points: np.ndarray  # (K, 3) nearest object points of the touching pad geoms
    vertices: np.ndarray  # mesh vertices within the footprint of any point, ascending
    centroid: np.ndarray  # (3,) mean contact point


def achieved_contacts(scene, footprint: float = FOOTPRINT_RADIUS, touch: float = TOUCH_DISTANCE) -> dict:
    """label -> AchievedContact for every followed fingertip touching the object now."""
    out = {}
    tree = scene.mesh.kdtree
    for label, geoms in scene.tip_geoms.items():
        points = []
        for g in geoms[scene.colliding(geoms)]:
            dist, fromto = scene.object_distance(int(g), touch)
            if dist < touch:
                points.append(fromto[3:].copy())  # the object's side of the nearest pair
        if not points:
            continue
        local = scene.pose.inverse_apply(np.array(points))
        near = tree.query_ball_point(local, footprint)
        verts = np.unique(np.concatenate([np.asarray(n, np.int64) for n in near]))
        out[label] = AchievedContact(points=local, vertices=verts, centroid=local.mean(axis=0))
    return out


def patch_iou(served: np.ndarray, achieved: np.ndarray) -> float:
    """|served & achieved| / |served | achieved| of two vertex index sets (0 when both are empty)."""
    a, b = np.unique(served), np.unique(achieved)
    union = len(np.union1d(a, b))
    return float(len(np.intersect1d(a, b, assume_unique=True)) / union) if union else 0.0
