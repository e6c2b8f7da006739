"""Surface graph queries against scipy references."""

import numpy as np
import pytest
from scipy.sparse.csgraph import shortest_path

from ct_mesh.graph import (
    GraphError,
    connected_components,
    dijkstra_path,
    flood_fill,
    neighbours,
    path_length,
    shortest_vertex_path,
    vertex_adjacency,
)
from ct_mesh.objects import sphere


@pytest.fixture(scope="module")
def mesh():
    return sphere(0.02, 0.005)


def test_adjacency_symmetric_with_lengths_and_cached(mesh):
    adj = vertex_adjacency(mesh)
    assert adj.shape == (mesh.vertex_count,) * 2
    assert (adj != adj.T).nnz == 0
    assert adj.nnz == 2 * len(mesh.edges)
    a, b = mesh.edges[3]
    assert np.isclose(adj[a, b], np.linalg.norm(mesh.vertices[a] - mesh.vertices[b]))
    assert vertex_adjacency(mesh) is adj
    nb = neighbours(mesh, a)
    assert b in nb and a not in nb and np.all(np.diff(nb) > 0)


def test_bfs_path_is_shortest_in_hops(mesh):
    adj = vertex_adjacency(mesh)
    hops = shortest_path(adj, unweighted=True, directed=False, indices=[0, 7])
    rng = np.random.default_rng(1)
    for src_row, src in enumerate([0, 7]):
        for dst in rng.choice(mesh.vertex_count, 25, replace=False):
            p = shortest_vertex_path(mesh, src, dst)
            assert p[0] == src and p[-1] == dst
            assert len(p) - 1 == hops[src_row, dst]
            # Consecutive vertices share an edge.
            assert all(adj[x, y] > 0 for x, y in zip(p[:-1], p[1:]))
    assert list(shortest_vertex_path(mesh, 4, 4)) == [4]


def test_bfs_respects_allowed(mesh):
    z = mesh.vertices[:, 2]
    south, north = int(np.argmin(z)), int(np.argmax(z))
    ring_z = z[np.argmin(np.abs(z))]
    band = np.abs(z - ring_z) < 1e-9  # one vertex ring separates the two hemispheres
    allowed = ~band
    allowed[np.argmax(np.where(band, mesh.vertices[:, 0], -1))] = True  # one gap in the wall
    gap = np.flatnonzero(band & allowed)
    p = shortest_vertex_path(mesh, south, north, allowed=allowed)
    assert np.all(allowed[p]) and set(gap) & set(p.tolist())
    with pytest.raises(GraphError, match="no vertex path"):
        shortest_vertex_path(mesh, south, north, allowed=~band)
    with pytest.raises(GraphError, match="no vertex path"):
        dijkstra_path(mesh, south, north, allowed=~band)


def test_dijkstra_matches_scipy_distance(mesh):
    adj = vertex_adjacency(mesh)
    d = shortest_path(adj, directed=False, indices=3)
    for dst in (0, 50, mesh.vertex_count - 1):
        p = dijkstra_path(mesh, 3, dst)
        assert p[0] == 3 and p[-1] == dst
        assert np.isclose(path_length(mesh, p), d[dst])


def test_components_and_flood_fill(mesh):
    z = mesh.vertices[:, 2]
    caps = np.abs(z) > 0.01
    comps = connected_components(mesh, caps)
    assert len(comps) == 2
    assert sorted(np.concatenate(comps).tolist()) == np.flatnonzero(caps).tolist()
    assert len(comps[0]) >= len(comps[1])
    assert connected_components(mesh, np.zeros(mesh.vertex_count, bool)) == []
    # Flooding from the south pole stops at the equator band and fills exactly the south cap.
    band = np.abs(z) < 0.003
    south = int(np.argmin(z))
    filled = flood_fill(mesh, south, band)
    assert set(filled.tolist()) == set(np.flatnonzero(z <= -0.003).tolist())
    assert flood_fill(mesh, south, band, as_mask=True).sum() == len(filled)
    assert flood_fill(mesh, int(np.flatnonzero(band)[0]), band).size == 0


def test_multi_seed_flood_fill_and_paths_on_box():
    from ct_mesh.objects import box

    m = box(edge_length=0.006)
    z = m.vertices[:, 2]
    wall = np.abs(z) < 0.004  # a band around the box's middle
    top, bottom = int(np.argmax(z)), int(np.argmin(z))
    both = flood_fill(m, [top, bottom], wall)
    assert set(both.tolist()) == set(np.flatnonzero(~wall).tolist())
    only_top = flood_fill(m, top, wall)
    assert np.all(z[only_top] > 0)
    hop = shortest_vertex_path(m, bottom, top)
    dij = dijkstra_path(m, bottom, top)
    assert len(hop) <= len(dij) and path_length(m, dij) <= path_length(m, hop) + 1e-12
    with pytest.raises(GraphError, match="out of range"):
        neighbours(m, m.vertex_count)


def test_connected_components_of_a_large_selection_match_the_subgraph_ones():
    """A selection over an eighth of the mesh takes the edge-list route; same groups, same order."""
    import scipy.sparse.csgraph as csgraph

    from ct_mesh.graph import vertex_adjacency
    from ct_mesh.objects import make_object

    mesh = make_object("sphere", edge_length=0.004)
    rng = np.random.default_rng(3)
    counts = []
    for fraction in (0.3, 0.6, 0.95):
        mask = rng.random(mesh.vertex_count) < fraction
        assert mask.sum() * 8 > mask.size
        idx = np.flatnonzero(mask)
        n, lab = csgraph.connected_components(vertex_adjacency(mesh)[idx][:, idx], directed=False)
        expected = sorted((idx[lab == k] for k in range(n)), key=lambda g: (-len(g), int(g[0])))
        got = connected_components(mesh, mask)
        assert len(got) == len(expected)
        assert all(np.array_equal(a, b) for a, b in zip(got, expected))
        counts.append(len(got))
    assert max(counts) > 10 and min(counts) == 1  # many pieces and one
