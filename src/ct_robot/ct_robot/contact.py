"""Closing the loop: what the simulated hand actually touches, as mesh vertices, against the served patch.

MuJoCo reports a contact for every fingertip geom within its margin (2 mm for the foam hand's
pads) of the object. Each contact point is taken into the object frame and the mesh vertices
within FOOTPRINT_RADIUS of it are the achieved contact patch of that fingertip's label: a rigid
contact is a point, and the footprint stands for the pad area a soft fingertip (8 mm radius,
~2 mm compression: sqrt(2 * 8 * 2) ~ 6 mm) covers around it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FOOTPRINT_RADIUS = 0.006  # m


@dataclass
class AchievedContact:
    """One label's achieved contact at an instant (object frame)."""

    points: np.ndarray  # (K, 3) MuJoCo contact points
    vertices: np.ndarray  # mesh vertices within the footprint of any point, ascending
    centroid: np.ndarray  # (3,) mean contact point


def achieved_contacts(scene, footprint: float = FOOTPRINT_RADIUS) -> dict:
    """label -> AchievedContact for every mapped fingertip touching the object now."""
    d = scene.data
    obj = scene.object_geom
    points: dict[str, list[np.ndarray]] = {}
    for k in range(d.ncon):
        c = d.contact[k]
        g1, g2 = int(c.geom1), int(c.geom2)
        if obj not in (g1, g2):
            continue
        other = g2 if g1 == obj else g1
        for label, geoms in scene.tip_geoms.items():
            if other in geoms:
                points.setdefault(label, []).append(np.array(c.pos))
    out = {}
    tree = scene.mesh.kdtree
    for label, pts in points.items():
        local = scene.pose.inverse_apply(np.array(pts))
        near = tree.query_ball_point(local, footprint)
        verts = np.unique(np.concatenate([np.asarray(n, np.int64) for n in near]))
        out[label] = AchievedContact(points=local, vertices=verts, centroid=local.mean(axis=0))
    return out


def patch_iou(served: np.ndarray, achieved: np.ndarray) -> float:
    """|served & achieved| / |served | achieved| of two vertex index sets (0 when both are empty)."""
    a, b = np.unique(served), np.unique(achieved)
    union = len(np.union1d(a, b))
    return float(len(np.intersect1d(a, b, assume_unique=True)) / union) if union else 0.0
