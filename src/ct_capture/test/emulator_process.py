"""The XM430 emulator in its own process for cross-process tests (not sharing the test's GIL with the ROS
harness): `python -m ct_capture.xm430_emulator` on a pty behind a symlink, driven over its control socket."""
from __future__ import annotations

import sys
from pathlib import Path

from ct_capture.xm430_emulator import EmulatorControl


def start_emulator(processes, tmp_path: Path, *args: str) -> EmulatorControl:
    """Start a standalone emulator; returns its control client, `port` = the symlink the node should open."""
    sock, link = tmp_path / "xm430.sock", tmp_path / "ttyDXL"
    proc = processes.start([sys.executable, "-m", "ct_capture.xm430_emulator", "--control", str(sock),
                            "--link", str(link), *args], name="xm430_emulator")
    processes.wait_for_output(proc, r"on /dev/\S+ -> .*, control ")
    control = EmulatorControl(sock, port=str(link))
    control.process = proc
    return control
