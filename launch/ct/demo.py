"""ct-demo: the README's main command (`make demo`), the whole product end to end on this machine.

Full pipeline (default; issue 5), on the simulated rig with the bundled box:

1. the example trial (box, 3 keyframes at 0, 1.5, 3.0 s, fingers sliding over an edge, the palm
   created at 2.0 s; known truth at every 10 fps frame) is written into a fresh output folder;
2. per keyframe, the simulated rig's nodes (turntable, camera, scanner, as `ct-scan-rig --sim`
   starts them) with the object painted from that keyframe's true labels, and one Scan goal: a bag;
3. per bag, the `reconstructor` node's Reconstruct action (or, with `--reconstruct core`, the core
   pipeline in this process) against the box CAD mesh, with a labels file derived from the trial:
   coloured mesh, annotated keyframe, report;
4. the reconstructed keyframes are interpolated through the ROS graph: the `interpolator` node's
   Interpolate service, the ContactFrame stream counted on contact_frames, one GetContactFrame,
   the series recorded as a bag by the node;
5. exports (series NPZ + JSON, one PLY per frame) and pictures (contact sheet, area plot) are
   written from the served series;
6. the consumer: the foam hand's model-based tracker (ct_robot, MuJoCo) follows the exported
   series: its fingertip-to-target distances, a time sequence, video and plot. A summary prints
   where everything is, the timings of each stage and the accuracy against the rig's truth.

The steps themselves are `ct.steps` (a user's script can call them); this module orchestrates them
and prints. Every path and figure comes from the interfaces' result fields, none from message text.

`--quick` runs only the ROS-graph interpolation of the trial's own (true) keyframes (issue 3's
first version): steps 1, 4, 5 and 6. Nothing existing is overwritten: every run writes a new
`out/demo-<UTC time>/` (or the empty/new folder given with `--out`).

ROS isolation: unless ROS_DOMAIN_ID is set, a random domain is used (printed, so `ros2 topic echo`
or RViz can join it); discovery is LOCALHOST unless ROS_AUTOMATIC_DISCOVERY_RANGE is set; node
logs go into the output folder unless ROS_LOG_DIR is set. Every child process is stopped at the
end, on errors and on Ctrl-C.
"""
from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ct import steps
from ct.steps import Children, RosClient, StepError

PREFIX = "[ct-demo]"
# Full-pipeline scan defaults: the D415's 1280x720 with 12 views x 2 frame pairs: a scan is 15-20 s
# (rig start included) and a reconstruction 10-15 s per keyframe on this 2-core machine, and the
# patches come back at IoU ~0.98 (640x360: ~0.9, hardly faster). docs/demo.md has the figures.
DEFAULT_VIEWS = 12
DEFAULT_FRAMES_PER_VIEW = 2
DEFAULT_RESOLUTION = (1280, 720)
EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 1, 2, 130


def say(text: str) -> None:
    """One progress line."""
    print(f"{PREFIX} {text}", flush=True)


@dataclass
class Run:
    """Everything a run produced, for the summary."""

    out: Path
    mode: str
    timings: list[tuple[str, float]] = field(default_factory=list)
    files: list[tuple[str, str]] = field(default_factory=list)
    facts: list[str] = field(default_factory=list)
    accuracy: list[str] = field(default_factory=list)
    robot: list[str] = field(default_factory=list)  # the tracker's figures, the summary's last block
    data: dict = field(default_factory=dict)

    def timed(self, name: str, seconds: float) -> None:
        """Record one step's wall-clock seconds."""
        self.timings.append((name, seconds))


def describe_score(score: steps.MethodScore) -> str:
    """One line of an accuracy: IoU, boundary and centroid error."""
    return (f"{score.frames} in-between frames, {score.patches_scored} patch-frames: mean IoU {score.mean_iou:.3f} "
            f"(min {score.min_iou:.3f}), boundary error mean {score.boundary_mean_mm:.2f} mm "
            f"(p95 {score.boundary_p95_mm:.2f} mm), centroid error mean {score.centroid_mean_mm:.2f} mm")


