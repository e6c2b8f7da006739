"""`ct-bench-capture`: recorder throughput at 1280x720 colour + depth, 30 fps, and a 12-view sim scan.

1. Recorder: rendered sim-rig frames (rgb8 + 16UC1, serialised as the camera node publishes them) are
   fed at 30 fps through ScanBagWriter's writer thread for a few seconds, per zstd level; then once
   flat out. Prints frames delivered / written / dropped, throughput and bag size.
2. Scan: turntable_node (sim: XM430 emulator, default motion profile), camera_node (sim) and scan_node
   as processes, one 12-view Scan goal; prints rotate / settle / capture per view from the bag's
   recorded timings, total rig time against the 30 s target, and the bag size.
Not a test: numbers depend on the machine and its load.
"""
from __future__ import annotations

import argparse
import math
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ct_capture import bag as scanbag
from ct_capture.bag import ScanBagReader, ScanBagWriter
from ct_capture.topics import (
    CAMERA_FRAME_ID,
    COLOR_INFO_TOPIC,
    COLOR_TOPIC,
    DEPTH_TOPIC,
    JOINT_STATES_TOPIC,
    SCAN_ACTION,
    TURNTABLE_JOINT,
    camera_topics,
)

TARGET_RIG_TIME_S = 30.0
FPS = 30.0


def _folder_size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _sample_messages(width: int, height: int, count: int) -> tuple[list[tuple[bytes, bytes]], bytes]:
    """Serialised (colour, depth) Image messages of sim-rig renders at `count` angles, and a CameraInfo."""
    from rclpy.serialization import serialize_message

    from ct_capture import images
    from ct_capture.sim_rig import SimRig

    rig = SimRig.from_yaml(None, width=width, height=height)
    out = []
    for i in range(count):
        frame = rig.render(2 * math.pi * i / max(count, 1), frame_index=i)
        out.append((serialize_message(images.color_message(frame.color, None, CAMERA_FRAME_ID)),
                    serialize_message(images.depth_message(frame.depth, None, CAMERA_FRAME_ID))))
    return out, serialize_message(images.camera_info_message(rig.intrinsics, frame_id=CAMERA_FRAME_ID))


@dataclass(frozen=True)
class RecorderRow:
    """One recorder run: frame counts (colour+depth pairs), throughputs in MB/s, times in s."""

    level: int
    mode: str
    frames: int
    uncompressed: int
    delivered: int
    written: int
    dropped: int
    readable: int
    offered_mb_s: float
    sustained_mb_s: float
    busy_mb_s: float
    busy_fraction: float
    flush_s: float
    peak_queue_mb: float
    bag_mb: float
    ratio: float
    late_ms: float


