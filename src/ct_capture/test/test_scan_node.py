"""scan_node across processes against a fake rig (Rotate server + camera in the test process).

The end-to-end scan against the real turntable_node and camera_node is in test_scan_rig.py; these
tests pin the scan node's own behaviour, including faults the real nodes cannot easily produce on cue.
"""
from __future__ import annotations

import math
import signal
import sys
import threading
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from scan_helpers import CX, FX, FY, FakeRig, H, ScanClient, W, scan_node_args  # noqa: E402

from ct_capture.bag import ScanBagReader  # noqa: E402


def start_scanner(processes, output_dir: Path, *extra: str):
    proc = processes.start(scan_node_args(output_dir, *extra), name="scan_node")
    processes.wait_for_output(proc, r"scan action ready")
    return proc


def test_scan_records_views_frames_and_survives_bad_goals(tmp_path, processes, ros) -> None:
    rig = FakeRig(ros.node)
    out = tmp_path / "scans"
    proc = start_scanner(processes, out, "-p", "settle_time:=0.05")
    client = ScanClient(ros)
    client.wait_ready()

    # A bad name is refused with the name in the message.
    res = client.run(trial_id="a/b", keyframe_name="initial")
    assert not res.result.success and "trial_id" in res.result.message

    # An existing bag folder is never overwritten: occupy the names of the next seconds.
    now = datetime.now(UTC)
    for s in range(0, 6):
        name = out / f"t1_final_{(now + timedelta(seconds=s)):%Y%m%dT%H%M%S}"
        name.mkdir(parents=True, exist_ok=True)
        (name / "keep.txt").write_text("recorded before")
    res = client.run(trial_id="t1", keyframe_name="final")
    assert not res.result.success and "exists already" in res.result.message
    assert all((p / "keep.txt").read_text() == "recorded before" for p in out.glob("t1_final_*"))

    # The real scan: 4 views x 2 pairs.
    client.feedback.clear()
    goals_before = len(rig.goals)
    res = client.run(trial_id="t1", keyframe_name="initial", view_count=4, frames_per_view=2)
    r = res.result
    assert r.success, r.message
    assert r.view_count == 4 and r.frame_count == 8
    assert [f.view_index for f in client.feedback] == [0, 1, 2, 3]
    assert [f.frames_recorded for f in client.feedback] == [2, 4, 6, 8]
    np.testing.assert_allclose(rig.goals[goals_before:], [0, math.pi / 2, math.pi, 1.5 * math.pi], atol=1e-9)
    bag = Path(r.bag_path)
    assert bag.parent == out and bag.name.startswith("t1_initial_2")
    with ScanBagReader(bag) as reader:
        assert reader.status == "complete" and reader.storage_identifier == "mcap"
        views = reader.views()
        assert [v.view_index for v in views] == [0, 1, 2, 3]
        for v in views:
            assert v.settled and v.frames_recorded == 2 and v.view_count == 4
            assert v.trial_id == "t1" and v.keyframe_name == "initial"
            assert abs(((v.angle - v.target_angle + math.pi) % (2 * math.pi)) - math.pi) < 0.01
        frames = list(reader.frames())
        assert [f.view_index for f in frames] == [0, 0, 1, 1, 2, 2, 3, 3]
        for f in frames:
            assert f.color.shape == (H, W, 3) and f.depth.shape == (H, W) and f.depth.dtype == np.uint16
            assert f.intrinsics.fx == FX and f.intrinsics.fy == FY and f.intrinsics.cx == CX
            # Captured after the turntable settled: the frame shows the view's angle.
            view = views[f.view_index]
            assert abs(int(f.color[0, 0, 0]) * 2 - math.degrees(view.target_angle)) <= 2
        js = reader.joint_states()
        assert len(js.positions) > 10  # recorded throughout the scan
        assert js.positions.max() == pytest.approx(1.5 * math.pi, abs=0.01)
        assert reader.topics()["/scan/views"][1] == 4
        timings = reader.view_timings()
        assert [t.view_index for t in timings] == [0, 1, 2, 3]
        assert all(t.settle >= 0.05 and t.capture > 0 for t in timings)
        assert all(t.rotate >= 0.1 for t in timings[1:])  # the fake turntable takes 0.15 s per move

    # A peer cannot redirect the bags: output_dir is read-only after start.
    result = set_output_dir(ros, tmp_path / "elsewhere")
    assert not result.successful and "read-only" in result.reason, result.reason
    # A recorder queue too small to hold a view (0 MiB dropped 70 messages and aborted the scan) is refused.
    result = set_parameter(ros, "queue_size_mb", 0)
    assert not result.successful, result.reason
    assert "parameter queue_size_mb 0: expected a number >= 16" in result.reason, result.reason

    # Output folder not writable (a file is in the way): clear error naming it, the node keeps serving.
    out.rename(tmp_path / "scans_before")
    out.write_text("not a folder")
    res = client.run(trial_id="t2", keyframe_name="initial", view_count=1, frames_per_view=1)
    assert not res.result.success and f"output folder {out} is not writable" in res.result.message
    out.unlink()
    res = client.run(trial_id="t2", keyframe_name="initial", view_count=1, frames_per_view=1)
    assert res.result.success, res.result.message
    assert proc.poll() is None


def set_output_dir(ros, path: Path):
    """Try to set /scanner output_dir; the SetParametersResult."""
    return set_parameter(ros, "output_dir", str(path))


def set_parameter(ros, name: str, value):
    """Try to set one /scanner parameter; the SetParametersResult."""
    from rclpy.parameter import Parameter
    params = ros.parameter_client("/scanner")
    future = params.set_parameters([Parameter(name, value=value)])
    ros.wait_until(future.done, 10.0, f"set {name}")
    return future.result().results[0]


