"""Scan bag writer/reader: rclpy-serialised messages in, numpy out, readable by ROS-free tools."""
from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ct_capture import bag as scanbag
from ct_capture.bag import ScanBagError, ScanBagReader, ScanBagWriter
from ct_capture.topics import (
    COLOR_INFO_TOPIC,
    COLOR_TOPIC,
    DEPTH_INFO_TOPIC,
    DEPTH_TOPIC,
    JOINT_STATES_TOPIC,
    TURNTABLE_JOINT,
    VIEWS_TOPIC,
)
from ct_ros.resources import interface_file, typestore

W, H = 64, 48


def _stamp(msg, ns: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)


def make_messages(ns: int, seed: int):
    """rclpy messages (colour, depth, colour info) as the camera node publishes them."""
    from sensor_msgs.msg import CameraInfo, Image

    rng = np.random.default_rng(seed)
    color = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = rng.integers(300, 600, (H, W), dtype=np.uint16)
    c = Image(height=H, width=W, encoding="rgb8", step=W * 3, data=color.tobytes())
    c.header.frame_id = "camera_color_optical_frame"
    d = Image(height=H, width=W, encoding="16UC1", step=W * 2, data=depth.tobytes())
    d.header.frame_id = "camera_color_optical_frame"
    info = CameraInfo(width=W, height=H, distortion_model="plumb_bob", d=[0.0] * 5,
                      k=[45.0, 0.0, 32.0, 0.0, 46.0, 24.0, 0.0, 0.0, 1.0])
    for m in (c, d, info):
        _stamp(m, ns)
    return c, d, info, color, depth


def scan_view(ns: int, index: int, count: int, angle: float, frames: int):
    from ct_interfaces.msg import ScanView

    v = ScanView(trial_id="t1", keyframe_name="initial", view_index=index, view_count=count,
                 target_angle=angle, angle=angle + 0.001, settled=True, frames_recorded=frames)
    _stamp(v, ns)
    return v


def joint_state(ns: int, pos: float):
    from sensor_msgs.msg import JointState

    js = JointState(name=[TURNTABLE_JOINT], position=[pos], velocity=[0.0], effort=[])
    _stamp(js, ns)
    return js


def write_scan(folder: Path, views: int = 3, frames: int = 2, partial: int = 0):
    """Write a small scan bag through ScanBagWriter exactly as the scan node does; returns the pixels."""
    from rclpy.serialization import serialize_message

    t = 1_700_000_000_000_000_000
    pixels = []
    with ScanBagWriter(folder) as writer:
        for k in range(views + (1 if partial else 0)):
            angle = 2 * math.pi * k / views
            writer.write(JOINT_STATES_TOPIC, scanbag.JOINT_STATE_TYPE, t, serialize_message(joint_state(t, angle)))
            first = t + 1_000_000
            n = frames if k < views else partial
            for f in range(n):
                t += 33_000_000
                c, d, info, color, depth = make_messages(first + f * 33_000_000, seed=100 * k + f)
                if f == 0:
                    writer.write(COLOR_INFO_TOPIC, scanbag.CAMERA_INFO_TYPE, t, serialize_message(info))
                    writer.write(DEPTH_INFO_TOPIC, scanbag.CAMERA_INFO_TYPE, t, serialize_message(info))
                writer.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, t, serialize_message(c))
                writer.write(DEPTH_TOPIC, scanbag.IMAGE_TYPE, t, serialize_message(d))
                pixels.append((k if k < views else None, color, depth))
            if k < views:
                t += 1_000_000
                writer.write(VIEWS_TOPIC, scanbag.SCAN_VIEW_TYPE, t,
                             serialize_message(scan_view(first, k, views, angle, n)))
            t += 500_000_000
        writer.set_status("complete", "test")
    return writer, pixels


def test_roundtrip_views_frames_intrinsics_joint_states(tmp_path: Path) -> None:
    folder = tmp_path / "t1_initial_20260101T000000"
    writer, pixels = write_scan(folder, views=3, frames=2)
    assert writer.stats.delivered == writer.stats.written == 3 + 3 * 2 * 2 + 3 * 2 + 3
    assert writer.stats.dropped == 0
    files = sorted(p.name for p in folder.iterdir())
    assert files == ["metadata.yaml", folder.name + ".mcap"]
    meta = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    assert meta["compression_mode"] == ""  # MCAP chunk compression, not rosbag2 file/message compression
    assert meta["custom_data"]["ct.status"] == "complete"

    with ScanBagReader(folder) as reader:
        assert reader.status == "complete"
        topics = reader.topics()
        assert topics[COLOR_TOPIC] == (scanbag.IMAGE_TYPE, 6)
        assert topics[VIEWS_TOPIC] == (scanbag.SCAN_VIEW_TYPE, 3)
        views = reader.views()
        assert [v.view_index for v in views] == [0, 1, 2]
        assert views[1].angle == pytest.approx(2 * math.pi / 3 + 0.001)
        assert all(v.settled and v.frames_recorded == 2 and v.trial_id == "t1" for v in views)
        frames = list(reader.frames())
        assert len(frames) == 6 == reader.frame_count()
        for frame, (view, color, depth) in zip(frames, pixels):
            assert frame.view_index == view
            np.testing.assert_array_equal(frame.color, color)
            np.testing.assert_array_equal(frame.depth, depth)
            assert frame.depth_m.dtype == np.float32
            assert frame.intrinsics.fx == 45.0 and frame.intrinsics.cy == 24.0
            assert frame.intrinsics.width == W and frame.color_frame_id == "camera_color_optical_frame"
        assert [f.view_index for f in reader.frames(view_index=2)] == [2, 2]
        js = reader.joint_states()
        assert len(js.positions) == 3
        assert js.positions[2] == pytest.approx(4 * math.pi / 3)


