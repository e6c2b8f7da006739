"""The scan sequence (ct_capture.scan.run_scan) in one process, with a plain fake rig and a real bag."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ct_capture.bag import IMAGE_TYPE, JOINT_STATE_TYPE, SCAN_VIEW_TYPE, ScanBagReader, ScanBagWriter
from ct_capture.scan import ScanStopped, ViewCapture, ViewRecord, is_settled, make_plan, measured_angle, run_scan
from ct_capture.topics import COLOR_TOPIC, DEPTH_TOPIC, JOINT_STATES_TOPIC, VIEWS_TOPIC
from ct_ros.resources import typestore

STORE = typestore()
Time = STORE.types["builtin_interfaces/msg/Time"]
Header = STORE.types["std_msgs/msg/Header"]


def _image(stamp_ns: int, encoding: str, data: bytes, step: int) -> bytes:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    msg = STORE.types[IMAGE_TYPE](header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="cam"), height=1,
                                  width=2, encoding=encoding, is_bigendian=0, step=step,
                                  data=np.frombuffer(data, dtype=np.uint8))
    return bytes(STORE.serialize_cdr(msg, IMAGE_TYPE))


def _joint(stamp_ns: int, angle: float) -> bytes:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    msg = STORE.types[JOINT_STATE_TYPE](header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=""),
                                        name=["turntable"], position=np.array([angle]), velocity=np.array([0.0]),
                                        effort=np.array([], dtype=np.float64))
    return bytes(STORE.serialize_cdr(msg, JOINT_STATE_TYPE))


def write_view(writer, plan, view: ViewRecord) -> None:
    """The node's ScanView record, written with rosbags instead of rclpy."""
    sec, nsec = divmod(view.stamp_ns, 1_000_000_000)
    msg = STORE.types[SCAN_VIEW_TYPE](header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=""),
                                      trial_id=plan.trial_id, keyframe_name=plan.keyframe_name,
                                      view_index=view.view_index, view_count=plan.view_count,
                                      target_angle=view.target_angle, angle=view.angle, settled=view.settled,
                                      frames_recorded=view.frames)
    writer.write(VIEWS_TOPIC, SCAN_VIEW_TYPE, view.stamp_ns, bytes(STORE.serialize_cdr(msg, SCAN_VIEW_TYPE)))


class FakeRig:
    """A turntable that lands `offset` rad off target, a camera that always delivers; fault injection."""

    def __init__(self, camera: bool = True, offset: float = 0.0, fail_at: int | None = None,
                 fail_with: Exception | None = None) -> None:
        self.camera, self.offset, self.fail_at, self.fail_with = camera, offset, fail_at, fail_with
        self.writer = None
        self.rotations: list[float] = []
        self.slept: list[float] = []
        self.t_ns = 1_000_000_000
        self.frames = 0

    def preflight(self) -> None:
        if not self.camera:
            raise ScanStopped("aborted", "camera missing: no images on /camera/color/image_raw")

    def start_recording(self, writer) -> None:
        self.writer = writer

    def stop_recording(self) -> None:
        self.writer = None

    def rotate(self, view_index: int, target: float) -> None:
        if view_index == self.fail_at:
            raise self.fail_with
        self.rotations.append(target)
        self.t_ns += 10_000_000
        self.writer.write(JOINT_STATES_TOPIC, JOINT_STATE_TYPE, self.t_ns, _joint(self.t_ns, target + self.offset))

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)

    def capture(self, view_index: int, target: float, frames: int) -> ViewCapture:
        first = self.t_ns + 1
        for _ in range(frames):
            self.t_ns += 33_000_000
            self.writer.write(COLOR_TOPIC, IMAGE_TYPE, self.t_ns, _image(self.t_ns, "rgb8", bytes(6), 6))
            self.writer.write(DEPTH_TOPIC, IMAGE_TYPE, self.t_ns, _image(self.t_ns, "16UC1", bytes(4), 4))
            self.frames += 1
        angle = target + self.offset
        return ViewCapture(frames, first, (angle, 0.0), [angle, angle])

    def frames_written(self) -> int:
        return self.frames


