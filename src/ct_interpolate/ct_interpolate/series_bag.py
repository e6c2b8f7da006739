"""Contact series bags: a prepared ContactTimeSeries as a ROS 2 bag (MCAP, zstd chunks), and back.

Layout of a series bag folder `<bag_dir>/<series_id>_<UTC YYYYmmddTHHMMSS>` (a `_2`, `_3`... suffix
if that exists; nothing is ever overwritten):
  metadata.yaml, <folder>.mcap
  /contact_series  ct_interfaces/msg/ContactTimeSeries  once, at the series stamp (transient_local)
  /contact_frames  ct_interfaces/msg/ContactFrame       every frame, logged at series stamp +
                                                        time_from_start (header.stamp the same),
                                                        series_id set; in log-time order
  custom_data: series_id, frame_count, frame_rate, mesh_uri, mesh_hash

Written with rosbags (no rosbag2 needed) from rclpy-serialized bytes; the ct_interfaces types are
registered in the rosbags typestore from their .msg files so the bag carries full message
definitions and RIHS01 hashes, which makes it readable by rosbags, `ros2 bag`, Foxglove and the
independent `mcap` + `mcap_ros2` readers. Channel metadata (offered QoS = the interpolator's
publishers' QoS, topic_type_hash) and ros_distro are as rosbag2 Jazzy writes them
(ct_ros.rosbag2_format).
"""
from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import yaml
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader, StoragePlugin
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from std_msgs.msg import Header

from ct_interfaces.msg import ContactFrame as ContactFrameMsg
from ct_interfaces.msg import ContactTimeSeries as ContactTimeSeriesMsg
from ct_interpolate import convert
from ct_interpolate.convert import duration_to_ns, time_from_ns, time_to_ns
from ct_ros.resources import typestore
from ct_ros.rosbag2_format import Rosbag2Writer, qos_profile

# Bags record absolute names: the node's relative topics as resolved in the root namespace.
FRAMES_TOPIC = "/" + convert.FRAMES_TOPIC
SERIES_TOPIC = "/" + convert.SERIES_TOPIC
FRAME_TYPE = "ct_interfaces/msg/ContactFrame"
SERIES_TYPE = "ct_interfaces/msg/ContactTimeSeries"
INTERFACE_PACKAGE = "ct_interfaces"


class SeriesBagError(ValueError):
    """A series bag could not be read or written; the message names the bag."""


