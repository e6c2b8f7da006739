"""End to end on the simulated rig: turntable_node + camera_node (sim) + scan_node as processes.

The camera renders small images (fast); the turntable is either `sim:=true` or a turntable_node on
the pty of an XM430 emulator run in its own process (`python -m ct_capture.xm430_emulator`, driven over
its control socket), so the test can unplug the servo mid-scan.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from emulator_process import start_emulator  # noqa: E402
from scan_helpers import ScanClient, scan_node_args  # noqa: E402

from ct_capture.bag import ScanBagReader  # noqa: E402
from ct_capture.topics import COLOR_TOPIC, DEPTH_TOPIC, VIEWS_TOPIC  # noqa: E402

CAM_W, CAM_H = 128, 72


def start_rig(processes, out: Path, turntable_args: list[str], camera: bool = True,
              size: tuple[int, int] = (CAM_W, CAM_H), scan_args: tuple[str, ...] = ()):
    # The camera is its own process here: on a loaded machine the scanner can take seconds to discover
    # it, longer than scan_helpers' 3 s, which would then abort as "camera missing" (a test passes 3 s back).
    scan_args = ("-p", "capture_timeout:=15.0", *scan_args)
    py = [sys.executable, "-m"]
    tt = processes.start(py + ["ct_capture.turntable_node", "--ros-args", *turntable_args], name="turntable")
    cam = None
    if camera:
        cam = processes.start(py + ["ct_capture.camera_node", "--ros-args", "-p", "backend:=sim",
                                    "-p", f"width:={size[0]}", "-p", f"height:={size[1]}"], name="camera")
    scan = processes.start(scan_node_args(out, *scan_args), name="scan_node")
    processes.wait_for_output(tt, r"turntable ready", timeout=30)
    if cam is not None:
        processes.wait_for_output(cam, r"camera sim started", timeout=60)
    processes.wait_for_output(scan, r"scan action ready", timeout=30)
    return tt, cam, scan


def test_sim_scan_end_to_end(tmp_path, processes, ros) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from ct_capture.sim_rig import SimRig

    start_rig(processes, tmp_path, ["-p", "sim:=true"])
    client = ScanClient(ros)
    client.wait_ready()
    r = client.run(timeout=120, trial_id="t1", keyframe_name="initial", view_count=4, frames_per_view=2).result
    assert r.success, r.message
    assert r.view_count == 4 and r.frame_count == 8

    rig = SimRig.from_yaml(None, width=CAM_W, height=CAM_H)
    intr = rig.intrinsics
    with ScanBagReader(r.bag_path) as reader:
        assert reader.status == "complete"
        views = reader.views()
        assert [v.view_index for v in views] == [0, 1, 2, 3]
        for v in views:
            assert v.settled, v
            assert v.target_angle == pytest.approx(v.view_index * math.pi / 2)
            err = (v.angle - v.target_angle + math.pi) % (2 * math.pi) - math.pi
            assert abs(err) < 0.01, v  # the turntable's position tolerance
        frames = list(reader.frames())
        assert [f.view_index for f in frames] == [0, 0, 1, 1, 2, 2, 3, 3]
        renders = [rig.render(v.target_angle) for v in views]
        for f in frames:
            assert f.color.shape == (CAM_H, CAM_W, 3) and f.depth.shape == (CAM_H, CAM_W)
            assert (f.intrinsics.width, f.intrinsics.height) == (CAM_W, CAM_H)
            assert (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx, f.intrinsics.cy) == pytest.approx(
                (intr.fx, intr.fy, intr.cx, intr.cy))
            assert f.depth_intrinsics == f.intrinsics
            assert 0.2 < np.median(f.depth_m[f.depth > 0]) < 0.7  # the object ~35 cm away
            # The frame shows its own view: closest to a fresh render at that view's angle.
            diffs = [np.abs(f.color.astype(int) - ren.color.astype(int)).mean() for ren in renders]
            assert int(np.argmin(diffs)) == f.view_index, diffs
        js = reader.joint_states()
        assert len(js.positions) > 10

    with open(Path(r.bag_path) / (Path(r.bag_path).name + ".mcap"), "rb") as fh:
        counts: dict[str, int] = {}
        for _, channel, _, decoded in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == VIEWS_TOPIC:
                assert decoded.trial_id == "t1"
    assert counts[COLOR_TOPIC] == counts[DEPTH_TOPIC] == 8 and counts[VIEWS_TOPIC] == 4


def test_servo_unplugged_mid_scan_aborts_with_a_readable_bag(tmp_path, processes, ros) -> None:
    servo = start_emulator(processes, tmp_path)  # its own process: not sharing this one's GIL
    tt, _, _ = start_rig(processes, tmp_path, ["-p", f"port:={servo.port}", "-p", "comm_retries:=1"])
    client = ScanClient(ros)
    client.wait_ready()
    handle = client.send(trial_id="t1", keyframe_name="initial", view_count=8, frames_per_view=2)
    client.wait_views(handle, 2, 60.0)
    servo.unplug()
    res = client.result(handle, timeout=60)
    r = res.result
    assert not r.success
    assert "turntable" in r.message and "readable" in r.message, r.message
    assert 2 <= r.view_count < 8
    with ScanBagReader(r.bag_path) as reader:
        assert reader.status == "aborted"
        assert len(reader.views()) == r.view_count
        frames = list(reader.frames())
        assert len(frames) == r.frame_count
        assert sum(f.view_index is not None for f in frames) == 2 * r.view_count
    assert not servo.state.torque_enabled  # power loss with the unplug


def test_servo_hardware_error_mid_scan_aborts_naming_it(tmp_path, processes, ros) -> None:
    servo = start_emulator(processes, tmp_path)  # its own process: not sharing this one's GIL
    start_rig(processes, tmp_path, ["-p", f"port:={servo.port}"])
    client = ScanClient(ros)
    client.wait_ready()
    handle = client.send(trial_id="t1", keyframe_name="initial", view_count=8, frames_per_view=1)
    client.wait_views(handle, 2, 60.0)
    servo.inject_hardware_error(0x20)  # overload
    r = client.result(handle, timeout=60).result
    assert not r.success and "hardware error" in r.message, r.message
    with ScanBagReader(r.bag_path) as reader:
        assert reader.status == "aborted" and len(reader.views()) == r.view_count >= 2


def test_camera_missing_is_a_clear_abort(tmp_path, processes, ros) -> None:
    start_rig(processes, tmp_path, ["-p", "sim:=true"], camera=False, scan_args=("-p", "capture_timeout:=3.0"))
    client = ScanClient(ros)
    client.wait_ready()
    r = client.run(timeout=30, trial_id="t1", keyframe_name="initial", view_count=2, frames_per_view=1).result
    assert not r.success and "camera missing" in r.message
    assert r.view_count == 0
