"""Measure the interpolator node across processes: service latency, round trips, sizes, stream rate.

    python -m ct_eval.bench_interpolation_node [--cases sphere,example,reference] [--calls 3] [--get-calls 200]

Starts `interpolation_node` as a child process on a private ROS domain, calls it from this process
and prints one table per measure. Figures depend on machine load; this is a benchmark command, not
a test (docs/ros-graph-interpolation.md quotes its output).
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

CASES = ("sphere", "example", "reference")


def _write_case(name: str, folder: Path) -> tuple[Path, list[Path], list, str]:
    """Mesh file, keyframe files, core events and a description of one benchmark case."""
    from ct_mesh.keyframe import Keyframe, save_keyframe
    from ct_mesh.mesh import save_mesh

    folder.mkdir(parents=True, exist_ok=True)
    if name == "sphere":
        from ct_mesh.objects import make_object

        mesh = make_object("sphere", edge_length=0.006)
        save_mesh(mesh, folder / "sphere.ply")

        def disk(d):
            c = np.asarray(d, float) / np.linalg.norm(d) * 0.03
            return np.linalg.norm(mesh.vertices - c, axis=1) < 0.012

        paths = []
        for i, (d, t) in enumerate((((1, 0, 0.2), 0.0), ((0.6, 0.6, 0.5), 2.0))):
            paths.append(folder / f"kf{i}.npz")
            save_keyframe(Keyframe.from_masks({"thumb": disk(d)}, t, mesh_hash=mesh.content_hash), paths[-1], mesh=mesh)
        return folder / "sphere.ply", paths, [], "coarse sphere, 1 patch, 2 s"
    if name == "example":
        from ct_mesh.example_trial import write_example_trial

        mesh_path, paths, events = write_example_trial(folder)
        return mesh_path, list(paths), list(events), "example trial (box), 5 patches, palm created, 3 s"
    if name == "reference":
        from ct_eval import synthetic
        from ct_eval.bench_interpolate import SPEED_OBJECT, mesh_with_vertices

        mesh = mesh_with_vertices(SPEED_OBJECT, 40_000)
        scenario = synthetic.reference_trial(mesh)
        save_mesh(mesh, folder / "mesh.ply")
        paths = []
        for i, kf in enumerate(scenario.keyframes()):
            paths.append(folder / f"keyframe_{i}.npz")
            save_keyframe(kf, paths[-1], mesh=mesh)
        return folder / "mesh.ply", paths, [], "reference trial (box ~40k vertices), 5 patches, 4.9 s"
    raise ValueError(f"unknown case {name!r}; expected one of {CASES}")


class _Client:
    """An rclpy node spun in a thread, with the interpolator's clients and a frame subscription."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import MultiThreadedExecutor
        from std_srvs.srv import Trigger

        from ct_interfaces.msg import ContactFrame
        from ct_interfaces.srv import GetContactFrame, Interpolate

        rclpy.init()
        self.node = rclpy.create_node("bench_node_client")
        self.interpolate = self.node.create_client(Interpolate, "/interpolator/interpolate")
        self.get = self.node.create_client(GetContactFrame, "/interpolator/get_contact_frame")
        self.play = self.node.create_client(Trigger, "/interpolator/play")
        self.frames: list[float] = []
        self.node.create_subscription(ContactFrame, "/contact_frames",
                                      lambda m: self.frames.append(time.monotonic()), 100)
        self.executor = MultiThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def call(self, client, request, timeout: float = 300.0):
        """Round trip of one service call: (response, seconds)."""
        if not client.wait_for_service(timeout_sec=30.0):
            raise RuntimeError(f"service {client.srv_name} not available")
        t0 = time.perf_counter()
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise TimeoutError(f"{client.srv_name}: no answer in {timeout} s")
            time.sleep(0.0005)
        return future.result(), time.perf_counter() - t0

    def wait_answering(self, timeout: float = 60.0) -> None:
        """Wait until the interpolator has answered our Interpolate and GetContactFrame clients once
        (refused at once; a first call sent before it matched our readers is lost: rmw_fastrtps#842)."""
        from ct_interfaces.srv import GetContactFrame, Interpolate
        from ct_ros.answering import wait_until_service_answers

        for client, probe in ((self.interpolate, Interpolate.Request()),
                              (self.get, GetContactFrame.Request(series_id="ct-probe", by_index=True))):
            if not wait_until_service_answers(client, probe, timeout):
                raise RuntimeError(f"service {client.srv_name} did not answer within {timeout} s")

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.shutdown()


