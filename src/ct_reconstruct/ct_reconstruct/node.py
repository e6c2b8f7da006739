"""Reconstruct node `reconstructor`: the `/reconstructor/reconstruct` action runs the pipeline on a scan bag.

A goal names a scan bag, the CAD mesh and optionally a labels file; the node runs
`ct_reconstruct.pipeline.reconstruct()` with its parameters as the core's options, forwards the
core's progress as feedback, writes the outputs with `write_outputs()` (never overwriting) and
answers with their paths and the quality figures. One goal at a time: a goal sent while one runs is
rejected. Cancel is honoured between frames/views/stages up to the moment the files are written;
nothing is written before that, so a cancelled or failed goal leaves no output behind.

    ros2 run ct_reconstruct reconstruct_node --ros-args -p rig_file:=/path/rig_sim.yaml
    ros2 action send_goal --feedback /reconstructor/reconstruct ct_interfaces/action/Reconstruct \
        "{scan_bag_path: /data/t1_initial_20261212T090000, cad_mesh_path: /data/box.ply}"
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ct_interfaces.action import Reconstruct
from ct_interfaces.msg import ReconstructionQuality
from ct_ros.goals import Finished, GoalContext, GoalStopped, Outcome
from ct_ros.params import Param, ParameterTable
from ct_ros.paths import DATA_ROOTS, PathRefused, data_roots_param, resolve_under
from ct_ros.runtime import CtNode, run_node

from .colormap import ColorOptions
from .patches import PatchOptions
from .pipeline import ReconstructOptions, reconstruct, write_outputs
from .register import RegisterOptions
from .rig import load_rig_prior
from .segment import ReconstructionError, SegmentOptions

# Share of the goal's fraction the core's stages take; the rest is writing the files (the report
# image takes about as long as a small reconstruction).
CORE_SHARE = 0.95
COLOR_METHODS = ("projection", "rigid", "non_rigid")
MAX_VIEW_COUNT = 3600  # a scan has at most 3600 views (ct_capture.scan.make_plan)
MAX_KEYFRAME_TIME = 1e6  # seconds, as the interpolator's keyframe times (ct_interpolate.limits.MAX_TIME)

# Core options a deployment sets, as (parameter name, options section, field, description). The
# defaults are read from the core's dataclasses, so node and core cannot disagree.
_SECTIONS = {"": ReconstructOptions, "segment": SegmentOptions, "register": RegisterOptions,
             "color": ColorOptions, "patches": PatchOptions}
CORE_PARAMETERS: list[tuple[str, str, str, str]] = [
    ("max_velocity", "", "max_velocity",
     "frames taken while the turntable turned faster than this (rad/s) are skipped"),
    ("min_sharpness_ratio", "", "min_sharpness_ratio",
     "frames (and views) blurrier than this fraction of the sharpest / median are skipped"),
    ("extra_views", "", "extra_views", "at most this many extra views are added where colouring is poor"),
    ("min_colored_fraction", "", "min_colored_fraction", "below this coloured vertex fraction, extra views are tried"),
    ("max_failed_views", "", "max_failed_views",
     "views whose ICP fails are dropped up to this count, else the goal fails"),
    ("segment.near", "segment", "near", "depth culling: points closer than this to the camera are dropped, m"),
    ("segment.far", "segment", "far", "depth culling: points farther than this from the camera are dropped, m"),
    ("segment.plane_distance", "segment", "plane_distance", "RANSAC inlier distance of the table plane, m"),
    ("segment.max_disk_height", "segment", "max_disk_height",
     "the turntable disk is searched up to this height above the table, m (rig file: its height is used)"),
    ("segment.height_margin", "segment", "height_margin", "object points start this far above the table/disk, m"),
    ("segment.max_height", "segment", "max_height", "the box grown from the table ends this high above it, m"),
    ("segment.hull_margin", "segment", "hull_margin", "the box's footprint is the table's hull shrunk by this, m"),
    ("segment.cluster_distance", "segment", "cluster_distance",
     "object points farther apart than this are separate clusters, m"),
    ("segment.voxel_size", "segment", "voxel_size", "object cloud downsampling for registration, m"),
    ("segment.min_object_points", "segment", "min_object_points",
     "fewer object points (after downsampling) means the object is not in view"),
    ("register.min_fitness", "register", "min_fitness",
     "ICP fitness below this (fraction of object points matched) counts as not converged"),
    ("register.max_rmse", "register", "max_rmse", "ICP inlier RMSE above this counts as not converged, m"),
    ("register.iterations", "register", "iterations", "ICP iterations per coarse-to-fine stage"),
    ("color.method", "color", "method",
     "projection (visibility-weighted average) | rigid | non_rigid (Open3D Color Map Optimization, slower)"),
    ("color.iterations", "color", "iterations", "Color Map Optimization iterations (rigid / non_rigid)"),
    ("color.depth_tolerance", "color", "depth_tolerance",
     "a vertex is visible in a view if its depth agrees with the image this closely, m"),
    ("color.min_facing_cos", "color", "min_facing_cos",
     "vertices seen more obliquely than this cosine of the view angle take no colour"),
    ("patches.min_patch_area", "patches", "min_patch_area", "activated islands smaller than this are removed, m^2"),
    ("patches.max_hole_area", "patches", "max_hole_area", "holes smaller than this inside a patch are filled, m^2"),
    ("patches.max_label_distance", "patches", "max_label_distance",
     "a labels-file point farther than this from every patch is an error, m"),
    ("patches.split_touching", "patches", "split_touching",
     "split patches joined by a narrow neck (touching finger pads)"),
]
# Values that must lie in [0, 1]; every other number must be >= 0.
_UNIT_INTERVAL = {"min_sharpness_ratio", "min_colored_fraction", "register.min_fitness", "color.min_facing_cos"}


def core_default(section: str, field_name: str):
    """The core's default for one option (ReconstructOptions or one of its sections)."""
    return getattr(_SECTIONS[section](), field_name)


