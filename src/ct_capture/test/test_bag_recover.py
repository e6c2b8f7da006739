"""ct-bag-recover: a scan bag whose writer was SIGKILLed is rebuilt beside it, complete views kept."""
from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "test"))

from bag_judges import check_in_log_time_order, check_rosbag2_metadata  # noqa: E402
from test_bag import write_scan  # noqa: E402

from ct_capture.bag import ScanBagError, ScanBagReader  # noqa: E402
from ct_capture.bag_recover import COMPLETE_VIEWS_KEY, main, recover, recovered_path  # noqa: E402

# A child process writes three complete views and part of a fourth through ScanBagWriter as the scan
# node does, waits until its writer thread is idle, then kills itself: no close, no summary.
KILLED_WRITER = r"""
import math, os, signal, sys, time
from pathlib import Path
sys.path.insert(0, {test_dir!r})
from rclpy.serialization import serialize_message
from ct_capture import bag as scanbag
from ct_capture.bag import ScanBagWriter
from ct_capture.topics import *
from test_bag import joint_state, make_messages, scan_view
t = 1_700_000_000_000_000_000
w = ScanBagWriter({folder!r})
w.open()
def js(t):
    w.write(JOINT_STATES_TOPIC, scanbag.JOINT_STATE_TYPE, t, serialize_message(joint_state(t, 0.0)))
for k in range(4):
    first = t
    for f in range(2 if k < 3 else 1):
        c, d, info, *_ = make_messages(t, seed=10 * k + f)
        if f == 0:
            w.write(COLOR_INFO_TOPIC, scanbag.CAMERA_INFO_TYPE, t, serialize_message(info))
        w.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, t, serialize_message(c))
        w.write(DEPTH_TOPIC, scanbag.IMAGE_TYPE, t, serialize_message(d))
        t += 33_000_000
        js(t)
    if k < 3:
        w.write(VIEWS_TOPIC, scanbag.SCAN_VIEW_TYPE, t, serialize_message(scan_view(first, k, 4, k * math.pi / 2, 2)))
    for _ in range(30):  # joint states while rotating to the next view
        t += 33_000_000
        js(t)
while w.pending_bytes() > 0 and w.stats.written + len(w._held) < w.stats.delivered:
    time.sleep(0.01)
time.sleep(0.5)
print("killing myself", flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.fixture
def killed_bag(tmp_path: Path) -> Path:
    folder = tmp_path / "t1_initial_20261218T000000"
    code = KILLED_WRITER.format(test_dir=str(Path(__file__).parent), folder=str(folder))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stdout + proc.stderr
    assert not (folder / "metadata.yaml").exists()
    return folder


def test_killed_writer_is_recovered_beside_the_original(killed_bag: Path) -> None:
    with pytest.raises(ScanBagError, match="ct-bag-recover"):
        ScanBagReader(killed_bag)
    before = digest(killed_bag)
    out, summary = recover(killed_bag)
    assert out == recovered_path(killed_bag) == killed_bag.with_name(killed_bag.name + ".recovered")
    assert digest(killed_bag) == before, "the original was changed"
    assert "3 complete views [0, 1, 2]" in summary
    with ScanBagReader(out) as reader:
        assert reader.status == "interrupted"
        custom = reader.custom_data
        assert json.loads(custom[COMPLETE_VIEWS_KEY]) == [0, 1, 2]
        assert (custom["ct.trial_id"], custom["ct.keyframe_name"], custom["ct.view_count"]) == ("t1", "initial", "4")
        assert [v.view_index for v in reader.views()] == [0, 1, 2]
        frames = [f.view_index for f in reader.frames()]
        # Every view the scan completed is whole; the unfinished view's pair may or may not have reached the disk.
        assert frames[:6] == [0, 0, 1, 1, 2, 2] and set(frames[6:]) <= {None}
        assert reader.camera_info().width == 64
        assert len(reader.joint_states().stamps_ns) >= 60
    check_in_log_time_order(next(out.glob("*.mcap")))
    check_rosbag2_metadata(out)


def test_cli_never_overwrites_and_reports_bad_input_in_one_line(killed_bag: Path, tmp_path: Path, capsys) -> None:
    assert main([str(killed_bag)]) == 0
    assert capsys.readouterr().out.startswith(str(recovered_path(killed_bag)))
    before = digest(recovered_path(killed_bag))
    closed = tmp_path / "closed"
    write_scan(closed, views=1, frames=1)
    not_mcap = tmp_path / "not_mcap"
    not_mcap.mkdir()
    (not_mcap / "not_mcap.mcap").write_bytes(b"hello, this is no MCAP file")
    for bad, words in ((killed_bag, "exists already"), (tmp_path / "missing", "no scan bag folder"),
                       (closed, "nothing to recover"), (not_mcap, "not an MCAP file")):
        assert main([str(bad)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("ct-bag-recover: error: ") and err.count("\n") == 1 and words in err, err
    assert digest(recovered_path(killed_bag)) == before


def test_console_script_is_installed(killed_bag: Path) -> None:
    script = Path(sys.executable).parent / "ct-bag-recover"
    assert script.is_file(), f"{script} missing: pip install -e src/ct_capture"
    proc = subprocess.run([str(script), str(killed_bag), "--output", str(killed_bag.parent / "elsewhere")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    with ScanBagReader(killed_bag.parent / "elsewhere") as reader:
        assert reader.status == "interrupted"


@pytest.mark.ros
@pytest.mark.slow
def test_sigkilled_sim_rig_scan_is_recovered_and_reconstruction_reads_it(tmp_path, processes, ros) -> None:
    """SIGKILL the scanner mid-scan on the simulated rig; reconstruction then reads the recovered views."""
    from scan_helpers import ScanClient
    from test_scan_rig import start_rig

    from ct_reconstruct.pipeline import ReconstructOptions, read_scan

    _, _, scan = start_rig(processes, tmp_path, ["-p", "sim:=true"])
    client = ScanClient(ros)
    client.wait_ready()
    client.send(trial_id="t1", keyframe_name="initial", view_count=8, frames_per_view=2)
    processes.wait_for_output(scan, r"view 2/8", timeout=120)
    time.sleep(1.5)  # the second ScanView leaves the reorder window and is flushed to disk
    os.kill(scan.pid, signal.SIGKILL)
    scan.wait(timeout=10)
    (bag,) = [p for p in tmp_path.iterdir() if p.is_dir() and p.name.startswith("t1_initial_")]
    assert not (bag / "metadata.yaml").exists()
    out, summary = recover(bag)
    with ScanBagReader(out) as reader:
        views = [v.view_index for v in reader.views()]
        assert 2 <= len(views) < 8 and views == list(range(len(views))), summary
        assert json.loads(reader.custom_data[COMPLETE_VIEWS_KEY]) == views
        assert reader.status == "interrupted"
        assert [f.view_index for f in reader.frames() if f.view_index is not None] == \
            [k for k in views for _ in range(2)]
    check_in_log_time_order(next(out.glob("*.mcap")))
    _, best, records, _ = read_scan(out, ReconstructOptions())
    assert [r.view_index for r in records] == views
    assert best and set(best) <= set(views)
