"""From a scan bag and the CAD mesh to a vertex-coloured mesh and an annotated keyframe.

Stages (each reports progress as (stage, fraction of the whole job, detail)):
reading (bag, view and frame selection) -> segmenting -> registering -> coloring -> labelling.
`reconstruct()` computes everything in memory; `write_outputs()` writes the files, never
overwriting anything (report.py draws the report image).
"""
from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ct_capture.bag import ScanBagError, ScanBagReader, ScanViewRecord
from ct_capture.topics import COLOR_INFO_TOPIC, COLOR_TOPIC, DEPTH_TOPIC, JOINT_STATES_TOPIC, VIEWS_TOPIC
from ct_mesh.keyframe import Keyframe, save_keyframe
from ct_mesh.mesh import MeshError, ObjectMesh, load_mesh, save_mesh

from .colormap import ColoredMesh, ColorOptions, color_mesh, vertex_visibility
from .patches import PatchOptions, PatchSegmentation, activation_score, label_confidence, segment_patches
from .register import (
    RegisterOptions,
    RigPrior,
    ShapeFit,
    ViewRegistration,
    check_mesh_size,
    fit_shape,
    pose_error,
    refine_view,
    register_view,
    residual_stats,
)
from .segment import Intrinsics, ReconstructionError, SegmentedView, SegmentOptions, TablePlane, segment_view

Progress = Callable[[str, float, str], None]

REQUIRED_TOPICS = (COLOR_TOPIC, DEPTH_TOPIC, COLOR_INFO_TOPIC, VIEWS_TOPIC)

# fraction of the whole job at the start of each stage
STAGE_START = {"reading": 0.0, "segmenting": 0.25, "registering": 0.4, "coloring": 0.65, "labelling": 0.9,
               "done": 1.0}


@dataclass
class ReconstructOptions:
    """Everything reconstruct() can be told; lengths metres, angles radians, times seconds."""

    view_count: int = 12               # views used (equal turntable increments); 0: every usable view
    max_velocity: float = 0.02         # frames taken while the turntable turned faster (rad/s) are skipped
    min_sharpness_ratio: float = 0.5   # frames blurrier than this x the sharpest of their view are skipped
    extra_views: int = 4               # at most this many views added where the colouring is poor
    min_colored_fraction: float = 0.75  # below this, extra views are tried
    max_failed_views: int = 0          # views whose ICP fails are dropped up to this count, else an error
    # warn when the fitted object differs from its CAD by more (per axis): 0.7 %, so that a true 1 % is
    # caught with the fit's error of about 0.3 % (ct-bench-reconstruct --stress; matched CADs fit within 0.2 %)
    warn_cad_mismatch: float = 0.007
    # a view whose ICP pose moves the CAD's vertices by more than this (RMS, m) from where the joint fit
    # of all views on the turntable puts them converged in a wrong minimum (a clamp's points biased its
    # start): it is re-registered from the joint pose, with a note
    max_view_disagreement: float = 0.003
    # warn when a view that sees a patch calls less than this fraction of it activated (its colour
    # disagrees with the consensus that made the patch)
    min_patch_agreement: float = 0.5
    keyframe_time: float = 0.0         # stored in the keyframe, seconds
    labels_file: str | None = None
    override_file: str | None = None
    rig: RigPrior | None = None        # rig prior; None: identity placement, azimuth searched, disk fitted
    segment: SegmentOptions = field(default_factory=SegmentOptions)
    register: RegisterOptions = field(default_factory=RegisterOptions)
    color: ColorOptions = field(default_factory=ColorOptions)
    patches: PatchOptions = field(default_factory=PatchOptions)


@dataclass
class ViewFrame:
    """The frame chosen for one scan view."""

    record: ScanViewRecord
    color: np.ndarray          # (H,W,3) uint8 RGB
    depth_m: np.ndarray        # (H,W) float32 metres
    stamp_ns: int
    sharpness: float           # variance of the Laplacian of the grey image
    velocity: float            # turntable speed at capture, rad/s


