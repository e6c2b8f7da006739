"""Isolate the scanned object in one RGB-D view (paper IV.B, segmentation steps 1-5).

1. back-project the aligned depth with the colour intrinsics and cull by depth (near/far);
2. find the table plane by RANSAC;
3. take the table's planar convex hull and its normal (oriented toward the camera);
4. grow a box from the hull along the normal (up to a height limit);
5. keep the points above a minimum height inside the box: that drops the turntable disk, whose
   height comes from the rig description or from a second plane fit parallel to the table.

Everything is in the camera frame (OpenCV: x right, y down, z forward), metres.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import open3d as o3d
from scipy.spatial import ConvexHull

from ct_capture.camera import Intrinsics as CameraIntrinsicsM
from ct_capture.camera import deproject


class ReconstructionError(ValueError):
    """Bad input or a stage that cannot give a trustworthy result; the message names the problem."""


class Intrinsics(Protocol):
    """Pinhole colour intrinsics (ct_mesh.render.PinholeCamera satisfies this)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass
class SegmentOptions:
    """Parameters of the object segmentation; lengths in metres."""

    near: float = 0.12                 # depth culling: closer points are dropped
    far: float = 0.9                   # depth culling: farther points are dropped
    plane_distance: float = 0.004      # RANSAC inlier distance for the table plane
    plane_iterations: int = 400
    ransac_points: int = 30000         # RANSAC runs on a random subset of this many points
    pixel_stride: int = 0              # use every n-th pixel in both directions; 0: about voxel_size / 2 apart
    # table normal expected in the camera frame: the rig's camera pose if known, else "camera upright"
    expected_up: np.ndarray | None = field(default_factory=lambda: np.array([0.0, -1.0, 0.0]))
    max_normal_angle_deg: float = 50.0  # a plane farther than this from expected_up is not the table
    disk_height: float | None = None   # turntable top above the table, if the rig knows it
    max_disk_height: float = 0.05      # a second parallel plane fit looks for the disk below this
    height_margin: float = 0.003       # object points start this far above the table/disk
    max_height: float = 0.4            # the box grown from the table ends here
    hull_margin: float = 0.03          # the box's footprint is the table hull shrunk by this
    cluster_distance: float = 0.006    # object points farther apart than this are separate clusters
    voxel_size: float = 0.002          # object cloud downsampling for registration
    min_object_points: int = 300       # fewer (after downsampling) means the object is not in view
    outlier_neighbours: int = 16       # statistical outlier removal (flying pixels at edges)
    outlier_std_ratio: float = 2.5


