"""Helpers shared by the interpolation tests."""
from __future__ import annotations

import numpy as np


def disk(mesh, direction, radius):
    """Vertex mask of a Euclidean ball (radius, metres) around the vertex farthest along `direction`."""
    d = np.asarray(direction, float)
    p = mesh.vertices[int(np.argmax(mesh.vertices @ (d / np.linalg.norm(d))))]
    return np.linalg.norm(mesh.vertices - p, axis=1) < radius
