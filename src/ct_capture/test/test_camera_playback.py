"""Playback judged by librealsense's own recorder: recordings made here with `rs.recorder` around a
`rs.software_device` (not the project's writer), played through PlaybackBackend.

librealsense's syncer hands each recorded frame out in several framesets and mixes neighbours (colour k
with depth k+1) unless the first frame number happens to suit it; the backend must still deliver every
recorded pair exactly once, ignore other streams and report, never invent, frames without a partner.
"""
from __future__ import annotations

import gc
import time
from pathlib import Path

import numpy as np
import pyrealsense2 as rs
import pytest

from ct_capture.camera import CameraError, EndOfRecording, PlaybackBackend, RecordingPairer, color_to_rgb

W, H, FPS = 32, 24, 30  # 768 pixels: a multiple of 16, which librealsense's YUY2 unpacker asserts
_FORMATS = {"rgb8": (rs.format.rgb8, 3), "bgr8": (rs.format.bgr8, 3), "rgba8": (rs.format.rgba8, 4),
            "bgra8": (rs.format.bgra8, 4), "yuyv": (rs.format.yuyv, 2)}


def _video_stream(kind, index: int, uid: int, fmt, bpp: int):
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, 30.0, 30.0, W / 2, H / 2
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = kind, index, uid
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt, vs.intrinsics = W, H, FPS, bpp, fmt, intr
    return vs


def record(path: Path, count: int = 8, start: int = 0, color_format: str = "rgb8", infrared: bool = False,
           drop: tuple[tuple[str, int], ...] = ()) -> list[dict]:
    """Record `count` frames numbered from `start` with rs.recorder; `drop` = (stream, frame number) never sent.

    Returns what was sent per frame number: colour bytes as recorded, depth, timestamp (ms).
    """
    fmt, bpp = _FORMATS[color_format]
    device = rs.software_device()
    stereo = device.add_sensor("Stereo Module")
    rgb = device.add_sensor("RGB Camera")
    depth_profile = stereo.add_video_stream(_video_stream(rs.stream.depth, 0, 0, rs.format.z16, 2))
    color_profile = rgb.add_video_stream(_video_stream(rs.stream.color, 0, 1, fmt, bpp))
    stereo_profiles = [depth_profile]
    if infrared:
        stereo_profiles.append(stereo.add_video_stream(_video_stream(rs.stream.infrared, 1, 2, rs.format.y8, 1)))
    stereo.add_read_only_option(rs.option.depth_units, 0.001)
    extrinsics = rs.extrinsics()
    extrinsics.rotation, extrinsics.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
    depth_profile.register_extrinsics_to(color_profile, extrinsics)
    device.create_matcher(rs.matchers.default)
    recorder = rs.recorder(str(path), device)
    queue = rs.frame_queue(64)
    stereo.open(stereo_profiles)
    rgb.open(color_profile)
    stereo.start(queue)
    rgb.start(queue)
    rng = np.random.default_rng(start)
    sent = []
    for i in range(count):
        number, stamp = start + i, 500.0 + 1000.0 * i / FPS
        frame = {"number": number, "timestamp": stamp,
                 "color": rng.integers(0, 256, (H, W, bpp), dtype=np.uint8),
                 "depth": rng.integers(1, 65536, (H, W), dtype=np.uint16),
                 "infrared": rng.integers(0, 256, (H, W), dtype=np.uint8)}
        sent.append(frame)
        streams = [("depth", stereo, stereo_profiles[0], 2), ("color", rgb, color_profile, bpp)]
        if infrared:
            streams.append(("infrared", stereo, stereo_profiles[1], 1))
        for name, sensor, profile, nbytes in streams:
            if (name, number) in drop:
                continue
            sf = rs.software_video_frame()
            sf.pixels = np.ascontiguousarray(frame[name])
            sf.bpp, sf.stride = nbytes, W * nbytes
            sf.timestamp, sf.frame_number, sf.domain = stamp, number, rs.timestamp_domain.hardware_clock
            sf.profile = profile.as_video_stream_profile()
            if name == "depth":
                sf.depth_units = 0.001
            sensor.on_video_frame(sf)
    expected = sum(1 for f in sent for name in (["depth", "color"] + ["infrared"] * infrared)
                   if (name, f["number"]) not in drop)
    deadline, delivered = time.monotonic() + 5.0, 0
    while delivered < expected and time.monotonic() < deadline:  # the recorder has seen what the sensors delivered
        if queue.poll_for_frame():
            delivered += 1
        else:
            time.sleep(0.005)
    for sensor in (stereo, rgb):
        sensor.stop()
        sensor.close()
    del recorder, queue, stereo_profiles, depth_profile, color_profile, stereo, rgb, device
    gc.collect()  # the recorder writes the file when its last reference goes
    assert path.is_file()
    return sent


