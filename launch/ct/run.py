"""Plain entry points that do what the launch files do, for installs without ROS 2 launch.

`ct-scan-rig` starts the same three executables as `ros2 launch ct scan.launch.py` (turntable_node,
camera_node, scan_node) with the same parameter file and the same overrides, forwards Ctrl-C, and
stops them all when one of them dies. With `--scan TRIAL KEYFRAME` it sends one Scan goal, prints
the progress and the bag path, and exits when the scan is done.

    ct-scan-rig --sim --scan t1 initial --output-dir /tmp/scans
    ct-scan-rig --port /dev/ttyUSB0 --camera-serial 123456789012
    ct-scan-rig --sim --keystore ~/ct_keystore    # SROS2 enforced (docs/security.md)

Every node gets its SROS2 enclave (`--ros-args --enclave /ct/<node>`); rcl uses it only when
ROS_SECURITY_ENABLE=true, which `--keystore` sets (with Enforce) for the nodes and the Scan client.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from ct.keystore import CLIENT_ENCLAVE, NODE_ENCLAVES, KeystoreError, security_environment
from ct.launch_args import ros_args, scan_nodes
from ct.paths import config_file

NODES = (  # (name, executable, module): the order they start in; they stop in reverse
    ("turntable", "turntable_node", "ct_capture.turntable_node"),
    ("camera", "camera_node", "ct_capture.camera_node"),
    ("scanner", "scan_node", "ct_capture.scan_node"),
)


def executable(name: str, module: str) -> list[str]:
    """argv prefix of a node executable: the console script next to this Python, on PATH, else `-m`."""
    beside = Path(sys.executable).parent / name
    if beside.is_file() and os.access(beside, os.X_OK):
        return [str(beside)]
    found = shutil.which(name)
    return [found] if found else [sys.executable, "-m", module]


def stop_process(proc: subprocess.Popen, timeout: float = 15.0, name: str = "",
                 on_timeout: Callable[[str, str], object] | None = None) -> int:
    """Stop a child started in its own session: SIGINT (like Ctrl-C), then SIGTERM, then SIGKILL.

    Whatever the child left running in its session is killed last. Returns its exit code;
    `on_timeout(name, signal_name)` is told each time a signal did not stop it in time.
    """
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            if on_timeout is not None:
                on_timeout(name, signal.Signals(sig).name)
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    return proc.wait()


def data_roots_args(*folders: str | Path) -> list[str]:
    """`-p data_roots:=[...]`: the node's default data roots plus folders this run writes and reads."""
    from ct_ros.paths import default_data_roots

    roots = list(dict.fromkeys(default_data_roots() + [str(Path(f).expanduser().resolve()) for f in folders]))
    return ["-p", f"data_roots:=[{', '.join(roots)}]"]


def node_commands(params_file: Path, sim: bool | None, port: str | None, camera_serial: str | None,
                  output_dir: str | None, extra: dict[str, list[str]] | None = None) -> dict[str, list[str]]:
    """The argv of each node: `--ros-args --params-file <file>` plus scan.launch.py's overrides of what is given.

    None (or empty) leaves a parameter to the file, as a launch argument left out does.
    """
    given = {name: text for name, text in (("sim", None if sim is None else str(sim).lower()), ("port", port),
                                           ("camera_serial", camera_serial), ("output_dir", output_dir)) if text}
    modules = {name: (exe, module) for name, exe, module in NODES}
    commands = {}
    for spec in scan_nodes(str(params_file), given):
        # In spec order (later ones win, as in launch_ros): a file as --params-file, a dict as -p pairs.
        parameters = [a for entry in spec.parameters
                      for a in (["--params-file", entry] if isinstance(entry, str) else ros_args(entry))]
        commands[spec.name] = executable(*modules[spec.name]) + ["--ros-args", "--enclave", NODE_ENCLAVES[spec.name],
                                                                 *parameters] + (extra or {}).get(spec.name, [])
    return commands


class Rig:
    """The rig's node processes: started together, stopped together (scanner first, so the bag closes)."""

    def __init__(self, commands: dict[str, list[str]]) -> None:
        self.commands = commands
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self) -> None:
        """Start every node in its own session (Ctrl-C reaches them through us, in order)."""
        for name, argv in self.commands.items():
            print(f"[ct-scan-rig] starting {name}: {' '.join(argv)}", flush=True)
            self.procs[name] = subprocess.Popen(argv, start_new_session=True)

    def dead(self) -> list[tuple[str, int]]:
        """Nodes that exited, with their exit codes."""
        return [(n, p.returncode) for n, p in self.procs.items() if p.poll() is not None]

    def stop(self, timeout: float = 15.0) -> None:
        """SIGINT each node (scanner, camera, turntable), escalate to SIGTERM/SIGKILL if it hangs."""
        for name in reversed(list(self.procs)):
            stop_process(self.procs[name], timeout, name,
                         lambda n, sig: print(f"[ct-scan-rig] {n} did not stop on {sig}", flush=True))


