"""Ctrl-C as a terminal under `ros2 launch` delivers it: SIGINT to the whole process group, then launch
forwards a second SIGINT to every node while it cleans up. Every node must exit 0 with no traceback,
the turntable must turn its torque off, and a client waiting on a running scan must get its result.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / "ct_capture" / "test"))
from scan_helpers import ScanClient  # noqa: E402

from ct_capture.bag import ScanBagReader  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]


class Terminal:
    """Processes in one process group, as a shell puts a foreground `ros2 launch` and its nodes."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: list[tuple[str, subprocess.Popen, Path]] = []
        self.pgid: int | None = None

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        log = self.log_dir / f"{name}.log"
        with open(log, "wb") as out:
            proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    process_group=self.pgid or 0)
        self.pgid = self.pgid or proc.pid
        self.procs.append((name, proc, log))
        return proc

    def output(self, name: str) -> str:
        return next(log for n, _, log in self.procs if n == name).read_text(errors="replace")

    def wait_for(self, name: str, text: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while text not in self.output(name):
            proc = next(p for n, p, _ in self.procs if n == name)
            assert proc.poll() is None and time.monotonic() < deadline, f"{name}: no {text!r}:\n{self.output(name)}"
            time.sleep(0.05)

    def ctrl_c_under_launch(self, forward_after: float = 0.3) -> None:
        """SIGINT to the group (the terminal), then one more to each node (launch's forward)."""
        os.killpg(self.pgid, signal.SIGINT)
        time.sleep(forward_after)
        for _, proc, _ in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)

    def kill_all(self) -> None:
        for _, proc, _ in self.procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@pytest.mark.parametrize("forward_after", [0.05, 0.4])
def test_double_sigint_stops_every_node_cleanly_mid_scan(tmp_path, ros, forward_after) -> None:
    term = Terminal(tmp_path)
    py = [sys.executable, "-m"]
    try:
        term.start("turntable", py + ["ct_capture.turntable_node", "--ros-args", "-p", "sim:=true",
                                      "-p", "packet_timeout:=0.25"])
        term.start("camera", py + ["ct_capture.camera_node", "--ros-args", "-p", "backend:=sim",
                                   "-p", "width:=128", "-p", "height:=72"])
        term.start("scanner", py + ["ct_capture.scan_node", "--ros-args", "-p", f"output_dir:={tmp_path / 'scans'}",
                                    # discovering the camera takes seconds under load; 5 s default
                                    "-p", "capture_timeout:=15.0"])
        term.wait_for("turntable", "turntable ready")
        term.wait_for("camera", "camera sim started")
        term.wait_for("scanner", "scan action ready")
        client = ScanClient(ros)
        client.wait_ready()
        handle = client.send(trial_id="t1", keyframe_name="initial", view_count=24, frames_per_view=2)
        client.wait_views(handle, 2, 60.0)

        result = handle.get_result_async()  # a client waiting on the scan, as `ros2 action send_goal` does
        term.ctrl_c_under_launch(forward_after)
        codes = {name: proc.wait(timeout=15) for name, proc, _ in term.procs}
        # The scanner sent the result before it exited; this test's executor may take a moment to take it.
        ros.wait_until(result.done, 10.0, "the interrupted scan's result at its client")
        res = result.result()
    finally:
        term.kill_all()
    logs = {name: term.output(name) for name, _, _ in term.procs}
    assert codes == {"turntable": 0, "camera": 0, "scanner": 0}, logs
    for name, text in logs.items():
        assert "Traceback" not in text and "KeyboardInterrupt" not in text, f"{name}:\n{text}"
        assert "escalating" not in text
    assert "shutdown: torque off" in logs["turntable"], logs["turntable"]
    assert not res.result.success and "interrupted" in res.result.message, res.result.message
    with ScanBagReader(res.result.bag_path) as reader:
        assert reader.status == "interrupted"
        assert len(reader.views()) == res.result.view_count >= 2
