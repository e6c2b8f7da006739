"""The demo's steps, reusable from a user's own script: each talks to the nodes through their public
interfaces (action and service goals, results, topics) and returns a small dataclass of paths and figures.

    from pathlib import Path
    from ct.steps import (Children, FrameStream, RosClient, interpolate_trial, interpolator_argv,
                          receive_stream, write_trial)

    out = Path("my_run"); (out / "logs").mkdir(parents=True)
    with Children(out / "logs") as children:
        node = children.start("interpolation_node", interpolator_argv(out / "bags"))
        trial = write_trial(out / "trial")
        with RosClient() as ros:
            stream = FrameStream(ros)  # before the call: the node plays the series right after it
            served = interpolate_trial(ros, children, node, trial.mesh_path, trial.keyframe_paths,
                                       trial.times, trial.events)
            print(served.series_bag, receive_stream(ros, children, node, stream, served).received)

Progress lines go to the `ct.steps` logger (INFO). Nothing here parses another process's output:
results come from interface fields, errors name the child's log.
"""
from __future__ import annotations

import logging
import os
import random
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ct.keystore import CLIENT_ENCLAVE, NODE_ENCLAVES
from ct.paths import config_file
from ct.run import data_roots_args, executable, node_commands, stop_process

if TYPE_CHECKING:  # the heavy imports stay lazy: a user's script pays only for the steps it calls
    from ct_eval.metrics import MethodScore
    from ct_interfaces.msg import ContactFrame as ContactFrameMsg
    from ct_interfaces.msg import ContactTimeSeries
    from ct_interpolate.core import ContactFrame, Interpolation, PatchEvent
    from ct_mesh.keyframe import Keyframe
    from ct_mesh.mesh import ObjectMesh
    from ct_robot.cli import RobotFigures

log = logging.getLogger("ct.steps")
TRIAL_ID = "example"
SERIES_ID = "example_trial"
INTERPOLATE_SERVICE = "/interpolator/interpolate"
GET_FRAME_SERVICE = "/interpolator/get_contact_frame"
RECONSTRUCT_ACTION = "/reconstructor/reconstruct"
ROBOT_HAND = "foam"  # the demo's robot: the tendon-driven foam hand after the paper's (docs/robot.md)


class StepError(RuntimeError):
    """A step that failed; the message says which and why (and where the child's log is)."""


# ---------------------------------------------------------------------------------------------
# Child processes and the ROS client
# ---------------------------------------------------------------------------------------------
class Children:
    """Child processes: own sessions, output in log files, always stopped at the end."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: list[tuple[str, subprocess.Popen, Path]] = []

    def __enter__(self) -> Children:
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        """Start `argv` in its own session (Ctrl-C reaches it through us), output to <log_dir>/<name>.log."""
        log_file = self.log_dir / f"{name}.log"
        with open(log_file, "ab") as out:
            proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.procs.append((name, proc, log_file))
        return proc

    def log_of(self, proc: subprocess.Popen) -> Path:
        """The log file of a child."""
        return next(log_file for _, p, log_file in self.procs if p is proc)

    def check_alive(self, *procs: subprocess.Popen) -> None:
        """Raise StepError naming a child (and its log tail) that exited."""
        for name, p, log_file in self.procs:
            if (not procs or p in procs) and p.poll() is not None:
                raise StepError(f"{name} exited with code {p.returncode}; its log {log_file} ends:\n{tail(log_file)}")

    def stop(self, proc: subprocess.Popen, timeout: float = 15.0) -> int:
        """SIGINT (like Ctrl-C), then SIGTERM, then SIGKILL to the child's session; its exit code."""
        return stop_process(proc, timeout)

    def stop_all(self) -> None:
        """Stop every child still running, the most recent first."""
        for _, proc, _ in reversed(self.procs):
            self.stop(proc, timeout=10.0)