def test_mcap_reader_opens_the_bag_independently(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    folder = tmp_path / "bag"
    write_scan(folder, views=2, frames=1)
    with open(folder / "bag.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert {c.topic for c in summary.channels.values()} >= {COLOR_TOPIC, DEPTH_TOPIC, VIEWS_TOPIC}
        assert all(chunk.compression == "zstd" for chunk in summary.chunk_indexes)
        seen = {}
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            seen.setdefault(channel.topic, []).append(decoded)
    assert [v.view_index for v in seen[VIEWS_TOPIC]] == [0, 1]
    assert seen[COLOR_TOPIC][0].width == W and seen[DEPTH_TOPIC][0].encoding == "16UC1"


def test_bytes_match_rclpy_both_ways(tmp_path: Path) -> None:
    """rosbags' CDR for ScanView equals rclpy's, so the registered .msg is the built interface."""
    from rclpy.serialization import deserialize_message, serialize_message

    from ct_interfaces.msg import ScanView

    store = typestore()
    raw = serialize_message(scan_view(123_000_000_456, 4, 12, 1.5, 3))
    decoded = store.deserialize_cdr(raw, scanbag.SCAN_VIEW_TYPE)
    assert decoded.view_index == 4 and decoded.header.stamp.nanosec == 456 and decoded.frames_recorded == 3
    back = deserialize_message(bytes(store.serialize_cdr(decoded, scanbag.SCAN_VIEW_TYPE)), ScanView)
    assert back.angle == pytest.approx(1.501)
    assert scanbag.cdr_header_stamp(raw) == 123_000_000_456


def test_existing_folder_is_never_overwritten(tmp_path: Path) -> None:
    folder = tmp_path / "t1_initial_x"
    folder.mkdir()
    (folder / "keep.txt").write_text("recorded")
    with pytest.raises(ScanBagError, match="exists already"):
        ScanBagWriter(folder).open()
    assert (folder / "keep.txt").read_text() == "recorded"
    assert sorted(p.name for p in folder.iterdir()) == ["keep.txt"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write into read-only folders")
def test_unwritable_output_folder_is_a_clear_error(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(ScanBagError, match="not writable"):
            ScanBagWriter(ro / "bag").open()
    finally:
        ro.chmod(0o755)


def test_output_path_under_a_file_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(ScanBagError, match="cannot create output folder"):
        ScanBagWriter(tmp_path / "file" / "sub" / "bag").open()


def test_interrupted_writer_leaves_a_readable_bag(tmp_path: Path) -> None:
    """An exception inside the `with` block still closes the bag: complete messages stay readable."""
    from rclpy.serialization import serialize_message

    folder = tmp_path / "bag"
    with pytest.raises(KeyboardInterrupt):
        with ScanBagWriter(folder) as writer:
            for i in range(5):
                c, d, *_ = make_messages(1_000 + i * 33_000_000, seed=i)
                writer.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, 1_000 + i, serialize_message(c))
                writer.write(DEPTH_TOPIC, scanbag.IMAGE_TYPE, 1_000 + i, serialize_message(d))
            raise KeyboardInterrupt
    with ScanBagReader(folder) as reader:
        assert reader.status == "interrupted"
        frames = list(reader.frames())
        assert len(frames) == 5 and all(f.view_index is None for f in frames)


def test_partial_view_frames_are_kept_without_a_view(tmp_path: Path) -> None:
    folder = tmp_path / "bag"
    write_scan(folder, views=2, frames=2, partial=1)
    with ScanBagReader(folder) as reader:
        assert [f.view_index for f in reader.frames()] == [0, 0, 1, 1, None]


def test_full_queue_drops_and_counts(tmp_path: Path) -> None:
    """The hot path never blocks: beyond the queue bound messages are dropped and counted."""
    writer = ScanBagWriter(tmp_path / "bag", queue_bytes=1000)
    writer.open()
    gate = threading.Event()
    real = writer._bag.write
    writer._bag.write = lambda *a: (gate.wait(), real(*a))  # hold the writer thread
    accepted = [writer.write("/x", scanbag.JOINT_STATE_TYPE, i, bytes(400)) for i in range(5)]
    gate.set()
    stats = writer.close()
    assert accepted.count(False) >= 2
    assert stats.delivered == 5 and stats.written + stats.dropped == 5 and stats.dropped == accepted.count(False)


def test_reader_rejects_a_folder_without_metadata(tmp_path: Path) -> None:
    (tmp_path / "bag").mkdir()
    with pytest.raises(ScanBagError, match="metadata.yaml"):
        ScanBagReader(tmp_path / "bag")


def test_scan_view_type_hash_matches_rosidl() -> None:
    """The RIHS01 hash in the bag equals the one rosidl generated for the installed interface."""
    import json

    found = interface_file("msg", "ScanView").with_suffix(".json")
    if not found.is_file():
        pytest.skip(f"no rosidl type description beside {found} (source tree, not an install)")
    rosidl = json.loads(found.read_text())["type_hashes"][0]["hash_string"]
    assert typestore().hash_rihs01(scanbag.SCAN_VIEW_TYPE) == rosidl


def test_writer_failure_is_reported_and_earlier_messages_stay_readable(tmp_path: Path) -> None:
    """A message the writer cannot store (unknown type) stops writing; close() says so, the rest reads."""
    from rclpy.serialization import serialize_message

    folder = tmp_path / "bag"
    writer = ScanBagWriter(folder).open()
    c, d, *_ = make_messages(1_000, seed=0)
    writer.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, 1, serialize_message(c))
    writer.write(DEPTH_TOPIC, scanbag.IMAGE_TYPE, 1, serialize_message(d))
    writer.write("/x", "no_pkg/msg/Unknown", 2, b"\0\1\0\0")
    with pytest.raises(ScanBagError, match="failed after 2 messages"):
        writer.close()
    assert writer.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, 3, serialize_message(c)) is False
    assert writer.stats.dropped == 1 and writer.stats.written == 2
    with ScanBagReader(folder) as reader:
        assert reader.status == "failed"
        assert len(list(reader.frames())) == 1


def test_deep_backlog_stores_chunks_uncompressed_and_every_reader_still_reads_them(tmp_path: Path) -> None:
    """When the writer falls behind it stops compressing (no drop) and compresses again once caught up."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    def image(i: int) -> bytes:
        pixels = np.full((256, 1024, 3), i, np.uint8)  # 768 KiB, compresses well
        msg = Image(height=256, width=1024, encoding="rgb8", step=3072, data=pixels.tobytes())
        _stamp(msg, 1_000 + i)
        return serialize_message(msg)

    folder = tmp_path / "bag"
    writer = ScanBagWriter(folder, queue_bytes=8 * 2**20, reorder_window_ns=0).open()  # written as they come
    gate = threading.Event()
    real = writer._bag.write
    writer._bag.write = lambda *a: (gate.wait(), real(*a))
    for i in range(6):  # ~4.5 MiB queued behind the held writer: backlog above the high mark
        assert writer.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, 1_000 + i, image(i))
    gate.set()
    while writer.pending_bytes():
        time.sleep(0.01)
    for i in range(6, 10):  # caught up: compressed again
        assert writer.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, 1_000 + i, image(i))
        while writer.pending_bytes():
            time.sleep(0.01)
    stats = writer.close()
    assert stats.dropped == 0 and stats.written == 10
    assert 0 < stats.written_uncompressed < 10
    with open(folder / "bag.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        kinds = {c.compression for c in reader.get_summary().chunk_indexes}
        assert kinds == {"", "zstd"}
        values = [int(d.data[0]) for _, _, _, d in reader.iter_decoded_messages()]
    assert values == list(range(10))
    with ScanBagReader(folder) as bag:
        assert bag.topics()[COLOR_TOPIC][1] == 10
        raws = [raw for _, _, raw in bag._messages(COLOR_TOPIC)]
        assert [scanbag.cdr_header_stamp(r) for r in raws] == [1_000 + i for i in range(10)]


def test_describe_cli_summarises_a_bag(tmp_path: Path) -> None:
    import subprocess
    import sys

    folder = tmp_path / "t1_initial_x"
    write_scan(folder, views=3, frames=2)
    out = subprocess.run([sys.executable, "-m", "ct_capture.bag", str(folder)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "status: complete" in out.stdout and "views: 3" in out.stdout and "frame pairs: 6" in out.stdout
    assert "target  120.00 deg" in out.stdout and "fx=45.0" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "ct_capture.bag", str(tmp_path / "missing")], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 1 and "no scan bag folder" in bad.stderr
