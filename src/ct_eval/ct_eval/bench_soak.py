"""Soak the interpolator and the sim scan rig: latency percentiles, lost frames and RSS over minutes.

    ct-bench-soak                       # 10 minutes (--duration 600)
    ct-bench-soak --quick               # about 45 s
    ct-bench-soak --duration 120 --no-scan

Loopback only and bounded: a private ROS_DOMAIN_ID, localhost discovery, a temporary folder for
the logs, bags and case files (removed at the end unless --keep), every loop bounded in count
and time, every child process in its own session and stopped at the end (SIGINT, then SIGTERM,
then SIGKILL). It starts the interpolation node and (for the Scan goals) the simulated scan rig
(turntable_node sim, camera_node sim with small images, scan_node), then in parallel:

- 4 GetContactFrame pollers at 100 Hz each, one process each (one call in flight per poller;
  a call unanswered within --call-timeout is counted and the poller goes on),
- 2 subscribers of the looping contact_frames stream (a separate process each), counting frames
  lost as gaps in each series' frame indices,
- a new Interpolate every 10 s (alternating the coarse sphere and the example trial, or the
  --cases given, a new series id each time: the node keeps 4 series, so the series cache is exercised),
- a Scan goal every 60 s (4 views, 1 frame pair each; the next one once the last has ended),

- a probe without ROS that sleeps 10 ms over and over and records how much longer it slept:
  the wake-up delay every process of the soak also pays for each message on a loaded machine,

and samples each node's RSS. It prints per call type p50/p95/p99/max latency, unanswered calls and
failures, the stream's frames and losses, an RSS table over time, and the issue-10 targets with
pass/fail: 0 unanswered calls, 0 lost frames, GetContactFrame p99 <= 20 ms throughout (over the
whole run and in every 60 s window; a quarter of the run if shorter than 5 minutes), RSS growth
<= 50 MB per node after the warm-up (the first third of the run, at most 120 s). Figures depend on load:
the CPU model, the load average and a yardstick (ct_eval.bench_interpolate) are printed with them.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ct_ros.answering import spinning, wait_until_service_answers

POLLERS = 4
POLL_RATE_HZ = 100.0
SUBSCRIBERS = 2
INTERPOLATE_PERIOD_S = 10.0
SCAN_PERIOD_S = 60.0
MAX_SERIES = 4
CASES = ("sphere", "example")  # ct_eval.bench_interpolation_node's cases a soak may take in turn
CAMERA_SIZE = (128, 72)  # small sim images: the rig is here for Scan goals, not for image load
TARGET_GET_P99_MS = 20.0
TARGET_RSS_GROWTH_MB = 50.0
P99_WINDOW_S = 60.0  # "p99 <= 20 ms throughout": the p99 of each minute, not only of the whole run
WARMUP_MAX_S = 120.0
STARTUP_TIMEOUT_S = 180.0


class SoakError(RuntimeError):
    """The soak could not run (a node did not start, a worker failed); the message says which."""


# -- workers (child processes): pollers and stream subscribers ------------------------------------


def _worker_init(name: str):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init()
    # No parameter services and no rosout: fewer entities in every wait set, less CPU per call, so
    # the load generator takes less of the machine from the node it measures.
    node = rclpy.create_node(name, start_parameter_services=False, enable_rosout=False)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    return rclpy, node, executor


def _poller(duration: float, rate: float, timeout: float, seed: int) -> dict:
    """Call GetContactFrame at `rate` Hz for `duration` s (one call in flight); latencies and counts."""
    from ct_interfaces.srv import GetContactFrame

    rclpy, node, executor = _worker_init(f"ct_soak_poller_{seed}")
    client = node.create_client(GetContactFrame, "/interpolator/get_contact_frame")
    # Answered once before the clock starts: a first call sent before the server matched this
    # client's reader would never be answered (ros2/rmw_fastrtps#842).
    probe = GetContactFrame.Request(series_id="ct-probe", by_index=True)
    if not wait_until_service_answers(client, probe, 60.0, wait=spinning(executor)):
        raise SoakError("poller: /interpolator/get_contact_frame did not answer within 60 s")
    print("ready", flush=True)
    rng = random.Random(seed)
    latencies: list[float] = []
    stamps: list[float] = []  # wall-clock time of each answered call (shared with the orchestrator)
    unanswered_at: list[float] = []  # wall-clock time of each call unanswered within `timeout`
    unanswered = failures = 0
    messages: list[str] = []
    late: list[tuple[float, object]] = []  # calls unanswered within `timeout`, still awaited
    late_latencies: list[float] = []
    period = 1.0 / rate
    start = time.monotonic()
    end = start + duration
    limit = int(duration * rate) + 1  # bounded in count as well as in time
    next_call = start
    while len(latencies) + unanswered + failures < limit and time.monotonic() < end:
        request = GetContactFrame.Request(series_id="", by_index=False, time=rng.uniform(0.0, 2.0))
        t0 = time.perf_counter()
        future = client.call_async(request)
        # spin_once, not spin_until_future_complete: in rclpy 7.1 the latter creates hundreds of
        # tasks per call (7 ms CPU per round trip against 0.5 ms here, measured with a Trigger service).
        while not future.done() and time.perf_counter() - t0 < timeout:
            executor.spin_once(timeout_sec=max(0.0, timeout - (time.perf_counter() - t0)))
        dt = time.perf_counter() - t0
        if not future.done():
            unanswered += 1
            late.append((t0, future))  # still matched if it comes: lost, or only very late?
            unanswered_at.append(round(time.time() - dt, 3))
        elif not future.result().success:
            failures += 1
            if len(messages) < 5:
                messages.append(future.result().message)
        else:
            latencies.append(dt)
            stamps.append(round(time.time() - dt, 3))
        for item in [x for x in late if x[1].done()]:
            late.remove(item)
            late_latencies.append(time.perf_counter() - item[0])  # noticed after the current call
        next_call += period
        pause = next_call - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        else:
            next_call = time.monotonic()  # late: no burst to catch up
    deadline = time.perf_counter() + timeout
    while late and time.perf_counter() < deadline:  # bounded: a last chance for late answers
        executor.spin_once(timeout_sec=0.05)
        for item in [x for x in late if x[1].done()]:
            late.remove(item)
            late_latencies.append(time.perf_counter() - item[0])
    node.destroy_node()
    rclpy.try_shutdown()
    return {"latencies": latencies, "stamps": stamps, "unanswered": unanswered, "failures": failures,
            "messages": messages, "late": late_latencies, "never": len(late), "unanswered_at": unanswered_at}


class FrameGaps:
    """Frames received and lost on a looping stream: gaps in each series' frame indices.

    A gap inside a pass is lost frames; so are the frames before the first one seen of a new series
    (except the very first series: the subscriber may join mid-pass), and, when the loop wraps, the
    ones after the last one seen if a pass of that series went further (the highest index seen is
    the series' last frame once one pass was complete).
    """

    def __init__(self) -> None:
        self.received = self.lost = self.restarts = 0
        self.series: str | None = None
        self.last = -1
        self.highest: dict[str, int] = {}  # series id -> highest frame index seen

    def add(self, series_id: str, index: int) -> None:
        """Count one received frame (series id, frame index)."""
        self.received += 1
        if series_id != self.series:  # a new series starts playing at frame 0
            # (not the very first series seen: the subscriber may join mid-pass; the old series'
            # pass ends early by design, a new Interpolate replaces the stream)
            if self.series is not None:
                self.lost += index
            self.series, self.last = series_id, index
        elif index == 0:  # the loop wrapped (or the same series was played again)
            self.restarts += 1
            self.lost += max(0, self.highest[series_id] - self.last)  # the end of the pass before
            self.last = 0
        else:
            if index > self.last + 1:
                self.lost += index - self.last - 1
            self.last = index
        self.highest[series_id] = max(index, self.highest.get(series_id, -1))

    def summary(self) -> dict:
        """received, lost, restarts."""
        return {"received": self.received, "lost": self.lost, "restarts": self.restarts}


def _subscriber(duration: float, seed: int) -> dict:
    """Count contact_frames for `duration` s; frames lost = gaps in each series' looping frame index."""
    from ct_interfaces.msg import ContactFrame
    from ct_interpolate.convert import FRAMES_QOS

    rclpy, node, executor = _worker_init(f"ct_soak_subscriber_{seed}")
    gaps = FrameGaps()

    def on_frame(msg) -> None:
        gaps.add(msg.series_id, int(msg.frame_index))

    node.create_subscription(ContactFrame, "/contact_frames", on_frame, FRAMES_QOS)
    deadline = time.monotonic() + 60.0
    while node.count_publishers("/contact_frames") == 0 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    print("ready", flush=True)
    end = time.monotonic() + duration
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=min(0.1, max(0.0, end - time.monotonic())))
    node.destroy_node()
    rclpy.try_shutdown()
    return gaps.summary()