def _feed(folder: Path, samples: Sequence[tuple[bytes, bytes]], info: bytes, seconds: float, level: int, paced: bool,
          queue_bytes: int = scanbag.DEFAULT_QUEUE_BYTES, adaptive: bool = True) -> RecorderRow:
    """Write colour + depth (+ camera info, joint states) at 30 fps (or flat out) through the writer."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    joint = serialize_message(JointState(name=[TURNTABLE_JOINT], position=[0.0], velocity=[0.0]))
    n = int(round(seconds * FPS))
    writer = ScanBagWriter(folder, compression_level=level, queue_bytes=queue_bytes, adaptive=adaptive)
    writer.open()
    t0 = time.monotonic()
    late = 0.0
    for i in range(n):
        if paced:
            delay = t0 + i / FPS - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                late = max(late, -delay)
        stamp = time.time_ns()
        color, depth = samples[i % len(samples)]
        writer.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, stamp, color)
        writer.write(DEPTH_TOPIC, scanbag.IMAGE_TYPE, stamp, depth)
        writer.write(COLOR_INFO_TOPIC, scanbag.CAMERA_INFO_TYPE, stamp, info)
        writer.write(JOINT_STATES_TOPIC, scanbag.JOINT_STATE_TYPE, stamp, joint)
    t_fed = time.monotonic()
    stats = writer.close()
    t_closed = time.monotonic()
    images = [stats.per_topic.get(t, [0, 0, 0]) for t in (COLOR_TOPIC, DEPTH_TOPIC)]
    raw = stats.bytes_written
    size = _folder_size(folder)
    with ScanBagReader(folder) as reader:
        readable = reader.frame_count()
    return RecorderRow(level=level, mode=("30 fps" if paced else "flat out") + ("" if adaptive else ", zstd only"),
                frames=n, uncompressed=stats.written_uncompressed,
                delivered=min(c[0] for c in images), written=min(c[1] for c in images),
                dropped=sum(c[2] for c in images), readable=readable,
                offered_mb_s=stats.bytes_delivered / 1e6 / (t_fed - t0),
                sustained_mb_s=raw / 1e6 / (t_closed - t0), busy_mb_s=stats.write_throughput_mb_s,
                busy_fraction=stats.write_seconds / max(t_closed - t0, 1e-9), flush_s=t_closed - t_fed,
                peak_queue_mb=stats.peak_queue_bytes / 2**20, bag_mb=size / 1e6, ratio=raw / max(size, 1),
                late_ms=late * 1e3)


def bench_recorder(seconds: float, levels: list[int], width: int, height: int, renders: int) -> list[RecorderRow]:
    """Recorder rows: each zstd level paced at 30 fps, then level[0] flat out."""
    print(f"rendering {renders} sim-rig frame(s) at {width}x{height} for the recorder input ...", flush=True)
    samples, info = _sample_messages(width, height, renders)
    mb_per_frame = sum(len(c) + len(d) for c, d in samples) / len(samples) / 1e6
    print(f"one colour + depth pair: {mb_per_frame:.2f} MB raw -> {mb_per_frame * FPS:.0f} MB/s at {FPS:.0f} fps",
          flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="ct-bench-capture-") as tmp:
        for i, level in enumerate(levels):
            rows.append(_feed(Path(tmp) / f"paced_{i}", samples, info, seconds, level, paced=True))
            rows.append(_feed(Path(tmp) / f"paced_fixed_{i}", samples, info, seconds, level, paced=True,
                              adaptive=False))
        # Capacity: everything queued at once (a queue that never fills), compression never skipped.
        rows.append(_feed(Path(tmp) / "flat", samples, info, min(seconds, 5.0), levels[0], paced=False,
                          queue_bytes=8 * 2**30, adaptive=False))
    header = ("zstd", "feed", "frames", "delivered", "written", "dropped msgs", "uncompressed msgs", "in bag",
              "offered MB/s", "sustained MB/s", "writer busy MB/s", "writer busy %", "flush s", "peak queue MiB",
              "bag MB", "ratio")
    print("\nRecorder: 1280x720-class colour (rgb8) + aligned depth (16UC1) pairs through ScanBagWriter")
    _table(header, [(r.level, r.mode, r.frames, r.delivered, r.written, r.dropped, r.uncompressed, r.readable,
                     f"{r.offered_mb_s:.0f}", f"{r.sustained_mb_s:.0f}", f"{r.busy_mb_s:.0f}",
                     f"{100 * r.busy_fraction:.0f}", f"{r.flush_s:.2f}", f"{r.peak_queue_mb:.0f}",
                     f"{r.bag_mb:.0f}", f"{r.ratio:.2f}") for r in rows])
    print("delivered/written/dropped: colour+depth pairs; uncompressed: messages stored in raw chunks while the "
          "queue was deep (adaptive); offered: raw bytes handed to write() per second of feeding; sustained: raw "
          "bytes in the bag per second from open to closed; writer busy: raw bytes per second of writer-thread "
          "time (its capacity).")
    return rows


def _table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    cells = [tuple(str(c) for c in r) for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) for i, h in enumerate(header)]
    print("  ".join(h.rjust(w) for h, w in zip(header, widths)))
    for r in cells:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths)))


def bench_scan(views: int, frames: int, width: int, height: int, keep: bool) -> dict | None:
    """Run one Scan on the simulated rig (three node processes) and print the per-view timing."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from ct_interfaces.action import Scan
    from ct_ros.action_client import ActionClient
    from ct_ros.answering import spinning

    out = Path(tempfile.mkdtemp(prefix="ct-bench-scan-"))
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(100, 200)))  # keep off other runs' graphs
    env.setdefault("ROS_LOG_DIR", str(out / "ros_log"))
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "ROS_LOG_DIR")})
    py = [sys.executable, "-m"]
    commands = {
        "turntable": py + ["ct_capture.turntable_node", "--ros-args", "-p", "sim:=true"],
        "camera": py + ["ct_capture.camera_node", "--ros-args", "-p", "backend:=sim", "-p", f"width:={width}",
                        "-p", f"height:={height}"],
        # The sim camera renders 1280x720 at ~1-2 fps on a small shared machine: allow it long gaps.
        "scanner": py + ["ct_capture.scan_node", "--ros-args",
                         "-p", f"output_dir:={out}", "-p", "capture_timeout:=30.0"],
    }
    procs = {name: subprocess.Popen(argv, env=env, stdout=open(out / f"{name}.log", "wb"), stderr=subprocess.STDOUT,
                                    start_new_session=True) for name, argv in commands.items()}
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("ct_bench_capture", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    client = ActionClient(node, Scan, SCAN_ACTION)
    feedback_times: list[float] = []
    try:
        from sensor_msgs.msg import Image

        seen = []
        node.create_subscription(Image, camera_topics().color, lambda m: seen.append(1), 1, raw=True)
        deadline = time.monotonic() + 180
        while not (client.server_is_ready() and seen) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
            dead = [n for n, p in procs.items() if p.poll() is not None]
            if dead:
                raise RuntimeError(f"{dead} exited; see logs in {out}")
        if not seen:
            raise RuntimeError(f"the sim rig did not come up within 180 s; logs in {out}")
        if not client.wait_until_answering(60.0, wait=spinning(executor)):  # ros2/rmw_fastrtps#842
            raise RuntimeError(f"the {SCAN_ACTION} action server did not answer within 60 s; logs in {out}")
        print(f"\nScan: {views} views x {frames} frame pairs on the simulated rig (camera {width}x{height}) ...",
              flush=True)
        t0 = time.monotonic()
        future = client.send_goal_async(Scan.Goal(trial_id="bench", keyframe_name="initial", view_count=views,
                                                  frames_per_view=frames, settle_time=-1.0),
                                        feedback_callback=lambda f: feedback_times.append(time.monotonic() - t0))
        while not future.done():
            executor.spin_once(timeout_sec=0.1)
        result_future = future.result().get_result_async()
        while not result_future.done():
            executor.spin_once(timeout_sec=0.1)
        wall = time.monotonic() - t0
        result = result_future.result().result
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for name in ("scanner", "camera", "turntable"):
            proc = procs[name]
            if proc.poll() is None:
                os.killpg(proc.pid, 2)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, 9)
    print(result.message)
    if not result.bag_path:
        return None
    bag = Path(result.bag_path)
    with ScanBagReader(bag) as reader:
        timings = reader.view_timings()
        views_rec = reader.views()
        rig_time = float(reader.custom_data.get("ct.rig_time", "nan"))
    rows = []
    for t, v in zip(timings, views_rec):
        rows.append((t.view_index, f"{math.degrees(v.target_angle):.1f}", f"{math.degrees(v.angle):.2f}",
                     "yes" if v.settled else "NO", f"{t.rotate:.2f}", f"{t.settle:.2f}", f"{t.capture:.2f}",
                     f"{t.total:.2f}"))
    _table(("view", "target deg", "measured deg", "settled", "rotate s", "settle s", "capture s", "view s"), rows)
    motion = sum(t.rotate + t.settle for t in timings)
    capture = sum(t.capture for t in timings)
    size = _folder_size(bag)
    at_30fps = motion + len(timings) * frames / FPS
    print(f"\nrig time {rig_time:.1f} s (goal to result {wall:.1f} s) for {len(timings)} views; target "
          f"{TARGET_RIG_TIME_S:.0f} s: {'MET' if rig_time <= TARGET_RIG_TIME_S else 'NOT met'}")
    print(f"  rotate + settle {motion:.1f} s, capture {capture:.1f} s (the sim camera renders at "
          f"{len(timings) * frames / capture if capture else float('nan'):.1f} pairs/s here)")
    print(f"  with a D415 at {FPS:.0f} fps the capture would take {len(timings) * frames / FPS:.1f} s: "
          f"rig time {at_30fps:.1f} s ({'MET' if at_30fps <= TARGET_RIG_TIME_S else 'NOT met'})")
    print(f"bag {bag.name}: {size / 1e6:.1f} MB, {result.frame_count} frame pairs, "
          f"{size / 1e6 / max(result.frame_count, 1):.2f} MB per pair")
    if keep:
        print(f"kept {out}")
    else:
        shutil.rmtree(out, ignore_errors=True)
    return dict(rig_time=rig_time, motion=motion, capture=capture, bag_mb=size / 1e6, frames=result.frame_count,
                success=result.success)


