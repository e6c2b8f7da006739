"""ct-demo (the README's main command) as a user runs it: a child process, its outputs, its clean-up."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from PIL import Image

from ct.run import executable

pytestmark = pytest.mark.ros


def demo_argv(*args: str) -> list[str]:
    """ct-demo as installed (console script beside this Python), else `python -m ct.demo`."""
    return executable("ct-demo", "ct.demo") + list(args)


def demo_env() -> dict[str, str]:
    """The test's environment without ROS_DOMAIN_ID and ROS_LOG_DIR: the demo chooses both itself.

    Its children then inherit ROS_LOG_DIR=<out>/logs/ros, which finds every one of them, also
    the rig nodes whose command lines do not name the output folder.
    """
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    env.pop("ROS_LOG_DIR", None)
    return env


def processes_mentioning(text: str) -> list[str]:
    """Running processes whose command line or ROS_LOG_DIR mentions `text` (the demo's folder)."""
    found = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            cmd = " ".join(p.info["cmdline"] or [])
            log_dir = p.environ().get("ROS_LOG_DIR", "") if p.pid != os.getpid() else ""
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
        if text in cmd or text in log_dir:
            found.append(f"{p.pid}: {cmd[:200]}")
    return found


def wait_for_exit(proc: subprocess.Popen, timeout: float) -> int:
    """The exit code, or fail (the processes fixture kills it afterwards)."""
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"ct-demo did not finish within {timeout} s")


def check_series_outputs(out: Path, frames: int) -> dict:
    """The exports, pictures and series bag are there and readable; returns summary.json."""
    from rosbags.rosbag2 import Reader

    from ct_interpolate.export import load_series
    from ct_interpolate.series_bag import read_series_bag

    summary = json.loads((out / "summary.json").read_text())
    series = load_series(out / "series")
    assert series.frame_count == frames
    assert set(series.labels) == {"thumb", "index", "middle", "ring", "palm"}
    # The palm is created at 2.0 s: absent before, present at the last frame.
    j = series.labels.index("palm")
    assert not series.arrays["present"][0, j] and series.arrays["present"][-1, j]
    assert series.metadata["frame_count"] == frames
    assert len(list((out / "series" / "frames").glob("frame_*.ply"))) == frames
    for name in ("contact_sheet.png", "areas.png"):
        with Image.open(out / "series" / name) as im:
            im.verify()
            assert im.format == "PNG" and im.size[0] > 200 and im.size[1] > 200
    bag = Path(summary["series_bag"])
    assert bag.parent == out / "bags"
    with Reader(bag) as reader:  # rosbags itself, not only our wrapper
        topics = {c.topic: c.msgcount for c in reader.connections}
    assert topics["/contact_frames"] == frames and topics["/contact_series"] == 1
    recorded = read_series_bag(bag)
    assert len(recorded.series.frames) == frames
    return summary