def send_scan(trial_id: str, keyframe_name: str, view_count: int, frames_per_view: int, rig: Rig,
              stop: threading.Event, timeout: float = 600.0) -> int:
    """Send one Scan goal (waiting for the scanner), print feedback and the result; 0 on success."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from ct_capture.topics import SCAN_ACTION, camera_topics
    from ct_interfaces.action import Scan
    from ct_ros.action_client import ActionClient

    context = rclpy.Context()
    rclpy.init(args=["--ros-args", "--enclave", CLIENT_ENCLAVE], context=context,
               signal_handler_options=SignalHandlerOptions.NO)  # Ctrl-C is ours
    node = rclpy.create_node("ct_scan_rig_client", context=context)
    client = ActionClient(node, Scan, SCAN_ACTION)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    t0 = time.monotonic()

    def spin_until(done: Callable[[], object], seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while not done():
            if stop.is_set() or rig.dead() or time.monotonic() > deadline:
                return False
            executor.spin_once(timeout_sec=0.05)
        return True

    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    images = []
    node.create_subscription(Image, camera_topics().color, lambda m: images.append(1), qos_profile_sensor_data,
                             raw=True)
    try:
        # The scanner checks for the camera when the goal arrives: wait until frames flow (the sim
        # camera's first frame can take seconds to render).
        # Answered once, not only discovered (ros2/rmw_fastrtps#842: an early first goal can lose its response).
        ready = (spin_until(lambda: client.server_is_ready() and images, 120.0)
                 and client.wait_until_answering(30.0, wait=spin_until))
        if not ready:
            what = f"no {SCAN_ACTION} action server answering" if images else "no camera images"
            print(f"[ct-scan-rig] {what} ({'interrupted' if stop.is_set() else 'gave up'})", file=sys.stderr)
            return 1
        goal = Scan.Goal(trial_id=trial_id, keyframe_name=keyframe_name, view_count=view_count,
                         frames_per_view=frames_per_view, settle_time=-1.0)

        def feedback(msg: Scan.Impl.FeedbackMessage) -> None:
            f = msg.feedback
            print(f"[ct-scan-rig] view {f.view_index} at {f.turntable_angle * 57.29578:.1f} deg, "
                  f"{f.frames_recorded} frame pairs, {time.monotonic() - t0:.1f} s", flush=True)

        future = client.send_goal_async(goal, feedback_callback=feedback)
        if not spin_until(future.done, 10.0) or not future.result().accepted:
            print("[ct-scan-rig] the scan goal was not accepted", file=sys.stderr)
            return 1
        handle = future.result()
        result_future = handle.get_result_async()
        if not spin_until(result_future.done, timeout):
            if stop.is_set():  # Ctrl-C: cancel so the scanner closes the bag cleanly
                cancel = handle.cancel_goal_async()
                stop.clear()
                spin_until(lambda: result_future.done() and cancel.done(), 15.0)
            if not result_future.done():
                print("[ct-scan-rig] the scan did not finish", file=sys.stderr)
                return 1
        result = result_future.result().result
        print(f"[ct-scan-rig] {result.message}", flush=True)
        print(f"[ct-scan-rig] bag: {result.bag_path}", flush=True)
        if result.bag_path and (Path(result.bag_path) / "metadata.yaml").is_file():
            from ct_capture.bag import ScanBagError, describe

            try:
                print(describe(result.bag_path), flush=True)
            except ScanBagError as exc:
                print(f"[ct-scan-rig] cannot read the bag back: {exc}", file=sys.stderr)
                return 1
        return 0 if result.success else 1
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def scan_rig(argv: list[str] | None = None) -> int:
    """`ct-scan-rig`: run turntable, camera and scanner nodes like scan.launch.py (optionally one scan)."""
    parser = argparse.ArgumentParser(prog="ct-scan-rig", description=__doc__.split("\n\n")[1])
    parser.add_argument("--sim", action="store_true",
                        help="simulated rig: XM430 emulator and sim camera (default: as the parameter file says)")
    parser.add_argument("--port", help="turntable serial port (hardware; default from the parameter file)")
    parser.add_argument("--camera-serial", help="RealSense serial number (hardware; default: the only one)")
    parser.add_argument("--output-dir", help="folder for the scan bags (default from the parameter file)")
    parser.add_argument("--params-file", type=Path, help="parameter file (default: the bringup's scan.yaml)")
    parser.add_argument("--scan", nargs=2, metavar=("TRIAL", "KEYFRAME"),
                        help="send one Scan goal, print the bag path, stop the rig")
    parser.add_argument("--views", type=int, default=0, help="with --scan: views (0: the scanner's default)")
    parser.add_argument("--frames", type=int, default=0, help="with --scan: frame pairs per view (0: default)")
    parser.add_argument("--camera-arg", action="append", default=[], metavar="NAME:=VALUE",
                        help="extra camera_node parameter, e.g. width:=640 (repeatable)")
    parser.add_argument("--keystore", type=Path,
                        help="SROS2 keystore (ct-keystore create): run every node and the client enforced")
    args = parser.parse_args(argv)
    security: dict[str, str] = {}
    if args.keystore is not None:
        try:
            security = security_environment(args.keystore)
        except KeystoreError as e:
            parser.error(f"--keystore: {e}")
    params = args.params_file or config_file("scan.yaml")
    if not params.is_file():
        parser.error(f"parameter file {params} does not exist")
    extra = {"camera": [x for a in args.camera_arg for x in ("-p", a)]}
    rig = Rig(node_commands(params, args.sim or None, args.port, args.camera_serial, args.output_dir, extra))
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    code = 0
    saved = {k: os.environ.get(k) for k in security}
    os.environ.update(security)  # rcl reads ROS_SECURITY_* from the environment: the children's and our client's
    try:
        rig.start()
        if args.scan:
            code = send_scan(args.scan[0], args.scan[1], args.views, args.frames, rig, stop)
        else:
            print("[ct-scan-rig] running; Ctrl-C stops every node", flush=True)
            while not stop.wait(0.2) and not rig.dead():
                pass
        for name, rc in rig.dead():
            print(f"[ct-scan-rig] {name} exited with code {rc}: stopping the rig", file=sys.stderr)
            code = code or 1
    finally:
        rig.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return code


if __name__ == "__main__":
    sys.exit(scan_rig())