@dataclass
class ProcessedView:
    """A view through segmentation and registration."""

    frame: ViewFrame
    segmented: SegmentedView
    registration: ViewRegistration

    @property
    def index(self) -> int:
        """The scan's view index."""
        return self.frame.record.view_index


@dataclass
class ReconstructionResult:
    """What a reconstruction produced, in memory."""

    mesh: ObjectMesh
    intrinsics: Intrinsics
    views: list[ProcessedView]
    colored: ColoredMesh
    patches: PatchSegmentation
    keyframe: Keyframe
    keyframe_name: str
    trial_id: str
    timings: dict[str, float]
    notes: list[str]
    skipped: dict[int, str]            # view index -> why it was not used
    shape: ShapeFit | None = None      # the CAD-object mismatch fit (None: not estimated)
    warnings: list[str] = field(default_factory=list)  # what the user must check (quality report)

    def _patch_point(self, i: int) -> list[float]:
        """A vertex of patch i near its centroid (object frame, metres): what a labels file points at."""
        idx = np.flatnonzero(self.patches.labels == i)
        p = self.mesh.vertices[idx]
        return [round(float(x), 5) for x in p[np.argmin(np.linalg.norm(p - p.mean(axis=0), axis=1))]]

    def quality(self) -> dict:
        """Figures of merit (mirrors ct_interfaces/msg/ReconstructionQuality, plus detail)."""
        return {
            "view_indices": [v.index for v in self.views],
            "view_angles_rad": [v.frame.record.angle for v in self.views],
            "icp_fitness": [v.registration.fitness for v in self.views],
            "icp_rmse": [v.registration.inlier_rmse for v in self.views],
            "colored_vertex_fraction": self.colored.colored_fraction,
            "activated_fraction": self.patches.activated_fraction,
            "patch_count": len(self.patches.names),
            "patch_names": list(self.patches.names),
            "patch_areas_m2": [float(self.mesh.vertex_areas[self.patches.labels == i].sum())
                               for i in range(len(self.patches.names))],
            "patch_points": [self._patch_point(i) for i in range(len(self.patches.names))],
            "score_threshold": self.patches.threshold,
            "color_method": self.colored.method,
            "vertex_count": int(len(self.mesh.vertices)),
            "mesh_hash": self.mesh.content_hash,
            "keyframe_name": self.keyframe_name,
            "trial_id": self.trial_id,
            "keyframe_time": self.keyframe.time,
            "timings_s": self.timings,
            "skipped_views": {str(k): v for k, v in self.skipped.items()},
            "cad_scale": self.shape.scale.tolist() if self.shape else None,
            "cad_mismatch": self.shape.mismatch if self.shape else None,
            "residuals_to_cad": residual_stats(self.shape.residuals_before) if self.shape else {},
            "residuals_to_scaled_cad": residual_stats(self.shape.residuals_after) if self.shape else {},
            "patch_view_counts": [float(np.median(self.colored.view_counts[self.patches.labels == i]))
                                  for i in range(len(self.patches.names))],
            "warnings": self.warnings,
            "notes": self.notes,
        }


def laplacian_variance(color: np.ndarray) -> float:
    """Variance of the 4-neighbour Laplacian of the grey image: low means blurred."""
    g = color.sum(axis=2, dtype=np.int16)  # 3 x grey: exact in int16, and 4x cheaper than a float mean
    lap = g[1:-1, :-2] + g[1:-1, 2:] + g[:-2, 1:-1] + g[2:, 1:-1] - 4 * g[1:-1, 1:-1]
    return float(lap.var(dtype=np.float64)) / 9.0


