"""Camera core: intrinsics, RealSense errors without a device, recordings through real librealsense, message helpers."""
from __future__ import annotations

import types

import numpy as np
import pyrealsense2 as rs
import pytest

from ct_capture import images
from ct_capture.camera import (
    CameraError,
    EndOfRecording,
    Frame,
    Intrinsics,
    PlaybackBackend,
    RealSenseBackend,
    deproject,
    write_realsense_recording,
)
from ct_capture.topics import COLOR_TOPIC, camera_topics

INTR = Intrinsics(96, 54, 68.6, 68.9, 47.6, 26.8, "inverse_brown_conrady", (0.01, -0.02, 0.001, 0.002, 0.003))


def _random_frames(n: int, intr: Intrinsics = INTR, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    return [Frame(rng.integers(0, 256, (intr.height, intr.width, 3), dtype=np.uint8),
                  rng.integers(0, 65536, (intr.height, intr.width), dtype=np.uint16), 0.5 + i / 30.0, 10 + i)
            for i in range(n)]


def test_intrinsics_resized_keeps_field_of_view():
    full = Intrinsics(1280, 720, 915.0, 915.0, 639.5, 359.5)
    half = full.resized(640, 360)
    assert (half.fx, half.fy, half.cx, half.cy) == (457.5, 457.5, 319.5, 179.5)
    assert np.allclose(half.K, [[457.5, 0, 319.5], [0, 457.5, 179.5], [0, 0, 1]])


def test_intrinsics_reject_bad_values():
    with pytest.raises(ValueError, match="focal"):
        Intrinsics(10, 10, 0.0, 1.0, 5, 5)
    with pytest.raises(ValueError, match="distortion model 'fisheye9'"):
        Intrinsics(10, 10, 1.0, 1.0, 5, 5, "fisheye9")


def test_frame_checks_shapes():
    with pytest.raises(ValueError, match="depth"):
        Frame(np.zeros((4, 5, 3), np.uint8), np.zeros((4, 6), np.uint16), 0.0, 0)


@pytest.mark.skipif(len(rs.context().query_devices()) > 0, reason="a RealSense is connected")
def test_realsense_without_device_is_a_clear_error():
    with pytest.raises(CameraError, match="^no RealSense connected$"):
        RealSenseBackend().start()


class _FakeDevice:
    def __init__(self, serial: str) -> None:
        self.serial = serial

    def get_info(self, what):
        assert what == rs.camera_info.serial_number
        return self.serial


def test_wrong_serial_names_the_connected_devices():
    ctx = types.SimpleNamespace(query_devices=lambda: [_FakeDevice("817612070123"), _FakeDevice("817612070456")])
    backend = RealSenseBackend(serial_number="000000000000", context=ctx)
    with pytest.raises(CameraError) as info:
        backend.start()
    assert str(info.value) == "serial 000000000000 not found; connected: ['817612070123', '817612070456']"


def test_unknown_visual_preset_lists_the_valid_ones():
    with pytest.raises(CameraError, match="unknown visual_preset 'close'.*high_accuracy"):
        RealSenseBackend(visual_preset="close")


def _software_d415(options: bool):
    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, "Intel RealSense D415 (software)")
    sensor = dev.add_sensor("Stereo Module")
    sensor.add_read_only_option(rs.option.depth_units, 0.001)
    if options:
        sensor.add_option(rs.option.visual_preset, rs.option_range(0, 7, 1, 1), True)
        sensor.add_option(rs.option.emitter_enabled, rs.option_range(0, 1, 1, 1), True)
    return dev, sensor


def test_realsense_options_reach_the_depth_sensor():
    """Visual preset by name and emitter through librealsense's option API (a software device stands in)."""
    dev, sensor = _software_d415(options=True)
    backend = RealSenseBackend(visual_preset="high_accuracy", emitter_enabled=False)
    backend._configure_device(rs, dev)
    assert sensor.get_option(rs.option.visual_preset) == int(rs.rs400_visual_preset.high_accuracy) == 3
    assert sensor.get_option(rs.option.emitter_enabled) == 0.0
    assert backend.warnings == []
    bare, _ = _software_d415(options=False)
    backend = RealSenseBackend(visual_preset="high_density")
    backend._configure_device(rs, bare)
    assert backend.warnings == [
        "Intel RealSense D415 (software) has no visual_preset high_density option; ignored",
        "Intel RealSense D415 (software) has no emitter_enabled option; ignored"]


