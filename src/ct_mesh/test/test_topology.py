"""ct_mesh.topology: batched fewest-hop paths, half-edges and closest points on triangles."""
from __future__ import annotations

import numpy as np
import pytest

from ct_mesh.graph import shortest_vertex_path, vertex_adjacency
from ct_mesh.objects import make_object
from ct_mesh.topology import closest_point_on_triangles, half_edges, hop_paths


@pytest.fixture(scope="module")
def sphere():
    return make_object("sphere", edge_length=0.0025)


def test_hop_paths_are_fewest_hop_edge_paths(sphere):
    rng = np.random.default_rng(3)
    a = rng.integers(0, len(sphere.vertices), 40)
    # Partners 1-6 hops away, plus identical pairs and one pair too far for the batched search.
    b = a.copy()
    adj = vertex_adjacency(sphere)
    for j in range(len(a)):
        for _ in range(int(rng.integers(0, 6))):
            nb = adj.indices[adj.indptr[b[j]]:adj.indptr[b[j] + 1]]
            b[j] = nb[int(rng.integers(0, len(nb)))]
    a = np.append(a, 0)
    b = np.append(b, int(np.argmin(sphere.vertices @ sphere.vertices[0])))  # antipode
    paths = hop_paths(sphere, a, b, max_levels=8)
    for j, p in enumerate(paths):
        assert p[0] == a[j] and p[-1] == b[j]
        assert all(adj[int(u), int(v)] > 0 for u, v in zip(p[:-1], p[1:]))
        assert len(p) == len(shortest_vertex_path(sphere, int(a[j]), int(b[j])))


def test_half_edges_and_closest_point(sphere):
    he = half_edges(sphere)
    f = sphere.faces[10]
    face, third = he.lookup(f[[0, 1, 2]], f[[1, 2, 0]])
    assert list(face) == [10, 10, 10] and list(third) == [f[2], f[0], f[1]]
    assert he.face(int(f[1]), int(f[0])) != 10 and he.face(0, 0) == -1
    rng = np.random.default_rng(1)
    tri = rng.normal(size=(6, 3, 3))
    for _ in range(20):
        p = rng.normal(size=3) * 2
        q, k = closest_point_on_triangles(p, tri)
        # Brute force over a dense barycentric grid of every triangle.
        u, v = np.meshgrid(np.linspace(0, 1, 81), np.linspace(0, 1, 81))
        ok = u + v <= 1
        u, v = u[ok], v[ok]
        pts = (tri[:, None, 0] * (1 - u - v)[None, :, None] + tri[:, None, 1] * u[None, :, None]
               + tri[:, None, 2] * v[None, :, None]).reshape(-1, 3)
        best = np.min(np.linalg.norm(pts - p, axis=1))
        assert np.linalg.norm(q - p) <= best + 1e-9
        assert np.linalg.norm(q - p) > best - 0.05


def test_hop_walk_joins_the_hop_paths_and_grouped_closest_points_match_one_by_one(sphere):
    from ct_mesh.topology import closest_points_on_triangle_groups, hop_walk

    rng = np.random.default_rng(5)
    a = rng.integers(0, len(sphere.vertices), 30)
    b = np.roll(a, -1)
    b[:10] = a[:10]  # identical pairs give empty pieces
    walk, offsets = hop_walk(sphere, a, b)
    pieces = hop_paths(sphere, a, b)
    assert np.array_equal(walk, np.concatenate([p[:-1] for p in pieces]))
    assert np.array_equal(np.diff(offsets), [len(p) - 1 for p in pieces])
    tri = rng.normal(size=(12, 3, 3))
    group = np.repeat([0, 1, 2], [3, 5, 4])
    points = rng.normal(size=(3, 3)) * 2
    got, which = closest_points_on_triangle_groups(points, tri, group)
    for g in range(3):
        q, k = closest_point_on_triangles(points[g], tri[group == g])
        assert np.array_equal(got[g], q) and which[g] == k