@dataclass
class TablePlane:
    """The table plane n.p + d = 0 in the camera frame, n pointing toward the camera."""

    normal: np.ndarray                 # (3,) unit
    offset: float                      # d; the camera centre is at height d > 0 above the table
    hull_points: np.ndarray            # (K,3) convex hull of the table inliers, on the plane
    inlier_count: int

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed height of camera-frame points above the table, metres."""
        return points @ self.normal + self.offset


@dataclass
class SegmentedView:
    """The object points of one view and how they were found."""

    view_index: int
    object_cloud: o3d.geometry.PointCloud   # camera frame, coloured, voxel-downsampled, outliers removed
    object_mask: np.ndarray                 # (H,W) bool: pixels (on the sampling stride's grid) kept as object
    table: TablePlane
    disk_height: float | None               # turntable top above the table (known or fitted), metres
    counts: dict[str, int] = field(default_factory=dict)  # points after each step

    @property
    def centroid(self) -> np.ndarray:
        """Centroid of the object points (camera frame, metres)."""
        return np.asarray(self.object_cloud.points).mean(axis=0)


def metric_intrinsics(intr: Intrinsics) -> CameraIntrinsicsM:
    """ct_capture Intrinsics with depth_scale 1 (depth images in metres) for the same camera."""
    return CameraIntrinsicsM(int(intr.width), int(intr.height), float(intr.fx), float(intr.fy), float(intr.cx),
                             float(intr.cy), depth_scale=1.0)


def _fit_table(points: np.ndarray, opts: SegmentOptions, view_index: int) -> tuple[np.ndarray, float, np.ndarray]:
    """RANSAC the table plane; returns normal, offset, inlier indices. Skips planes far from expected_up."""
    remaining = np.arange(len(points))
    rng = np.random.default_rng(view_index)
    for _ in range(4):
        if len(remaining) < 100:
            break
        # RANSAC on a random subset (speed at 720p), inliers then counted over every point
        sub = remaining if len(remaining) <= opts.ransac_points else \
            rng.choice(remaining, opts.ransac_points, replace=False)
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[sub]))
        model, _ = pcd.segment_plane(opts.plane_distance, 3, opts.plane_iterations)
        n = np.asarray(model[:3], dtype=np.float64)
        d = float(model[3])
        scale = np.linalg.norm(n)
        n, d = n / scale, d / scale
        if d < 0:  # orient toward the camera (origin on the positive side)
            n, d = -n, -d
        dist = np.abs(points[remaining] @ n + d)
        inliers = remaining[dist <= opts.plane_distance]
        # least-squares refinement on the inliers (RANSAC's plane is from 3 points)
        q = points[inliers]
        c = q.mean(axis=0)
        n2 = np.linalg.svd(q - c, full_matrices=False)[2][2]
        n2 = n2 if n2 @ n > 0 else -n2
        n, d = n2, float(-n2 @ c)
        if opts.expected_up is None:
            return n, d, inliers
        up = np.asarray(opts.expected_up, dtype=np.float64)
        angle = np.degrees(np.arccos(np.clip(n @ up / np.linalg.norm(up), -1, 1)))
        if angle <= opts.max_normal_angle_deg:
            return n, d, inliers
        remaining = np.setdiff1d(remaining, inliers)  # a wall or an object face: try the next plane
    raise ReconstructionError(
        f"no table plane in view {view_index}: no plane within {opts.max_normal_angle_deg:.0f} deg "
        "of the expected table normal (is the camera looking at the table?)")


def _plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def _fit_disk(points: np.ndarray, heights: np.ndarray, table_n: np.ndarray, opts: SegmentOptions) -> float | None:
    """Height of a plane parallel to the table below max_disk_height (the turntable top), if any."""
    low = (heights > opts.height_margin) & (heights < opts.max_disk_height)
    if low.sum() < 200:
        return None
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[low]))
    model, inliers = pcd.segment_plane(opts.plane_distance * 0.5, 3, opts.plane_iterations)
    n = np.asarray(model[:3]) / np.linalg.norm(model[:3])
    if abs(n @ table_n) < np.cos(np.radians(8.0)) or len(inliers) < 150:
        return None
    return float(np.median(heights[low][np.asarray(inliers)]))


def segment_view(color: np.ndarray, depth_m: np.ndarray, intrinsics: Intrinsics,
                 opts: SegmentOptions | None = None, view_index: int = 0,
                 table: TablePlane | None = None) -> SegmentedView:
    """Object points of one aligned RGB-D view (colour RGB uint8, depth metres) above the table.

    `table`: the plane found in another view of the same scan. The camera and the table do not move
    while the turntable turns, so it is reused when at least half as many points lie on it here
    (RANSAC and the hull were a third of the segmentation's time); otherwise the plane is fitted.
    """
    opts = opts or SegmentOptions()
    if depth_m.shape != color.shape[:2]:
        raise ReconstructionError(
            f"view {view_index}: depth {depth_m.shape} and colour {color.shape[:2]} are not aligned")
    depth = np.where((depth_m >= opts.near) & (depth_m <= opts.far), depth_m, 0).astype(np.float64)
    counts = {"valid_depth": int((depth_m > 0).sum())}
    zc = depth[depth.shape[0] // 4: 3 * depth.shape[0] // 4, depth.shape[1] // 4: 3 * depth.shape[1] // 4]
    z_typ = float(np.median(zc[zc > 0])) if (zc > 0).any() else 0.5
    stride = opts.pixel_stride or max(1, int(round(opts.voxel_size * intrinsics.fx / (2 * z_typ))))
    p, rc = deproject(depth, metric_intrinsics(intrinsics), stride=stride)
    pix = rc[:, 0] * depth_m.shape[1] + rc[:, 1]
    counts["depth_culled"] = int(len(p))
    if counts["depth_culled"] < 500:
        raise ReconstructionError(
            f"view {view_index}: only {counts['depth_culled']} points between {opts.near} m and {opts.far} m "
            "(depth culling); is the depth image empty or in the wrong unit?")
    inliers = None
    if table is not None:
        n, d = table.normal, table.offset
        heights = p @ n + d
        inliers = np.flatnonzero(np.abs(heights) <= opts.plane_distance)
        if len(inliers) < 0.5 * table.inlier_count:
            inliers = None  # the view does not show that table: fit its own
    if inliers is None:
        n, d, inliers = _fit_table(p, opts, view_index)
        heights = p @ n + d
    counts["table_inliers"] = int(len(inliers))
    # convex hull of the table inliers in plane coordinates
    u_ax, v_ax = _plane_basis(n)
    if table is not None and n is table.normal:
        hull_points = table.hull_points
        hull = ConvexHull(np.stack([hull_points @ u_ax, hull_points @ v_ax], axis=1))
    else:
        hull = ConvexHull(np.stack([p[inliers] @ u_ax, p[inliers] @ v_ax], axis=1))
        hull_points = p[inliers][hull.vertices] - np.outer(heights[inliers][hull.vertices], n)
    # inside the hull shrunk by hull_margin: the table's rim touches walls and clutter
    eq = hull.equations  # rows (a, b, c): a*u + b*v + c <= 0 inside, (a, b) unit
    # only points above the table can be the object: the hull test on those (the table is most of the image)
    cand = np.flatnonzero((heights > opts.height_margin) & (heights <= opts.max_height))
    cu, cv = p[cand] @ u_ax, p[cand] @ v_ax
    # A point nearer the hull's centre than every shrunk facet is inside them all: only the others are
    # tested facet by facet (the same result; the loop over the facets was a fifth of the segmentation).
    centre = hull.points[hull.vertices].mean(axis=0)
    r_in = float(np.min(-(eq[:, :2] @ centre + eq[:, 2]))) - opts.hull_margin
    rest = np.flatnonzero((cu - centre[0]) ** 2 + (cv - centre[1]) ** 2 >= r_in ** 2) if r_in > 0 \
        else np.arange(len(cand))
    ok = np.ones(len(rest), dtype=bool)
    for a, b, c in eq:  # per facet: elementwise is ~10x faster than a (N,2)x(2,K) BLAS product here
        ok &= cu[rest] * a + cv[rest] * b + c <= -opts.hull_margin
    inside = np.ones(len(cand), dtype=bool)
    inside[rest] = ok
    in_box = np.zeros(len(p), dtype=bool)
    in_box[cand[inside]] = True
    counts["in_box"] = int(in_box.sum())
    disk = opts.disk_height if opts.disk_height is not None else _fit_disk(p[in_box], heights[in_box], n, opts)
    floor = (disk if disk is not None else 0.0) + opts.height_margin
    sel = in_box & (heights > floor)
    counts["above_floor"] = int(sel.sum())
    table = TablePlane(normal=n, offset=d, hull_points=hull_points, inlier_count=len(inliers))
    if counts["above_floor"] < opts.min_object_points:
        raise ReconstructionError(
            f"object not in view: {counts['above_floor']} points above the table in view {view_index}")
    cols = color.reshape(-1, 3)[pix[sel]].astype(np.float64) / 255.0
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[sel]))
    cloud.colors = o3d.utility.Vector3dVector(cols)
    if opts.voxel_size > 0:
        cloud = cloud.voxel_down_sample(opts.voxel_size)
    counts["downsampled"] = len(cloud.points)
    if opts.outlier_neighbours > 0 and len(cloud.points) > opts.outlier_neighbours:
        cloud, _ = cloud.remove_statistical_outlier(opts.outlier_neighbours, opts.outlier_std_ratio)
    if opts.cluster_distance > 0 and len(cloud.points) > 0:
        # keep the object: of the clusters with min_object_points or more (else the largest), the one nearest
        # the optical axis (the camera is aimed at the object; a strip of wall or clutter lies off-centre;
        # a clamp in front of a thin object is nearer the axis but smaller)
        eps = max(opts.cluster_distance, 4.0 * stride * z_typ / intrinsics.fx, 1.5 * opts.voxel_size)
        lab = np.asarray(cloud.cluster_dbscan(eps, 5))
        if (lab >= 0).any():
            sizes = np.bincount(lab[lab >= 0])
            pts_c = np.asarray(cloud.points)
            best, best_angle = -1, np.inf
            for k in np.flatnonzero(sizes >= min(sizes.max(), opts.min_object_points)):
                c = pts_c[lab == k].mean(axis=0)
                angle = np.arccos(np.clip(c[2] / np.linalg.norm(c), -1, 1))
                if angle < best_angle:
                    best, best_angle = int(k), angle
            counts["clusters"] = int(len(sizes))
            cloud = cloud.select_by_index(np.flatnonzero(lab == best).tolist())
    counts["object_points"] = len(cloud.points)
    if counts["object_points"] < opts.min_object_points:
        raise ReconstructionError(
            f"object not in view: {counts['object_points']} points above the table in view {view_index}")
    mask = np.zeros(depth_m.size, dtype=bool)
    mask[pix[sel]] = True
    return SegmentedView(view_index=view_index, object_cloud=cloud, object_mask=mask.reshape(depth_m.shape),
                         table=table, disk_height=disk, counts=counts)