def test_playback_of_missing_file_names_it(tmp_path):
    with pytest.raises(CameraError, match="nothing.db3 does not exist"):
        PlaybackBackend(tmp_path / "nothing.db3").start()


def test_recording_round_trip_is_bit_exact(tmp_path):
    frames = _random_frames(4)
    path = write_realsense_recording(tmp_path / "rec.db3", frames, INTR)
    backend = PlaybackBackend(path)
    backend.start()
    try:
        got = backend.intrinsics()
        played = []
        with pytest.raises(EndOfRecording):
            for _ in range(len(frames) + 1):
                played.append(backend.wait_for_frame(timeout=3.0))
    finally:
        backend.stop()
    assert got.distortion_model == INTR.distortion_model
    assert (got.width, got.height) == (INTR.width, INTR.height)
    assert np.allclose([got.fx, got.fy, got.cx, got.cy], [INTR.fx, INTR.fy, INTR.cx, INTR.cy], rtol=0, atol=1e-4)
    assert np.allclose(got.distortion_coeffs, INTR.distortion_coeffs, atol=1e-6)
    assert [f.frame_number for f in played] == [f.frame_number for f in frames]
    for want, have in zip(frames, played):
        assert np.array_equal(have.color, want.color)
        assert np.array_equal(have.depth, want.depth)
        assert have.timestamp == pytest.approx(want.timestamp, abs=1e-6)


def test_playback_aligns_depth_from_a_separate_depth_camera(tmp_path):
    """The live-camera path: depth in its own grid (own intrinsics, 50 mm baseline) is aligned to colour by rs.align."""
    color_intr = Intrinsics(96, 54, 68.6, 68.6, 47.5, 26.5)
    depth_intr = Intrinsics(96, 54, 68.6, 68.6, 47.5, 27.0)
    color_from_depth = np.eye(4)
    color_from_depth[0, 3] = 0.05  # depth camera 50 mm to the left of the colour camera
    rng = np.random.default_rng(3)
    frames = [Frame(rng.integers(0, 256, (54, 96, 3), dtype=np.uint8), np.full((54, 96), 500, np.uint16), i / 30, i)
              for i in range(3)]
    path = write_realsense_recording(tmp_path / "d415.db3", frames, color_intr, depth_intrinsics=depth_intr,
                                     color_from_depth=color_from_depth)
    backend = PlaybackBackend(path)
    backend.start()
    try:
        played = []
        with pytest.raises(EndOfRecording):
            while True:
                played.append(backend.wait_for_frame(timeout=3.0))
    finally:
        backend.stop()
    assert [f.frame_number for f in played] == [0, 1, 2]
    for want, got in zip(frames, played):
        assert np.array_equal(got.color, want.color)
        # A fronto-parallel plane keeps its depth; the baseline shifts it right by fx * 0.05 / 0.5 = 6.9 px.
        assert np.all(got.depth[:, :6] == 0)
        assert np.all(got.depth[1:-1, 8:] == 500)


def test_recording_never_overwrites(tmp_path):
    path = tmp_path / "rec.db3"
    path.write_bytes(b"user data")
    with pytest.raises(CameraError, match="already exists"):
        write_realsense_recording(path, _random_frames(1), INTR)
    assert path.read_bytes() == b"user data"


# ------------------------------------------------------------------------------------------------ messages

def test_image_messages_round_trip():
    frame = _random_frames(1)[0]
    cm = images.color_message(frame.color, frame_id="cam")
    dm = images.depth_message(frame.depth, frame_id="cam")
    assert (cm.encoding, cm.step, dm.encoding, dm.step) == ("rgb8", INTR.width * 3, "16UC1", INTR.width * 2)
    assert np.array_equal(images.color_from_image(cm), frame.color)
    assert np.array_equal(images.depth_from_image(dm), frame.depth)
    # rosbags hands out byte fields as numpy arrays and pads rows at will: both must decode.
    padded = np.zeros((INTR.height, INTR.width * 3 + 4), np.uint8)
    padded[:, : INTR.width * 3] = frame.color.reshape(INTR.height, -1)
    bagged = types.SimpleNamespace(height=INTR.height, width=INTR.width, encoding="rgb8", is_bigendian=0,
                                   step=INTR.width * 3 + 4, data=padded.ravel())
    assert np.array_equal(images.color_from_image(bagged), frame.color)
    bgr = types.SimpleNamespace(**{**bagged.__dict__, "encoding": "bgr8"})
    assert np.array_equal(images.color_from_image(bgr), frame.color[:, :, ::-1])


