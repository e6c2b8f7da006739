"""`ct-robot`: the interpolator and hand_controller_node together, as `ros2 launch ct robot.launch.py` does.

    ct-robot --hand shadow                      # then call Interpolate, or:
    ct-robot --bag ~/ct_series/box_20260101T120000   # replay a recorded series bag instead

Both nodes run as child processes with the same parameters the launch file gives them; Ctrl-C
stops both (SIGINT, then SIGTERM and SIGKILL after a grace period), and when one exits the other
is stopped too. The exit code is the first non-zero one of the children (0 if both stopped cleanly).
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

GRACE = 10.0  # s for a node to stop after SIGINT before SIGTERM


def _command(executable: str, module: str) -> list[str]:
    beside = Path(sys.executable).parent / executable
    if beside.is_file():
        return [str(beside)]
    found = shutil.which(executable)
    return [found] if found else [sys.executable, "-m", module]


def commands(args: argparse.Namespace) -> dict[str, list[str]]:
    """argv of the series source (interpolator or replay) and of the hand controller."""
    if args.bag:
        source = _command("ct-replay", "ct_interpolate.replay") + [args.bag] + (["--loop"] if args.loop else [])
    else:
        source = _command("interpolation_node", "ct_interpolate.node") + [
            "--ros-args", "-r", "__node:=interpolator", "-p", f"loop:={'true' if args.loop else 'false'}"]
    controller = _command("hand_controller_node", "ct_robot.node") + [
        "--ros-args", "-p", f"hand:={args.hand}", "-p", f"controller:={args.controller}"]
    if args.policy:
        controller += ["-p", f"policy_path:={args.policy}"]
    if args.mesh:
        controller += ["-p", f"mesh_path:={args.mesh}"]
    return {"series": source, "hand_controller": controller}


def _stop(proc: subprocess.Popen) -> int:
    for sig, wait in ((signal.SIGINT, GRACE), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
            proc.wait(wait)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            continue
    return proc.wait()


def main(argv: list[str] | None = None) -> int:
    """Start the series source and the hand controller; stop both on Ctrl-C or when one ends."""
    p = argparse.ArgumentParser(prog="ct-robot", description=__doc__.splitlines()[0])
    p.add_argument("--hand", default="shadow", help="foam, shadow or a hand mapping file (default shadow)")
    p.add_argument("--controller", default="tracker", choices=("tracker", "policy"))
    p.add_argument("--policy", help="PPO checkpoint for --controller policy")
    p.add_argument("--mesh", help="object mesh file (default: the mesh each series records)")
    p.add_argument("--bag", help="replay this series bag instead of starting the interpolator")
    p.add_argument("--loop", action="store_true", help="stream the series over and over")
    args = p.parse_args(argv)
    procs = {name: subprocess.Popen(cmd, start_new_session=True) for name, cmd in commands(args).items()}
    stop = {"signal": False}

    def on_signal(signum, frame) -> None:
        stop["signal"] = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    while not stop["signal"] and all(pr.poll() is None for pr in procs.values()):
        time.sleep(0.1)
    codes = {name: _stop(pr) for name, pr in reversed(list(procs.items()))}
    bad = [c for c in codes.values() if c not in (0, -signal.SIGINT)]
    return bad[0] if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
