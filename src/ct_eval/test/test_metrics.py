"""Accuracy metrics on hand-made cases with answers worked out by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ct_eval import metrics
from ct_mesh.keyframe import Keyframe
from ct_mesh.mesh import ObjectMesh

H = 0.001  # grid spacing, metres
N = 12  # grid is N x N vertices


def grid_mesh() -> ObjectMesh:
    """Flat N x N grid, spacing H, two triangles per square with the same diagonal.

    Every interior vertex touches six triangles of area H^2/2, so its vertex area is exactly H^2.
    """
    ij = np.array([(i, j) for i in range(N) for j in range(N)], float)
    vertices = np.column_stack([ij * H, np.zeros(len(ij))])
    faces = []
    for i in range(N - 1):
        for j in range(N - 1):
            a, b, c, d = i * N + j, (i + 1) * N + j, (i + 1) * N + j + 1, i * N + j + 1
            faces += [(a, b, c), (a, c, d)]
    return ObjectMesh(vertices, np.array(faces))


def block(i0: int, i1: int, j0: int, j1: int) -> np.ndarray:
    """Mask of grid vertices with i0 <= i <= i1 and j0 <= j <= j1."""
    m = np.zeros(N * N, bool)
    for i in range(i0, i1 + 1):
        m[i * N + j0:i * N + j1 + 1] = True
    return m


@pytest.fixture(scope="module")
def grid() -> ObjectMesh:
    return grid_mesh()


def test_interior_vertex_areas_are_uniform(grid):
    # The hand computations below rely on this.
    inner = block(1, N - 2, 1, N - 2)
    assert np.allclose(grid.vertex_areas[inner], H * H)


def test_iou_identical_disjoint_and_partial(grid):
    a = block(2, 5, 2, 5)  # 16 vertices
    b = block(2, 5, 4, 7)  # 16 vertices, 8 shared
    far = block(8, 10, 8, 10)
    assert metrics.area_iou(grid, a, a) == pytest.approx(1.0)
    assert metrics.area_iou(grid, a, far) == 0.0
    assert metrics.area_iou(grid, a, b) == pytest.approx(8 / 24)
    # A subset: IoU is the area ratio.
    assert metrics.area_iou(grid, block(2, 3, 2, 5), a) == pytest.approx(0.5)
    # Both empty: nothing to disagree on.
    empty = np.zeros(N * N, bool)
    assert metrics.area_iou(grid, empty, empty) == 1.0
    assert metrics.area_iou(grid, a, empty) == 0.0


def test_iou_is_area_weighted(grid):
    # The corner vertex touches two triangles (area H^2/3), an interior one six (H^2): the IoU
    # must weight by those areas, not count vertices.
    corner = np.zeros(N * N, bool)
    corner[0] = True
    inner = np.zeros(N * N, bool)
    inner[5 * N + 5] = True
    both = corner | inner
    assert grid.vertex_areas[0] == pytest.approx(H * H / 3)
    expected = (1 / 3) / (1 / 3 + 1)
    assert metrics.area_iou(grid, corner, both) == pytest.approx(expected)
    assert expected != pytest.approx(0.5)


def test_boundary_mask_is_the_ring(grid):
    a = block(2, 5, 2, 5)
    ring = metrics.boundary_mask(grid, a)
    assert ring.sum() == 12
    assert not ring[block(3, 4, 3, 4)].any()
    single = np.zeros(N * N, bool)
    single[40] = True
    assert metrics.boundary_mask(grid, single).sum() == 1


def test_boundary_distances_identical_and_shifted(grid):
    a = block(2, 5, 2, 5)
    assert np.all(metrics.boundary_distances(grid, a, a) == 0.0)
    # Shifted by one column: in each direction half of the 12 ring vertices lie on the other ring,
    # the other half one spacing away (worked out on paper).
    b = block(2, 5, 3, 6)
    d = metrics.boundary_distances(grid, a, b)
    assert len(d) == 24
    assert np.isclose(d, 0).sum() == 12 and np.isclose(d, H).sum() == 12
    score = metrics.score_patch(grid, "index", 0.5, a, b)
    assert score.boundary_mean_m == pytest.approx(H / 2)
    assert score.boundary_p95_m == pytest.approx(H)
    assert score.centroid_error_m == pytest.approx(H)  # the blocks' centroids are a column apart
    with pytest.raises(ValueError, match="only one"):
        metrics.boundary_distances(grid, a, np.zeros(N * N, bool))


def test_score_frame_missing_and_absent_patches(grid):
    a = block(2, 5, 2, 5)
    empty = np.zeros(N * N, bool)
    scores = metrics.score_frame(grid, 1.0, {"index": a, "thumb": empty}, {"index": a, "palm": a})
    by_label = {s.label: s for s in scores}
    assert set(by_label) == {"index", "palm"}  # thumb is empty on both sides: not scored
    assert by_label["index"].iou == pytest.approx(1.0)
    assert by_label["palm"].iou == 0.0 and math.isnan(by_label["palm"].boundary_mean_m)


def test_aggregate_pools_frames(grid):
    a, b = block(2, 5, 2, 5), block(2, 5, 3, 6)
    frames = [metrics.score_frame(grid, 0.1, {"index": a}, {"index": a}),
              metrics.score_frame(grid, 0.2, {"index": a}, {"index": b})]
    agg = metrics.aggregate("s", "m", frames)
    iou_shift = 12 / 20
    assert agg.frames == 2 and agg.patches_scored == 2
    assert agg.mean_iou == pytest.approx((1 + iou_shift) / 2)
    assert agg.min_iou == pytest.approx(iou_shift)
    # Pooled distances: 24 zeros (identical frame) + 12 zeros + 12 at H.
    assert agg.boundary_mean_mm == pytest.approx(12 * H / 48 * 1e3)
    assert agg.missed == 0
    assert agg.centroid_mean_mm == pytest.approx(H / 2 * 1e3)
    assert agg.per_label_iou == {"index": pytest.approx((1 + iou_shift) / 2)}
    assert [(p["time"], p["label"]) for p in agg.patches] == [(0.1, "index"), (0.2, "index")]
    assert agg.patches[1]["iou"] == pytest.approx(iou_shift)
    assert agg.patches[1]["true_area_mm2"] == pytest.approx(16 * H * H * 1e6)


def test_evaluate_skips_keyframe_times(grid):
    a = block(2, 5, 2, 5)
    seen = []

    def predict(i, t):
        seen.append(t)
        return {"index": a}

    score = metrics.evaluate(grid, "s", "m", [0.0, 0.1, 0.2], predict, lambda t: {"index": a},
                             keyframe_times=[0.0, 0.2])
    assert seen == [0.1] and score.frames == 1 and score.mean_iou == 1.0


def test_nearest_keyframe_baseline(grid):
    a, b = block(2, 5, 2, 5), block(6, 9, 6, 9)
    k0 = Keyframe.from_masks({"index": a}, time=0.0)
    k1 = Keyframe.from_masks({"index": b, "palm": a}, time=2.0)
    assert np.array_equal(metrics.nearest_keyframe_membership([k0, k1], 0.9)["index"], a)
    near_end = metrics.nearest_keyframe_membership([k0, k1], 1.1)
    assert set(near_end) == {"index", "palm"} and np.array_equal(near_end["index"], b)
    assert set(metrics.nearest_keyframe_membership([k0, k1], 1.0)) == {"index"}  # tie: earlier
    with pytest.raises(ValueError, match="at least one keyframe"):
        metrics.nearest_keyframe_membership([], 0.0)


def test_bad_mask_shape_is_named(grid):
    with pytest.raises(ValueError, match=r"predicted mask has shape \(3,\)"):
        metrics.area_iou(grid, np.zeros(3, bool), np.zeros(N * N, bool))