def select_views(records: list[ScanViewRecord], count: int) -> list[ScanViewRecord]:
    """`count` views at about equal turntable increments (all of them if count is 0 or too large)."""
    records = sorted(records, key=lambda r: r.angle)
    if count <= 0 or count >= len(records):
        return records
    ang = np.mod([r.angle for r in records], 2 * np.pi)
    start = ang[0]
    chosen: list[int] = []
    for k in range(count):
        target = np.mod(start + k * 2 * np.pi / count, 2 * np.pi)
        d = np.abs(np.angle(np.exp(1j * (ang - target))))
        d[chosen] = np.inf
        chosen.append(int(np.argmin(d)))
    return [records[i] for i in sorted(chosen, key=lambda i: ang[i])]


def _emit(progress: Progress | None, stage: str, within: float, detail: str) -> None:
    if progress is None:
        return
    stages = list(STAGE_START)
    a = STAGE_START[stage]
    b = STAGE_START[stages[min(stages.index(stage) + 1, len(stages) - 1)]]
    progress(stage, float(a + (b - a) * min(max(within, 0.0), 1.0)), detail)


def read_scan(bag: str | os.PathLike, opts: ReconstructOptions, progress: Progress | None = None
              ) -> tuple[Intrinsics, dict[int, ViewFrame], list[ScanViewRecord], dict[int, str]]:
    """Intrinsics, the best frame per view (still, sharp), the view records and why views were skipped."""
    try:
        reader = ScanBagReader(bag)
    except ScanBagError as exc:
        raise ReconstructionError(str(exc)) from None
    with reader:
        topics = reader.topics()
        missing = [t for t in REQUIRED_TOPICS if topics.get(t, ("", 0))[1] == 0]
        if missing:
            raise ReconstructionError(
                f"scan bag {bag} lacks the topics {', '.join(missing)} (it has: {', '.join(sorted(topics)) or 'none'})")
        intr = reader.camera_info()
        records = reader.views()
        joints = reader.joint_states() if topics.get(JOINT_STATES_TOPIC, ("", 0))[1] else None
        by_index = {r.view_index: r for r in records}
        best: dict[int, ViewFrame] = {}
        skipped: dict[int, str] = {}
        candidates: dict[int, int] = {}  # view -> frames seen
        total = max(1, reader.frame_count())
        for n, fr in enumerate(reader.frames()):
            _emit(progress, "reading", (n + 1) / total, f"frame {n + 1}/{total}")
            if fr.view_index is None or fr.view_index not in by_index:
                continue
            vel = 0.0
            if joints is not None and len(joints.stamps_ns):
                near = np.abs(joints.stamps_ns - fr.stamp_ns) <= 60_000_000
                vel = float(np.abs(joints.velocities[near]).max()) if near.any() else \
                    float(abs(np.interp(fr.stamp_ns, joints.stamps_ns, joints.velocities)))
            sharp = laplacian_variance(fr.color)
            candidates[fr.view_index] = candidates.get(fr.view_index, 0) + 1
            if vel > opts.max_velocity:
                continue
            cur = best.get(fr.view_index)
            if cur is None or sharp > cur.sharpness:
                if fr.depth.shape != fr.color.shape[:2]:
                    raise ReconstructionError(
                        f"scan bag {bag}: depth {fr.depth.shape} is not aligned to colour {fr.color.shape[:2]}")
                best[fr.view_index] = ViewFrame(by_index[fr.view_index], fr.color, fr.depth_m, fr.stamp_ns,
                                                sharp, vel)
    for idx in candidates:
        if idx not in best:
            skipped[idx] = f"every frame taken while the turntable moved (> {opts.max_velocity} rad/s)"
    for r in records:
        if r.view_index not in candidates:
            skipped[r.view_index] = "no frames recorded"
    # a whole view blurred relative to the scan's other views
    if best:
        med = float(np.median([f.sharpness for f in best.values()]))
        for idx, f in list(best.items()):
            if f.sharpness < opts.min_sharpness_ratio * med:
                skipped[idx] = (f"blurred (Laplacian variance {f.sharpness:.1f} < {opts.min_sharpness_ratio} x "
                                f"median {med:.1f})")
                del best[idx]
    if not best:
        raise ReconstructionError(f"scan bag {bag}: no usable view ({len(records)} views recorded; "
                                  + "; ".join(f"view {k}: {v}" for k, v in sorted(skipped.items())) + ")")
    return intr, best, records, skipped