def test_image_message_rejects_wrong_dtype():
    with pytest.raises(ValueError, match="16UC1 image needs"):
        images.depth_message(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="must be 16UC1"):
        images.depth_from_image(images.color_message(np.zeros((2, 2, 3), np.uint8)))


def test_camera_info_carries_the_intrinsics():
    msg = images.camera_info_message(INTR, frame_id="camera_color_optical_frame")
    assert msg.header.frame_id == "camera_color_optical_frame"
    assert (msg.width, msg.height, msg.distortion_model) == (INTR.width, INTR.height, "plumb_bob")
    assert list(msg.k) == [INTR.fx, 0, INTR.cx, 0, INTR.fy, INTR.cy, 0, 0, 1]
    assert list(msg.p) == [INTR.fx, 0, INTR.cx, 0, 0, INTR.fy, INTR.cy, 0, 0, 0, 1, 0]
    assert list(msg.d) == list(INTR.distortion_coeffs)
    back = images.intrinsics_from_camera_info(msg)
    assert (back.fx, back.fy, back.cx, back.cy, back.distortion_coeffs) == \
        (INTR.fx, INTR.fy, INTR.cx, INTR.cy, INTR.distortion_coeffs)


def test_pointcloud_matches_deprojection():
    intr = Intrinsics(8, 6, 10.0, 11.0, 3.5, 2.5)
    depth = np.zeros((6, 8), np.uint16)
    depth[1, 2], depth[4, 7] = 500, 1250
    color = np.zeros((6, 8, 3), np.uint8)
    color[1, 2], color[4, 7] = (255, 105, 180), (1, 2, 3)
    xyz, rgb = images.pointcloud_to_numpy(images.pointcloud_message(depth, color, intr))
    assert np.allclose(xyz, [[(2 - 3.5) / 10 * 0.5, (1 - 2.5) / 11 * 0.5, 0.5],
                             [(7 - 3.5) / 10 * 1.25, (4 - 2.5) / 11 * 1.25, 1.25]], atol=1e-6)
    assert rgb.tolist() == [[255, 105, 180], [1, 2, 3]]
    points, pixels = deproject(depth, intr)
    assert pixels.tolist() == [[1, 2], [4, 7]] and np.allclose(points, xyz, atol=1e-6)


# ------------------------------------------------------------------------------------------------ topic names

def test_camera_topics_default_to_realsense_ros_4():
    """realsense-ros 4.x (ros2-master, rs_launch.py camera_namespace:=camera camera_name:=camera) names."""
    names = camera_topics()
    assert (names.color, names.depth, names.color_info, names.depth_info, names.points) == (
        "/camera/camera/color/image_raw", "/camera/camera/aligned_depth_to_color/image_raw",
        "/camera/camera/color/camera_info", "/camera/camera/aligned_depth_to_color/camera_info",
        "/camera/camera/depth/color/points")
    assert camera_topics("", "d415").color == "/d415/color/image_raw"
    assert camera_topics("/lab/rig/", "d415").depth_info == "/lab/rig/d415/aligned_depth_to_color/camera_info"
    # The scan bag keeps its canonical names whatever the live camera is called.
    assert COLOR_TOPIC == "/camera/color/image_raw" != names.color


@pytest.mark.parametrize("namespace, name, bad", [("camera", "", "camera_name ''"), ("camera", "d4/15", "camera_name"),
                                                  ("1lab", "camera", "camera_namespace '1lab'"),
                                                  ("lab//rig", "camera", "camera_namespace")])
def test_camera_topics_reject_invalid_names(namespace, name, bad):
    with pytest.raises(ValueError, match=f"^{bad}.* is not a valid ROS name"):
        camera_topics(namespace, name)