def _probe(duration: float, period: float = 0.01) -> dict:
    """Oversleep of a `period` s sleep, repeated for `duration` s: how long a waking process waits for a CPU."""
    print("ready", flush=True)
    delays = []
    end = time.monotonic() + duration
    while time.monotonic() < end and len(delays) < int(duration / period) + 1:
        t0 = time.perf_counter()
        time.sleep(period)
        delays.append(time.perf_counter() - t0 - period)
    return {"delays": delays}


def _worker_main(kind: str, duration: float, rate: float, timeout: float, seed: int) -> int:
    try:
        if kind == "probe":
            out = _probe(duration)
        else:
            out = _poller(duration, rate, timeout, seed) if kind == "poller" else _subscriber(duration, seed)
    except SoakError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out), flush=True)
    return 0


# -- the orchestrator --------------------------------------------------------------------------------


@dataclass
class Calls:
    """Latencies (s) and counts of one call type."""

    latencies: list[float] = field(default_factory=list)
    stamps: list[float] = field(default_factory=list)  # wall-clock time of each answered call (GetContactFrame)
    unanswered: int = 0
    late: list[float] = field(default_factory=list)  # of the unanswered: seconds until a late answer
    never: int = 0  # of the unanswered: no answer by the end of the run
    unanswered_at: list[float] = field(default_factory=list)  # wall-clock times of the unanswered calls
    failures: int = 0
    messages: list[str] = field(default_factory=list)

    def fail(self, message: str) -> None:
        """Count a failed call; keep its first messages."""
        self.failures += 1
        if len(self.messages) < 5:
            self.messages.append(message)