def _segment_options(opts: ReconstructOptions) -> SegmentOptions:
    s = opts.segment
    if opts.rig is not None:
        if opts.rig.world_from_camera is not None:
            s = replace(s, expected_up=opts.rig.world_from_camera[:3, :3].T[:, 2],
                        max_normal_angle_deg=min(s.max_normal_angle_deg, 25.0))
        if opts.rig.turntable_height is not None and s.disk_height is None:
            s = replace(s, disk_height=opts.rig.turntable_height)
    return s


def process_view(frame: ViewFrame, intr: Intrinsics, opts: ReconstructOptions,
                 table: TablePlane | None = None) -> tuple[SegmentedView, float]:
    """Segment one view (`table`: another view's table plane, to reuse); the segmented view and its seconds."""
    t0 = time.perf_counter()
    seg = segment_view(frame.color, frame.depth_m, intr, _segment_options(opts), frame.record.view_index, table)
    return seg, time.perf_counter() - t0


def reconstruct(scan_bag: str | os.PathLike, cad_mesh: str | os.PathLike | ObjectMesh,
                labels: str | os.PathLike | None = None, options: ReconstructOptions | None = None,
                progress: Progress | None = None) -> ReconstructionResult:
    """Scan bag + CAD mesh -> coloured mesh, patches and annotated keyframe (nothing is written)."""
    opts = options or ReconstructOptions()
    if labels is not None:
        opts = replace(opts, labels_file=str(labels))
    timings: dict[str, float] = {}
    notes: list[str] = []
    t_all = time.perf_counter()
    if isinstance(cad_mesh, ObjectMesh):
        mesh = cad_mesh
    else:
        try:
            mesh = load_mesh(cad_mesh)
        except (MeshError, OSError, ValueError) as exc:
            raise ReconstructionError(f"CAD mesh {cad_mesh}: {exc}") from None
    if opts.labels_file:  # read it now: a bad labels file should fail before minutes of work
        from .patches import load_labels
        load_labels(opts.labels_file)
    prior = opts.rig or RigPrior(placement_rotation=np.eye(3))
    if opts.rig is None:
        notes.append("no rig file: identity placement, camera azimuth searched, turntable disk fitted")

    # -- reading ------------------------------------------------------------------------------
    t0 = time.perf_counter()
    _emit(progress, "reading", 0.0, f"opening {scan_bag}")
    intr, frames, records, skipped = read_scan(scan_bag, opts, progress)
    usable = [r for r in records if r.view_index in frames]
    chosen = select_views(usable, opts.view_count)
    spare = [r for r in usable if r not in chosen]
    keyframe_name = records[0].keyframe_name if records else ""
    trial_id = records[0].trial_id if records else ""
    timings["reading"] = time.perf_counter() - t0

    # -- segmenting + registering (per view) ---------------------------------------------------
    t_seg = t_reg = 0.0
    processed: list[ProcessedView] = []
    failures: list[str] = []
    segs: list[tuple[ViewFrame, SegmentedView]] = []
    for k, r in enumerate(chosen):
        _emit(progress, "segmenting", k / len(chosen), f"view {r.view_index}")
        try:
            seg, dt = process_view(frames[r.view_index], intr, opts, segs[0][1].table if segs else None)
        except ReconstructionError as exc:
            if opts.max_failed_views == 0:
                raise
            failures.append(str(exc))  # counted with the ICP failures against max_failed_views
            skipped[r.view_index] = str(exc)
            continue
        t_seg += dt
        segs.append((frames[r.view_index], seg))
    _emit(progress, "segmenting", 1.0, f"{len(segs)} views segmented")
    if not segs:
        raise ReconstructionError("no view could be segmented: " + "; ".join(failures))
    check_mesh_size(mesh, [s for _, s in segs], prior)
    yaw: float | None = None
    for k, (fr, seg) in enumerate(segs):
        _emit(progress, "registering", k / len(segs), f"view {fr.record.view_index}")
        t0 = time.perf_counter()
        reg = register_view(mesh, seg, intr, fr.record.angle, prior, opts.register, yaw=yaw)
        t_reg += time.perf_counter() - t0
        if prior.world_from_camera is None and reg.converged and yaw is None:
            yaw = _found_yaw(prior, reg, seg, fr.record.angle)  # later views start from the found azimuth
        if not reg.converged:
            why = (f"fitness {reg.fitness:.2f} < {opts.register.min_fitness}" if reg.fitness < opts.register.min_fitness
                   else f"RMSE {reg.inlier_rmse * 1000:.1f} mm > {opts.register.max_rmse * 1000:.1f} mm")
            failures.append(f"ICP did not converge in view {fr.record.view_index} ({why})")
            skipped[fr.record.view_index] = failures[-1]
            continue
        processed.append(ProcessedView(fr, seg, reg))
    _emit(progress, "registering", 1.0, f"{len(processed)} views registered")
    if failures:
        icp_failures = [f for f in failures if f.startswith("ICP")]
        if len(icp_failures) > len(segs) / 2:
            raise ReconstructionError(
                f"the mesh does not match the scanned object: ICP failed in {len(icp_failures)} of {len(segs)} views "
                f"({'; '.join(icp_failures[:3])}{'; ...' if len(icp_failures) > 3 else ''})")
        if len(failures) > opts.max_failed_views:
            raise ReconstructionError("; ".join(failures))
        notes.append(f"dropped {len(failures)} views: " + "; ".join(failures))
    timings["segmenting"] = t_seg
    timings["registering"] = t_reg

    # -- the object vs its CAD: a joint fit on the turntable with a per-axis scale -----------------
    t0 = time.perf_counter()
    shape, seen_mesh = None, mesh
    if opts.register.estimate_scale != "none" and len(processed) >= 3:
        try:
            shape = fit_shape(mesh, [np.asarray(v.segmented.object_cloud.points) for v in processed],
                              [v.frame.record.angle for v in processed],
                              [v.registration.camera_from_object for v in processed], prior,
                              per_axis=opts.register.estimate_scale == "per_axis",
                              supports=[(v.segmented.table.normal, v.segmented.table.offset, v.segmented.disk_height)
                                        for v in processed] if all(v.segmented.disk_height is not None
                                                                   for v in processed) else None)
        except ReconstructionError as exc:
            notes.append(f"CAD-object mismatch not estimated: {exc}")
    if shape is not None:
        processed = _reconcile_views(mesh, processed, shape, intr, opts, notes)
    if shape is not None and shape.mismatch > opts.register.apply_scale_above:
        seen_mesh = shape.scaled(mesh)
        notes.append("coloured with the CAD scaled by " + " / ".join(f"{x:.4f}" for x in shape.scale)
                     + " (x / y / z, fitted over all views)")
        refined = []
        # From each view's own ICP pose, not the joint one: on surfaces of revolution the joint pose
        # moved the rotation ICP had locked to the recorded angle (flashlight: 0.04 -> 2.3 deg).
        for v in processed:
            reg = refine_view(seen_mesh, v.segmented, intr, v.registration.camera_from_object, opts.register)
            refined.append(ProcessedView(v.frame, v.segmented, reg if reg.converged else v.registration))
        processed = refined
    timings["shape_fit"] = time.perf_counter() - t0

    # -- coloring -----------------------------------------------------------------------------
    t0 = time.perf_counter()
    _emit(progress, "coloring", 0.0, f"{len(processed)} views")
    colored = _color(seen_mesh, processed, intr, opts)
    if colored.colored_fraction < opts.min_colored_fraction and spare and opts.extra_views > 0:
        added = _extra_views(seen_mesh, processed, spare, frames, intr, opts, prior, yaw, colored)
        if added:
            notes.append(f"coloured fraction {colored.colored_fraction:.2f} < {opts.min_colored_fraction}: added "
                         f"views {', '.join(str(v.index) for v in added)}")
            processed = sorted(processed + added, key=lambda v: v.frame.record.angle)
            colored = _color(seen_mesh, processed, intr, opts)
    notes += colored.notes
    for k, why in colored.rejected_views.items():
        notes.append(f"view {processed[k].index}: colours left out ({why}); its geometry was used")
        skipped[processed[k].index] = f"colours left out: {why}"
    timings["coloring"] = time.perf_counter() - t0
    _emit(progress, "coloring", 1.0, f"{colored.colored_fraction:.0%} of vertices coloured ({colored.method})")

    # -- labelling ----------------------------------------------------------------------------
    t0 = time.perf_counter()
    _emit(progress, "labelling", 0.0, "classifying vertices")
    patches = segment_patches(mesh, colored.colors, colored.colored, opts.labels_file, opts.override_file,
                              opts.patches)
    notes += patches.notes
    keyframe = patches.keyframe(mesh, opts.keyframe_time)
    keyframe.confidence = label_confidence(patches.score, patches.threshold, colored.view_counts)
    keyframe.validate()
    timings["labelling"] = time.perf_counter() - t0
    warnings = quality_warnings(shape, patches, colored, opts, [v.index for v in processed])
    timings["total"] = time.perf_counter() - t_all
    _emit(progress, "done", 1.0, f"{len(patches.names)} patches: {', '.join(patches.names)}")
    return ReconstructionResult(mesh=mesh, intrinsics=intr, views=processed, colored=colored, patches=patches,
                                keyframe=keyframe, keyframe_name=keyframe_name, trial_id=trial_id,
                                timings=timings, notes=notes, skipped=skipped, shape=shape, warnings=warnings)