def _run(tmp_path: Path, rig: FakeRig, views: int = 4, frames: int = 2, settle: float = 0.05):
    plan = make_plan("t1", "initial", views, frames, settle)
    folder = tmp_path / "scan"
    feedback: list[tuple[int, int]] = []
    report = run_scan(plan, rig, lambda: ScanBagWriter(folder).open(), 0.01, write_view,
                      lambda view, n: feedback.append((view.view_index, n)))
    return report, folder, feedback


def test_a_complete_scan_records_every_view_with_its_timings(tmp_path) -> None:
    rig = FakeRig()
    report, folder, feedback = _run(tmp_path, rig)
    assert report.success and report.status == "complete", report.message
    assert report.views_done == 4 and report.frame_count == 8 and report.bag_path == folder
    np.testing.assert_allclose(rig.rotations, [0, math.pi / 2, math.pi, 1.5 * math.pi])
    assert rig.slept == [0.05] * 4 and feedback == [(0, 2), (1, 4), (2, 6), (3, 8)]
    assert "scan complete: 4/4 views, 8 frame pairs" in report.message and "recorder: " in report.message
    with ScanBagReader(folder) as reader:
        assert reader.status == "complete"
        assert reader.custom_data["ct.trial_id"] == "t1" and reader.custom_data["ct.view_count"] == "4"
        assert [v.view_index for v in reader.views()] == [0, 1, 2, 3]
        assert all(v.settled and v.frames_recorded == 2 for v in reader.views())
        assert [t.view_index for t in reader.view_timings()] == [0, 1, 2, 3]


def test_a_failed_preflight_creates_no_bag_folder(tmp_path) -> None:
    report, folder, _ = _run(tmp_path, FakeRig(camera=False))
    assert report.status == "aborted" and report.bag_path is None
    assert report.message.startswith("scan not started: camera missing")
    assert not folder.exists()


def test_an_existing_folder_is_never_written_over(tmp_path) -> None:
    (tmp_path / "scan").mkdir()
    (tmp_path / "scan" / "keep.txt").write_text("recorded before")
    report, folder, _ = _run(tmp_path, FakeRig())
    assert report.status == "aborted" and report.bag_path is None and "scan not started" in report.message
    assert (folder / "keep.txt").read_text() == "recorded before"


@pytest.mark.parametrize("status", ["cancelled", "interrupted", "aborted"])
def test_a_scan_stopped_mid_way_keeps_its_complete_views(tmp_path, status) -> None:
    rig = FakeRig(fail_at=2, fail_with=ScanStopped(status, f"stopped: {status}"))
    report, folder, _ = _run(tmp_path, rig)
    assert report.status == status and not report.success
    assert report.views_done == 2 and report.frame_count == 4
    assert f"scan {status}: 2/4 views" in report.message and "closed and readable" in report.message
    with ScanBagReader(folder) as reader:
        assert reader.status == status and f"stopped: {status}" in reader.custom_data["ct.message"]
        assert [v.view_index for v in reader.views()] == [0, 1]
        assert len(list(reader.frames())) == 4


def test_a_bug_in_the_rig_aborts_and_still_closes_the_bag(tmp_path) -> None:
    report, folder, _ = _run(tmp_path, FakeRig(fail_at=1, fail_with=KeyError("boom")))
    assert report.status == "aborted" and "KeyError" in report.message
    with ScanBagReader(folder) as reader:
        assert reader.status == "aborted" and len(reader.views()) == 1


def test_a_view_off_target_is_recorded_as_not_settled(tmp_path) -> None:
    report, folder, _ = _run(tmp_path, FakeRig(offset=0.05), views=2)
    assert report.success and [v.settled for v in report.views] == [False, False]
    assert report.views[1].angle == pytest.approx(math.pi + 0.05)


def test_settle_judgement_and_measured_angle() -> None:
    assert is_settled((0.005, 0.0), 0.0, 0.01) and not is_settled((0.02, 0.0), 0.0, 0.01)
    assert not is_settled((0.0, 0.2), 0.0, 0.01) and not is_settled(None, 0.0, 0.01)
    assert is_settled((2 * math.pi - 0.005, 0.0), 0.0, 0.01)  # wraps
    wrapped = ViewCapture(1, 0, None, [2 * math.pi - 0.01, 0.01])
    assert measured_angle(wrapped, 0.0) == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(measured_angle(ViewCapture(1, 0, None, []), 1.0))
    assert measured_angle(ViewCapture(1, 0, (1.2, 0.0), []), 1.0) == pytest.approx(1.2)
