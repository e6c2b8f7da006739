"""`ct-replay BAG [--loop] [--rate X]`: republish a recorded contact series bag (node `contact_replay`).

Publishes on the interpolator's topics: contact_series once (latched), contact_frames at the
recorded timing (divided by --rate), and contact_markers rebuilt from the mesh file when it is
available and has the recorded content hash. Exits after one pass unless --loop.
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from rclpy.task import Future
from rclpy.utilities import remove_ros_args
from visualization_msgs.msg import MarkerArray

from ct_interfaces.msg import ContactFrame as ContactFrameMsg
from ct_interfaces.msg import ContactTimeSeries as ContactTimeSeriesMsg
from ct_interpolate import convert
from ct_interpolate.series_bag import SeriesBag, read_series_bag
from ct_mesh.commands import run_command
from ct_ros.runtime import CtNode, run_node

NODE_NAME = "contact_replay"


def load_marker_mesh(bag: SeriesBag, mesh_path: str | None = None):
    """The series' mesh for markers, or (None, reason) when missing or not the recorded mesh."""
    from ct_mesh.mesh import load_mesh  # only needed for markers

    uri = mesh_path or bag.series.mesh.uri
    path = Path(uri[len("file://"):] if uri.startswith("file://") else uri).expanduser()
    if not uri or not path.is_file():
        return None, f"mesh file {uri!r} not found"
    try:
        mesh = load_mesh(path)
    except (ValueError, OSError) as e:
        return None, f"mesh file {str(path)!r} unreadable: {e}"
    if bag.series.mesh.content_hash and mesh.content_hash != bag.series.mesh.content_hash:
        return None, (f"mesh file {str(path)!r} is {mesh.content_hash}, but the series was made on "
                      f"{bag.series.mesh.content_hash}")
    return mesh, ""


class ReplayNode(CtNode):
    """Republishes one series bag's frames at their recorded timing."""

    def __init__(self, bag: SeriesBag, *, loop: bool = False, rate: float = 1.0, start_delay: float = 1.0,
                 wait_subscribers: int = 0, mesh_path: str | None = None, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        if not rate > 0.0:
            raise ValueError(f"--rate {rate}: must be positive")
        self.bag = bag
        self.loop = loop
        self.rate = rate
        self.start_delay = start_delay
        self.wait_subscribers = wait_subscribers
        self.done = Future()
        self._stop = threading.Event()
        self._frames_pub = self.create_publisher(ContactFrameMsg, convert.FRAMES_TOPIC, convert.FRAMES_QOS)
        self._markers_pub = self.create_publisher(MarkerArray, convert.MARKERS_TOPIC, convert.LATCHED_QOS)
        self._series_pub = self.create_publisher(ContactTimeSeriesMsg, convert.SERIES_TOPIC, convert.LATCHED_QOS)
        self._markers = convert.MarkerWorker(self._markers_pub, self.get_clock(), self.get_logger())
        self.mesh, reason = load_marker_mesh(bag, mesh_path)
        if self.mesh is None:
            self.get_logger().warning(f"no contact_markers: {reason} (give --mesh PATH)")
        self._series_pub.publish(bag.series)
        self.get_logger().info(
            f"replaying {bag.path} series '{bag.series_id}': {len(bag.frames)} frames at rate x{rate:g}"
            f"{' in a loop' if loop else ''}")
        self._thread = threading.Thread(target=self._play, name="replay", daemon=True)
        self._thread.start()

    def _play(self) -> None:
        # A thread sleeping to each frame's due time follows the recorded timing more closely than a
        # fixed-rate timer, and the bag's gaps need not be uniform.
        if self.wait_subscribers > 0:
            # Discovery can take seconds on a loaded machine: wait until the publisher has matched.
            self.get_logger().info(f"waiting for {self.wait_subscribers} contact_frames subscriber(s)")
            while self._frames_pub.get_subscription_count() < self.wait_subscribers:
                if self._stop.wait(0.05):
                    return
        if self._stop.wait(self.start_delay):
            return
        passes = 0
        frames = self.bag.frames
        while frames and not self._stop.is_set():
            t0_ns = frames[0][0]
            start = time.monotonic()
            for t_ns, frame in frames:
                due = start + (t_ns - t0_ns) * 1e-9 / self.rate
                if self._stop.wait(max(0.0, due - time.monotonic())):
                    return
                self._publish(frame)
            passes += 1
            if not self.loop:
                break
            # In a loop, wait one frame period before frame 0 again.
            if self._stop.wait(1.0 / (max(self.bag.series.frame_rate, 1e-9) * self.rate)):
                return
        self.get_logger().info(f"replayed {len(frames)} frames ({passes} pass{'es' if passes != 1 else ''})")
        self.done.set_result(passes)
        self.finish()

    def _publish(self, frame: ContactFrameMsg) -> None:
        stamp = self.get_clock().now().to_msg()
        # Bags written before frames carried series_id hold '': the bag's series_id is theirs.
        out = ContactFrameMsg(series_id=frame.series_id or self.bag.series_id, frame_index=frame.frame_index,
                              time_from_start=frame.time_from_start, mesh_hash=frame.mesh_hash,
                              patches=frame.patches)
        out.header.frame_id = frame.header.frame_id
        out.header.stamp = stamp
        self._frames_pub.publish(out)
        if self.mesh is not None:
            self._markers.submit(frame, self.mesh, frame.header.frame_id)

    def stop(self) -> None:
        """Stop the playback thread."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._markers.stop()

    def destroy_node(self) -> None:
        """Stop the playback, then destroy the node."""
        self.stop()
        super().destroy_node()


def parse_args(argv: list[str]) -> argparse.Namespace:
    """Command line of ct-replay (ROS arguments removed)."""
    p = argparse.ArgumentParser(prog="ct-replay", description=__doc__.splitlines()[0])
    p.add_argument("bag", help="series bag folder written by the interpolator (series_bag_dir)")
    p.add_argument("--loop", action="store_true", help="play over and over until Ctrl-C")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor: 2 plays twice as fast (default 1)")
    p.add_argument("--mesh", default=None, help="mesh file for contact_markers (default: the recorded mesh uri)")
    p.add_argument("--start-delay", type=float, default=1.0,
                   help="seconds to wait before the first frame, so subscribers can connect (default 1)")
    p.add_argument("--wait-subscribers", type=int, default=0, metavar="N",
                   help="before the first frame, wait until N subscribers listen on contact_frames (default 0)")
    args = p.parse_args(argv)
    if not args.rate > 0.0:
        p.error(f"--rate {args.rate}: must be positive")
    if args.start_delay < 0.0:
        p.error(f"--start-delay {args.start_delay}: must not be negative")
    return args


def main(args: list[str] | None = None) -> int:
    """Replay a series bag until done (or Ctrl-C with --loop)."""
    argv = list(sys.argv if args is None else args)
    opts = parse_args(remove_ros_args(argv)[1:])
    loaded: list = []
    code = run_command("ct-replay", lambda: loaded.append(read_series_bag(opts.bag)))
    if code:
        return code
    bag = loaded[0]
    return run_node(lambda: ReplayNode(bag, loop=opts.loop, rate=opts.rate, start_delay=opts.start_delay,
                                       wait_subscribers=opts.wait_subscribers, mesh_path=opts.mesh),
                    NODE_NAME, argv, threads=1)


if __name__ == "__main__":
    sys.exit(main())