def quality_warnings(shape: ShapeFit | None, patches: PatchSegmentation, colored: ColoredMesh,
                     opts: ReconstructOptions, view_indices: list[int] | None = None) -> list[str]:
    """What the user must check: the CAD not matching the object, patches seen by fewer than 2 views,
    patches whose colour disagrees across views (`view_indices`: the scan's index of each coloured view)."""
    out = []
    if shape is not None and shape.mismatch > opts.warn_cad_mismatch:
        axes = " / ".join(f"{(x - 1) * 100:+.1f} %" for x in shape.scale)
        out.append(f"the CAD mesh does not match the object: the object is {axes} (x / y / z) of the CAD "
                   f"(> {opts.warn_cad_mismatch:.1%}); the patches were found on the CAD scaled to the object, "
                   f"check the mesh")
    for i, name in enumerate(patches.names):
        seen = colored.view_counts[patches.labels == i]
        if len(seen) and float(np.median(seen)) < 2:
            out.append(f"patch {name} is seen by fewer than 2 views (median {float(np.median(seen)):.0f}): "
                       f"its boundary rests on one view's colour")
    for i, name in enumerate(patches.names):
        agree = patch_view_agreement(patches.labels == i, patches.threshold, colored)
        low = {k: a for k, a in agree.items() if a < opts.min_patch_agreement}
        if low and len(agree) >= 2:
            others = [a for k, a in agree.items() if k not in low]
            seen_as = [f"view {view_indices[k] if view_indices else k} sees {a:.0%}" for k, a in low.items()]
            out.append(f"patch {name}'s colour disagrees across views: " + ", ".join(seen_as)
                       + f" of it activated (the other views {np.median(others) if others else 0:.0%}): a glare, "
                       "shadow, occluder or registration error there; check the patch in the report")
    return out