def check_robot_outputs(out: Path, summary: dict, text: str) -> None:
    """The demo ends with the foam hand following the exported series: its distances, figures and pictures."""
    robot = summary["robot"]
    assert robot["hand"] == "foam" and robot["frames"] == 31
    # The foam hand maps every label of the trial (the palm too) and reports each one's distance.
    assert set(robot["mean_distance_mm"]) == {"thumb", "index", "middle", "ring", "palm"}
    # The summary ends with the tracker's figures: one line per label, every distance as measured.
    block = text[text.index("robot (the model-based tracker followed the exported series):"):]
    assert block.rstrip().endswith("=" * 100) and "accuracy:" not in block, block
    m = re.search(r"foam hand on .*: 31 frames, (\d+) lost, controller step (\d+) us", block)
    assert m, block
    assert int(m.group(1)) == robot["frames_lost"] and int(m.group(2)) == round(robot["controller_step_us"])
    for label, mm in robot["mean_distance_mm"].items():
        m = re.search(rf"\n  +{label} +fingertip-target +(\d+\.\d) mm +reachable +(\d+\.\d) %", block)
        assert m, (label, block)
        assert float(m.group(1)) == pytest.approx(mm, abs=0.051)
        assert float(m.group(2)) == pytest.approx(100 * robot["reach_fraction"][label], abs=0.051)
    followed = [lab for lab in robot["mean_distance_mm"] if lab not in robot["not_followed"]]
    # The tracker follows: its best finger is within a few mm (docs/robot.md), not wandering off.
    assert followed and min(robot["mean_distance_mm"][lab] for lab in followed) < 5.0, robot
    for label in robot["not_followed"]:
        assert label in block.split("not followed")[1], block
    figures = json.loads(Path(robot["files"]["figures"]).read_text())
    assert figures["mean_distance_mm"] == pytest.approx(robot["mean_distance_mm"])
    for key in ("time_sequence", "tracking_plot"):
        path = Path(robot["files"][key])
        assert path.parent == out / "robot"
        with Image.open(path) as im:
            im.verify()
            assert im.format == "PNG" and im.size[0] > 200 and im.size[1] > 200
    assert "video" not in robot["files"]  # ct-robot-track makes it; the demo keeps its time down
    assert "robot: foam hand follows the series" in summary["timings_s"]


def test_quick_demo_runs_through_the_ros_graph(tmp_path: Path, processes) -> None:
    out = tmp_path / "demo"
    proc = processes.start(demo_argv("--quick", "--out", str(out)), name="ct-demo", env=demo_env())
    code = wait_for_exit(proc, 240.0)
    text = processes.output(proc)
    assert code == 0, text
    # One progress line per stage, then the summary.
    for line in (r"ROS_DOMAIN_ID=\d+ \(random, no other node seen in it", r"started interpolation_node",
                 r"trial written in", r"Interpolate: 31 frames at 10 fps",
                 r"writing the exports", r"ct-demo summary: quick"):
        assert re.search(line, text), f"no line matching {line!r} in:\n{text}"
    assert re.search(r"31 frames published on /contact_frames .*, 31 received", text), text
    assert re.search(r"GetContactFrame t=2\.25 s -> frame 22 .* identical to the streamed frame", text), text
    assert "interpolation_node stopped with exit code 0" in text
    m = re.search(r"mean IoU (\d\.\d+) .* boundary error mean (\d+\.\d+) mm", text)
    assert m, text
    summary = check_series_outputs(out, 31)
    acc = summary["interpolation_accuracy"]
    assert float(m.group(1)) == pytest.approx(acc["mean_iou"], abs=1e-3)
    # The interpolation of the true keyframes is good (docs/interpolation.md: about 0.93 on this trial).
    assert acc["mean_iou"] > 0.85 and acc["boundary_mean_mm"] < 1.0
    assert summary["frames_received"] == 31
    check_robot_outputs(out, summary, text)
    assert (out / "summary.txt").read_text().startswith("=" * 20)
    for key in ("example trial written", "interpolate (service round trip)", "total"):
        assert key in summary["timings_s"]
    # Node output and ROS logs went into the output folder.
    assert (out / "logs" / "interpolation_node.log").read_text().count("recorded to") == 1
    assert any((out / "logs" / "ros").iterdir())
    assert not processes_mentioning(str(out)), "child processes left behind"


