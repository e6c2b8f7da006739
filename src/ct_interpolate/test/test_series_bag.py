"""Series bags: written with rosbags (MCAP, zstd chunks), read back by us, by rosbags and by mcap."""
from __future__ import annotations

import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time

from ct_interfaces.msg import ContactTimeSeries
from ct_interpolate import convert
from ct_interpolate.core import ContactFrame, ContactPatch
from ct_interpolate.series_bag import FRAME_TYPE, SERIES_TYPE, SeriesBagError, read_series_bag, write_series_bag
from ct_mesh.mesh import ObjectMesh
from ct_ros.resources import typestore

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "test"))
from bag_judges import check_in_log_time_order, check_rosbag2_metadata, file_order  # noqa: E402

STAMP_NS = 1_765_000_000_123_456_789  # series stamp: the frames' time origin in the bag


def disk_patch(label: str, shift: int, n_boundary: int = 24) -> ContactPatch:
    """A hand-made patch: index ranges and a circle of boundary points, moved by `shift`."""
    angles = np.linspace(0, 2 * np.pi, n_boundary, endpoint=False)
    ring = np.stack([0.01 * np.cos(angles), 0.01 * np.sin(angles), np.full(n_boundary, 0.03)], axis=1)
    return ContactPatch(label=label, root_only=False, vertices=np.arange(100 + shift, 400 + shift),
                        boundary_points=ring + [0.001 * shift, 0, 0],
                        boundary_vertices=np.arange(100 + shift, 100 + shift + n_boundary),
                        root_vertex=250 + shift, root_point=np.array([0.001 * shift, 0, 0.03]),
                        centroid=np.array([0.001 * shift, 0, 0.03]), normal=np.array([0, 0, 1.0]), area=3e-4)