def patch_view_agreement(patch: np.ndarray, threshold: float, colored: ColoredMesh,
                         min_share: float = 0.2) -> dict[int, float]:
    """Per view that sees at least `min_share` of a patch's vertices (and 10): the fraction of them its own
    colours call activated (the patch's cross-view colour consistency)."""
    size = int(patch.sum())
    out = {}
    for k, (idx, c) in enumerate(colored.view_colors):
        mine = patch[idx]
        if mine.sum() >= max(10, min_share * size):
            out[k] = float(np.mean(activation_score(c[mine]) >= threshold))
    return out


def _found_yaw(prior: RigPrior, reg: ViewRegistration, seg: SegmentedView, angle: float) -> float:
    """The azimuth offset that makes the prior's initial rotation match a registered view."""
    best, best_err = 0.0, np.inf
    for y in np.linspace(0, 2 * np.pi, 360, endpoint=False):
        R = prior.initial_rotation(angle, seg.table.normal, yaw=y)
        err = np.linalg.norm(R - reg.camera_from_object[:3, :3])
        if err < best_err:
            best, best_err = float(y), err
    return best


def _reconcile_views(mesh: ObjectMesh, views: list[ProcessedView], shape: ShapeFit, intr: Intrinsics,
                     opts: ReconstructOptions, notes: list[str]) -> list[ProcessedView]:
    """Views whose ICP pose disagrees with the joint turntable fit, re-registered from the joint pose."""
    out = []
    for v, joint in zip(views, shape.camera_from_object):
        off = pose_error(v.registration.camera_from_object, joint, mesh.vertices)[0]
        if off <= opts.max_view_disagreement:
            out.append(v)
            continue
        try:
            reg = refine_view(mesh, v.segmented, intr, joint, opts.register)
        except ReconstructionError:
            reg = None
        if reg is not None and reg.converged and \
                pose_error(reg.camera_from_object, joint, mesh.vertices)[0] < off:
            notes.append(f"view {v.index}: its ICP pose was {off * 1000:.1f} mm off the joint fit of all views "
                         f"on the turntable; re-registered from the joint pose")
            out.append(ProcessedView(v.frame, v.segmented, reg))
        else:
            out.append(v)
    return out