@dataclass
class Child:
    """One child process and its log."""

    name: str
    proc: subprocess.Popen
    log: Path


def _read_line(proc: subprocess.Popen, timeout: float) -> str:
    """One line of a child's stdout, read unbuffered (a buffered readline could swallow what follows,
    which communicate() then never sees); "" at EOF or after `timeout` s."""
    fd = proc.stdout.fileno()
    data = b""
    deadline = time.monotonic() + timeout
    while not data.endswith(b"\n"):
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            return ""
        byte = os.read(fd, 1)
        if not byte:
            return ""
        data += byte
    return data.decode(errors="replace").strip()


def _rss_mb(pid: int) -> float:
    """Resident set size of a process, MB (VmRSS from /proc); nan once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used (/proc/<pid>/stat); nan once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _stop(children: list[Child]) -> dict[str, int | None]:
    """SIGINT (a node's normal stop), then SIGTERM, then SIGKILL, each to every child's whole session at once."""
    for sig, wait in ((signal.SIGINT, 10.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
        running = [c for c in children if c.proc.poll() is None]
        for child in running:
            try:
                os.killpg(child.proc.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait  # together: the nodes stop in parallel, not one after the other
        for child in running:
            try:
                child.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    for child in children:
        try:
            os.killpg(child.proc.pid, signal.SIGKILL)  # anything the child left in its session
        except (ProcessLookupError, PermissionError):
            pass
    return {c.name: c.proc.poll() for c in children}


def _percentiles_ms(values: list[float]) -> tuple[float, float, float, float]:
    if not values:
        return (float("nan"),) * 4
    a = np.asarray(values) * 1e3
    return (float(np.percentile(a, 50)), float(np.percentile(a, 95)), float(np.percentile(a, 99)), float(a.max()))


def window_p99_ms(stamps: list[float], latencies: list[float], start: float, window: float,
                  min_calls: int = 20) -> list[tuple[float, float, int]]:
    """(window start s, p99 ms, calls) per `window` s from `start` (wall clock), windows of >= `min_calls` calls."""
    if not stamps:
        return []
    t = np.asarray(stamps) - start
    lat = np.asarray(latencies) * 1e3
    index = np.floor(t / window).astype(int)
    out = []
    for k in np.unique(index):
        sel = lat[index == k]
        if len(sel) >= min_calls:
            out.append((float(k * window), float(np.percentile(sel, 99)), len(sel)))
    return out


def rss_growth(rss: list[tuple[float, dict[str, float]]], names: list[str], warmup: float) -> dict[str, float]:
    """Per node, the last RSS sample minus the lowest one after `warmup` s (MB); nan without samples."""
    after = [v for t, v in rss if t >= warmup]
    return {n: (after[-1][n] - min(v[n] for v in after)) if after else float("nan") for n in names}


def evaluate_targets(unanswered: int, lost: int, received: int, p99_ms: float, worst_window_p99_ms: float,
                     growth: dict[str, float]) -> list[tuple[str, str, str, bool]]:
    """Issue 10's soak targets: (what, measured, target, met); nan (nothing measured) never meets one."""
    worst = max(growth.values()) if growth else float("nan")
    p99_throughout = max(p99_ms, worst_window_p99_ms)
    return [
        ("unanswered calls", f"{unanswered}", "0", unanswered == 0),
        ("lost stream frames", f"{lost}", "0", lost == 0 and received > 0),
        ("GetContactFrame p99", f"{p99_throughout:.1f} ms (worst window)", f"<= {TARGET_GET_P99_MS:g} ms",
         p99_throughout <= TARGET_GET_P99_MS),
        ("RSS growth after warm-up", f"{worst:+.1f} MB (worst node)", f"<= {TARGET_RSS_GROWTH_MB:g} MB",
         worst <= TARGET_RSS_GROWTH_MB),
    ]


class Soak:
    """Starts the nodes and workers, drives Interpolate and Scan, samples RSS, and reports."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.tmp = Path(tempfile.mkdtemp(prefix="ct-soak-"))
        self.env = dict(os.environ)
        self.env.update({"ROS_DOMAIN_ID": str(args.domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                         "ROS_LOG_DIR": str(self.tmp / "ros_log"), "PYTHONUNBUFFERED": "1"})
        self.env.pop("ROS_STATIC_PEERS", None)  # loopback only: no peers named from outside
        os.environ.update({k: self.env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR")})
        self.nodes: list[Child] = []
        self.workers: list[Child] = []
        self.calls = {"GetContactFrame": Calls(), "Interpolate": Calls(), "Scan": Calls()}
        self.rss: list[tuple[float, dict[str, float]]] = []
        self.stream: list[dict] = []
        self.cpu: dict[str, float] = {}  # CPU seconds each child used during the soak
        self.wakeup: list[float] = []  # seconds a sleeping process overslept (10 ms sleeps)
        self.wall_start = time.time()  # when the workers were started (wall clock, as the pollers' stamps)

    # -- processes ------------------------------------------------------------------------------
    def _start(self, name: str, argv: list[str], group: list[Child], stdout=None) -> Child:
        log = self.tmp / f"{name}.log"
        proc = subprocess.Popen(argv, env=self.env, stdout=stdout if stdout is not None else open(log, "wb"),
                                stderr=open(log, "ab") if stdout is not None else subprocess.STDOUT,
                                start_new_session=True, text=stdout is not None)
        child = Child(name, proc, log)
        group.append(child)
        return child

    def _wait_for_log(self, child: Child, text: str, timeout: float = STARTUP_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in child.log.read_text(errors="replace"):
                return
            if child.proc.poll() is not None:
                raise SoakError(f"{child.name} exited with {child.proc.returncode} before '{text}'; "
                                f"log {child.log}:\n{child.log.read_text(errors='replace')[-2000:]}")
            time.sleep(0.1)
        raise SoakError(f"{child.name}: no '{text}' within {timeout:.0f} s; log {child.log}")

    def start_nodes(self) -> list[tuple[Child, str]]:
        """Start the interpolation node and (unless --no-scan) the sim scan rig; (node, its ready line)."""
        py = [sys.executable, "-m"]
        interp = self._start("interpolator", py + [
            "ct_interpolate.node", "--ros-args", "-p", "autostart:=true", "-p", "loop:=true",
            "-p", "publish_markers:=true", "-p", f"max_series:={MAX_SERIES}"], self.nodes)
        waits = [(interp, "ready: services /interpolator/interpolate")]
        if self.args.scan:
            w, h = CAMERA_SIZE
            tt = self._start("turntable", py + ["ct_capture.turntable_node", "--ros-args", "-p", "sim:=true"],
                             self.nodes)
            cam = self._start("camera", py + ["ct_capture.camera_node", "--ros-args", "-p", "backend:=sim",
                                              "-p", f"width:={w}", "-p", f"height:={h}"], self.nodes)
            scan = self._start("scanner", py + ["ct_capture.scan_node", "--ros-args",
                                                "-p", f"output_dir:={self.tmp / 'scans'}",
                                                "-p", "capture_timeout:=30.0"], self.nodes)
            waits += [(tt, "turntable ready"), (cam, "camera sim started"), (scan, "scan action ready")]
        return waits

    def start_workers(self, duration: float) -> None:
        """The pollers, the subscribers and the wake-up probe; returns once each reported ready."""
        base = [sys.executable, "-m", "ct_eval.bench_soak", "--duration", str(duration),
                "--call-timeout", str(self.args.call_timeout)]
        for i in range(self.args.pollers):
            self._start(f"poller{i}", base + ["--worker", "poller", "--seed", str(i)], self.workers,
                        stdout=subprocess.PIPE)
        for i in range(self.args.subscribers):
            self._start(f"subscriber{i}", base + ["--worker", "subscriber", "--seed", str(100 + i)],
                        self.workers, stdout=subprocess.PIPE)
        self._wait_ready(self.workers)
        # Without ROS: wake-up delays of a sleeping process, the machine's share of the latency. Started
        # last, once the ROS workers run, so that its samples cover the soak, not the start-up.
        probe = self._start("probe", base + ["--worker", "probe"], self.workers, stdout=subprocess.PIPE)
        self._wait_ready([probe])

    def _wait_ready(self, children: list[Child], timeout: float = STARTUP_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout
        for child in children:
            line = _read_line(child.proc, max(1.0, deadline - time.monotonic()))  # "ready", or "" on failure
            if line != "ready":
                _stop([child])
                raise SoakError(f"{child.name} did not start: {child.log.read_text(errors='replace')[-1000:]}")

    def collect_workers(self, timeout: float) -> None:
        """Each worker's JSON result (its last stdout line) into the call and stream figures."""
        deadline = time.monotonic() + timeout
        for child in self.workers:
            try:
                out, _ = child.proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _stop([child])
                raise SoakError(f"{child.name} did not finish in time; log {child.log}") from None
            lines = [ln for ln in out.splitlines() if ln.startswith("{")]
            if child.proc.returncode != 0 or not lines:
                raise SoakError(f"{child.name} failed ({child.proc.returncode}): "
                                f"{child.log.read_text(errors='replace')[-1000:]}")
            result = json.loads(lines[-1])
            if child.name.startswith("poller"):
                calls = self.calls["GetContactFrame"]
                calls.latencies += result["latencies"]
                calls.stamps += result["stamps"]
                calls.unanswered += result["unanswered"]
                calls.late += result["late"]
                calls.never += result["never"]
                calls.unanswered_at += result["unanswered_at"]
                calls.failures += result["failures"]
                calls.messages += result["messages"][: max(0, 5 - len(calls.messages))]
            elif child.name == "probe":
                self.wakeup = result["delays"]
            else:
                self.stream.append(result)

    def stop_all(self) -> dict[str, int | None]:
        """Stop the workers, then the scanner (its bag closed while the rig still runs), then the other nodes."""
        codes = _stop(self.workers)
        codes.update(_stop([c for c in self.nodes if c.name == "scanner"]))
        codes.update(_stop([c for c in self.nodes if c.name != "scanner"]))
        return codes

    # -- the timeline -----------------------------------------------------------------------------
    def run(self) -> None:
        """Start everything, drive it for --duration seconds, collect the figures."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from ct_capture.topics import SCAN_ACTION
        from ct_eval.bench_interpolation_node import _write_case
        from ct_interfaces.action import Scan
        from ct_interfaces.srv import Interpolate
        from ct_interpolate.convert import event_to_msg
        from ct_ros.action_client import ActionClient

        args = self.args
        waits = self.start_nodes()
        cases = []  # written while the nodes start
        for name in args.cases:
            mesh_path, paths, events, _ = _write_case(name, self.tmp / name)
            cases.append((name, mesh_path, paths, events))
        for child, text in waits:
            self._wait_for_log(child, text)
        rclpy.init()
        node = rclpy.create_node("ct_soak_driver")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        interp = node.create_client(Interpolate, "/interpolator/interpolate")
        scan_client = ActionClient(node, Scan, SCAN_ACTION) if args.scan else None
        try:
            if not wait_until_service_answers(interp, Interpolate.Request(), 60.0, wait=spinning(executor)):
                raise SoakError("/interpolator/interpolate did not answer within 60 s")
            count = [0]

            def request() -> Interpolate.Request:
                name, mesh_path, paths, events = cases[count[0] % len(cases)]
                count[0] += 1
                return Interpolate.Request(mesh_path=str(mesh_path), keyframe_paths=[str(p) for p in paths],
                                           events=[event_to_msg(e) for e in events],
                                           series_id=f"soak_{count[0]:04d}_{name}")

            # The first series before the pollers start (GetContactFrame needs one), not measured.
            first = interp.call_async(request())
            executor.spin_until_future_complete(first, timeout_sec=120.0)
            if not first.done() or not first.result().success:
                why = first.result().message if first.done() else "no answer"
                raise SoakError(f"the first Interpolate failed: {why}")
            if scan_client is not None and not scan_client.wait_until_answering(60.0, wait=spinning(executor)):
                raise SoakError("no /scan action server answering within 60 s")
            self.wall_start = time.time()  # the pollers call from their start, before the timeline's
            self.start_workers(args.duration)
            self._timeline(node, executor, interp, scan_client, request, Scan)
            self.collect_workers(timeout=60.0 + args.call_timeout)
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown()

    def _timeline(self, node, executor, interp, scan_client, request, Scan) -> None:
        args = self.args
        start = time.monotonic()
        end = start + args.duration
        next_interp, next_rss = start + args.interpolate_period, start
        next_scan = start + min(5.0, args.scan_period / 2)
        pending_interp: list[tuple[float, object]] = []
        scan_state: dict = {}
        max_interps = int(args.duration / args.interpolate_period) + 1
        cpu0 = {c.name: _cpu_s(c.proc.pid) for c in self.nodes + self.workers}
        cpu0["driver"] = time.process_time()
        sent = 0
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_rss:
                self.rss.append((now - start, {c.name: _rss_mb(c.proc.pid) for c in self.nodes}))
                next_rss += args.rss_period
            if now >= next_interp and sent < max_interps:
                pending_interp.append((time.perf_counter(), interp.call_async(request())))
                sent += 1
                next_interp += args.interpolate_period
            if scan_client is not None and now >= next_scan and not scan_state:
                goal = Scan.Goal(trial_id=f"soak{int(now - start)}", keyframe_name="initial",
                                 view_count=args.scan_views, frames_per_view=1, settle_time=-1.0)
                scan_state = {"t0": time.perf_counter(), "goal": scan_client.send_goal_async(goal)}
                next_scan += args.scan_period
            executor.spin_once(timeout_sec=0.05)
            self._reap_interpolates(pending_interp, timeout=args.interpolate_timeout)
            scan_state = self._advance_scan(scan_state)
            dead = [c.name for c in self.nodes if c.proc.poll() is not None]
            if dead:
                raise SoakError(f"node(s) {dead} exited during the soak; logs in {self.tmp}")
        # Let the last calls finish (bounded), then count what is still unanswered.
        deadline = time.monotonic() + args.interpolate_timeout
        while (pending_interp or scan_state) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            self._reap_interpolates(pending_interp, timeout=args.interpolate_timeout)
            scan_state = self._advance_scan(scan_state)
        self.cpu = {c.name: _cpu_s(c.proc.pid) - cpu0.get(c.name, 0.0) for c in self.nodes + self.workers}
        self.cpu["driver"] = time.process_time() - cpu0["driver"]
        self.calls["Interpolate"].unanswered += len(pending_interp)
        if scan_state:
            self.calls["Scan"].unanswered += 1
        self.rss.append((time.monotonic() - start, {c.name: _rss_mb(c.proc.pid) for c in self.nodes}))

    def _reap_interpolates(self, pending: list, timeout: float) -> None:
        calls = self.calls["Interpolate"]
        for item in list(pending):
            t0, future = item
            if future.done():
                pending.remove(item)
                response = future.result()
                if response.success:
                    calls.latencies.append(time.perf_counter() - t0)
                else:
                    calls.fail(response.message)
            elif time.perf_counter() - t0 > timeout:
                pending.remove(item)
                calls.unanswered += 1

    def _advance_scan(self, state: dict) -> dict:
        """One step of the running Scan goal: goal response, then result; {} when done."""
        if not state:
            return state
        calls = self.calls["Scan"]
        if time.perf_counter() - state["t0"] > self.args.scan_timeout:
            calls.unanswered += 1
            return {}
        if "result" not in state:
            if state["goal"].done():
                handle = state["goal"].result()
                if not handle.accepted:
                    calls.fail("goal rejected")
                    return {}
                state["result"] = handle.get_result_async()
            return state
        if not state["result"].done():
            return state
        result = state["result"].result().result
        if result.success:
            calls.latencies.append(time.perf_counter() - state["t0"])
        else:
            calls.fail(result.message)
        return {}

    # -- report ------------------------------------------------------------------------------------
    def report(self, machine_before: str, machine_after: str, codes: dict[str, int | None]) -> bool:
        """Print the tables and the targets; True if every target is met."""
        args = self.args
        print(f"\nct-bench-soak: {args.duration:.0f} s, {args.pollers} GetContactFrame pollers at {POLL_RATE_HZ:g} Hz, "
              f"{args.subscribers} stream subscribers, Interpolate every {args.interpolate_period:g} s"
              + (f", Scan every {args.scan_period:g} s" if args.scan else ", no Scan"))
        print(f"before: {machine_before}")
        print(f"after:  {machine_after}")
        w = _percentiles_ms(self.wakeup)
        print(f"wake-up delay of a sleeping process (10 ms sleeps, no ROS, same niceness; {len(self.wakeup)} samples): "
              f"p50 {w[0]:.1f} ms, p95 {w[1]:.1f} ms, p99 {w[2]:.1f} ms, max {w[3]:.1f} ms")
        print(f"\n{'call':16} {'answered':>8} {'unanswered':>10} {'failed':>6} {'p50 ms':>9} {'p95 ms':>9} "
              f"{'p99 ms':>9} {'max ms':>9}")
        for name, calls in self.calls.items():
            if name == "Scan" and not args.scan:
                continue
            p = _percentiles_ms(calls.latencies)
            print(f"{name:16} {len(calls.latencies):8d} {calls.unanswered:10d} {calls.failures:6d} "
                  + " ".join(f"{v:9.1f}" for v in p))
            if calls.late or calls.never:
                print(f"    unanswered within the timeout: {len(calls.late)} answered later "
                      f"({', '.join(f'{t:.1f} s' for t in sorted(calls.late)[-5:])}), {calls.never} never; "
                      "sent at " + ", ".join(f"{t - self.wall_start:.0f} s" for t in sorted(calls.unanswered_at)[:10])
                      + " after the workers' start")
            for m in calls.messages[:3]:
                print(f"    failure: {m[:160]}")
        answered = len(self.calls["GetContactFrame"].latencies)
        rate = answered / args.pollers / args.duration
        print(f"GetContactFrame pollers reached {rate:.0f} Hz each of {POLL_RATE_HZ:g} "
              "(one call in flight each: a slow answer delays the next call)")
        received = sum(s["received"] for s in self.stream)
        lost = sum(s["lost"] for s in self.stream)
        print(f"\ncontact_frames: {len(self.stream)} subscribers received {received} frames "
              f"({received / max(1, len(self.stream)) / args.duration:.1f} per s each), lost {lost}, "
              f"loop restarts {sum(s['restarts'] for s in self.stream)}")
        names = [c.name for c in self.nodes]
        print(f"\nRSS (MB) over time\n{'t s':>6} " + " ".join(f"{n:>12}" for n in names))
        step = max(1, len(self.rss) // 12)
        rows = self.rss[::step] + ([self.rss[-1]] if (len(self.rss) - 1) % step else [])
        for t, values in rows:
            print(f"{t:6.0f} " + " ".join(f"{values.get(n, float('nan')):12.1f}" for n in names))
        warmup = min(WARMUP_MAX_S, args.duration / 3.0)
        growth = rss_growth(self.rss, names, warmup)
        print(f"RSS growth after the warm-up ({warmup:.0f} s), last minus lowest: "
              + ", ".join(f"{n} {g:+.1f} MB" for n, g in growth.items()))
        print(f"exit codes at the end (SIGINT; 0 = clean stop): {codes}")
        busy = sum(v for v in self.cpu.values() if v == v)
        print(f"CPU seconds used during the soak: {busy:.0f} s in {args.duration:.0f} s ({busy / args.duration:.2f} "
              "cores of 2): " + ", ".join(f"{n} {v:.0f}" for n, v in self.cpu.items()))
        unanswered = sum(c.unanswered for c in self.calls.values())
        get = self.calls["GetContactFrame"]
        p99 = _percentiles_ms(get.latencies)[2]
        window = P99_WINDOW_S if args.duration >= 5 * P99_WINDOW_S else args.duration / 4.0
        windows = window_p99_ms(get.stamps, get.latencies, self.wall_start, window)
        if windows:
            w99 = [w[1] for w in windows]
            t_worst = windows[int(np.argmax(w99))][0]
            print(f"GetContactFrame p99 per {window:g} s window ({len(windows)} windows): "
                  f"median {np.median(w99):.1f} ms, best {min(w99):.1f} ms, worst {max(w99):.1f} ms "
                  f"(from {t_worst:.0f} s after the workers' start); windows over {TARGET_GET_P99_MS:g} ms: "
                  f"{sum(v > TARGET_GET_P99_MS for v in w99)}")
        worst_window = max((w[1] for w in windows), default=float("nan"))
        targets = evaluate_targets(unanswered, lost, received, p99, worst_window, growth)
        print(f"\n{'target':26} {'measured':>24} {'target':>12}  result")
        for what, measured, target, ok in targets:
            print(f"{what:26} {measured:>24} {target:>12}  {'PASS' if ok else 'FAIL'}")
        failed = sum(c.failures for c in self.calls.values())
        if failed:
            print(f"({failed} calls answered with a failure: see above)")
        return all(ok for *_, ok in targets)


def run(args: argparse.Namespace) -> int:
    """Run one soak and print its report; 0 when it ran (whatever the targets), 2 when it could not."""
    from ct_eval.bench_interpolate import machine_line

    machine_before = machine_line()
    soak = Soak(args)
    codes: dict[str, int | None] = {}
    try:
        soak.run()
    except SoakError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        codes = soak.stop_all()
        if not args.keep:
            shutil.rmtree(soak.tmp, ignore_errors=True)
    soak.report(machine_before, machine_line(), codes)
    if args.keep:
        print(f"logs and bags kept in {soak.tmp}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command line: duration, periods, --quick, --no-scan; workers are this module run with --worker."""
    p = argparse.ArgumentParser(prog="ct-bench-soak", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=600.0, help="seconds of soak after start-up (default 600)")
    p.add_argument("--quick", action="store_true", help="45 s, Interpolate every 5 s, Scan every 20 s")
    p.add_argument("--interpolate-period", type=float, default=INTERPOLATE_PERIOD_S,
                   help="seconds between Interpolates")
    p.add_argument("--scan-period", type=float, default=SCAN_PERIOD_S, help="seconds between Scan goals")
    p.add_argument("--scan-views", type=int, default=4, help="views per Scan goal (1 frame pair each)")
    p.add_argument("--no-scan", dest="scan", action="store_false", help="no scan rig, no Scan goals")
    p.add_argument("--cases", default="sphere,example",
                   help="Interpolate cases, taken in turn: sphere (361 vertices), example (14,314); default both")
    p.add_argument("--pollers", type=int, default=POLLERS, help=f"GetContactFrame pollers (default {POLLERS})")
    p.add_argument("--subscribers", type=int, default=SUBSCRIBERS,
                   help=f"contact_frames subscribers (default {SUBSCRIBERS})")
    p.add_argument("--rss-period", type=float, default=5.0, help="seconds between RSS samples")
    p.add_argument("--call-timeout", type=float, default=5.0, help="a GetContactFrame unanswered this long counts")
    p.add_argument("--interpolate-timeout", type=float, default=120.0, help="likewise for Interpolate")
    p.add_argument("--scan-timeout", type=float, default=180.0, help="likewise for a Scan goal's result")
    p.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: a free-looking one in 150..229)")
    p.add_argument("--keep", action="store_true", help="keep the temporary folder (logs, bags)")
    p.add_argument("--worker", choices=("poller", "subscriber", "probe"), help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        return _worker_main(args.worker, args.duration, POLL_RATE_HZ, args.call_timeout, args.seed)
    if args.quick:
        args.duration = 45.0 if args.duration == 600.0 else args.duration
        args.interpolate_period, args.scan_period = 5.0, 20.0
    problems = [f"--{name.replace('_', '-')} {value:g}: expected a number > 0" for name, value in (
        ("duration", args.duration), ("interpolate_period", args.interpolate_period),
        ("scan_period", args.scan_period), ("rss_period", args.rss_period), ("call_timeout", args.call_timeout),
        ("interpolate_timeout", args.interpolate_timeout), ("scan_timeout", args.scan_timeout))
        if not value > 0 or not np.isfinite(value)]
    if not 1 <= args.pollers <= 16 or not 1 <= args.subscribers <= 16:
        problems.append(f"--pollers {args.pollers} / --subscribers {args.subscribers}: expected 1..16 each")
    args.cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    if not args.cases or any(c not in CASES for c in args.cases):
        problems.append(f"--cases {','.join(args.cases)}: expected one or more of {', '.join(CASES)}")
    if not 1 <= args.scan_views <= 360:
        problems.append(f"--scan-views {args.scan_views}: expected 1..360")
    if args.duration > 7200:
        problems.append(f"--duration {args.duration:g}: at most 7200 s (a soak is bounded)")
    if args.domain is None:
        args.domain = 150 + os.getpid() % 80
    elif not 0 <= args.domain <= 232:
        problems.append(f"--domain {args.domain}: expected 0..232")
    if problems:
        print(f"error: {'; '.join(problems)}", file=sys.stderr)
        return 2
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
