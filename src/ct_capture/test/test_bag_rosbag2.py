"""Scan bags judged by other people's readers: log-time order in the file (the independent `mcap`
reader), channel metadata and ros_distro as rosbag2 Jazzy writes them (its mcap_storage.cpp)."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import yaml

from ct_ros.resources import typestore

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "test"))
from bag_judges import check_in_log_time_order, check_rosbag2_metadata, file_order  # noqa: E402
from test_bag import joint_state, make_messages, scan_view  # noqa: E402

from ct_capture import bag as scanbag  # noqa: E402
from ct_capture.bag import ScanBagReader, ScanBagWriter  # noqa: E402
from ct_capture.topics import COLOR_TOPIC, DEPTH_TOPIC, JOINT_STATES_TOPIC, VIEWS_TOPIC  # noqa: E402
from ct_ros.rosbag2_format import qos_profile, ros_distro  # noqa: E402


def test_out_of_order_writes_are_stored_in_log_time_order(tmp_path: Path) -> None:
    """As the scan node does: a colour pair is written at its receive time after newer joint states."""
    from rclpy.serialization import serialize_message

    t = 1_700_000_000_000_000_000
    folder = tmp_path / "bag"
    with ScanBagWriter(folder) as writer:
        for k in range(3):
            c, d, *_ = make_messages(t, seed=k)
            for j in range(3):  # joint states received while the depth partner was still on its way
                js = t + (j + 1) * 10_000_000
                writer.write(JOINT_STATES_TOPIC, scanbag.JOINT_STATE_TYPE, js, serialize_message(joint_state(js, 0.1)))
            writer.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, t, serialize_message(c))
            writer.write(DEPTH_TOPIC, scanbag.IMAGE_TYPE, t, serialize_message(d))
            writer.write(VIEWS_TOPIC, scanbag.SCAN_VIEW_TYPE, t + 40_000_000,
                         serialize_message(scan_view(t, k, 3, 2 * math.pi * k / 3, 1)))
            t += 100_000_000
        writer.set_status("complete", "test")
    assert writer.stats.retimed == 0 and writer.stats.written == 18
    check_in_log_time_order(next(folder.glob("*.mcap")))
    with ScanBagReader(folder) as reader:
        assert [f.view_index for f in reader.frames()] == [0, 1, 2]


def test_message_later_than_the_window_keeps_the_order_and_is_counted(tmp_path: Path) -> None:
    folder = tmp_path / "bag"
    with ScanBagWriter(folder, reorder_window_ns=1_000) as writer:
        for t in (10_000, 20_000, 30_000, 5_000):  # the last one 25 us late, window 1 us
            writer.write(JOINT_STATES_TOPIC, scanbag.JOINT_STATE_TYPE, t, bytes(16))
    assert writer.stats.retimed == 1 and writer.stats.written == 4
    # 30 us is still held when the late one comes: that one is logged at the last written time, 20 us.
    assert [t for _, t in file_order(next(folder.glob("*.mcap")))] == [10_000, 20_000, 20_000, 30_000]


def test_channel_metadata_and_ros_distro_as_rosbag2_jazzy_writes_them(tmp_path: Path, monkeypatch) -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message

    monkeypatch.delenv("ROS_DISTRO", raising=False)
    profile = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    folder = tmp_path / "bag"
    with ScanBagWriter(folder, offered_qos=lambda topic: [qos_profile(profile)] if topic == COLOR_TOPIC else []) as w:
        c, d, *_ = make_messages(1_000, seed=0)
        w.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, 1_000, serialize_message(c))
        w.write(DEPTH_TOPIC, scanbag.IMAGE_TYPE, 1_000, serialize_message(d))
    meta = check_rosbag2_metadata(folder, expected_distro="jazzy")  # the installed ros-jazzy-rclpy wheel
    assert meta[COLOR_TOPIC]["topic_type_hash"] == typestore().hash_rihs01(scanbag.IMAGE_TYPE)
    (color_qos,) = yaml.safe_load(meta[COLOR_TOPIC]["offered_qos_profiles"])
    assert color_qos == {"history": "keep_last", "depth": 5, "reliability": "best_effort",
                         "durability": "transient_local", "deadline": {"sec": 0, "nsec": 0},
                         "lifespan": {"sec": 0, "nsec": 0}, "liveliness": "system_default",
                         "liveliness_lease_duration": {"sec": 0, "nsec": 0},
                         "avoid_ros_namespace_conventions": False}
    assert yaml.safe_load(meta[DEPTH_TOPIC]["offered_qos_profiles"]) == []


def test_ros_distro_follows_the_environment(monkeypatch) -> None:
    monkeypatch.setenv("ROS_DISTRO", "rolling")
    assert ros_distro() == "rolling"
    monkeypatch.delenv("ROS_DISTRO")
    assert ros_distro() == "jazzy"  # from the ros-jazzy-rclpy wheel in requirements.txt


def test_infinite_durations_are_recorded_as_rmw_writes_them() -> None:
    """Discovered endpoints report 'infinite' (2^63 - 1 ns): rosbag2 records sec 9223372036, nsec 854775807."""
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile

    profile = QoSProfile(depth=1)
    profile.deadline = Duration(nanoseconds=2**63 - 1)
    q = qos_profile(profile)
    assert (q.deadline.sec, q.deadline.nsec) == (9223372036, 854775807)


@pytest.mark.ros
@pytest.mark.slow
def test_sim_rig_scan_bag_is_judged_clean(tmp_path, processes, ros, monkeypatch) -> None:
    """A real scan on the simulated rig: log-time order, type hashes, the publishers' QoS, ros_distro.

    At the D415's 1280x720 a depth image arrives milliseconds after its colour image, long enough for
    joint states to come in between: before the fix such a scan (4 x 3) stored 6 messages before older
    ones (mcap doctor: 15 errors); at 128x72 none.
    """
    from scan_helpers import ScanClient
    from test_scan_rig import start_rig

    monkeypatch.delenv("ROS_DISTRO", raising=False)
    # capture_timeout as ct-bench-capture gives it: the sim camera's first 1280x720 frame at a new angle is slow here
    start_rig(processes, tmp_path, ["-p", "sim:=true"], size=(1280, 720), scan_args=("-p", "capture_timeout:=30.0"))
    client = ScanClient(ros)
    client.wait_ready()
    r = client.run(timeout=240, trial_id="t1", keyframe_name="initial", view_count=4, frames_per_view=3).result
    assert r.success, r.message
    bag = Path(r.bag_path)
    check_in_log_time_order(next(bag.glob("*.mcap")))
    meta = check_rosbag2_metadata(bag)
    for topic, channel in meta.items():
        profiles = yaml.safe_load(channel["offered_qos_profiles"])
        if topic == VIEWS_TOPIC:
            assert profiles == []  # written by the recorder itself: nobody publishes it
        else:
            assert len(profiles) == 1 and profiles[0]["reliability"] == "reliable", (topic, profiles)