def _color(mesh: ObjectMesh, views: list[ProcessedView], intr: Intrinsics, opts: ReconstructOptions) -> ColoredMesh:
    return color_mesh(mesh, [v.frame.color for v in views], [v.frame.depth_m for v in views], intr,
                      [v.registration.camera_from_object for v in views], opts.color)


def _extra_views(mesh: ObjectMesh, processed: list[ProcessedView], spare: list[ScanViewRecord],
                 frames: dict[int, ViewFrame], intr: Intrinsics, opts: ReconstructOptions, prior: RigPrior,
                 yaw: float | None, colored: ColoredMesh) -> list[ProcessedView]:
    """Spare views that see the most still-uncoloured vertices, while each adds >= 1 % of the mesh."""
    covered = colored.colored.copy()
    cands = []
    for r in spare:
        try:
            seg, _ = process_view(frames[r.view_index], intr, opts, processed[0].segmented.table if processed else None)
            reg = register_view(mesh, seg, intr, r.angle, prior, opts.register, yaw=yaw)
        except ReconstructionError:
            continue
        if reg.converged:
            vis = vertex_visibility(mesh, frames[r.view_index].depth_m, intr, reg.camera_from_object, opts.color)[0]
            cands.append((ProcessedView(frames[r.view_index], seg, reg), vis))
    added = []
    while cands and len(added) < opts.extra_views:
        gains = [int((vis & ~covered).sum()) for _, vis in cands]
        k = int(np.argmax(gains))
        if gains[k] < 0.01 * len(covered):
            break
        view, vis = cands.pop(k)
        covered |= vis
        added.append(view)
    return added