def check_parameters(values: dict) -> list[str]:
    """Problems with a set of parameter values (name -> value), each naming the parameter."""
    problems = []
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if not math.isfinite(value) or value < 0:
            problems.append(f"{name} must be a finite number >= 0 (got {value})")
        elif name in _UNIT_INTERVAL and value > 1:
            problems.append(f"{name} must be within 0..1 (got {value})")
    if values.get("color.method") not in COLOR_METHODS:
        problems.append(f"color.method must be one of {', '.join(COLOR_METHODS)} (got {values.get('color.method')!r})")
    if values.get("segment.near", 0) >= values.get("segment.far", math.inf):
        problems.append(f"segment.near ({values['segment.near']} m) must be less than segment.far "
                        f"({values['segment.far']} m)")
    return problems


def options_from_parameters(values: dict, view_count: int, keyframe_time: float) -> ReconstructOptions:
    """ReconstructOptions from the node's parameter values (name -> value) and the goal's choices."""
    sections = {s: {} for s in _SECTIONS}
    for name, section, field_name, _ in CORE_PARAMETERS:
        sections[section][field_name] = values[name]
    opts = ReconstructOptions(view_count=view_count, keyframe_time=keyframe_time, **sections[""])
    for s in ("segment", "register", "color", "patches"):
        setattr(opts, s, dataclasses.replace(getattr(opts, s), **sections[s]))
    rig_file = str(values.get("rig_file") or "")
    if rig_file:
        roots = values.get(DATA_ROOTS)
        path = resolve_under(rig_file, roots, "parameter rig_file") if roots else Path(rig_file).expanduser()
        opts.rig = load_rig_prior(path)
    return opts


@dataclass(frozen=True)
class GoalPaths:
    """A Reconstruct goal's files, resolved under the data roots, and its checked numbers."""

    scan_bag: Path
    cad_mesh: Path
    labels: Path | None
    output_dir: Path
    view_count: int
    keyframe_time: float


def check_goal(req: Reconstruct.Goal, values: dict) -> GoalPaths:
    """Check a goal before any work: paths under the data roots, view_count and keyframe_time bounds."""
    if not req.scan_bag_path:
        raise ReconstructionError("the goal names no scan bag (scan_bag_path is empty)")
    if not req.cad_mesh_path:
        raise ReconstructionError("the goal names no CAD mesh (cad_mesh_path is empty)")
    if req.view_count > MAX_VIEW_COUNT:
        raise ReconstructionError(f"view_count {req.view_count}: limit {MAX_VIEW_COUNT} (0: the node's default)")
    t = float(req.keyframe_time)
    if not math.isfinite(t) or not 0.0 <= t <= MAX_KEYFRAME_TIME:
        raise ReconstructionError(f"keyframe_time {t:g}: must be a finite number of seconds within "
                                  f"0..{MAX_KEYFRAME_TIME:g}")
    roots = values[DATA_ROOTS]
    try:
        bag = resolve_under(req.scan_bag_path, roots, "scan_bag_path")
        cad = resolve_under(req.cad_mesh_path, roots, "cad_mesh_path")
        labels = resolve_under(req.labels_path, roots, "labels_path") if req.labels_path else None
        if req.output_dir:
            out = resolve_under(req.output_dir, roots, "output_dir")
        elif values["output_dir"]:
            out = resolve_under(values["output_dir"], roots, "parameter output_dir")
        else:
            out = bag.parent  # beside the bag: under the roots as the bag is
    except PathRefused as exc:
        raise ReconstructionError(str(exc)) from None
    return GoalPaths(bag, cad, labels, out, int(req.view_count) or int(values["view_count"]), t)


def quality_message(quality: dict) -> ReconstructionQuality:
    """The quality figures of ReconstructionResult.quality() as the interface message."""
    return ReconstructionQuality(
        view_indices=[int(i) for i in quality["view_indices"]],
        icp_fitness=[float(x) for x in quality["icp_fitness"]],
        icp_rmse=[float(x) for x in quality["icp_rmse"]],
        colored_vertex_fraction=float(quality["colored_vertex_fraction"]),
        activated_fraction=float(quality["activated_fraction"]),
        patch_count=int(quality["patch_count"]),
        patch_names=[str(n) for n in quality["patch_names"]])