def record_trial(run: Run, trial: steps.Trial) -> None:
    """The trial's files and facts."""
    run.timed("example trial written", trial.seconds)
    run.files += [("trial mesh", str(trial.mesh_path))] + [(f"true keyframe {i}", str(p))
                                                            for i, p in enumerate(trial.keyframe_paths)]
    run.files += [("trial events", str(trial.events_path)), ("trial truth", str(trial.truth_path))]
    run.facts.append(f"trial: box {len(trial.mesh.vertices)} vertices; keyframes at "
                     f"{', '.join(f'{x:g}' for x in trial.times)} s "
                     f"with {', '.join('/'.join(k.names) for k in trial.keyframes)}; "
                     + ", ".join(f"{e.kind} {e.label} at {e.time:g} s" for e in trial.events))
    say(f"trial written in {trial.seconds:.1f} s: {trial.folder}")


def record_scan(run: Run, scan: steps.ScanStep) -> None:
    """A scan's bag, figures and timing."""
    run.timed(f"scan {scan.name} (rig start + scan + stop)", scan.seconds)
    run.files.append((f"scan bag {scan.name}", str(scan.bag_path)))
    codes = set(scan.rig_exit_codes.values())
    run.facts.append(f"scan {scan.name}: scan complete: {scan.view_count}/{scan.views_planned} views, "
                     f"{scan.frame_count} frame pairs in {scan.scan_seconds:.1f} s (rig up after "
                     f"{scan.rig_up_seconds:.1f} s); bag {scan.bag_bytes / 1e6:.1f} MB; rig nodes stopped with "
                     + (f"exit code {codes.pop()}" if len(codes) == 1 else f"exit codes {scan.rig_exit_codes}"))


def record_reconstruction(run: Run, rec: steps.ReconstructStep, trial: steps.Trial, index: int) -> None:
    """A reconstruction's files, figures and its accuracy against the keyframe the rig was painted from."""
    from ct_mesh.keyframe import load_keyframe

    run.timed(f"reconstruct {rec.name} ({rec.via})", rec.seconds)
    run.facts.append(f"reconstruct {rec.name}: {len(rec.patch_names)} patches ({', '.join(rec.patch_names)}) from "
                     f"{rec.view_count} views in {rec.seconds:.1f} s; coloured {rec.colored_fraction:.1%}, "
                     f"activated {rec.activated_fraction:.1%}; ICP fitness {min(rec.icp_fitness):.3f}-"
                     f"{max(rec.icp_fitness):.3f}, RMSE {max(rec.icp_rmse) * 1e3:.2f} mm max")
    run.files += [(f"keyframe {rec.name}", str(rec.keyframe_path)),
                  (f"keyframe PLY {rec.name}", str(rec.keyframe_ply_path)),
                  (f"coloured mesh {rec.name}", str(rec.colored_mesh_path))]
    run.files += [(f"{what} {rec.name}", str(p)) for what, p in (("report", rec.report_path),
                                                                   ("quality", rec.quality_path)) if p]
    true, kt = trial.keyframes[index], trial.times[index]
    reconstructed = load_keyframe(rec.keyframe_path)
    ious = steps.keyframe_iou(trial.mesh, reconstructed, true)
    extra = [x for x in reconstructed.names if x not in true.names]
    run.accuracy.append(f"reconstructed keyframe {rec.name} (t={kt:g} s) vs the rig's true patches: IoU "
                        + ", ".join(f"{k} {v:.3f}" for k, v in ious.items())
                        + f"; mean {np.mean(list(ious.values())):.3f}" + (f"; extra patches {extra}" if extra else ""))
    run.data.setdefault("keyframe_iou", {})[rec.name] = ious


