"""Bags judged by other people's readers: the independent `mcap` reader for the order of messages
in the file and the channel metadata, rosbag2 Jazzy's rules (rosbag2_storage_mcap/src/mcap_storage.cpp,
rosbag2_storage/src/rosbag2_storage/qos.cpp) for what the metadata holds. Shared by the scan bag and
series bag tests."""
from __future__ import annotations

from pathlib import Path

import yaml

# The policy words rmw_qos_*_policy_to_str gives, which rosbag2 Jazzy (version 9) records.
QOS_WORDS = {"history": {"system_default", "keep_last", "keep_all", "unknown"},
             "reliability": {"system_default", "reliable", "best_effort", "unknown", "best_available"},
             "durability": {"system_default", "transient_local", "volatile", "unknown", "best_available"},
             "liveliness": {"system_default", "automatic", "manual_by_topic", "unknown", "best_available"}}


def file_order(mcap_path: Path) -> list[tuple[str, int]]:
    """(topic, log time) of every message in the order the file stores them (mcap's stream reader)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics: dict[int, str] = {}
    out = []
    with open(mcap_path, "rb") as fh:
        for record in StreamReader(fh, skip_magic=False).records:
            if isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Message):
                out.append((topics[record.channel_id], record.log_time))
    return out


def channel_metadata(mcap_path: Path) -> dict[str, dict[str, str]]:
    """topic -> the metadata map of its MCAP channel (from the summary, as rosbag2 reads it)."""
    from mcap.reader import make_reader

    with open(mcap_path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    return {c.topic: dict(c.metadata) for c in summary.channels.values()}


def check_rosbag2_qos_text(text: str) -> list[dict]:
    """The offered_qos_profiles YAML as rosbag2 Jazzy's decoder expects it; returns the profiles."""
    profiles = yaml.safe_load(text)
    assert isinstance(profiles, list), text
    for p in profiles:
        for key, words in QOS_WORDS.items():
            assert p[key] in words, (key, p)
        for key in ("deadline", "lifespan", "liveliness_lease_duration"):
            assert set(p[key]) == {"sec", "nsec"} and p[key]["nsec"] < 1_000_000_000, p
        assert isinstance(p["depth"], int) and isinstance(p["avoid_ros_namespace_conventions"], bool)
    return profiles


def check_in_log_time_order(mcap_path: Path) -> None:
    """Log times never decrease in file order, across channels (mcap doctor --strict-message-order)."""
    order = file_order(mcap_path)
    assert order, "no messages"
    late = [(i, a, b) for i, (a, b) in enumerate(zip(order, order[1:])) if b[1] < a[1]]
    assert not late, f"{len(late)} messages stored before an older one, first: {late[0]}"


def check_rosbag2_metadata(bag: Path, expected_distro: str = "jazzy") -> dict[str, dict[str, str]]:
    """metadata.yaml and MCAP channel metadata as rosbag2 Jazzy writes them; returns channel metadata."""
    from mcap.reader import make_reader

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["ros_distro"] == expected_distro
    mcap_path = bag / info["relative_file_paths"][0]
    with open(mcap_path, "rb") as fh:
        records = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert yaml.safe_load(records["rosbag2"]["serialized_metadata"])["ros_distro"] == expected_distro
    meta = channel_metadata(mcap_path)
    for entry in info["topics_with_message_count"]:
        topic = entry["topic_metadata"]
        channel = meta[topic["name"]]
        assert channel["topic_type_hash"].startswith("RIHS01_") and len(channel["topic_type_hash"]) == 71
        assert channel["topic_type_hash"] == topic["type_description_hash"]
        assert check_rosbag2_qos_text(channel["offered_qos_profiles"]) == topic["offered_qos_profiles"]
    return meta