def safe_name(text: str) -> str:
    """`text` made safe as part of a folder name (anything but letters, digits, . _ - becomes _)."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", text).strip("._") or "series"


def _new_writer(bag_dir: Path, series_id: str, when: datetime) -> Rosbag2Writer:
    base = f"{safe_name(series_id)}_{when.strftime('%Y%m%dT%H%M%S')}"
    for n in range(1, 1000):
        path = bag_dir / (base if n == 1 else f"{base}_{n}")
        if path.exists():
            continue
        writer = Rosbag2Writer(path, version=Rosbag2Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)  # MCAP zstd chunks
        try:
            writer.open()
        except Exception:
            if path.exists():  # another writer took the name between our check and open: next one
                continue
            raise
        return writer
    raise SeriesBagError(f"no free bag name for {base!r} in {bag_dir}")


def write_series_bag(series: ContactTimeSeriesMsg, bag_dir: str | os.PathLike, series_id: str,
                     when: datetime | None = None) -> Path:
    """Record a ContactTimeSeries as a new MCAP bag folder under `bag_dir`; returns its path.

    The frames are logged at the series stamp (now if zero) plus their time from start, in log-time
    order, each carrying `series_id`.
    """
    bag_dir = Path(bag_dir).expanduser()
    try:
        bag_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SeriesBagError(f"series_bag_dir {str(bag_dir)!r}: cannot create it ({e})") from e
    when = when or datetime.now(UTC)
    start_ns = time_to_ns(series.header.stamp) or time.time_ns()
    store = typestore()
    try:
        writer = _new_writer(bag_dir, series_id, when)
    except SeriesBagError:
        raise
    except Exception as e:
        raise SeriesBagError(f"series_bag_dir {str(bag_dir)!r}: cannot create a bag there ({e})") from e
    try:
        for key, value in (("series_id", series_id), ("frame_count", str(len(series.frames))),
                           ("frame_rate", repr(series.frame_rate)), ("mesh_uri", series.mesh.uri),
                           ("mesh_hash", series.mesh.content_hash)):
            writer.set_custom_data(key, value)
        # The QoS the interpolator (and ct-replay) offer on these topics.
        series_conn = writer.add_connection(SERIES_TOPIC, SERIES_TYPE, typestore=store,
                                            offered_qos_profiles=[qos_profile(convert.LATCHED_QOS)])
        frames_conn = writer.add_connection(FRAMES_TOPIC, FRAME_TYPE, typestore=store,
                                            offered_qos_profiles=[qos_profile(convert.FRAMES_QOS)])
        records = [(start_ns, 0, series_conn, serialize_message(series))]
        for n, frame in enumerate(series.frames, start=1):
            t_ns = start_ns + duration_to_ns(frame.time_from_start)
            stamped = ContactFrameMsg(header=Header(frame_id=frame.header.frame_id, stamp=time_from_ns(t_ns)),
                                      series_id=series_id, frame_index=frame.frame_index,
                                      time_from_start=frame.time_from_start, mesh_hash=frame.mesh_hash,
                                      patches=frame.patches)
            records.append((t_ns, n, frames_conn, serialize_message(stamped)))
        # MCAP readers expect log-time order across channels; a frame stamped before the series
        # message (negative time_from_start) must not come after it in the file.
        for t_ns, _, conn, data in sorted(records, key=lambda r: r[:2]):
            writer.write(conn, t_ns, data)
        writer.close()
    except Exception as e:
        writer.abort()
        raise SeriesBagError(f"series bag {writer.path}: writing failed ({e})") from e
    return writer.path


@dataclass
class SeriesBag:
    """A series bag read back: the series message and every frame with its log time (ns)."""

    path: Path
    series_id: str
    series: ContactTimeSeriesMsg
    frames: list[tuple[int, ContactFrameMsg]] = field(default_factory=list)

    @property
    def start_ns(self) -> int:
        """Log time of the series message (the frames' time origin)."""
        return time_to_ns(self.series.header.stamp)


def _custom_data(path: Path) -> dict[str, str]:
    """custom_data of a bag's metadata.yaml ({} if absent)."""
    try:
        info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except (OSError, KeyError, TypeError, yaml.YAMLError) as e:
        raise SeriesBagError(f"series bag {str(path)!r}: unreadable metadata.yaml ({e})") from e
    custom = info.get("custom_data") or {}
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


def read_series_bag(path: str | os.PathLike) -> SeriesBag:
    """Read a series bag folder (or its .mcap file's folder); raises SeriesBagError naming it."""
    path = Path(path).expanduser()
    if path.is_file():
        path = path.parent
    if not (path / "metadata.yaml").is_file():
        raise SeriesBagError(f"series bag {str(path)!r}: no such bag folder (metadata.yaml missing)")
    series_id = _custom_data(path).get("series_id", path.name)
    series: ContactTimeSeriesMsg | None = None
    frames: list[tuple[int, ContactFrameMsg]] = []
    try:
        with Reader(path) as reader:
            wanted = [c for c in reader.connections
                      if c.topic.lstrip("/") in (convert.SERIES_TOPIC, convert.FRAMES_TOPIC)]
            for conn, t_ns, raw in reader.messages(connections=wanted):
                if conn.topic.lstrip("/") == convert.SERIES_TOPIC:
                    series = deserialize_message(bytes(raw), ContactTimeSeriesMsg)
                else:
                    frames.append((t_ns, deserialize_message(bytes(raw), ContactFrameMsg)))
    except SeriesBagError:
        raise
    except Exception as e:
        raise SeriesBagError(f"series bag {str(path)!r}: cannot read it ({e})") from e
    if series is None:
        raise SeriesBagError(f"series bag {str(path)!r}: no {SERIES_TOPIC} message")
    frames.sort(key=lambda item: item[0])
    return SeriesBag(path=path, series_id=series_id, series=series, frames=frames)