def test_demo_refuses_a_folder_with_files(tmp_path: Path) -> None:
    out = tmp_path / "used"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    res = subprocess.run(demo_argv("--quick", "--out", str(out)), capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "not an empty folder" in res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    res = subprocess.run(demo_argv("--resolution", "64x36", "--out", str(tmp_path / "new")), capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 2 and "--resolution '64x36'" in res.stderr
    assert not (tmp_path / "new").exists()


def ignore_sigint() -> None:
    """What a shell does to a background job's SIGINT (inherited by every child it starts)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("background", [False, True], ids=["foreground", "background-job"])
def test_ctrl_c_stops_every_child(tmp_path: Path, processes, background: bool) -> None:
    out = tmp_path / "demo"
    proc = processes.start(demo_argv("--quick", "--out", str(out)), name="ct-demo", env=demo_env(),
                           preexec_fn=ignore_sigint if background else None)
    processes.wait_for_output(proc, r"started interpolation_node", timeout=60.0)
    deadline = time.monotonic() + 30.0
    while not processes_mentioning(f"series_bag_dir:={out}") and time.monotonic() < deadline:
        time.sleep(0.05)
    assert processes_mentioning(f"series_bag_dir:={out}"), "the interpolator was not started"
    proc.send_signal(signal.SIGINT)  # the demo alone, as a terminal's Ctrl-C would reach it
    code = wait_for_exit(proc, 60.0)
    assert code == 130, processes.output(proc)
    assert "interrupted: stopping every child process" in processes.output(proc)
    assert not processes_mentioning(str(out)), "child processes left behind"


@pytest.mark.slow
def test_ctrl_c_during_a_scan_stops_the_rig(tmp_path: Path, processes) -> None:
    """The rig's nodes are ct-scan-rig's children in their own sessions: they must stop too."""
    out = tmp_path / "demo"
    proc = processes.start(demo_argv("--out", str(out), "--resolution", "320x180"), name="ct-demo", env=demo_env())
    processes.wait_for_output(proc, r"scan kf0: rig up after", timeout=120.0)
    rig = [p for p in processes_mentioning(str(out)) if re.search(r"turntable_node|camera_node|scan_node", p)]
    assert len(rig) == 3, rig
    proc.send_signal(signal.SIGINT)
    code = wait_for_exit(proc, 60.0)
    assert code == 130, processes.output(proc)
    assert not processes_mentioning(str(out)), "child processes left behind"
    # The cancelled scan's bag was closed and is readable (nothing recorded is lost).
    from ct_capture.bag import ScanBagReader

    bags = list((out / "scans").iterdir())
    assert len(bags) == 1
    with ScanBagReader(bags[0]) as reader:
        assert reader.status == "cancelled", reader.custom_data


@pytest.mark.slow
def test_full_pipeline_small(tmp_path: Path, processes) -> None:
    """Scan -> Reconstruct action -> interpolate, 8 views x 2 pairs at 480x270: about 70-120 s here."""
    out = tmp_path / "demo"
    proc = processes.start(demo_argv("--out", str(out), "--views", "8", "--frames-per-view", "2",
                                     "--resolution", "480x270"), name="ct-demo", env=demo_env())
    code = wait_for_exit(proc, 420.0)
    text = processes.output(proc)
    assert code == 0, text
    assert "ct-demo summary: full pipeline" in text and "the Reconstruct action" in text
    for k in ("kf0", "kf1", "kf2"):
        assert re.search(rf"scan {k}: scan complete: 8/8 views, 16 frame pairs", text), text
        assert re.search(rf"reconstructed keyframe {k} .* mean (\d\.\d+)", text), text
    summary = check_series_outputs(out, 31)
    assert len(list((out / "scans").iterdir())) == 3
    assert len(list((out / "reconstruction").glob("*_keyframe.npz"))) == 3
    # Every true patch was found and named by the labels file (the palm only exists at kf2).
    ious = summary["keyframe_iou"]
    assert set(ious["kf2"]) == {"thumb", "index", "middle", "ring", "palm"}
    # At 480x270 the patch boundaries blur by about a vertex ring (about 0.85 measured; 0.9 at 640x360).
    assert min(v for kf in ious.values() for v in kf.values()) > 0.6
    assert all(np.mean(list(kf.values())) > 0.75 for kf in ious.values()), ious
    assert summary["interpolation_accuracy"]["mean_iou"] > 0.75
    assert not processes_mentioning(str(out)), "child processes left behind"