def new_output_folder(requested: Path | None, prefix: str = "demo") -> Path:
    """A new output folder: `requested` (new or empty) or out/<prefix>-<UTC time> (suffixed, never reused)."""
    from datetime import UTC, datetime

    if requested is not None:
        if requested.exists() and (not requested.is_dir() or any(requested.iterdir())):
            raise ValueError(f"--out {requested}: exists and is not an empty folder (nothing is overwritten)")
        requested.mkdir(parents=True, exist_ok=True)
        return requested.resolve()
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    for n in range(1, 1000):
        path = Path("out") / (f"{prefix}-{stamp}" if n == 1 else f"{prefix}-{stamp}_{n}")
        try:
            path.mkdir(parents=True)
            return path.resolve()
        except FileExistsError:
            continue
    raise ValueError(f"no free output folder name out/{prefix}-{stamp}_N")


def tail(path: Path, lines: int = 12) -> str:
    """The last lines of a log file."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


class RosClient:
    """An rclpy context and node of our own, spun in a background thread; Ctrl-C stays the caller's."""

    def __init__(self, name: str = "ct_demo") -> None:
        import rclpy
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.context = rclpy.Context()
        rclpy.init(args=["--ros-args", "--enclave", CLIENT_ENCLAVE], context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, name="ct-demo-ros", daemon=True)
        self._thread.start()
        self._clients: dict[str, object] = {}
        self._counts: dict[str, list[int]] = {}

    def __enter__(self) -> RosClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def action_client(self, action_type, name: str):
        """The race-free ActionClient for `name`, created once (entities live as long as the node)."""
        from ct_ros.action_client import ActionClient

        if name not in self._clients:
            self._clients[name] = ActionClient(self.node, action_type, name)
        return self._clients[name]

    def service_client(self, srv_type, name: str):
        """A service client for `name`, created once."""
        if name not in self._clients:
            self._clients[name] = self.node.create_client(srv_type, name)
        return self._clients[name]

    def message_count(self, topic: str, msg_type, qos) -> Callable[[], int]:
        """How many messages arrived on `topic` since the first call (raw: nothing is deserialised)."""
        if topic not in self._counts:
            count = self._counts[topic] = [0]

            def seen(_msg) -> None:
                count[0] += 1
            self.node.create_subscription(msg_type, topic, seen, qos, raw=True)
        count = self._counts[topic]
        return lambda: count[0]

    def wait(self, done: Callable[[], bool], timeout: float, what: str,
             check: Callable[[], None] | None = None) -> None:
        """Poll `done` until true; StepError naming `what` on timeout; `check` raises if a child died."""
        deadline = time.monotonic() + timeout
        while not done():
            if check is not None:
                check()
            if time.monotonic() > deadline:
                raise StepError(f"timed out after {timeout:.0f} s waiting for {what}")
            time.sleep(0.02)

    def wait_answering(self, client, what: str, check: Callable[[], None] | None = None,
                       probe_request=None, timeout: float = 60.0) -> None:
        """Wait until `client` (an action client, or a service client given a harmless `probe_request`)
        has been answered once; StepError naming `what` on timeout (ct_ros.answering)."""
        from ct_ros.answering import poll, wait_until_service_answers

        def wait(done: Callable[[], bool], seconds: float) -> bool:
            if check is not None:
                check()
            return poll(done, seconds)
        answered = (client.wait_until_answering(timeout, wait=wait) if probe_request is None
                    else wait_until_service_answers(client, probe_request, timeout, wait=wait))
        if not answered:
            raise StepError(f"timed out after {timeout:.0f} s waiting for {what} to answer")

    def close(self) -> None:
        """Shut down in the order that does not abort: executor, thread, node, context."""
        import rclpy

        self.executor.shutdown()
        self._thread.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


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
        rclpy.init(args=["--ros-args", "--enclave", CLIENT_ENCLAVE], context=context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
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


def interpolator_argv(bag_dir: Path) -> list[str]:
    """interpolation_node with the launch file's parameter file and the series bag folder."""
    return executable("interpolation_node", "ct_interpolate.node") + [
        "--ros-args", "--enclave", NODE_ENCLAVES["interpolator"], "--params-file",
        str(config_file("interpolate.yaml")), "-p", f"series_bag_dir:={bag_dir}",
        *data_roots_args(bag_dir.parent)]  # the run's folder: trial files, scans and series bags


def reconstructor_argv(out_dir: Path) -> list[str]:
    """reconstruct_node with the bringup's parameter file, the sim rig as prior and an output folder."""
    return executable("reconstruct_node", "ct_reconstruct.node") + [
        "--ros-args", "--enclave", NODE_ENCLAVES["reconstructor"],
        "--params-file", str(config_file("reconstruct.yaml")),
        "-p", f"rig_file:={config_file('rig_sim.yaml')}", "-p", f"output_dir:={out_dir}",
        *data_roots_args(out_dir.parent)]  # the run's folder: scan bags in, reconstruction out


def sim_rig_commands(scan_dir: Path, mesh_path: Path, keyframe_path: Path,
                     resolution: tuple[int, int]) -> dict[str, list[str]]:
    """The simulated rig's nodes (as ct-scan-rig --sim starts them), the camera painting the object from a keyframe."""
    camera = ["-p", f"width:={resolution[0]}", "-p", f"height:={resolution[1]}",
              "-p", f"object_mesh:={mesh_path}", "-p", f"object_keyframe:={keyframe_path}"]
    return node_commands(config_file("scan.yaml"), sim=True, port=None, camera_serial=None,
                         output_dir=str(scan_dir), extra={"camera": camera, "scanner": data_roots_args(scan_dir)})


# ---------------------------------------------------------------------------------------------
# Trial
# ---------------------------------------------------------------------------------------------
@dataclass
class Trial:
    """The example trial as written: mesh, true keyframes (loaded too), events, truth."""

    folder: Path
    mesh_path: Path
    keyframe_paths: list[Path]
    events: list[PatchEvent]
    truth_path: Path
    events_path: Path
    mesh: ObjectMesh
    keyframes: list[Keyframe]
    seconds: float

    @property
    def times(self) -> list[float]:
        """The keyframes' times, seconds."""
        return [float(k.time) for k in self.keyframes]


def write_trial(folder: Path) -> Trial:
    """Write the example trial (box, 3 keyframes, the palm created mid-way, truth at every frame) into folder."""
    from ct_mesh.example_trial import write_example_trial  # the one call site of the example trial
    from ct_mesh.keyframe import load_keyframe
    from ct_mesh.mesh import load_mesh

    t = time.monotonic()
    mesh_path, keyframe_paths, events = write_example_trial(folder)
    return Trial(folder, mesh_path, list(keyframe_paths), list(events), folder / "truth.npz", folder / "events.json",
                 load_mesh(mesh_path), [load_keyframe(p) for p in keyframe_paths], time.monotonic() - t)


def labels_file_from_keyframe(mesh: ObjectMesh, keyframe: Keyframe, path: Path) -> Path:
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
# Scan
# ---------------------------------------------------------------------------------------------
@dataclass
class ScanStep:
    """One Scan goal on the simulated rig: the Scan result's fields and the timings around it."""

    name: str
    bag_path: Path
    views_planned: int
    view_count: int  # views completed (the result's view_count)
    frame_count: int  # colour+depth pairs written (the result's frame_count)
    rig_up_seconds: float  # rig start until the goal was accepted
    scan_seconds: float  # goal accepted until the result
    seconds: float  # rig start + scan + stop
    bag_bytes: int
    rig_exit_codes: dict[str, int]


def scan_keyframe(ros: RosClient, children: Children, name: str, mesh_path: Path, keyframe_path: Path,
                  scan_dir: Path, views: int, frames: int, resolution: tuple[int, int],
                  trial_id: str = TRIAL_ID, timeout: float = 600.0) -> ScanStep:
    """Start the simulated rig painted from a keyframe, send one Scan goal, stop the rig; the bag.

    Ctrl-C (KeyboardInterrupt) during the scan cancels the goal and waits for its result, so the
    scanner closes the bag (status cancelled) before the caller stops the nodes.
    """
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from ct_capture.topics import SCAN_ACTION, camera_topics
    from ct_interfaces.action import Scan

    t = time.monotonic()
    images = ros.message_count(camera_topics().color, Image, qos_profile_sensor_data)
    images_before = images()
    rig = {node: children.start(f"scan_{name}_{node}", argv)
           for node, argv in sim_rig_commands(scan_dir, mesh_path, keyframe_path, resolution).items()}
    alive = lambda: children.check_alive(*rig.values())  # noqa: E731
    log.info(f"scan {name}: simulated rig painted from {keyframe_path.name}, {views} views x {frames} pairs at "
             f"{resolution[0]}x{resolution[1]} (logs {children.log_dir}/scan_{name}_*.log) ...")
    client = ros.action_client(Scan, SCAN_ACTION)
    # The scanner checks for the camera when the goal arrives: wait until frames flow (the sim
    # camera's first frame can take seconds to render).
    ros.wait(lambda: client.server_is_ready() and images() > images_before, 120.0,
             f"the {SCAN_ACTION} action server and camera images", alive)
    ros.wait_answering(client, f"the {SCAN_ACTION} action server", alive)
    progress = {"shown": 0, "up": False}
    t_accepted = [t]

    def feedback(msg) -> None:
        done = int(msg.feedback.view_index) + 1
        if not progress["up"]:  # the first view is in the bag: the rig works
            progress["up"] = True
            log.info(f"  scan {name}: rig up after {t_accepted[0] - t:.0f} s, scanning")
        if done >= progress["shown"] + max(1, views // 3) or (done == views and progress["shown"] < views):
            log.info(f"  scan {name}: {done}/{views} views, {time.monotonic() - t:.0f} s")
            progress["shown"] = done

    goal = Scan.Goal(trial_id=trial_id, keyframe_name=name, view_count=views, frames_per_view=frames,
                     settle_time=-1.0)
    gf = client.send_goal_async(goal, feedback_callback=feedback)
    ros.wait(gf.done, 30.0, "the Scan goal to be accepted", alive)
    handle = gf.result()
    if not handle.accepted:
        raise StepError(f"scan {name}: the scanner rejected the goal; logs {children.log_dir}/scan_{name}_*.log")
    t_accepted[0] = time.monotonic()
    rf = handle.get_result_async()
    try:
        ros.wait(rf.done, timeout, f"scan {name}", alive)
    except KeyboardInterrupt:
        handle.cancel_goal_async()
        try:  # a second Ctrl-C or a dead node ends this wait; the caller stops the rig either way
            ros.wait(rf.done, 15.0, f"the cancelled scan {name}'s result")
        except StepError:
            pass
        raise
    result = rf.result().result
    scan_s = time.monotonic() - t_accepted[0]
    if not result.success:
        raise StepError(f"scan {name} failed: {result.message}; bag {result.bag_path or '(none)'}; "
                        f"logs {children.log_dir}/scan_{name}_*.log")
    codes = {node: children.stop(proc) for node, proc in reversed(list(rig.items()))}  # scanner first
    bag = Path(result.bag_path)
    size = sum(f.stat().st_size for f in bag.rglob("*") if f.is_file())
    step = ScanStep(name, bag, views, int(result.view_count), int(result.frame_count), t_accepted[0] - t, scan_s,
                    time.monotonic() - t, size, codes)
    log.info(f"scan {name}: {step.view_count}/{views} views, {step.frame_count} frame pairs; "
             f"{step.seconds:.1f} s in all")
    return step


# ---------------------------------------------------------------------------------------------
# Reconstruction
# ---------------------------------------------------------------------------------------------
@dataclass
class ReconstructStep:
    """One reconstruction (the Reconstruct action's result fields, or the core's outputs in-process)."""

    name: str
    via: str  # "action" or "core"
    keyframe_path: Path
    keyframe_ply_path: Path
    colored_mesh_path: Path
    report_path: Path | None
    patches_image_path: Path | None
    quality_path: Path
    patch_names: list[str]
    view_count: int
    colored_fraction: float
    activated_fraction: float
    icp_fitness: list[float]
    icp_rmse: list[float]
    seconds: float
    warnings: list[str] = field(default_factory=list)  # the reconstruction's quality warnings


def _stage_printer(name: str, t0: float) -> Callable[[str, float, str], None]:
    """A progress callback that logs each new stage once."""
    stages: list[str] = []

    def progress(stage: str, fraction: float, detail: str) -> None:
        if not stages or stages[-1] != stage:
            stages.append(stage)
            log.info(f"  reconstruct {name}: {stage} ({fraction:.0%}) {detail} [{time.monotonic() - t0:.0f} s]")
    return progress


def reconstruct_scan(ros: RosClient, children: Children, node: subprocess.Popen, name: str, bag: Path,
                     mesh_path: Path, labels: Path, out_dir: Path, keyframe_time: float) -> ReconstructStep:
    """One Reconstruct goal to the reconstructor node (`node`: its process); Ctrl-C cancels the goal."""
    from ct_interfaces.action import Reconstruct

    alive = lambda: children.check_alive(node)  # noqa: E731
    client = ros.action_client(Reconstruct, RECONSTRUCT_ACTION)
    ros.wait(client.server_is_ready, 120.0, f"the {RECONSTRUCT_ACTION} action server", alive)
    ros.wait_answering(client, f"the {RECONSTRUCT_ACTION} action server", alive)
    goal = Reconstruct.Goal(scan_bag_path=str(bag), cad_mesh_path=str(mesh_path), labels_path=str(labels),
                            output_dir=str(out_dir), view_count=0, keyframe_time=float(keyframe_time))
    t = time.monotonic()
    progress = _stage_printer(name, t)
    log.info(f"reconstruct {name}: Reconstruct goal on {bag.name} ...")
    gf = client.send_goal_async(goal, feedback_callback=lambda m: progress(m.feedback.stage, m.feedback.fraction,
                                                                           m.feedback.detail))
    ros.wait(gf.done, 30.0, "the Reconstruct goal to be accepted", alive)
    handle = gf.result()
    if not handle.accepted:
        raise StepError(f"the reconstructor rejected the goal for {bag}")
    rf = handle.get_result_async()
    try:
        ros.wait(rf.done, 900.0, f"the reconstruction of {bag.name}", alive)
    except KeyboardInterrupt:
        handle.cancel_goal_async()  # the node stops at its next progress report; nothing is written
        raise
    r = rf.result().result
    if not r.success:
        raise StepError(f"reconstruction of {bag} failed: {r.message}")
    q = r.quality
    step = ReconstructStep(name, "action", Path(r.keyframe_path), Path(r.keyframe_ply_path), Path(r.colored_mesh_path),
                           Path(r.report_path) if r.report_path else None,
                           Path(r.patches_image_path) if r.patches_image_path else None, Path(r.quality_path),
                           list(q.patch_names), len(q.view_indices), q.colored_vertex_fraction, q.activated_fraction,
                           list(q.icp_fitness), list(q.icp_rmse), time.monotonic() - t, list(r.warnings))
    _log_step(step)
    return step


def reconstruct_scan_core(name: str, bag: Path, mesh_path: Path, labels: Path, out_dir: Path,
                          keyframe_time: float) -> ReconstructStep:
    """The same as reconstruct_scan with the core pipeline in this process (the sim rig as prior)."""
    from dataclasses import replace

    from ct_reconstruct.pipeline import ReconstructOptions, reconstruct, write_outputs
    from ct_reconstruct.rig import load_rig_prior

    opts = replace(ReconstructOptions(), keyframe_time=float(keyframe_time),
                   rig=load_rig_prior(config_file("rig_sim.yaml")))
    t = time.monotonic()
    log.info(f"reconstruct {name}: core pipeline on {bag.name} ...")
    result = reconstruct(bag, mesh_path, labels, opts, _stage_printer(name, t))
    paths = write_outputs(result, out_dir)
    q = result.quality()
    step = ReconstructStep(name, "core", paths.keyframe, paths.keyframe_ply, paths.colored_mesh, paths.report,
                           paths.patches_image, paths.quality, list(q["patch_names"]), len(q["view_indices"]),
                           q["colored_vertex_fraction"], q["activated_fraction"], list(q["icp_fitness"]),
                           list(q["icp_rmse"]), time.monotonic() - t, list(result.warnings))
    _log_step(step)
    return step


def _log_step(step: ReconstructStep) -> None:
    """The reconstruction's outcome line, then each of its quality warnings (docs/reconstruction.md)."""
    log.info(f"reconstruct {step.name}: {len(step.patch_names)} patches in {step.seconds:.1f} s")
    for w in step.warnings:
        log.warning(f"reconstruct {step.name}: WARNING: {w}")


# ---------------------------------------------------------------------------------------------
# Interpolation through the ROS graph: the service, the stream, one frame on demand
# ---------------------------------------------------------------------------------------------
class FrameStream:
    """The ContactFrame stream as received: subscribe before the Interpolate call (autostart plays it right after)."""

    def __init__(self, ros: RosClient) -> None:
        from ct_interfaces.msg import ContactFrame as ContactFrameMsg
        from ct_interpolate.convert import FRAMES_QOS
        from ct_interpolate.series_bag import FRAMES_TOPIC  # the absolute name, as recorded

        self.topic = FRAMES_TOPIC
        self.received: dict[int, tuple[float, ContactFrameMsg]] = {}  # frame index -> (arrival time, message)
        self._lock = threading.Lock()
        ros.node.create_subscription(ContactFrameMsg, FRAMES_TOPIC, self._on_frame, FRAMES_QOS)

    def _on_frame(self, msg: ContactFrameMsg) -> None:
        with self._lock:
            self.received.setdefault(int(msg.frame_index), (time.monotonic(), msg))

    def snapshot(self) -> dict[int, tuple[float, ContactFrameMsg]]:
        """The frames received so far."""
        with self._lock:
            return dict(self.received)


@dataclass
class Served:
    """The Interpolate response: the series message, the bag the node recorded it to, timings."""

    series: ContactTimeSeries
    series_bag: Path | None
    series_id: str
    frame_count: int
    frame_rate: float
    labels: list[str]
    wait_seconds: float  # until the services were up
    seconds: float  # the service round trip
    t_response: float  # time.monotonic() at the response


def interpolate_trial(ros: RosClient, children: Children, node: subprocess.Popen, mesh_path: Path,
                      keyframe_paths: list[Path], times: list[float], events: list[PatchEvent],
                      series_id: str = SERIES_ID) -> Served:
    """Call the interpolator's Interpolate service with keyframes, times and events; the served series."""
    from ct_interfaces.srv import GetContactFrame, Interpolate
    from ct_interpolate.convert import event_to_msg
    from ct_interpolate.series_bag import FRAMES_TOPIC

    alive = lambda: children.check_alive(node)  # noqa: E731
    interp_client = ros.service_client(Interpolate, INTERPOLATE_SERVICE)
    frame_client = ros.service_client(GetContactFrame, GET_FRAME_SERVICE)
    t = time.monotonic()
    log.info(f"waiting for the interpolator ({INTERPOLATE_SERVICE}; log {children.log_of(node)})")
    ros.wait(lambda: interp_client.service_is_ready() and frame_client.service_is_ready()
             and ros.node.count_publishers(FRAMES_TOPIC) > 0, 120.0, f"the {INTERPOLATE_SERVICE} service", alive)
    # Requests answered at once (and logged as refused by the node): a first request sent before
    # the server has matched our reader would lose its answer (ros2/rmw_fastrtps#842).
    ros.wait_answering(interp_client, f"the {INTERPOLATE_SERVICE} service", alive, Interpolate.Request())
    ros.wait_answering(frame_client, f"the {GET_FRAME_SERVICE} service", alive,
                       GetContactFrame.Request(series_id="ct-probe", by_index=True))
    t_wait = time.monotonic() - t
    req = Interpolate.Request(mesh_path=str(mesh_path), keyframe_paths=[str(p) for p in keyframe_paths],
                              keyframe_times=[float(x) for x in times], events=[event_to_msg(e) for e in events],
                              series_id=series_id)
    log.info(f"Interpolate: {len(keyframe_paths)} keyframes at {', '.join(f'{x:g}' for x in times)} s, events "
             f"{', '.join(f'{e.kind} {e.label} at {e.time:g} s' for e in events) or 'none'} ...")
    t = time.monotonic()
    future = interp_client.call_async(req)
    ros.wait(future.done, 600.0, "the Interpolate response", alive)
    t_response = time.monotonic()
    response = future.result()
    if not response.success:
        raise StepError(f"the interpolator refused the request: {response.message}")
    msg = response.series
    served = Served(msg, Path(response.series_bag) if response.series_bag else None, series_id, len(msg.frames),
                    float(msg.frame_rate), [str(x) for x in msg.labels], t_wait, t_response - t, t_response)
    log.info(f"Interpolate: {served.frame_count} frames at {served.frame_rate:g} fps, labels "
             f"{', '.join(served.labels)} in {served.seconds:.1f} s")
    return served


def patch_sets(frame: ContactFrame) -> list[tuple[str, bool, tuple[int, ...], int]]:
    """A frame's patches as comparable plain data: label, root_only, vertices, root vertex."""
    return sorted((p.label, bool(p.root_only), tuple(int(v) for v in p.vertices), int(p.root_vertex))
                  for p in frame.patches)


@dataclass
class Streamed:
    """The stream of a served series as received: every frame checked against the served one."""

    topic: str
    received: int
    first_to_last_seconds: float
    after_response_seconds: float  # from the Interpolate response to the last frame
    frames: dict[int, ContactFrameMsg]  # frame index -> message


def receive_stream(ros: RosClient, children: Children, node: subprocess.Popen, stream: FrameStream,
                   served: Served) -> Streamed:
    """Wait for every frame of the served series on the stream; StepError if one differs from the served frame."""
    from ct_interpolate.convert import frame_from_msg

    n = served.frame_count
    ros.wait(lambda: len(stream.received) >= n, n / served.frame_rate * 3 + 15.0, f"{n} frames on {stream.topic}",
             lambda: children.check_alive(node))
    got = stream.snapshot()
    differ = [i for i in range(n) if i not in got
              or patch_sets(frame_from_msg(got[i][1])) != patch_sets(frame_from_msg(served.series.frames[i]))]
    if differ:
        raise StepError(f"streamed frames {differ[:5]} differ from the served series' frames")
    arrivals = sorted(a for a, _ in got.values())
    return Streamed(stream.topic, len(got), arrivals[-1] - arrivals[0], arrivals[-1] - served.t_response,
                    {i: m for i, (_, m) in got.items()})


@dataclass
class FrameOnDemand:
    """One GetContactFrame answer, compared with the streamed frame of the same index."""

    asked_time: float
    frame: ContactFrame
    seconds: float
    matches_stream: bool


def get_contact_frame(ros: RosClient, children: Children, node: subprocess.Popen, served: Served, time_s: float,
                      streamed: Streamed | None = None) -> FrameOnDemand:
    """GetContactFrame by time, as a controller polling at its own rate would ask; checked against the stream."""
    from ct_interfaces.srv import GetContactFrame
    from ct_interpolate.convert import frame_from_msg

    client = ros.service_client(GetContactFrame, GET_FRAME_SERVICE)
    t = time.monotonic()
    future = client.call_async(GetContactFrame.Request(series_id=served.series_id, by_index=False, time=time_s))
    ros.wait(future.done, 30.0, "the GetContactFrame response", lambda: children.check_alive(node))
    seconds = time.monotonic() - t
    res = future.result()
    if not res.success:
        raise StepError(f"GetContactFrame t={time_s:g} s failed: {res.message}")
    frame = frame_from_msg(res.frame)
    same = streamed is None or patch_sets(frame) == patch_sets(frame_from_msg(streamed.frames[frame.index]))
    if not same:
        raise StepError(f"GetContactFrame t={time_s:g} s returned frame {frame.index} unlike the streamed frame")
    return FrameOnDemand(float(time_s), frame, seconds, streamed is not None)


# ---------------------------------------------------------------------------------------------
# Export of the served series
# ---------------------------------------------------------------------------------------------
class ServedSeries:
    """A ContactTimeSeries received from the interpolator, with Interpolation's frame interface.

    ct_interpolate.export (export_series, render_contact_sheet, plot_areas) reads frames, times,
    labels, keyframe frames and events; this gives it those from the message, so the files are
    written from what the node served, not from a second local interpolation.
    """

    def __init__(self, msg: ContactTimeSeries, mesh: ObjectMesh, events: list[PatchEvent], path_method: str) -> None:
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

    def frame(self, i: int) -> ContactFrame:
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


def path_method_of_params() -> str:
    """The interpolator's path_method in interpolate.yaml (what the node will use)."""
    import yaml

    data = yaml.safe_load(config_file("interpolate.yaml").read_text()) or {}
    return str(((data.get("interpolator") or {}).get("ros__parameters") or {}).get("path_method", "flip"))


@dataclass
class Exported:
    """The files written from a served series."""

    series: ServedSeries
    npz: Path
    json: Path
    frames_dir: Path
    contact_sheet: Path
    area_plot: Path
    export_seconds: float
    pictures_seconds: float


def export_served_series(served: Served, mesh_path: Path, events: list[PatchEvent], series_dir: Path) -> Exported:
    """Series NPZ + JSON + one PLY per frame, contact sheet and area plot, from the series the node served."""
    from ct_interpolate.export import export_series, plot_areas, render_contact_sheet
    from ct_mesh.mesh import load_mesh
    from ct_mesh.render import save_png

    log.info("writing the exports and pictures from the served series ...")
    t = time.monotonic()
    mesh = load_mesh(mesh_path)
    if mesh.content_hash != served.series.mesh.content_hash:
        raise StepError(f"the served series is on mesh {served.series.mesh.content_hash}, "
                        f"not {mesh_path} ({mesh.content_hash})")
    series = ServedSeries(served.series, mesh, events, path_method_of_params())
    written = export_series(series, series_dir)
    t_export = time.monotonic() - t
    t = time.monotonic()
    sheet = series_dir / "contact_sheet.png"
    save_png(render_contact_sheet(series), sheet)
    areas = plot_areas(series, series_dir / "areas.png")
    return Exported(series, Path(written["npz"]), Path(written["json"]), Path(written["frames"]), sheet, Path(areas),
                    t_export, time.monotonic() - t)


# ---------------------------------------------------------------------------------------------
# The robot consumer (issue 12)
# ---------------------------------------------------------------------------------------------
@dataclass
class Tracked:
    """A simulated hand's model-based tracking of an exported series: its figures and files, and the wall time."""

    figures: RobotFigures
    seconds: float


def track_with_hand(series_dir: Path, out_dir: Path, hand: str = ROBOT_HAND, video: bool = False) -> Tracked:
    """The DLS tracker drives `hand` (MuJoCo) along an exported series: distances, time sequence, tracking plot
    and figures.json in out_dir (and the GIF with `video`: ~2 s CPU more, so the demo leaves it to ct-robot-track)."""
    from ct_robot.cli import track_series

    log.info(f"the {hand} hand follows the series (model-based tracker, MuJoCo) ...")
    t = time.monotonic()
    figures = track_series(series_dir, hand=hand, out_dir=out_dir, video=video)
    return Tracked(figures, time.monotonic() - t)


# ---------------------------------------------------------------------------------------------
# Accuracy against the trial's truth (the only users of the metrics)
# ---------------------------------------------------------------------------------------------
def interpolation_accuracy(series: ServedSeries | Interpolation, truth_npz: Path,
                           method: str = "served") -> MethodScore:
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


def keyframe_iou(mesh: ObjectMesh, reconstructed: Keyframe, true: Keyframe) -> dict[str, float]:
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


def reference_accuracy(trial: Trial) -> MethodScore:
    """MethodScore of the trial's true keyframes interpolated by the core in-process (what reconstruction costs)."""
    from ct_interpolate.core import InterpolationOptions, interpolate

    ideal = interpolate(trial.mesh, trial.keyframes,
                        InterpolationOptions(events=trial.events, path_method=path_method_of_params()))
    return interpolation_accuracy(ideal, trial.truth_path, "true keyframes")


def stage_totals(timings: list[tuple[str, float]]) -> dict[str, float]:
    """Seconds per pipeline stage (trial, scan, reconstruct, interpolate, stream, export), from the step timings."""
    groups = (("trial", ("example trial",)), ("scan", ("scan ",)), ("reconstruct", ("reconstruct ",)),
              ("interpolate", ("interpolate (",)), ("stream", ("stream ",)), ("export", ("export", "pictures")),
              ("robot", ("robot",)))
    out = {}
    for stage, prefixes in groups:
        values = [v for k, v in timings if k.startswith(prefixes)]
        if values:
            out[stage] = float(sum(values))
    return out