def interpolate_through_graph(run: Run, ros: RosClient, children: Children, node, trial: steps.Trial,
                              keyframe_paths: list[Path]) -> None:
    """Interpolate service -> stream counted -> GetContactFrame -> node stopped -> exports, pictures, accuracy."""
    stream = steps.FrameStream(ros)
    served = steps.interpolate_trial(ros, children, node, trial.mesh_path, keyframe_paths, trial.times, trial.events)
    run.timed("waiting for the interpolator to be up", served.wait_seconds)
    run.timed("interpolate (service round trip)", served.seconds)
    streamed = steps.receive_stream(ros, children, node, stream, served)
    run.timed("stream received (after the response)", streamed.after_response_seconds)
    run.facts.append(f"stream: {served.frame_count} frames published on {streamed.topic} (autostart, played once at "
                     f"{served.frame_rate:g} fps), {streamed.received} received by ct-demo over "
                     f"{streamed.first_to_last_seconds:.2f} s, every one equal to the served series' frame")
    times = trial.times
    ask = steps.get_contact_frame(ros, children, node, served, float(np.mean(times[-2:])), streamed)
    got = ask.frame
    run.timed("GetContactFrame (round trip)", ask.seconds)
    run.facts.append(f"GetContactFrame t={ask.asked_time:g} s -> frame {got.index} at {got.time:g} s, patches "
                     f"{', '.join(f'{p.label} {p.area * 1e4:.2f} cm2' for p in got.patches)}; "
                     f"{ask.seconds * 1e3:.0f} ms, identical to the streamed frame")

    # Stop the node like Ctrl-C: it must end cleanly (exit 0).
    t = time.monotonic()
    code = children.stop(node)
    run.timed("interpolator stopped", time.monotonic() - t)
    run.facts.append(f"interpolation_node stopped with exit code {code}"
                     + ("" if code == 0 else f" (NOT clean; log {children.log_of(node)})"))
    run.data["interpolator_exit"] = code

    ex = steps.export_served_series(served, trial.mesh_path, trial.events, run.out / "series")
    run.timed("export NPZ + JSON + frame PLYs", ex.export_seconds)
    run.timed("pictures (contact sheet, area plot)", ex.pictures_seconds)
    run.files += [("series (membership)", str(ex.npz)), ("series (metadata)", str(ex.json)),
                  ("frame PLYs", f"{ex.frames_dir}/ ({served.frame_count} files)"),
                  ("contact sheet", str(ex.contact_sheet)), ("area plot", str(ex.area_plot))]
    if served.series_bag is not None:
        run.files.append(("series bag (node)", str(served.series_bag)))
    else:
        run.facts.append("WARNING: the node did not record the series bag (its log says why)")
    run.data.update(series_bag=str(served.series_bag) if served.series_bag else None, frames=served.frame_count,
                    frames_received=streamed.received, series_npz=str(ex.npz), series_json=str(ex.json),
                    contact_sheet=str(ex.contact_sheet), area_plot=str(ex.area_plot))
    score = steps.interpolation_accuracy(ex.series, trial.truth_path)
    run.accuracy.append(f"interpolated frames vs the trial's truth ({describe_score(score)})")
    run.accuracy.append("  per patch IoU: " + ", ".join(f"{k} {v:.3f}" for k, v in score.per_label_iou.items()))
    run.data["interpolation_accuracy"] = {k: getattr(score, k) for k in (
        "frames", "patches_scored", "mean_iou", "min_iou", "boundary_mean_mm", "boundary_p95_mm",
        "centroid_mean_mm", "missed", "per_label_iou")}


def track_with_robot(run: Run) -> None:
    """The consumer (issue 12): a simulated hand's tracker follows the exported series; its error and pictures."""
    tracked = steps.track_with_hand(run.out / "series", run.out / "robot")
    f = tracked.figures
    run.timed(f"robot: {f.hand} hand follows the series", tracked.seconds)
    run.files += [(f"robot {k.replace('_', ' ')}", v) for k, v in f.files.items()]
    run.robot = [line for line in f.lines() if not line.lstrip().startswith(tuple(f"{k}:" for k in f.files))]
    run.data["robot"] = {k: getattr(f, k) for k in ("hand", "frames", "frames_lost", "mean_distance_mm", "files",
                                                    "reach_fraction", "mean_iou", "controller_step_us",
                                                    "not_followed")}


def scan_and_reconstruct(run: Run, ros: RosClient, children: Children, reconstructor, trial: steps.Trial,
                         args: argparse.Namespace, resolution: tuple[int, int]) -> list[Path]:
    """Per keyframe: a scan on the rig painted from it, a labels file, a reconstruction; the keyframes."""
    out = run.out
    keyframes = []
    scans = []
    for i, kp in enumerate(trial.keyframe_paths):
        scan = steps.scan_keyframe(ros, children, f"kf{i}", trial.mesh_path, kp, out / "scans", args.views,
                                   args.frames_per_view, resolution)
        record_scan(run, scan)
        scans.append(scan)
    for i, scan in enumerate(scans):
        labels = steps.labels_file_from_keyframe(trial.mesh, trial.keyframes[i], out / f"labels_{scan.name}.yaml")
        run.files.append((f"labels file {scan.name}", str(labels)))
        if reconstructor is not None:
            rec = steps.reconstruct_scan(ros, children, reconstructor, scan.name, scan.bag_path, trial.mesh_path,
                                         labels, out / "reconstruction", trial.times[i])
        else:
            rec = steps.reconstruct_scan_core(scan.name, scan.bag_path, trial.mesh_path, labels,
                                              out / "reconstruction", trial.times[i])
        record_reconstruction(run, rec, trial, i)
        keyframes.append(rec.keyframe_path)
    if reconstructor is not None:
        t = time.monotonic()
        rc = children.stop(reconstructor)
        run.facts.append(f"reconstruct_node stopped with exit code {rc}")
        run.timed("reconstructor stopped", time.monotonic() - t)
    return keyframes