def play(path: Path) -> tuple[list, str]:
    """Every frame the backend delivers until EndOfRecording, and the end message."""
    backend = PlaybackBackend(path)
    backend.start()
    played = []
    try:
        while True:
            try:
                played.append(backend.wait_for_frame(timeout=5.0))
            except EndOfRecording as end:
                return played, str(end)
            assert len(played) < 100, "playback never ended"
    finally:
        backend.stop()


def _check_pairs(played, sent) -> None:
    by_number = {f["number"]: f for f in sent}
    for frame in played:
        want = by_number[frame.frame_number]
        assert frame.timestamp == pytest.approx(want["timestamp"] / 1000.0, abs=1e-6)
        assert np.array_equal(frame.depth, want["depth"]), f"frame {frame.frame_number}: depth of another frame"
        assert np.array_equal(frame.color, want["color"][:, :, :3]), f"frame {frame.frame_number}: wrong colour"


@pytest.mark.parametrize("start", [0, 1, 10])
def test_each_recorded_pair_plays_once_whatever_the_first_frame_number(tmp_path, start):
    sent = record(tmp_path / "rec.db3", start=start)
    played, end = play(tmp_path / "rec.db3")
    assert [f.frame_number for f in played] == [start + i for i in range(8)]
    _check_pairs(played, sent)
    assert "end of recording (8 colour+depth pairs)" in end


def test_an_infrared_stream_in_the_recording_is_ignored(tmp_path):
    sent = record(tmp_path / "ir.db3", infrared=True)
    played, end = play(tmp_path / "ir.db3")
    assert [f.frame_number for f in played] == list(range(8))
    _check_pairs(played, sent)
    assert "(8 colour+depth pairs)" in end


def test_dropped_frames_are_reported_never_invented(tmp_path):
    # Depth 3 and colour 5 never reached the recorder, frame 6 lost on both streams.
    sent = record(tmp_path / "drop.db3", count=10, drop=(("depth", 3), ("color", 5), ("depth", 6), ("color", 6)))
    played, end = play(tmp_path / "drop.db3")
    assert [f.frame_number for f in played] == [0, 1, 2, 4, 7, 8, 9]
    _check_pairs(played, sent)
    assert end.endswith("(7 colour+depth pairs; 1 colour frame(s) without a partner dropped (frame numbers 3); "
                        "2 colour frame number(s) missing from the recording; "
                        "1 depth frame(s) without a partner dropped (frame numbers 5); "
                        "2 depth frame number(s) missing from the recording)")


def _bt601_rgb(yuyv: np.ndarray) -> np.ndarray:
    """The judge for yuyv: ITU-R BT.601 limited-range YUV -> RGB in floating point, (H, W, 3) float."""
    y = yuyv[:, :, 0].astype(float) - 16
    # Bytes Y0 U Y1 V: as (H, W, 2), even pixels carry U, odd ones V, both shared by the pixel pair.
    u = np.repeat(yuyv[:, 0::2, 1].astype(float), 2, axis=1) - 128
    v = np.repeat(yuyv[:, 1::2, 1].astype(float), 2, axis=1) - 128
    rgb = np.stack([1.164 * y + 1.596 * v, 1.164 * y - 0.392 * u - 0.813 * v, 1.164 * y + 2.017 * u], axis=2)
    return np.clip(rgb, 0, 255)