def test_record_pointcloud_adds_the_points_topic(tmp_path, processes, ros) -> None:
    rig = FakeRig(ros.node)
    start_scanner(processes, tmp_path, "-p", "record_pointcloud:=true")
    client = ScanClient(ros)
    client.wait_ready()
    # Discovery matches each topic on its own: the scan is short, so wait until the clouds can reach it.
    ros.wait_until(lambda: rig.points_pub.get_subscription_count() >= 1, 30.0, "the scanner on the points topic")
    r = client.run(trial_id="t1", keyframe_name="initial", view_count=2, frames_per_view=2).result
    assert r.success, r.message
    with ScanBagReader(r.bag_path) as reader:
        kind, count = reader.topics()["/camera/depth/color/points"]
        assert kind == "sensor_msgs/msg/PointCloud2" and count >= 2
        assert len(list(reader.frames())) == 4


def test_servo_fault_aborts_and_keeps_complete_views(tmp_path, processes, ros) -> None:
    rig = FakeRig(ros.node)
    rig.fail_at_goal = 2
    start_scanner(processes, tmp_path)
    client = ScanClient(ros)
    client.wait_ready()
    r = client.run(trial_id="t1", keyframe_name="initial", view_count=6, frames_per_view=2).result
    assert not r.success
    assert "turntable fault" in r.message and "unplugged" in r.message and "readable" in r.message
    assert r.view_count == 2 and r.frame_count == 4
    with ScanBagReader(r.bag_path) as reader:
        assert reader.status == "aborted" and "unplugged" in reader.custom_data["ct.message"]
        assert [v.view_index for v in reader.views()] == [0, 1]
        assert len(list(reader.frames())) == 4


def test_cancel_and_missing_camera(tmp_path, processes, ros) -> None:
    rig = FakeRig(ros.node, rotate_time=0.5)
    start_scanner(processes, tmp_path)
    client = ScanClient(ros)
    client.wait_ready()
    handle = client.send(trial_id="t1", keyframe_name="initial", view_count=12, frames_per_view=2)
    client.wait_views(handle, 2, 30.0)
    second = client.client.send_goal_async(client.Scan.Goal(trial_id="t9", keyframe_name="initial"))
    ros.wait_until(second.done, 10.0, "second goal response")
    assert not second.result().accepted  # one scan at a time
    cancel = handle.cancel_goal_async()
    ros.wait_until(cancel.done, 10.0, "cancel response")
    res = client.result(handle)
    from action_msgs.msg import GoalStatus

    assert res.status == GoalStatus.STATUS_CANCELED
    assert "cancelled" in res.result.message and 2 <= res.result.view_count < 12
    with ScanBagReader(res.result.bag_path) as reader:
        assert reader.status == "cancelled"
        views = reader.views()
        assert len(views) == res.result.view_count
        frames = list(reader.frames())
        assert len(frames) == res.result.frame_count
        assert sum(f.view_index is not None for f in frames) == 2 * len(views)

    rig.camera_on = False
    r = client.run(trial_id="t1", keyframe_name="final", view_count=2, frames_per_view=1).result
    assert not r.success and r.view_count == 0, r.message
    # Images still queued from before the camera went off do not count (the preflight wants images
    # stamped after the goal): 2 of 40 runs once started the scan on them.
    assert "camera missing" in r.message and "/camera/camera/color/image_raw" in r.message, r.message
    # A scan that never started leaves no (empty) bag folder behind (issue 8).
    assert r.bag_path == "" and not list((tmp_path / "scans").glob("t1_final_*")), r.message


def test_a_rotation_refused_just_before_the_scanner_is_stopped_is_an_interruption(tmp_path, processes, ros) -> None:
    # Under ros2 launch every node gets Ctrl-C at once; the turntable, shutting down first, rejects the
    # next goal before the scanner notices its own signal (seen once in a fresh clone's CI).
    rig = FakeRig(ros.node, rotate_time=0.2)
    proc = start_scanner(processes, tmp_path)
    client = ScanClient(ros)
    client.wait_ready()
    rig.reject_from_goal = 2
    rig.on_reject = lambda: threading.Timer(0.3, proc.send_signal, (signal.SIGINT,)).start()
    r = client.run(trial_id="t1", keyframe_name="initial", view_count=6, frames_per_view=1).result
    assert proc.wait(timeout=15) == 0, processes.output(proc)
    assert not r.success and "interrupted" in r.message and "rejected" not in r.message, r.message
    with ScanBagReader(r.bag_path) as reader:
        assert reader.status == "interrupted" and len(reader.views()) == r.view_count >= 1


def test_ctrl_c_mid_scan_leaves_a_readable_bag(tmp_path, processes, ros) -> None:
    FakeRig(ros.node, rotate_time=0.5)
    proc = start_scanner(processes, tmp_path)
    client = ScanClient(ros)
    client.wait_ready()
    handle = client.send(trial_id="t1", keyframe_name="initial", view_count=12, frames_per_view=2)
    client.wait_views(handle, 2, 30.0)
    code = processes.stop(proc)
    log = processes.output(proc)
    assert code == 0, log
    assert "scan interrupted" in log and "closed and readable" in log
    bags = list(tmp_path.glob("t1_initial_*"))
    assert len(bags) == 1
    with ScanBagReader(bags[0]) as reader:
        assert reader.status == "interrupted"
        n = len(reader.views())
        assert n >= 2
        assert sum(f.view_index is not None for f in reader.frames()) == 2 * n