def make_series(frame_count: int = 11, fps: float = 10.0) -> ContactTimeSeries:
    """A ContactTimeSeries of `frame_count` frames with two patches, one created half-way."""
    mesh = ObjectMesh(np.random.default_rng(0).random((1000, 3)), np.array([[0, 1, 2]]), uri="/data/box.ply")
    series = ContactTimeSeries()
    series.header.frame_id = "object"
    series.header.stamp = Time(sec=STAMP_NS // 10**9, nanosec=STAMP_NS % 10**9)
    series.mesh = convert.mesh_identity_msg(mesh)
    series.frame_rate = fps
    series.keyframe_times = [0.0, (frame_count - 1) / fps]
    series.labels = ["thumb", "index"]
    for i in range(frame_count):
        patches = [disk_patch("thumb", i)] + ([disk_patch("index", 2 * i)] if i >= frame_count // 2 else [])
        frame = ContactFrame(index=i, time=i / fps, patches=patches)
        series.frames.append(convert.frame_to_msg(frame, frame_id="object", mesh_hash=mesh.content_hash,
                                                  stamp=series.header.stamp))
    return series


def mcap_file(bag: Path) -> Path:
    files = list(bag.glob("*.mcap"))
    assert len(files) == 1, files
    return files[0]


def test_write_then_read_back(tmp_path: Path):
    series = make_series()
    when = datetime(2026, 12, 12, 9, 30, 0, tzinfo=UTC)
    bag = write_series_bag(series, tmp_path / "bags", "trial 1/box", when=when)
    assert bag.parent == tmp_path / "bags"
    assert bag.name == "trial_1_box_20261212T093000"  # series id made safe for a folder name
    assert (bag / "metadata.yaml").is_file()
    back = read_series_bag(bag)
    assert back.series_id == "trial 1/box"
    assert back.series == series  # the whole series message survives bit for bit
    assert back.start_ns == STAMP_NS
    assert [f.frame_index for _, f in back.frames] == list(range(11))
    # Each frame is logged (and stamped) at the series stamp plus its time from start.
    for t_ns, frame in back.frames:
        expected = STAMP_NS + convert.duration_to_ns(frame.time_from_start)
        assert t_ns == expected
        assert convert.time_to_ns(frame.header.stamp) == expected
        assert frame.patches == series.frames[frame.frame_index].patches


def test_never_overwrites(tmp_path: Path):
    series = make_series(3)
    when = datetime(2026, 12, 12, 9, 30, 0, tzinfo=UTC)
    first = write_series_bag(series, tmp_path, "s", when=when)
    before = {p.name: p.read_bytes() for p in first.iterdir()}
    second = write_series_bag(make_series(5), tmp_path, "s", when=when)
    third = write_series_bag(series, tmp_path, "s", when=when)
    assert len({first, second, third}) == 3
    assert second.name == first.name + "_2" and third.name == first.name + "_3"
    assert {p.name: p.read_bytes() for p in first.iterdir()} == before
    assert len(read_series_bag(second).frames) == 5


def test_readable_by_rosbags_with_registered_types(tmp_path: Path):
    from rosbags.rosbag2 import Reader

    series = make_series()
    bag = write_series_bag(series, tmp_path, "s")
    store = typestore()
    with Reader(bag) as reader:
        topics = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert topics == {"/contact_series": (SERIES_TYPE, 1), "/contact_frames": (FRAME_TYPE, 11)}
        assert reader.message_count == 12
        frames = []
        for conn, _t_ns, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == "/contact_frames":
                frames.append(msg)
            else:
                assert len(msg.frames) == 11 and msg.mesh.uri == "/data/box.ply"
    assert [f.frame_index for f in frames] == list(range(11))
    np.testing.assert_array_equal(frames[7].patches[1].vertex_indices, np.arange(114, 414))
    assert frames[7].patches[0].boundary_points[0].x == pytest.approx(0.01 + 0.007)


def test_readable_by_the_independent_mcap_reader(tmp_path: Path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    series = make_series()
    bag = write_series_bag(series, tmp_path, "s")
    with open(mcap_file(bag), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
        decoded = [(channel.topic, schema.name, msg) for schema, channel, _, msg in reader.iter_decoded_messages()]
    assert [t for t, _, _ in decoded].count("/contact_frames") == 11
    assert {(t, s) for t, s, _ in decoded} == {("/contact_series", SERIES_TYPE), ("/contact_frames", FRAME_TYPE)}
    frames = [m for t, _, m in decoded if t == "/contact_frames"]
    assert [m.frame_index for m in frames] == list(range(11))
    assert list(frames[10].patches[1].vertex_indices) == list(range(120, 420))
    assert [p.label for p in frames[10].patches] == ["thumb", "index"]


def test_every_recorded_frame_names_its_series(tmp_path: Path):
    series = make_series()
    back = read_series_bag(write_series_bag(series, tmp_path, "example_trial"))
    assert back.series_id == "example_trial"
    assert [f.series_id for _, f in back.frames] == ["example_trial"] * 11


def test_judged_by_mcap_and_rosbag2_rules(tmp_path: Path, monkeypatch):
    """Log-time order across channels in the file, topic_type_hash, the publishers' QoS, ros_distro."""
    monkeypatch.delenv("ROS_DISTRO", raising=False)
    series = make_series()
    # A frame stamped before the series (negative time from start) must still be stored in log-time order.
    series.frames[0].time_from_start.sec, series.frames[0].time_from_start.nanosec = -1, 900_000_000
    bag = write_series_bag(series, tmp_path, "s")
    check_in_log_time_order(mcap_file(bag))
    assert [topic for topic, _ in file_order(mcap_file(bag))][:2] == ["/contact_frames", "/contact_series"]
    meta = check_rosbag2_metadata(bag, expected_distro="jazzy")
    store = typestore()
    assert meta["/contact_frames"]["topic_type_hash"] == store.hash_rihs01(FRAME_TYPE)
    (frames_qos,) = yaml.safe_load(meta["/contact_frames"]["offered_qos_profiles"])
    (series_qos,) = yaml.safe_load(meta["/contact_series"]["offered_qos_profiles"])
    assert (frames_qos["reliability"], frames_qos["durability"], frames_qos["depth"]) == ("reliable", "volatile", 10)
    assert (series_qos["reliability"], series_qos["durability"], series_qos["depth"]) == \
        ("reliable", "transient_local", 1)


def test_bad_bag_dir_and_bad_bags_raise_naming_the_path(tmp_path: Path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("a file where the bag folder should go")
    with pytest.raises(SeriesBagError, match="series_bag_dir .*not_a_dir"):
        write_series_bag(make_series(2), blocker, "s")
    with pytest.raises(SeriesBagError, match="nowhere.*no such bag folder"):
        read_series_bag(tmp_path / "nowhere")
    empty = tmp_path / "empty_bag"
    empty.mkdir()
    (empty / "metadata.yaml").write_text("not: [a bag")
    with pytest.raises(SeriesBagError, match="empty_bag"):
        read_series_bag(empty)