def build_parser() -> argparse.ArgumentParser:
    """The ct-demo argument parser."""
    p = argparse.ArgumentParser(
        prog="ct-demo", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Contact Tracing end to end: scan the example trial's keyframes on the simulated rig, "
                    "reconstruct them, interpolate through the ROS graph, export the series and pictures, "
                    "and print where everything is, the timings and the accuracy against the rig's truth.",
        epilog="--quick: only the interpolation of the trial's true keyframes through the ROS graph.")
    p.add_argument("--out", type=Path, help="output folder, new or empty (default: out/demo-<UTC time>)")
    p.add_argument("--quick", action="store_true",
                   help="interpolation through the ROS graph only (no scan, no reconstruction)")
    p.add_argument("--views", type=int, default=DEFAULT_VIEWS, help="views per scan (default %(default)s)")
    p.add_argument("--frames-per-view", type=int, default=DEFAULT_FRAMES_PER_VIEW,
                   help="colour + depth pairs per view (default %(default)s)")
    p.add_argument("--resolution", default=f"{DEFAULT_RESOLUTION[0]}x{DEFAULT_RESOLUTION[1]}", metavar="WxH",
                   help="simulated camera resolution (default %(default)s; the D415's is 1280x720)")
    p.add_argument("--reconstruct", choices=("action", "core"), default="action",
                   help="through the reconstructor node's Reconstruct action (default) or the core in-process")
    return p


def print_summary(run: Run) -> str:
    """The summary block (also written to summary.txt)."""
    lines = ["", "=" * 100, f"ct-demo summary: {run.mode}", f"output folder: {run.out}", "outputs:"]
    width = max((len(k) for k, _ in run.files), default=10)
    lines += [f"  {k:<{width}}  {v}" for k, v in run.files]
    lines.append("what happened:")
    lines += [f"  {x}" for x in run.facts]
    lines.append("timings (s, wall clock on this machine):")
    tw = max((len(k) for k, _ in run.timings), default=10)
    lines += [f"  {k:<{tw}}  {v:7.2f}" for k, v in run.timings]
    lines.append("  by stage: " + ", ".join(f"{k} {v:.1f}" for k, v in steps.stage_totals(run.timings).items()))
    lines.append("accuracy:")
    lines += [f"  {x}" for x in run.accuracy]
    if run.robot:  # the consumer's figures last: what the series did for the robot
        lines.append("robot (the model-based tracker followed the exported series):")
        lines += [f"  {x}" for x in run.robot]
    lines.append("=" * 100)
    text = "\n".join(lines)
    print(text, flush=True)
    return text


def progress_to_stdout() -> logging.Handler:
    """Print the steps' progress lines (the `ct.steps` logger) as the demo's own."""
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(logging.Formatter(f"{PREFIX} %(message)s"))
    steps.log.addHandler(handler)
    steps.log.setLevel(logging.INFO)
    steps.log.propagate = False
    return handler