@pytest.mark.parametrize("color_format", ["rgb8", "bgr8", "rgba8", "bgra8", "yuyv"])
def test_each_colour_format_plays_as_rgb(tmp_path, color_format):
    sent = record(tmp_path / "fmt.db3", count=4, start=1, color_format=color_format)
    played, _ = play(tmp_path / "fmt.db3")
    assert [f.frame_number for f in played] == [1, 2, 3, 4]
    raw = {f["number"]: f["color"] for f in sent}
    if color_format == "yuyv":
        # librealsense's integer YUY2 decoder is within 2 levels of exact BT.601 (measured: max 2.04, mean 0.49;
        # red and blue swapped: mean 66).
        for frame in played:
            error = np.abs(frame.color.astype(float) - _bt601_rgb(raw[frame.frame_number]))
            assert frame.color.shape == (H, W, 3) and error.max() <= 2.5 and error.mean() < 1.0, error.max()
            assert np.array_equal(frame.depth, sent[frame.frame_number - 1]["depth"])
        return
    else:
        order = {"rgb8": [0, 1, 2], "bgr8": [2, 1, 0], "rgba8": [0, 1, 2], "bgra8": [2, 1, 0]}[color_format]
        want = {n: c[:, :, order] for n, c in raw.items()}
    for frame in played:
        assert frame.color.shape == (H, W, 3) and frame.color.dtype == np.uint8
        assert np.array_equal(frame.color, want[frame.frame_number]), color_format
        assert np.array_equal(frame.depth, sent[frame.frame_number - 1]["depth"])


def test_unsupported_colour_format_is_named():
    with pytest.raises(CameraError, match="^playback x.db3: colour stream format uyvy is not supported"):
        color_to_rgb(np.zeros((2, 8), np.uint8), "uyvy", 4, 2, "playback x.db3")
    with pytest.raises(CameraError, match="rgb8 image 4x2 needs 2 rows of 12 bytes"):
        color_to_rgb(np.zeros((2, 8), np.uint8), "rgb8", 4, 2)


def test_pairer_pairs_by_timestamp_and_ignores_repeats():
    """Independent colour and depth counters (as on a D415), repeats, a missing depth: no neighbour is paired."""
    pairer = RecordingPairer(tolerance_ms=500.0 / 30)
    period = 1000.0 / 30
    events = []
    for k in range(5):
        events.append(("color", 100 + k, 10.0 + k * period))
        if k != 2:
            events.append(("depth", 7 + k, 10.4 + k * period))
    # The syncer repeats every frame two or three times, neighbours interleaved.
    arrivals = [e for i in range(len(events)) for e in events[max(0, i - 1):i + 1]]
    new = [pairer.add(stream, number, stamp, (stream, number)) for stream, number, stamp in arrivals]
    assert sum(new) == len(events)
    pairer.finish()
    assert list(pairer.ready) == [(("color", 100), ("depth", 7)), (("color", 101), ("depth", 8)),
                                  (("color", 103), ("depth", 10)), (("color", 104), ("depth", 11))]
    assert pairer.unpaired == {"color": [102], "depth": []}
    assert pairer.gaps == {"color": 0, "depth": 1}
    with pytest.raises(ValueError, match="stream must be one of"):
        pairer.add("infrared", 1, 0.0, None)


@pytest.mark.slow
def test_playback_never_loses_the_first_frames(tmp_path):
    """The file reader starts with the first sensor the pipeline starts: unpaused, depth 1-3 of 4 were lost
    in ~1 of 6 plays (a colour-only start), so one play proves little; 20 plays all complete."""
    sent = record(tmp_path / "short.db3", count=4, start=1)
    for attempt in range(20):
        played, _ = play(tmp_path / "short.db3")
        assert [f.frame_number for f in played] == [1, 2, 3, 4], f"play {attempt}"
    _check_pairs(played, sent)