class ReconstructNode(CtNode):
    """Serves `~/reconstruct`: scan bag + CAD mesh -> coloured mesh, keyframe, report (one goal at a time)."""

    def __init__(self) -> None:
        super().__init__("reconstructor")
        rows = [
            Param("output_dir", "", "folder (under data_roots) for the outputs when the goal leaves output_dir "
                  "empty; empty: beside the scan bag", read_only=True),
            Param("view_count", ReconstructOptions.view_count, "views used when the goal asks for 0 (equal "
                  "turntable increments); 0 here: every usable view"),
            Param("rig_file", "", "rig parameter file (under data_roots; e.g. the ct package's config/rig_sim.yaml) "
                  "used as the registration prior: camera pose, object placement, turntable height; empty: none "
                  "(azimuth searched, disk fitted), as ct-reconstruct", read_only=True),
            data_roots_param(),
            Param("write_report", True, "also draw the report image (views, registration overlay, coloured mesh, "
                  "patches)"),
        ] + [Param(name, core_default(section, field_name), text)
             for name, section, field_name, text in CORE_PARAMETERS]
        self._params = ParameterTable(self, rows, check_parameters)
        self._server = self.single_goal_server(Reconstruct, "~/reconstruct", self._run, "reconstruction")
        self.get_logger().info(f"reconstruct action ready on {self.get_fully_qualified_name()}/reconstruct")

    def _run(self, ctx: GoalContext) -> Finished:
        """One reconstruction: run the core with feedback, write the outputs, answer with their paths."""
        req = ctx.request
        log = self.get_logger()
        result = Reconstruct.Result(success=False)
        values = self._params.values()
        t0 = time.monotonic()
        outcome = Outcome.ABORTED

        def feedback(stage: str, fraction: float, detail: str) -> None:
            ctx.publish_feedback(Reconstruct.Feedback(stage=stage, fraction=float(fraction), detail=detail))

        def progress(stage: str, fraction: float, detail: str) -> None:
            ctx.check()  # the core has no cancel hook: stopping it means raising here
            if stage == "done":  # the core is done; the files are not written yet
                feedback("writing", CORE_SHARE, f"{detail}; writing the outputs")
            else:
                feedback(stage, CORE_SHARE * min(max(fraction, 0.0), 1.0), detail)

        try:
            goal = check_goal(req, values)
            bag, out_dir = goal.scan_bag, goal.output_dir
            try:
                opts = options_from_parameters(values, goal.view_count, goal.keyframe_time)
            except PathRefused as exc:
                raise ReconstructionError(str(exc)) from None
            log.info(f"reconstructing {bag} with {goal.cad_mesh} ({opts.view_count or 'all'} views) -> {out_dir}")
            res = reconstruct(bag, goal.cad_mesh, goal.labels, opts, progress)
            ctx.check()  # last chance to stop: from here the goal finishes
            paths = write_outputs(res, out_dir, report=bool(values["write_report"]))
            quality = res.quality()
            images = ("report", "patches_image")  # drawn only with write_report
            extra = [v for k, v in paths.as_dict().items() if k not in ("colored_mesh", "keyframe", "report")
                     and (values["write_report"] or k not in images)]
            result.colored_mesh_path = str(paths.colored_mesh)
            result.keyframe_path = str(paths.keyframe)
            result.report_path = str(paths.report) if values["write_report"] else ""
            result.keyframe_ply_path = str(paths.keyframe_ply)
            result.patches_image_path = str(paths.patches_image) if values["write_report"] else ""
            result.quality_path = str(paths.quality)
            result.quality = quality_message(quality)
            result.warnings = list(res.warnings)
            result.success = True
            outcome = Outcome.SUCCEEDED
            result.message = (
                f"{quality['patch_count']} patches ({', '.join(quality['patch_names'])}) from "
                f"{len(quality['view_indices'])} views in {time.monotonic() - t0:.1f} s; coloured "
                f"{quality['colored_vertex_fraction']:.1%}, activated {quality['activated_fraction']:.1%}; "
                f"also written: {', '.join(extra)}"
                + "".join(f"; WARNING: {w}" for w in res.warnings)
                + "".join(f"; note: {n}" for n in res.notes))
            feedback("done", 1.0, f"wrote {paths.keyframe.name} and the other outputs in {out_dir}")
        except GoalStopped as exc:
            outcome = exc.outcome
            result.message = f"{exc}; no output was written"
        except ReconstructionError as exc:
            result.message = str(exc)
        return Finished(outcome, result)


def main(args: list[str] | None = None) -> int:
    """Run the reconstruct node until Ctrl-C (exit codes: ct_ros.runtime)."""
    return run_node(ReconstructNode, "reconstruct", args)


if __name__ == "__main__":
    sys.exit(main())