def main(argv: list[str] | None = None) -> int:
    """`ct-demo` (`make demo`): the full pipeline on the simulated rig, or `--quick` interpolation only."""
    args = build_parser().parse_args(argv)
    try:
        w, h = (int(x) for x in args.resolution.lower().split("x"))
        if w < 160 or h < 90 or args.views < 1 or args.frames_per_view < 1:
            raise ValueError
    except ValueError:
        print(f"ct-demo: error: --resolution {args.resolution!r}, --views {args.views}, --frames-per-view "
              f"{args.frames_per_view}: expected WxH of at least 160x90 and positive counts", file=sys.stderr)
        return EXIT_USAGE
    try:
        out = steps.new_output_folder(args.out)
    except (ValueError, OSError) as e:
        print(f"ct-demo: error: {e}", file=sys.stderr)
        return EXIT_USAGE

    t_start = time.monotonic()
    mode = ("quick: the example trial's keyframes interpolated through the ROS graph" if args.quick else
            f"full pipeline on the simulated rig (scan -> reconstruct via "
            f"{'the Reconstruct action' if args.reconstruct == 'action' else 'the core pipeline in-process'} "
            f"-> interpolate through the ROS graph -> export)")
    run = Run(out=out, mode=mode)
    (out / "logs").mkdir()
    handler = progress_to_stdout()
    run.facts += steps.isolate_ros(out)
    say(f"{mode}")
    say(f"output folder {out}; {run.facts[0]}")

    # SIGTERM ends the demo like Ctrl-C: the finally below stops every child. SIGINT gets Python's
    # handler even when we were started as a background job with SIGINT ignored: an ignored SIGINT
    # would be inherited by the children, and a node that ignores it cannot be stopped like Ctrl-C.
    interrupted: list[int] = []

    def on_signal(signum, frame):
        interrupted.append(signum)
        raise KeyboardInterrupt
    def checkpoint() -> None:  # a library may swallow the KeyboardInterrupt; the signal is on record
        if interrupted:
            raise KeyboardInterrupt
    previous = {signal.SIGTERM: signal.signal(signal.SIGTERM, on_signal),
                signal.SIGINT: signal.signal(signal.SIGINT, on_signal)}
    children = Children(out / "logs")
    ros = None
    code = 0
    try:
        # Start the nodes first: their start-up overlaps with writing the trial.
        interpolator = children.start("interpolation_node", steps.interpolator_argv(out / "bags"))
        say(f"started interpolation_node (pid {interpolator.pid}, --params-file interpolate.yaml)")
        reconstructor = None
        if not args.quick and args.reconstruct == "action":
            reconstructor = children.start("reconstruct_node", steps.reconstructor_argv(out / "reconstruction"))
            say(f"started reconstruct_node (pid {reconstructor.pid}, --params-file reconstruct.yaml, "
                "rig_sim.yaml prior)")
        say("writing the example trial (box, 3 keyframes, palm created mid-way, truth at every frame) ...")
        trial = steps.write_trial(out / "trial")
        record_trial(run, trial)
        checkpoint()

        ros = RosClient()
        keyframes = trial.keyframe_paths if args.quick else \
            scan_and_reconstruct(run, ros, children, reconstructor, trial, args, (w, h))
        checkpoint()
        interpolate_through_graph(run, ros, children, interpolator, trial, keyframes)
        checkpoint()
        if not args.quick:
            # What the interpolation alone loses: the true keyframes through the same core, in-process.
            t = time.monotonic()
            score = steps.reference_accuracy(trial)
            run.timed("reference: true keyframes interpolated (core)", time.monotonic() - t)
            run.accuracy.append(f"for reference, the trial's true keyframes interpolated by the same core "
                                f"({describe_score(score)})")
            run.data["reference_accuracy"] = {"mean_iou": score.mean_iou, "boundary_mean_mm": score.boundary_mean_mm}
        checkpoint()
        track_with_robot(run)  # the last step: the series' consumer
        checkpoint()
        run.files.append(("child logs", str(out / "logs")))
        run.timed("total", time.monotonic() - t_start)
    except KeyboardInterrupt:
        say("interrupted: stopping every child process")
        code = EXIT_INTERRUPTED
    except Exception as e:
        if interrupted:  # the interrupt surfaced as another error (e.g. open3d's import turns it into ImportError)
            say("interrupted: stopping every child process")
            code = EXIT_INTERRUPTED
        elif isinstance(e, (StepError, OSError, ValueError)):
            print(f"{PREFIX} FAILED: {e}\n{PREFIX} what was written so far, and every child's log, is in {out}",
                  file=sys.stderr, flush=True)
            code = EXIT_FAILED
        else:
            raise
    finally:
        # A second Ctrl-C must not cut the clean-up short (each child's stop is bounded: <= 21 s).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if ros is not None:
            ros.close()
        children.stop_all()
        for sig, handler_ in previous.items():
            signal.signal(sig, handler_)
        steps.log.removeHandler(handler)
    if code == 0:
        text = print_summary(run)
        (out / "summary.txt").write_text(text.strip() + "\n")
        data = dict(run.data)
        data.update(mode=run.mode, output_folder=str(out), timings_s=dict(run.timings),
                    stage_timings_s=steps.stage_totals(run.timings), files=dict(run.files))
        (out / "summary.json").write_text(json.dumps(data, indent=1, default=float) + "\n")
        if run.data.get("interpolator_exit", 0) != 0:
            code = EXIT_FAILED
    return code


if __name__ == "__main__":
    sys.exit(main())
