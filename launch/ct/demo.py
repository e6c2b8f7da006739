"""ct-demo: the README's main command (`make demo`), the whole product end to end on this machine.

Full pipeline (default; issue 5), on the simulated rig with the bundled box:

1. the example trial (box, 3 keyframes at 0, 1.5, 3.0 s, fingers sliding over an edge, the palm
   created at 2.0 s; known truth at every 10 fps frame) is written into a fresh output folder;
2. per keyframe, a scan on the simulated rig (`ct-scan-rig --sim --scan`: turntable, camera and
   scanner nodes, one Scan goal) with the object painted from that keyframe's true labels: a bag;
3. per bag, the `reconstructor` node's Reconstruct action (or, with `--reconstruct core`, the core
   pipeline in this process) against the box CAD mesh, with a labels file derived from the trial:
   coloured mesh, annotated keyframe, report;
4. the reconstructed keyframes are interpolated through the ROS graph: the `interpolator` node's
   Interpolate service, the ContactFrame stream counted on contact_frames, one GetContactFrame,
   the series recorded as a bag by the node;
5. exports (series NPZ + JSON, one PLY per frame) and pictures (contact sheet, area plot) are
   written from the served series; a summary prints where everything is, the timings of each
   stage and the accuracy against the rig's truth.

`--quick` runs only the ROS-graph interpolation of the trial's own (true) keyframes (issue 3's
first version): steps 1, 4 and 5. Nothing existing is overwritten: every run writes a new
`out/demo-<UTC time>/` (or the empty/new folder given with `--out`).

ROS isolation: unless ROS_DOMAIN_ID is set, a random domain is used (printed, so `ros2 topic echo`
or RViz can join it); discovery is LOCALHOST unless ROS_AUTOMATIC_DISCOVERY_RANGE is set; node
logs go into the output folder unless ROS_LOG_DIR is set. Every child process is stopped at the
end, on errors and on Ctrl-C.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from ct.paths import config_file
from ct.run import executable, stop_process
from ct_interpolate.series_bag import FRAMES_TOPIC  # the absolute name, as recorded

PREFIX = "[ct-demo]"
TRIAL_ID = "example"
SERIES_ID = "example_trial"
INTERPOLATE_SERVICE = "/interpolator/interpolate"
GET_FRAME_SERVICE = "/interpolator/get_contact_frame"
RECONSTRUCT_ACTION = "/reconstructor/reconstruct"
# Full-pipeline scan defaults: the D415's 1280x720 with 12 views x 2 frame pairs: a scan is 15-20 s
# (rig start included) and a reconstruction 10-15 s per keyframe on this 2-core machine, and the
# patches come back at IoU ~0.98 (640x360: ~0.9, hardly faster). docs/demo.md has the figures.
DEFAULT_VIEWS = 12
DEFAULT_FRAMES_PER_VIEW = 2
DEFAULT_RESOLUTION = (1280, 720)
EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 1, 2, 130


class DemoError(RuntimeError):
    """A stage that failed; the message says which and why (and where its log is)."""


def say(text: str) -> None:
    """One progress line."""
    print(f"{PREFIX} {text}", flush=True)


# ---------------------------------------------------------------------------------------------
# Child processes
# ---------------------------------------------------------------------------------------------
class Children:
    """The demo's child processes: own sessions, output in log files, always stopped at the end."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: list[tuple[str, subprocess.Popen, Path]] = []

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        """Start `argv` in its own session (Ctrl-C reaches it through us), output to logs/<name>.log."""
        log = self.log_dir / f"{name}.log"
        with open(log, "ab") as out:
            proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.procs.append((name, proc, log))
        return proc

    def log_of(self, proc: subprocess.Popen) -> Path:
        """The log file of a child."""
        return next(log for _, p, log in self.procs if p is proc)

    def check_alive(self, *procs: subprocess.Popen) -> None:
        """Raise DemoError naming a child (and its log tail) that exited."""
        for name, p, log in self.procs:
            if (not procs or p in procs) and p.poll() is not None:
                raise DemoError(f"{name} exited with code {p.returncode}; its log {log} ends:\n{tail(log)}")

    def stop(self, proc: subprocess.Popen, timeout: float = 15.0) -> int:
        """SIGINT (like Ctrl-C), then SIGTERM, then SIGKILL to the child's session; its exit code."""
        return stop_process(proc, timeout)

    def stop_all(self) -> None:
        """Stop every child still running, the most recent first."""
        for _, proc, _ in reversed(self.procs):
            self.stop(proc, timeout=10.0)