def _stats_ms(values: list[float]) -> str:
    a = np.asarray(values) * 1e3
    return f"{np.median(a):8.2f} {np.percentile(a, 95):8.2f} {a.max():8.2f}"


def run(cases: list[str], calls: int, get_calls: int) -> int:
    """Measure every case and print the tables."""
    from rclpy.serialization import serialize_message
    from std_srvs.srv import Trigger

    from ct_interfaces.srv import GetContactFrame, Interpolate
    from ct_interpolate import convert
    from ct_interpolate.convert import event_to_msg
    from ct_mesh.mesh import load_mesh

    tmp = Path(tempfile.mkdtemp(prefix="ct-bench-node-"))
    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_LOG_DIR", str(tmp / "ros_log"))
    written = {}
    for name in cases:
        print(f"[bench_node] writing case {name} ...", file=sys.stderr, flush=True)
        written[name] = _write_case(name, tmp / name)
    log = open(tmp / "node.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "ct_interpolate.node", "--ros-args", "-p", "autostart:=false",
                             "-p", f"series_bag_dir:={tmp / 'bags'}", "-p", "publish_markers:=true"],
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    client = _Client()
    rows_interp, rows_get, rows_size, rows_stream = [], [], [], []
    try:
        client.wait_answering()
        for name in cases:
            mesh_path, paths, events, what = written[name]
            req = Interpolate.Request(mesh_path=str(mesh_path), keyframe_paths=[str(p) for p in paths],
                                      events=[event_to_msg(e) for e in events], series_id=name)
            totals, cores, msgs = [], [], []
            res = None
            for _ in range(calls):
                res, dt = client.call(client.interpolate, req)
                if not res.success:
                    raise RuntimeError(f"{name}: Interpolate failed: {res.message}")
                m = re.search(r"interpolate ([0-9.]+) s, frames to messages ([0-9.]+) s", res.message)
                totals.append(dt)
                cores.append(float(m.group(1)))
                msgs.append(float(m.group(2)))
            series = res.series
            rows_interp.append((name, series.mesh.vertex_count, len(series.frames), len(series.labels),
                                totals[0], float(np.median(totals[1:] or totals)), float(np.median(cores)),
                                float(np.median(msgs))))
            rng = np.random.default_rng(0)
            by_index = [client.call(client.get, GetContactFrame.Request(series_id=name, by_index=True,
                                                                        frame_index=int(i)))[1]
                        for i in rng.integers(0, len(series.frames), get_calls)]
            by_time = [client.call(client.get, GetContactFrame.Request(series_id=name, by_index=False,
                                                                       time=float(t)))[1]
                       for t in rng.uniform(0, series.keyframe_times[-1], get_calls)]
            # While the same case is interpolated again (service busy for seconds), GetContactFrame on it.
            pending = client.interpolate.call_async(req)
            during = []
            while not pending.done():
                r, dt = client.call(client.get, GetContactFrame.Request(series_id=name, by_index=True, frame_index=0))
                if not pending.done():
                    during.append(dt)
            rows_get.append((name, by_index, by_time, during))
            mesh = load_mesh(mesh_path)
            frame_sizes = [len(serialize_message(f)) for f in series.frames]
            big = int(np.argmax(frame_sizes))
            core_frames = [convert.frame_from_msg(f) for f in series.frames]
            t0 = time.perf_counter()
            marker_bytes = [convert.frame_markers_cdr(f, mesh, frame_id="object") for f in core_frames]
            cdr_ms = (time.perf_counter() - t0) / len(core_frames) * 1e3
            t0 = time.perf_counter()
            for f in core_frames:
                serialize_message(convert.frame_markers(f, mesh, frame_id="object"))
            objects_ms = (time.perf_counter() - t0) / len(core_frames) * 1e3
            marker_sizes = [len(b) for b in marker_bytes]
            rows_size.append((name, len(serialize_message(series)), int(np.median(frame_sizes)), frame_sizes[big],
                              int(np.median(marker_sizes)), max(marker_sizes), cdr_ms, objects_ms))
            # Stream: play the series once, measure the gaps between received frames.
            client.frames.clear()
            client.call(client.play, Trigger.Request())
            duration = len(series.frames) / series.frame_rate
            time.sleep(duration + 1.0)
            gaps = np.diff(client.frames)
            rows_stream.append((name, series.frame_rate, len(series.frames), len(client.frames),
                                1.0 / float(np.median(gaps)) if len(gaps) else 0.0,
                                float(np.max(np.abs(gaps - 1.0 / series.frame_rate))) * 1e3 if len(gaps) else 0.0))
    finally:
        client.close()
        proc.send_signal(2)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()

    print(f"\nInterpolate service round trip (s), {calls} calls per case; first call loads the mesh")
    print(f"{'case':10} {'V':>7} {'frames':>6} {'labels':>6} {'first':>7} {'again':>7} {'core':>7} {'to msgs':>7}")
    for r in rows_interp:
        print(f"{r[0]:10} {r[1]:7d} {r[2]:6d} {r[3]:6d} {r[4]:7.2f} {r[5]:7.2f} {r[6]:7.2f} {r[7]:7.2f}")
    print(f"\nGetContactFrame round trip (ms), {get_calls} calls each: median p95 max; "
          "'during': calls answered while an Interpolate ran")
    for name, a, b, c in rows_get:
        print(f"{name:10} by index {_stats_ms(a)}   by time {_stats_ms(b)}   "
              f"during ({len(c):3d}) {_stats_ms(c) if c else '      --'}")
    print("\nMessage sizes (bytes, CDR); markers per frame built + serialised (ms): "
          "spliced CDR (used) vs Point objects")
    print(f"{'case':10} {'series':>9} {'frame med':>9} {'frame max':>9} {'markers med':>11} {'markers max':>11} "
          f"{'cdr ms':>7} {'objs ms':>7}")
    for r in rows_size:
        print(f"{r[0]:10} {r[1]:9d} {r[2]:9d} {r[3]:9d} {r[4]:11d} {r[5]:11d} {r[6]:7.1f} {r[7]:7.1f}")
    print("\ncontact_frames stream (play once, markers on)")
    print(f"{'case':10} {'fps':>5} {'frames':>6} {'received':>8} {'rate':>6} {'max |gap-1/fps| ms':>18}")
    for r in rows_stream:
        print(f"{r[0]:10} {r[1]:5g} {r[2]:6d} {r[3]:8d} {r[4]:6.2f} {r[5]:18.1f}")
    print(f"\nnode log: {tmp / 'node.log'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command line: which cases, how many calls."""
    p = argparse.ArgumentParser(prog="python -m ct_eval.bench_interpolation_node", description=__doc__.splitlines()[0])
    p.add_argument("--cases", default="sphere,example", help=f"comma-separated, of {', '.join(CASES)}")
    p.add_argument("--calls", type=int, default=3, help="Interpolate calls per case")
    p.add_argument("--get-calls", type=int, default=200, help="GetContactFrame calls per case and mode")
    args = p.parse_args(argv)
    cases = [c for c in args.cases.split(",") if c]
    bad = [c for c in cases if c not in CASES]
    if bad:
        p.error(f"unknown case(s) {bad}; expected {', '.join(CASES)}")
    return run(cases, max(1, args.calls), max(1, args.get_calls))


if __name__ == "__main__":
    sys.exit(main())
