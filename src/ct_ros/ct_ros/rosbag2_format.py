"""What rosbag2 Jazzy writes that rosbags leaves out: one Writer for every bag the suite records.

rosbags 0.11.9 writes MCAP channels with only `offered_qos_profiles` in their metadata, and
`ros_distro: rosbags` in metadata.yaml and in the MCAP's `rosbag2` metadata record. rosbag2 Jazzy
(rosbag2_storage_mcap/src/mcap_storage.cpp, `create_topic`) writes two channel metadata keys,
`offered_qos_profiles` (the YAML list of the publishers' QoS, the same text as in metadata.yaml)
and `topic_type_hash` (the type's RIHS01 hash), and the running ROS distribution. `Rosbag2Writer`
does the same; `qos_profile` turns an rclpy QoS profile (e.g. from `get_publishers_info_by_topic`)
into the rosbags `Qos` those lists hold. ROS-free: nothing here imports rclpy.
"""
from __future__ import annotations

import os
from enum import Enum
from importlib import metadata as importlib_metadata
from io import BytesIO
from pathlib import Path
from typing import Protocol, TypeVar

import yaml
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import Channel, McapWriter, write_channel, write_string

# Channel metadata keys exactly as rosbag2 Jazzy's MCAP storage plugin writes them.
QOS_KEY = "offered_qos_profiles"
TYPE_HASH_KEY = "topic_type_hash"
# The PyPI/ROS wheels are named ros-<distro>-rclpy; a sourced ROS 2 install sets ROS_DISTRO.
_RCLPY_WHEEL_PREFIX, _RCLPY_WHEEL_SUFFIX = "ros-", "-rclpy"
_Policy = TypeVar("_Policy", bound=Enum)


class Duration(Protocol):
    """What qos_profile reads of an rclpy Duration (this module stays free of rclpy)."""

    @property
    def nanoseconds(self) -> int: ...


class QoSProfileLike(Protocol):
    """The fields of an rclpy QoSProfile that rosbag2 records; policies are read by their enum name."""

    @property
    def history(self) -> object: ...
    @property
    def depth(self) -> int: ...
    @property
    def reliability(self) -> object: ...
    @property
    def durability(self) -> object: ...
    @property
    def deadline(self) -> Duration: ...
    @property
    def lifespan(self) -> Duration: ...
    @property
    def liveliness(self) -> object: ...
    @property
    def liveliness_lease_duration(self) -> Duration: ...
    @property
    def avoid_ros_namespace_conventions(self) -> bool: ...


def ros_distro() -> str:
    """The running ROS 2 distribution: $ROS_DISTRO, else that of the installed rclpy wheel ('' if none)."""
    env = os.environ.get("ROS_DISTRO", "").strip()
    if env:
        return env
    for dist in importlib_metadata.distributions():
        name = (dist.metadata["Name"] or "").lower().replace("_", "-")
        if name.startswith(_RCLPY_WHEEL_PREFIX) and name.endswith(_RCLPY_WHEEL_SUFFIX):
            distro = name[len(_RCLPY_WHEEL_PREFIX):-len(_RCLPY_WHEEL_SUFFIX)]
            if distro and "-" not in distro:
                return distro
    return ""  # what rosbag2 records when ROS_DISTRO is unset


def _qos_time(duration: Duration) -> QosTime:
    ns = int(duration.nanoseconds)
    return QosTime(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _policy(enum: type[_Policy], value: object) -> _Policy:
    name = getattr(value, "name", str(value)).upper()
    return enum.__members__.get(name, enum["UNKNOWN"])


def qos_profile(profile: QoSProfileLike) -> Qos:
    """An rclpy QoSProfile as the rosbags Qos rosbag2 records (durations as sec/nsec, infinite kept)."""
    return Qos(history=_policy(QosHistory, profile.history), depth=int(profile.depth),
               reliability=_policy(QosReliability, profile.reliability),
               durability=_policy(QosDurability, profile.durability),
               deadline=_qos_time(profile.deadline), lifespan=_qos_time(profile.lifespan),
               liveliness=_policy(QosLiveliness, profile.liveliness),
               liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def _with_distro(text: str) -> str:
    """metadata YAML text with ros_distro set to the running distribution."""
    info = yaml.safe_load(text)
    inner = info.get("rosbag2_bagfile_information", info)
    inner["ros_distro"] = ros_distro()
    return yaml.safe_dump(info, sort_keys=False, default_flow_style=False).strip()


class _Rosbag2McapWriter(McapWriter):
    """rosbags' MCAP writer with rosbag2 Jazzy's channel metadata and ros_distro."""

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        """Add a channel whose metadata holds offered_qos_profiles and topic_type_hash."""
        if not isinstance(connection.ext, ConnectionExtRosbag2):  # rosbags' rosbag2 Writer makes only these
            raise TypeError(f"connection {connection.topic!r} is not a rosbag2 connection")
        meta = BytesIO()
        for key, value in ((QOS_KEY, offered_qos_profiles), (TYPE_HASH_KEY, connection.digest)):
            write_string(meta, key)
            write_string(meta, value)
        self.channels.append(Channel(connection.id, connection.msgtype, connection.topic,
                                     connection.ext.serialization_format, meta.getvalue()))
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    def close(self, version: int, metadata: str) -> None:
        """Write the summary with the `rosbag2` metadata record naming the running distribution."""
        super().close(version, _with_distro(metadata))

    def flush_chunk(self) -> None:
        """Write the pending chunk (if any) to disk now, so a killed writer loses nothing before it."""
        if self.chunk.bio.tell():
            self.close_chunk()
        self.bio.flush()


class Rosbag2Writer(Writer):
    """A rosbags Writer whose bags carry what rosbag2 Jazzy writes (see the module docstring)."""

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _Rosbag2McapWriter}

    @property
    def mcap_storage(self) -> _Rosbag2McapWriter:
        """The open MCAP storage (chunk compression, flush_chunk); an error if not open or not MCAP."""
        if not isinstance(self.storage, _Rosbag2McapWriter):
            raise TypeError(f"bag {self.path}: not open with the MCAP storage plugin")
        return self.storage

    def close(self) -> None:
        """Close the storage and write metadata.yaml with the running ros_distro."""
        super().close()
        meta = Path(self.metapath)
        tmp = meta.with_suffix(".yaml.tmp")
        tmp.write_text(_with_distro(meta.read_text()) + "\n", "utf8")
        tmp.replace(meta)