def tail(path: Path, lines: int = 12) -> str:
    """The last lines of a log file."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


# ---------------------------------------------------------------------------------------------
# ROS client
# ---------------------------------------------------------------------------------------------
class RosClient:
    """An rclpy context and node of our own, spun in a background thread; Ctrl-C stays ours."""

    def __init__(self, name: str = "ct_demo") -> None:
        import rclpy
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, name="ct-demo-ros", daemon=True)
        self._thread.start()

    def wait(self, done: Callable[[], bool], timeout: float, what: str,
             check: Callable[[], None] | None = None) -> None:
        """Poll `done` until true; DemoError naming `what` on timeout; `check` raises if a child died."""
        deadline = time.monotonic() + timeout
        while not done():
            if check is not None:
                check()
            if time.monotonic() > deadline:
                raise DemoError(f"timed out after {timeout:.0f} s waiting for {what}")
            time.sleep(0.02)

    def close(self) -> None:
        """Shut down in the order that does not abort: executor, thread, node, context."""
        import rclpy

        self.executor.shutdown()
        self._thread.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


# ---------------------------------------------------------------------------------------------
# The served series in the shape ct_interpolate.export reads
# ---------------------------------------------------------------------------------------------
class ServedSeries:
    """A ContactTimeSeries received from the interpolator, with Interpolation's frame interface.

    ct_interpolate.export (export_series, render_contact_sheet, plot_areas) reads frames, times,
    labels, keyframe frames and events; this gives it those from the message, so the files are
    written from what the node served, not from a second local interpolation.
    """

    def __init__(self, msg, mesh, events: list, path_method: str) -> None:
        from ct_interpolate.convert import frames_from_series_msg
        from ct_interpolate.core import InterpolationOptions

        self.mesh = mesh
        self._frames = frames_from_series_msg(msg)
        self.labels = [str(x) for x in msg.labels]
        self.frame_rate = float(msg.frame_rate)
        self.frame_count = len(self._frames)
        self.times = np.array([f.time for f in self._frames], dtype=np.float64)
        self.keyframe_times = [float(t) for t in msg.keyframe_times]
        t0 = self.keyframe_times[0]
        self.keyframe_frames = [int(round((t - t0) * self.frame_rate)) for t in self.keyframe_times]
        self.events = list(events)
        self.options = InterpolationOptions(frame_rate=self.frame_rate, path_method=path_method, events=self.events)
        self.tracks: list = []  # interpolation boundary tracks are not part of the message
        self.stage_timings: dict[str, float] = {}  # the core's stages ran in the node (see its log)
        # Keyframe patches (for the contact sheet's view direction): the frames at keyframe times.
        self.patches = [{p.label: p for p in self._frames[k].patches if not p.root_only}
                        for k in self.keyframe_frames if k < self.frame_count]

    def frame(self, i: int):
        """Frame i (a core ContactFrame)."""
        return self._frames[int(i)]

    def membership(self, i: int) -> dict[str, np.ndarray]:
        """(V,) bool per patch present at frame i (root-only patches all False, as the core's)."""
        out = {}
        for p in self._frames[int(i)].patches:
            m = np.zeros(len(self.mesh.vertices), dtype=bool)
            if not p.root_only:
                m[np.asarray(p.vertices, dtype=np.int64)] = True
            out[p.label] = m
        return out


# ---------------------------------------------------------------------------------------------
# Accuracy
# ---------------------------------------------------------------------------------------------
def interpolation_accuracy(series, truth_npz: Path, method: str = "served"):
    """MethodScore of a series' frames (ServedSeries or core Interpolation) against the trial's truth.

    Frames at keyframe times are left out (every method reproduces its keyframes there).
    """
    from ct_eval.metrics import evaluate

    with np.load(truth_npz, allow_pickle=False) as z:
        t_times, t_names, t_labels = z["times"], [str(x) for x in z["names"]], z["labels"]

    def truth(t: float) -> dict[str, np.ndarray]:
        row = t_labels[int(np.argmin(np.abs(t_times - t)))]
        out = {name: row == j for j, name in enumerate(t_names)}
        return {k: m for k, m in out.items() if m.any()}

    return evaluate(series.mesh, SERIES_ID, method, series.times, lambda i, t: series.membership(i), truth,
                    series.keyframe_times)


def describe_score(score) -> str:
    """One line of a MethodScore: IoU, boundary and centroid error."""
    return (f"{score.frames} in-between frames, {score.patches_scored} patch-frames: mean IoU {score.mean_iou:.3f} "
            f"(min {score.min_iou:.3f}), boundary error mean {score.boundary_mean_mm:.2f} mm "
            f"(p95 {score.boundary_p95_mm:.2f} mm), centroid error mean {score.centroid_mean_mm:.2f} mm")


def keyframe_iou(mesh, reconstructed, true) -> dict[str, float]:
    """Area-weighted IoU per true patch of a reconstructed keyframe (0 where a patch is missing)."""
    from ct_eval.metrics import area_iou

    out = {}
    labels = np.asarray(reconstructed.labels)
    for i, name in enumerate(true.names):
        t = np.asarray(true.labels) == i
        if not t.any():
            continue
        p = labels == reconstructed.names.index(name) if name in reconstructed.names else np.zeros_like(t)
        out[name] = area_iou(mesh, p, t)
    return out


def labels_file_from_keyframe(mesh, keyframe, path: Path) -> Path:
    """Write a labels file (docs/reconstruction.md): each true patch's vertex nearest its area centroid."""
    import yaml

    labels = {}
    for i, name in enumerate(keyframe.names):
        idx = np.flatnonzero(np.asarray(keyframe.labels) == i)
        if len(idx) == 0:
            continue
        w = mesh.vertex_areas[idx]
        centroid = (w[:, None] * mesh.vertices[idx]).sum(axis=0) / w.sum()
        nearest = idx[int(np.argmin(np.linalg.norm(mesh.vertices[idx] - centroid, axis=1)))]
        labels[name] = {"point": [round(float(x), 6) for x in mesh.vertices[nearest]]}
    header = ("# Hand-part labels for the reconstruction (docs/reconstruction.md): each true patch's\n"
              "# vertex nearest its area centroid, object frame, metres. Written by ct-demo.\n")
    path.write_text(header + yaml.safe_dump({"labels": labels}, sort_keys=False))
    return path


# ---------------------------------------------------------------------------------------------
# Stages
# ---------------------------------------------------------------------------------------------
@dataclass
class Run:
    """Everything a run produced, for the summary."""

    out: Path
    mode: str
    timings: list[tuple[str, float]] = field(default_factory=list)
    files: list[tuple[str, str]] = field(default_factory=list)
    facts: list[str] = field(default_factory=list)
    accuracy: list[str] = field(default_factory=list)
    data: dict = field(default_factory=dict)

    def timed(self, name: str, seconds: float) -> None:
        self.timings.append((name, seconds))


def patch_sets(frame) -> list[tuple[str, bool, tuple[int, ...], int]]:
    """A frame's patches as comparable plain data: label, root_only, vertices, root vertex."""
    return sorted((p.label, bool(p.root_only), tuple(int(v) for v in p.vertices), int(p.root_vertex))
                  for p in frame.patches)


def interpolator_argv(bag_dir: Path) -> list[str]:
    """interpolation_node with the launch file's parameter file and the series bag folder."""
    return executable("interpolation_node", "ct_interpolate.node") + [
        "--ros-args", "--params-file", str(config_file("interpolate.yaml")), "-p", f"series_bag_dir:={bag_dir}"]


def reconstructor_argv(out_dir: Path) -> list[str]:
    """reconstruct_node with the bringup's parameter file, the sim rig as prior and our output folder."""
    return executable("reconstruct_node", "ct_reconstruct.node") + [
        "--ros-args", "--params-file", str(config_file("reconstruct.yaml")),
        "-p", f"rig_file:={config_file('rig_sim.yaml')}", "-p", f"output_dir:={out_dir}"]


def path_method_of_params() -> str:
    """The interpolator's path_method in interpolate.yaml (what the node will use)."""
    import yaml

    data = yaml.safe_load(config_file("interpolate.yaml").read_text()) or {}
    return str(((data.get("interpolator") or {}).get("ros__parameters") or {}).get("path_method", "flip"))


def interpolate_through_graph(run: Run, ros: RosClient, children: Children, node: subprocess.Popen,
                              mesh_path: Path, keyframe_paths: list[Path], times: list[float], events: list,
                              bag_dir: Path, series_dir: Path, truth_npz: Path) -> ServedSeries:
    """Interpolate service -> stream counted -> GetContactFrame -> node stopped -> exports and pictures."""
    from ct_interfaces.msg import ContactFrame as ContactFrameMsg
    from ct_interfaces.srv import GetContactFrame, Interpolate
    from ct_interpolate.convert import FRAMES_QOS, event_to_msg, frame_from_msg
    from ct_interpolate.export import export_series, plot_areas, render_contact_sheet
    from ct_mesh.mesh import load_mesh
    from ct_mesh.render import save_png

    alive = lambda: children.check_alive(node)  # noqa: E731
    received: dict[int, tuple[float, object]] = {}  # frame index -> (arrival time, message)
    lock = threading.Lock()

    def on_frame(msg) -> None:
        with lock:
            received.setdefault(int(msg.frame_index), (time.monotonic(), msg))

    ros.node.create_subscription(ContactFrameMsg, FRAMES_TOPIC, on_frame, FRAMES_QOS)
    interp_client = ros.node.create_client(Interpolate, INTERPOLATE_SERVICE)
    frame_client = ros.node.create_client(GetContactFrame, GET_FRAME_SERVICE)

    t = time.monotonic()
    say(f"waiting for the interpolator ({INTERPOLATE_SERVICE}; log {children.log_of(node)})")
    ros.wait(lambda: interp_client.service_is_ready() and frame_client.service_is_ready()
             and ros.node.count_publishers(FRAMES_TOPIC) > 0, 120.0, f"the {INTERPOLATE_SERVICE} service", alive)
    run.timed("waiting for the interpolator to be up", time.monotonic() - t)

    req = Interpolate.Request()
    req.mesh_path = str(mesh_path)
    req.keyframe_paths = [str(p) for p in keyframe_paths]
    req.keyframe_times = [float(x) for x in times]
    req.events = [event_to_msg(e) for e in events]
    req.series_id = SERIES_ID
    say(f"Interpolate: {len(keyframe_paths)} keyframes at {', '.join(f'{x:g}' for x in times)} s, events "
        f"{', '.join(f'{e.kind} {e.label} at {e.time:g} s' for e in events) or 'none'} ...")
    t = time.monotonic()
    future = interp_client.call_async(req)
    ros.wait(future.done, 600.0, "the Interpolate response", alive)
    response = future.result()
    t_service = time.monotonic() - t
    run.timed("interpolate (service round trip)", t_service)
    if not response.success:
        raise DemoError(f"the interpolator refused the request: {response.message}")
    msg = response.series
    n = len(msg.frames)
    say(f"Interpolate: {n} frames at {msg.frame_rate:g} fps, labels {', '.join(msg.labels)} in {t_service:.1f} s")
    m = re.search(r"recorded to (\S+)", response.message)
    bag_path = Path(m.group(1)) if m else None

    # The node streams the series once (autostart) at the frame rate: wait for every frame.
    stream_s = n / msg.frame_rate
    ros.wait(lambda: len(received) >= n, stream_s * 3 + 15.0, f"{n} frames on {FRAMES_TOPIC}", alive)
    with lock:
        streamed = dict(received)
    arrivals = sorted(a for a, _ in streamed.values())
    differ = [i for i in range(n) if i not in streamed
              or patch_sets(frame_from_msg(streamed[i][1])) != patch_sets(frame_from_msg(msg.frames[i]))]
    if differ:
        raise DemoError(f"streamed frames {differ[:5]} differ from the served series' frames")
    run.timed("stream received (after the response)", arrivals[-1] - (t + t_service))
    run.facts.append(f"stream: {n} frames published on {FRAMES_TOPIC} (autostart, played once at "
                     f"{msg.frame_rate:g} fps), {len(streamed)} received by ct-demo over "
                     f"{arrivals[-1] - arrivals[0]:.2f} s, every one equal to the served series' frame")

    # One frame on demand, as a controller polling at its own rate would ask.
    ask_t = float(np.mean(times[-2:])) if len(times) > 1 else float(times[0])
    greq = GetContactFrame.Request(series_id=SERIES_ID, by_index=False, time=ask_t)
    t = time.monotonic()
    gfuture = frame_client.call_async(greq)
    ros.wait(gfuture.done, 30.0, "the GetContactFrame response", alive)
    g_s = time.monotonic() - t
    gres = gfuture.result()
    if not gres.success:
        raise DemoError(f"GetContactFrame t={ask_t:g} s failed: {gres.message}")
    got = frame_from_msg(gres.frame)
    if patch_sets(got) != patch_sets(frame_from_msg(streamed[got.index][1])):
        raise DemoError(f"GetContactFrame t={ask_t:g} s returned frame {got.index} unlike the streamed frame")
    run.timed("GetContactFrame (round trip)", g_s)
    run.facts.append(f"GetContactFrame t={ask_t:g} s -> frame {got.index} at {got.time:g} s, patches "
                     f"{', '.join(f'{p.label} {p.area * 1e4:.2f} cm2' for p in got.patches)}; "
                     f"{g_s * 1e3:.0f} ms, identical to the streamed frame")

    # Stop the node like Ctrl-C: it must end cleanly (exit 0).
    t = time.monotonic()
    code = children.stop(node)
    run.timed("interpolator stopped", time.monotonic() - t)
    run.facts.append(f"interpolation_node stopped with exit code {code}"
                     + ("" if code == 0 else f" (NOT clean; log {children.log_of(node)})"))
    run.data["interpolator_exit"] = code

    say("writing the exports and pictures from the served series ...")
    t = time.monotonic()
    mesh = load_mesh(mesh_path)
    if mesh.content_hash != msg.mesh.content_hash:
        raise DemoError(f"the served series is on mesh {msg.mesh.content_hash}, not {mesh_path} ({mesh.content_hash})")
    series = ServedSeries(msg, mesh, events, path_method_of_params())
    written = export_series(series, series_dir)
    t_export = time.monotonic() - t
    t = time.monotonic()
    sheet = series_dir / "contact_sheet.png"
    save_png(render_contact_sheet(series), sheet)
    areas = plot_areas(series, series_dir / "areas.png")
    t_pictures = time.monotonic() - t
    run.timed("export NPZ + JSON + frame PLYs", t_export)
    run.timed("pictures (contact sheet, area plot)", t_pictures)
    run.files += [("series (membership)", str(written["npz"])), ("series (metadata)", str(written["json"])),
                  ("frame PLYs", f"{written['frames']}/ ({n} files)"), ("contact sheet", str(sheet)),
                  ("area plot", str(areas))]
    if bag_path is not None:
        run.files.append(("series bag (node)", str(bag_path)))
    else:
        run.facts.append(f"WARNING: the node did not record the series bag: {response.message}")
    run.data.update(series_bag=str(bag_path) if bag_path else None, frames=n, frames_received=len(streamed),
                    series_npz=str(written["npz"]), series_json=str(written["json"]),
                    contact_sheet=str(sheet), area_plot=str(areas))

    score = interpolation_accuracy(series, truth_npz)
    run.accuracy.append(f"interpolated frames vs the trial's truth ({describe_score(score)})")
    run.accuracy.append("  per patch IoU: " + ", ".join(f"{k} {v:.3f}" for k, v in score.per_label_iou.items()))
    run.data["interpolation_accuracy"] = {k: getattr(score, k) for k in (
        "frames", "patches_scored", "mean_iou", "min_iou", "boundary_mean_mm", "boundary_p95_mm",
        "centroid_mean_mm", "missed", "per_label_iou")}
    return series


def scan_keyframe(run: Run, children: Children, name: str, mesh_path: Path, keyframe_path: Path,
                  scan_dir: Path, views: int, frames: int, resolution: tuple[int, int]) -> Path:
    """One Scan goal on the simulated rig painted from a keyframe (`ct-scan-rig --sim --scan`); the bag."""
    argv = executable("ct-scan-rig", "ct.run") + [
        "--sim", "--scan", TRIAL_ID, name, "--output-dir", str(scan_dir), "--views", str(views),
        "--frames", str(frames), "--camera-arg", f"width:={resolution[0]}", "--camera-arg", f"height:={resolution[1]}",
        "--camera-arg", f"object_mesh:={mesh_path}", "--camera-arg", f"object_keyframe:={keyframe_path}"]
    t = time.monotonic()
    proc = children.start(f"scan_{name}", argv)
    log = children.log_of(proc)
    say(f"scan {name}: simulated rig painted from {keyframe_path.name}, {views} views x {frames} pairs at "
        f"{resolution[0]}x{resolution[1]} (log {log}) ...")
    shown, rig_up = 0, False
    while proc.poll() is None:
        time.sleep(0.25)
        text = log.read_text(errors="replace")
        if not rig_up and f"scan {TRIAL_ID}/{name}:" in text:  # the scanner took the goal
            rig_up = True
            say(f"  scan {name}: rig up after {time.monotonic() - t:.0f} s, scanning")
        views_done = len(re.findall(r"^\[ct-scan-rig\] view \d+ at", text, re.M))
        if views_done >= shown + max(1, views // 3) or (views_done == views and shown < views):
            say(f"  scan {name}: {views_done}/{views} views, {time.monotonic() - t:.0f} s")
            shown = views_done
        if time.monotonic() - t > 600.0:
            raise DemoError(f"scan {name} did not finish in 600 s; log {log}")
    text = log.read_text(errors="replace")
    bag = re.search(r"^\[ct-scan-rig\] bag: (.+)$", text, re.M)
    done = re.search(r"^\[ct-scan-rig\] (scan complete: .+)$", text, re.M)
    if proc.returncode != 0 or not bag or not done:
        raise DemoError(f"scan {name} failed (ct-scan-rig exit {proc.returncode}); log {log} ends:\n{tail(log)}")
    seconds = time.monotonic() - t
    run.timed(f"scan {name} (rig start + scan + stop)", seconds)
    bag_path = Path(bag.group(1).strip())
    size = sum(f.stat().st_size for f in bag_path.rglob("*") if f.is_file())
    run.files.append((f"scan bag {name}", str(bag_path)))
    run.facts.append(f"scan {name}: {done.group(1)}; bag {size / 1e6:.1f} MB")
    say(f"scan {name}: {done.group(1).split(' (')[0]}; {seconds:.1f} s in all")
    return bag_path


def reconstruct_action(run: Run, ros: RosClient, client, children: Children, node: subprocess.Popen, name: str,
                       bag: Path, mesh_path: Path, labels: Path, out_dir: Path, keyframe_time: float) -> Path:
    """One Reconstruct goal to the reconstructor (`client`: an ActionClient); the annotated keyframe it wrote."""
    from ct_interfaces.action import Reconstruct

    alive = lambda: children.check_alive(node)  # noqa: E731
    ros.wait(client.server_is_ready, 120.0, f"the {RECONSTRUCT_ACTION} action server", alive)
    goal = Reconstruct.Goal(scan_bag_path=str(bag), cad_mesh_path=str(mesh_path), labels_path=str(labels),
                            output_dir=str(out_dir), view_count=0, keyframe_time=float(keyframe_time))
    stages: list[str] = []
    t = time.monotonic()

    def feedback(msg) -> None:
        f = msg.feedback
        if not stages or stages[-1] != f.stage:
            stages.append(f.stage)
            say(f"  reconstruct {name}: {f.stage} ({f.fraction:.0%}) {f.detail} [{time.monotonic() - t:.0f} s]")

    say(f"reconstruct {name}: Reconstruct goal on {bag.name} ...")
    gf = client.send_goal_async(goal, feedback_callback=feedback)
    ros.wait(gf.done, 30.0, "the Reconstruct goal to be accepted", alive)
    handle = gf.result()
    if not handle.accepted:
        raise DemoError(f"the reconstructor rejected the goal for {bag}")
    rf = handle.get_result_async()
    try:
        ros.wait(rf.done, 900.0, f"the reconstruction of {bag.name}", alive)
    except KeyboardInterrupt:
        handle.cancel_goal_async()  # the node stops at its next progress report; nothing is written
        raise
    result = rf.result().result
    seconds = time.monotonic() - t
    if not result.success:
        raise DemoError(f"reconstruction of {bag} failed: {result.message}")
    run.timed(f"reconstruct {name} (action)", seconds)
    q = result.quality
    run.facts.append(f"reconstruct {name}: {result.message.split('; also written')[0]}; ICP fitness "
                     f"{min(q.icp_fitness):.3f}-{max(q.icp_fitness):.3f}, RMSE "
                     f"{max(q.icp_rmse) * 1e3:.2f} mm max")
    run.files += [(f"keyframe {name}", result.keyframe_path), (f"coloured mesh {name}", result.colored_mesh_path)]
    if result.report_path:
        run.files.append((f"report {name}", result.report_path))
    say(f"reconstruct {name}: {q.patch_count} patches in {seconds:.1f} s")
    return Path(result.keyframe_path)


def reconstruct_core(run: Run, name: str, bag: Path, mesh_path: Path, labels: Path, out_dir: Path,
                     keyframe_time: float) -> Path:
    """The same as the action, with the core pipeline in this process; the keyframe written."""
    from dataclasses import replace

    from ct_reconstruct.pipeline import ReconstructOptions, reconstruct, write_outputs
    from ct_reconstruct.rig import load_rig_prior

    opts = replace(ReconstructOptions(), keyframe_time=float(keyframe_time),
                   rig=load_rig_prior(config_file("rig_sim.yaml")))
    stages: list[str] = []
    t = time.monotonic()

    def progress(stage: str, fraction: float, detail: str) -> None:
        if not stages or stages[-1] != stage:
            stages.append(stage)
            say(f"  reconstruct {name}: {stage} ({fraction:.0%}) {detail} [{time.monotonic() - t:.0f} s]")

    say(f"reconstruct {name}: core pipeline on {bag.name} ...")
    result = reconstruct(bag, mesh_path, labels, opts, progress)
    paths = write_outputs(result, out_dir)
    seconds = time.monotonic() - t
    run.timed(f"reconstruct {name} (core)", seconds)
    q = result.quality()
    run.facts.append(f"reconstruct {name}: {q['patch_count']} patches ({', '.join(q['patch_names'])}) from "
                     f"{len(q['view_indices'])} views; coloured {q['colored_vertex_fraction']:.1%}; ICP fitness "
                     f"{min(q['icp_fitness']):.3f}-{max(q['icp_fitness']):.3f}")
    run.files += [(f"keyframe {name}", str(paths.keyframe)), (f"coloured mesh {name}", str(paths.colored_mesh)),
                  (f"report {name}", str(paths.report))]
    say(f"reconstruct {name}: {q['patch_count']} patches in {seconds:.1f} s")
    return paths.keyframe


# ---------------------------------------------------------------------------------------------
# Main
# ---------------------------------------------------------------------------------------------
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


def output_folder(requested: Path | None) -> Path:
    """A new output folder: --out (new or empty) or out/demo-<UTC time> (suffixed, never reused)."""
    if requested is not None:
        if requested.exists() and (not requested.is_dir() or any(requested.iterdir())):
            raise ValueError(f"--out {requested}: exists and is not an empty folder (nothing is overwritten)")
        requested.mkdir(parents=True, exist_ok=True)
        return requested.resolve()
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    for n in range(1, 1000):
        path = Path("out") / (f"demo-{stamp}" if n == 1 else f"demo-{stamp}_{n}")
        try:
            path.mkdir(parents=True)
            return path.resolve()
        except FileExistsError:
            continue
    raise ValueError(f"no free output folder name out/demo-{stamp}_N")


def quiet_domain(tries: int = 6, listen_s: float = 0.8) -> tuple[int, str]:
    """A random ROS domain (1..101, valid on every OS) in which no other node shows up within listen_s.

    A domain someone else uses would mix their graph with ours (a second /scanner/scan server, say);
    returns (domain, "") or, if every try was busy, the last one and the nodes seen there.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rng = random.SystemRandom()
    domain, seen = 0, ""
    for _ in range(tries):
        domain = rng.randint(1, 101)
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = rclpy.create_node("ct_demo_domain_probe", context=context)
            time.sleep(listen_s)  # discovery runs in the middleware's threads: no spinning needed
            others = [f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()
                      if n != "ct_demo_domain_probe"]
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)
        if not others:
            return domain, ""
        seen = ", ".join(others[:4])
    return domain, seen


def isolate_ros(out: Path) -> list[str]:
    """Private ROS settings for this run unless the user set them; what was chosen, for the summary."""
    notes = []
    if "ROS_AUTOMATIC_DISCOVERY_RANGE" not in os.environ and "ROS_LOCALHOST_ONLY" not in os.environ:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if "ROS_DOMAIN_ID" not in os.environ:
        domain, seen = quiet_domain()
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        notes.append(f"ROS_DOMAIN_ID={domain} (random, {'no other node seen in it' if not seen else 'busy: ' + seen}; "
                     "set ROS_DOMAIN_ID to choose)")
    else:
        notes.append(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} (yours)")
    discovery = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") or \
        f"ROS_LOCALHOST_ONLY={os.environ.get('ROS_LOCALHOST_ONLY', '')}"
    notes.append(f"discovery {discovery}")
    if "ROS_LOG_DIR" not in os.environ:
        os.environ["ROS_LOG_DIR"] = str(out / "logs" / "ros")
    return notes


def stage_totals(timings: list[tuple[str, float]]) -> dict[str, float]:
    """Seconds per pipeline stage (trial, scan, reconstruct, interpolate, stream, export), from the step timings."""
    groups = (("trial", ("example trial",)), ("scan", ("scan ",)), ("reconstruct", ("reconstruct ",)),
              ("interpolate", ("interpolate (",)), ("stream", ("stream ",)), ("export", ("export", "pictures")))
    out = {}
    for stage, prefixes in groups:
        values = [v for k, v in timings if k.startswith(prefixes)]
        if values:
            out[stage] = float(sum(values))
    return out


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
    lines.append("  by stage: " + ", ".join(f"{k} {v:.1f}" for k, v in stage_totals(run.timings).items()))
    lines.append("accuracy:")
    lines += [f"  {x}" for x in run.accuracy]
    lines.append("=" * 100)
    text = "\n".join(lines)
    print(text, flush=True)
    return text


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
        out = output_folder(args.out)
    except (ValueError, OSError) as e:
        print(f"ct-demo: error: {e}", file=sys.stderr)
        return EXIT_USAGE

    t_start = time.monotonic()
    mode = ("quick: the example trial's keyframes interpolated through the ROS graph" if args.quick else
            f"full pipeline on the simulated rig (scan -> reconstruct via "
            f"{'the Reconstruct action' if args.reconstruct == 'action' else 'the core pipeline in-process'} "
            f"-> interpolate through the ROS graph -> export)")
    run = Run(out=out, mode=mode, data={"t_start": t_start})
    (out / "logs").mkdir()
    run.facts += isolate_ros(out)
    say(f"{mode}")
    say(f"output folder {out}; {run.facts[0]}")

    # SIGTERM ends the demo like Ctrl-C: the finally below stops every child. SIGINT gets Python's
    # handler even when we were started as a background job with SIGINT ignored: an ignored SIGINT
    # would be inherited by the children, and a node that ignores it cannot be stopped like Ctrl-C.
    interrupted: list[int] = []

    def on_signal(signum, frame):
        interrupted.append(signum)
        raise KeyboardInterrupt
    previous = {signal.SIGTERM: signal.signal(signal.SIGTERM, on_signal),
                signal.SIGINT: signal.signal(signal.SIGINT, on_signal)}
    children = Children(out / "logs")
    ros = None
    code = 0
    try:
        # Start the nodes first: their start-up overlaps with writing the trial.
        interpolator = children.start("interpolation_node", interpolator_argv(out / "bags"))
        say(f"started interpolation_node (pid {interpolator.pid}, --params-file interpolate.yaml)")
        reconstructor = None
        if not args.quick and args.reconstruct == "action":
            reconstructor = children.start("reconstruct_node", reconstructor_argv(out / "reconstruction"))
            say(f"started reconstruct_node (pid {reconstructor.pid}, --params-file reconstruct.yaml, "
                "rig_sim.yaml prior)")

        from ct_mesh.example_trial import write_example_trial
        from ct_mesh.keyframe import load_keyframe
        from ct_mesh.mesh import load_mesh

        say("writing the example trial (box, 3 keyframes, palm created mid-way, truth at every frame) ...")
        t = time.monotonic()
        trial_dir = out / "trial"
        mesh_path, keyframe_paths, events = write_example_trial(trial_dir)
        truth = trial_dir / "truth.npz"
        mesh = load_mesh(mesh_path)
        true_keyframes = [load_keyframe(p) for p in keyframe_paths]
        times = [k.time for k in true_keyframes]
        run.timed("example trial written", time.monotonic() - t)
        run.files += [("trial mesh", str(mesh_path))] + [(f"true keyframe {i}", str(p))
                                                          for i, p in enumerate(keyframe_paths)]
        run.files += [("trial events", str(trial_dir / "events.json")), ("trial truth", str(truth))]
        run.facts.append(f"trial: box {len(mesh.vertices)} vertices; keyframes at "
                         f"{', '.join(f'{x:g}' for x in times)} s "
                         f"with {', '.join('/'.join(k.names) for k in true_keyframes)}; "
                         + ", ".join(f"{e.kind} {e.label} at {e.time:g} s" for e in events))
        say(f"trial written in {time.monotonic() - t:.1f} s: {trial_dir}")

        ros = RosClient()
        if args.quick:
            interp_keyframes = keyframe_paths
        else:
            names = [f"kf{i}" for i in range(len(keyframe_paths))]
            scan_dir, rec_dir = out / "scans", out / "reconstruction"
            bags = [scan_keyframe(run, children, n, mesh_path, kp, scan_dir, args.views, args.frames_per_view,
                                  (w, h)) for n, kp in zip(names, keyframe_paths)]
            interp_keyframes = []
            if reconstructor is not None:
                from ct_capture.action_client import ActionClient

                from ct_interfaces.action import Reconstruct

                client = ActionClient(ros.node, Reconstruct, RECONSTRUCT_ACTION)
            for n, bag, kf, kt in zip(names, bags, true_keyframes, times):
                labels = labels_file_from_keyframe(mesh, kf, out / f"labels_{n}.yaml")
                run.files.append((f"labels file {n}", str(labels)))
                if reconstructor is not None:
                    kp = reconstruct_action(run, ros, client, children, reconstructor, n, bag, mesh_path, labels,
                                            rec_dir, kt)
                else:
                    kp = reconstruct_core(run, n, bag, mesh_path, labels, rec_dir, kt)
                rec = load_keyframe(kp)
                ious = keyframe_iou(mesh, rec, kf)
                extra = [x for x in rec.names if x not in kf.names]
                run.accuracy.append(f"reconstructed keyframe {n} (t={kt:g} s) vs the rig's true patches: IoU "
                                    + ", ".join(f"{k} {v:.3f}" for k, v in ious.items())
                                    + f"; mean {np.mean(list(ious.values())):.3f}"
                                    + (f"; extra patches {extra}" if extra else ""))
                run.data.setdefault("keyframe_iou", {})[n] = ious
                interp_keyframes.append(kp)
            if reconstructor is not None:
                t = time.monotonic()
                rc = children.stop(reconstructor)
                run.facts.append(f"reconstruct_node stopped with exit code {rc}")
                run.timed("reconstructor stopped", time.monotonic() - t)
        interpolate_through_graph(run, ros, children, interpolator, mesh_path, interp_keyframes, times, events,
                                  out / "bags", out / "series", truth)
        if not args.quick:
            # What the interpolation alone loses: the true keyframes through the same core, in-process.
            from ct_interpolate.core import InterpolationOptions, interpolate

            t = time.monotonic()
            ideal = interpolate(mesh, true_keyframes, InterpolationOptions(events=events,
                                                                           path_method=path_method_of_params()))
            score = interpolation_accuracy(ideal, truth, "true keyframes")
            run.timed("reference: true keyframes interpolated (core)", time.monotonic() - t)
            run.accuracy.append(f"for reference, the trial's true keyframes interpolated by the same core "
                                f"({describe_score(score)})")
            run.data["reference_accuracy"] = {"mean_iou": score.mean_iou,
                                              "boundary_mean_mm": score.boundary_mean_mm}
        run.files.append(("child logs", str(out / "logs")))
        run.timed("total", time.monotonic() - t_start)
    except KeyboardInterrupt:
        say("interrupted: stopping every child process")
        code = EXIT_INTERRUPTED
    except Exception as e:
        if interrupted:  # the interrupt surfaced as another error (e.g. open3d's import turns it into ImportError)
            say("interrupted: stopping every child process")
            code = EXIT_INTERRUPTED
        elif isinstance(e, (DemoError, OSError, ValueError)):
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
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if code == 0:
        text = print_summary(run)
        (out / "summary.txt").write_text(text.strip() + "\n")
        data = {k: v for k, v in run.data.items() if k != "t_start"}
        data.update(mode=run.mode, output_folder=str(out), timings_s=dict(run.timings),
                    stage_timings_s=stage_totals(run.timings), files=dict(run.files))
        (out / "summary.json").write_text(json.dumps(data, indent=1, default=float) + "\n")
        if run.data.get("interpolator_exit", 0) != 0:
            code = EXIT_FAILED
    return code


if __name__ == "__main__":
    sys.exit(main())