def main(argv: list[str] | None = None) -> int:
    """Print the recorder and scan tables."""
    parser = argparse.ArgumentParser(prog="ct-bench-capture", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 s recorder runs, 4-view scan at 320x180")
    parser.add_argument("--seconds", type=float, default=10.0, help="recorder feed per run, seconds")
    parser.add_argument("--levels", default="1,3", help="zstd levels to compare (first is used flat out)")
    parser.add_argument("--renders", type=int, default=3, help="distinct sim frames cycled as recorder input")
    parser.add_argument("--views", type=int, default=12)
    parser.add_argument("--frames", type=int, default=3, help="frame pairs per view")
    parser.add_argument("--scan-size", default="1280x720", help="sim camera resolution for the scan")
    parser.add_argument("--no-recorder", action="store_true")
    parser.add_argument("--no-scan", action="store_true")
    parser.add_argument("--keep", action="store_true", help="keep the scan bag and node logs")
    args = parser.parse_args(argv)
    if args.quick:
        args.seconds, args.renders, args.views, args.scan_size = 3.0, 1, 4, "320x180"
    levels = [int(x) for x in args.levels.split(",")]
    ok = True
    if not args.no_recorder:
        rows = bench_recorder(args.seconds, levels, 1280, 720, args.renders)
        ok &= all(r.dropped == 0 for r in rows if r.mode == "30 fps" and r.level == levels[0])  # the default
    if not args.no_scan:
        w, h = (int(v) for v in args.scan_size.lower().split("x"))
        scan = bench_scan(args.views, args.frames, w, h, args.keep)
        ok &= bool(scan and scan["success"])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