# ---------------------------------------------------------------------------------------------
# Output files
# ---------------------------------------------------------------------------------------------

@dataclass
class OutputPaths:
    """The files write_outputs() wrote."""

    colored_mesh: Path
    keyframe: Path
    keyframe_ply: Path
    report: Path
    patches_image: Path
    quality: Path

    def as_dict(self) -> dict[str, str]:
        """Field name -> path string."""
        return {k: str(v) for k, v in self.__dict__.items()}


def output_paths(out_dir: Path, stem: str) -> OutputPaths:
    """Output names for a stem; the first of stem, stem_1, stem_2, ... with no file already there."""
    for n in range(1000):
        s = stem if n == 0 else f"{stem}_{n}"
        p = OutputPaths(out_dir / f"{s}_colored.ply", out_dir / f"{s}_keyframe.npz", out_dir / f"{s}_keyframe.ply",
                        out_dir / f"{s}_report.png", out_dir / f"{s}_patches.png", out_dir / f"{s}_quality.json")
        if not any(x.exists() for x in p.__dict__.values()):
            return p
    raise ReconstructionError(f"{out_dir}: outputs {stem}_* exist up to {stem}_999; choose another folder")


def _publish(tmp: Path, final: Path) -> None:
    """Move a finished temp file to its name, refusing to replace an existing file."""
    try:
        os.link(tmp, final)  # atomic and fails if `final` exists: never overwrite
    except FileExistsError:
        raise ReconstructionError(f"{final} appeared while writing; it was left as it is") from None
    finally:
        tmp.unlink(missing_ok=True)


def write_outputs(result: ReconstructionResult, out_dir: str | os.PathLike, stem: str | None = None,
                  report: bool = True) -> OutputPaths:
    """Write coloured mesh PLY, keyframe (npz + ply), report and numbered-patch PNGs and quality JSON.

    Never overwrites: the stem gets a _1, _2, ... suffix when any of its files exists, and each file
    is hard-linked into place from a temp file (which fails rather than replace a file).
    """
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReconstructionError(f"cannot create output folder {out_dir}: {exc.strerror or exc}") from None
    if not os.access(out_dir, os.W_OK):
        raise ReconstructionError(f"output folder {out_dir} is not writable")
    stem = stem or "_".join(x for x in (result.trial_id, result.keyframe_name) if x) or "reconstruction"
    paths = output_paths(out_dir, stem)
    tmp = {k: v.with_name(f".{v.stem}.tmp{os.getpid()}{v.suffix}") for k, v in paths.__dict__.items()}
    written: list[Path] = []
    try:
        save_mesh(result.mesh, tmp["colored_mesh"], vertex_colors=result.colored.colors)
        save_keyframe(result.keyframe, tmp["keyframe"], mesh=result.mesh)
        save_keyframe(result.keyframe, tmp["keyframe_ply"], mesh=result.mesh)
        quality = result.quality()
        quality["files"] = {k: v for k, v in paths.as_dict().items()
                            if report or k not in ("report", "patches_image")}
        tmp["quality"].write_text(json.dumps(quality, indent=2))
        if report:
            from .report import draw_patch_image, draw_report
            draw_report(result, tmp["report"])
            draw_patch_image(result.mesh, result.patches.components, result.patches.component_names,
                             tmp["patches_image"])
        for k, final in paths.__dict__.items():
            if k in ("report", "patches_image") and not report:
                continue
            _publish(tmp[k], final)
            written.append(final)
    except BaseException:
        for final in written:  # all or nothing: a failed goal leaves no half set of outputs behind
            final.unlink(missing_ok=True)
        raise
    finally:
        for t in tmp.values():
            t.unlink(missing_ok=True)
    return paths
