"""Scan bags: a ROS-free recorder and reader for the ROS 2 bags the Scan action writes.

A scan bag is a rosbag2 folder (version 9, MCAP storage, zstd MCAP chunk compression, metadata.yaml)
holding the camera topics, the turntable's joint states and one `ct_interfaces/msg/ScanView` per
completed view (docs/scan-bag.md). Writing takes already-serialised CDR bytes (rclpy subscriptions
with `raw=True`), so nothing is deserialised on the hot path; a dedicated thread writes them from a
bounded queue. Reading decodes with the rosbags typestore, so it needs no ROS installation.
"""
from __future__ import annotations

import functools
import heapq
import json
import os
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import yaml
from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2.errors import WriterError
from rosbags.serde import SerdeError
from rosbags.typesys.store import Typestore

from ct_capture.bag_metadata import ViewTiming
from ct_capture.camera import DEPTH_SCALE_M, Intrinsics
from ct_capture.images import color_from_image, depth_from_image, intrinsics_from_camera_info
from ct_capture.topics import (
    COLOR_INFO_TOPIC,
    COLOR_TOPIC,
    DEPTH_INFO_TOPIC,
    DEPTH_TOPIC,
    JOINT_STATES_TOPIC,
    TURNTABLE_JOINT,
    VIEWS_TOPIC,
)
from ct_ros.resources import typestore
from ct_ros.rosbag2_format import Rosbag2Writer

if sys.version_info >= (3, 14):
    from compression import zstd
else:
    from backports import zstd

# The bag's message types (its topic names are ct_capture.topics).
IMAGE_TYPE = "sensor_msgs/msg/Image"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
POINTS_TYPE = "sensor_msgs/msg/PointCloud2"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
SCAN_VIEW_TYPE = "ct_interfaces/msg/ScanView"

# zstd level 1: measured (ct-bench-capture) about 3-4x faster than the default level 3 on sim-rig
# frames for 6 % more size; the recorder must sustain ~140 MB/s on one (shared) core.
DEFAULT_COMPRESSION_LEVEL = 1
# At level 1 a smaller hash table and longer minimum match compress those frames about a third
# faster for 1 % more size (measured); the chunks stay plain zstd frames every reader decodes.
LEVEL1_TUNING: dict[int, int] = {zstd.CompressionParameter.hash_log: 10, zstd.CompressionParameter.min_match: 6}
# Backlog (fraction of the queue bound) above which chunks are stored uncompressed until it falls
# below the low mark: MCAP allows per-chunk compression, and keeping every delivered frame matters
# more than bag size when the CPU is short.
BACKLOG_HIGH, BACKLOG_LOW = 0.25, 0.05
# About two seconds of 1280x720 colour + depth at 30 fps: absorbs disk hiccups without unbounded memory.
DEFAULT_QUEUE_BYTES = 320 * 2**20
# Messages reach write() out of log-time order across topics: a colour frame is written (at its
# receive time) only once its depth partner has arrived, after newer joint states. The writer thread
# holds messages this long (in log time, behind the newest one queued) and writes them sorted, so the
# MCAP is in log-time order across channels (`mcap doctor --strict-message-order`).
DEFAULT_REORDER_WINDOW_NS = 500_000_000
# Status written into metadata.yaml custom_data so a reader can tell a complete scan from an interrupted one.
STATUS_KEY = "ct.status"
MESSAGE_KEY = "ct.message"


class ScanBagError(RuntimeError):
    """A scan bag cannot be written or read; the message names the folder and the problem."""


# ---------------------------------------------------------------------------------------------
# Types
# ---------------------------------------------------------------------------------------------

def cdr_header_stamp(data: bytes | memoryview) -> int:
    """The header stamp (ns) of a CDR-serialised message that starts with std_msgs/Header."""
    # CDR: 4-byte encapsulation (byte 1: 1 little endian), then Header.stamp int32 sec, uint32 nanosec.
    if len(data) < 12:
        raise ScanBagError(f"CDR message of {len(data)} bytes is too short to hold a header")
    sec, nanosec = struct.unpack_from("<iI" if data[1] else ">iI", data, 4)
    return sec * 1_000_000_000 + nanosec


def _identity(data: bytes) -> bytes:
    return data


def decode_cdr(store: Typestore, raw: bytes | memoryview, msgtype: str) -> Any:
    """Deserialise CDR bytes with a rosbags typestore, accepting the trailing padding rclpy writes.

    The result is an instance of the class rosbags generates from `msgtype`'s definition at run time,
    so no static type names it (rosbags itself says `object`); callers read the interface's fields.
    """
    try:
        return store.deserialize_cdr(raw, msgtype)
    except SerdeError as exc:
        # Fast CDR (rclpy) pads some messages (e.g. JointState) to 8 bytes, one more word than rosbags'
        # size check allows; the fields themselves decode the same.
        if "size mismatch" not in str(exc) or len(raw) < 4 or bytes(raw[:1]) != b"\x00":
            raise
        msgdef = store.get_msgdef(msgtype)
        func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
        message, pos = func(memoryview(raw)[4:], 0, msgdef.cls, store)
        if pos + 4 + 8 <= len(raw):
            raise
        return message


# ---------------------------------------------------------------------------------------------
# Writer
# ---------------------------------------------------------------------------------------------

@dataclass
class RecorderStats:
    """What the recorder did: messages offered (delivered), written and dropped, bytes and times."""

    delivered: int = 0
    written: int = 0
    dropped: int = 0
    bytes_delivered: int = 0
    bytes_written: int = 0
    write_seconds: float = 0.0  # time the writer thread spent inside rosbags (serialise, compress, disk)
    wall_seconds: float = 0.0  # from open to close
    peak_queue_bytes: int = 0
    written_uncompressed: int = 0  # messages stored in uncompressed chunks while the queue was deep
    retimed: int = 0  # messages later than the reorder window: logged at the last written log time instead
    per_topic: dict[str, list[int]] = field(default_factory=dict)  # topic -> [delivered, written, dropped]

    @property
    def write_throughput_mb_s(self) -> float:
        """Raw (uncompressed) megabytes per second the writer thread can absorb while busy."""
        return self.bytes_written / 1e6 / self.write_seconds if self.write_seconds > 0 else 0.0


class ScanBagWriter:
    """A new rosbag2 folder (MCAP, zstd chunks) written from raw CDR bytes by a background thread.

    `write()` never blocks: it queues the message or, when the bounded queue is full, drops it and
    counts the drop. The writer thread writes in log-time order across topics (a message later than
    `reorder_window_ns` is logged at the last written time, counted in `stats.retimed`). A topic's
    `offered_qos_profiles` come from `offered_qos(topic)` (the publishers' QoS), called when its
    first message is written. `close()` (also on leaving the `with` block, whatever the reason)
    writes every queued message, the MCAP summary and metadata.yaml, so what was delivered is
    readable; the chunk holding a ScanView goes to disk at once, so a killed scanner leaves every
    completed view recoverable (`ct-bag-recover`).
    """

    def __init__(self, folder: str | os.PathLike, *, compression_level: int = DEFAULT_COMPRESSION_LEVEL,
                 queue_bytes: int = DEFAULT_QUEUE_BYTES, adaptive: bool = True,
                 reorder_window_ns: int = DEFAULT_REORDER_WINDOW_NS,
                 offered_qos: Callable[[str], Sequence[Qos]] | None = None) -> None:
        self.folder = Path(folder)
        self.compression_level = int(compression_level)
        self.queue_bytes = int(queue_bytes)
        self.adaptive = adaptive
        if reorder_window_ns < 0:
            raise ScanBagError(f"reorder_window_ns {reorder_window_ns}: must not be negative")
        self.reorder_window_ns = int(reorder_window_ns)
        self._offered_qos = offered_qos
        self._held: list = []  # heap of (log time, sequence, topic, msgtype, data) the writer thread holds
        self._held_bytes = 0
        self._sequence = 0
        self._newest_ns = 0
        self._last_written_ns = 0
        # (compression name, compressor) of the storage while compressing
        self._zstd: tuple[str, Callable[[bytes], bytes]] | None = None
        self._raw = False
        self.stats = RecorderStats()
        self._bag: Rosbag2Writer | None = None
        self._typestore = typestore()
        self._connections: dict[tuple[str, str], Connection] = {}
        self._queue: deque = deque()
        self._queued_bytes = 0
        self._cond = threading.Condition()
        self._closing = False
        self._closed = False
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._opened_at = 0.0

    # -- lifecycle ------------------------------------------------------------------------------
    def open(self) -> ScanBagWriter:
        """Create the bag folder (refusing an existing one) and start the writer thread."""
        if self.folder.exists():
            raise ScanBagError(f"bag folder {self.folder} exists already: a scan bag is never overwritten")
        parent = self.folder.parent
        if not parent.exists():
            try:
                parent.mkdir(parents=True)
            except OSError as exc:
                raise ScanBagError(f"cannot create output folder {parent}: {exc.strerror or exc}") from exc
        if not os.access(parent, os.W_OK | os.X_OK):
            raise ScanBagError(f"output folder {parent} is not writable: cannot create the bag {self.folder.name}")
        bag = Rosbag2Writer(self.folder, version=9, storage_plugin=StoragePlugin.MCAP)
        # STORAGE mode = MCAP's own chunk compression (readable by Foxglove and the mcap tools), not
        # rosbag2 file/message compression.
        bag.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            bag.open()
        except (WriterError, OSError) as exc:
            raise ScanBagError(f"cannot create bag folder {self.folder}: {exc}") from exc
        storage = bag.mcap_storage
        if storage.compression:  # rosbags uses zstd's default level; choose ours (see above)
            options: dict[int, int] = {zstd.CompressionParameter.compression_level: self.compression_level}
            if self.compression_level == 1:
                options.update(LEVEL1_TUNING)
            storage.compressor = functools.partial(zstd.compress, options=options)
            self._zstd = (storage.compression, storage.compressor)
        self._bag = bag
        self._opened_at = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=f"bag-writer:{self.folder.name}", daemon=True)
        self._thread.start()
        return self

    def __enter__(self) -> ScanBagWriter:
        return self.open() if self._bag is None else self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is not None and self._bag is not None and STATUS_KEY not in self._custom():
            self.set_status("interrupted", f"{type(exc).__name__}: {exc}")
        self.close()

    @property
    def is_open(self) -> bool:
        """True between open() and close()."""
        return self._bag is not None and not self._closed

    def set_custom_data(self, key: str, value: str) -> None:
        """A key/value pair for metadata.yaml's custom_data (written at close)."""
        if self._bag is None:
            raise ScanBagError(f"bag {self.folder} is not open")
        self._bag.set_custom_data(key, str(value))

    def set_status(self, status: str, message: str = "") -> None:
        """Record how the scan ended (complete / cancelled / aborted / interrupted) in metadata.yaml."""
        self.set_custom_data(STATUS_KEY, status)
        self.set_custom_data(MESSAGE_KEY, message)

    def _custom(self) -> dict[str, str]:
        return self._bag.custom_data if self._bag is not None else {}

    # -- hot path -------------------------------------------------------------------------------
    def write(self, topic: str, msgtype: str, timestamp_ns: int, data: bytes | memoryview) -> bool:
        """Queue one serialised message; False if not queued (dropped: queue full or writer failed; or closed)."""
        size = len(data)
        with self._cond:
            if self._closing or self._bag is None:
                return False  # not recording (yet / any more): not part of the bag, not a drop
            counts = self.stats.per_topic.setdefault(topic, [0, 0, 0])
            self.stats.delivered += 1
            self.stats.bytes_delivered += size
            counts[0] += 1
            if self._error is not None or self._queued_bytes + size > self.queue_bytes:
                self.stats.dropped += 1
                counts[2] += 1
                return False
            self._queue.append((topic, msgtype, int(timestamp_ns), data))
            self._queued_bytes += size
            self.stats.peak_queue_bytes = max(self.stats.peak_queue_bytes, self._queued_bytes)
            self._cond.notify()
        return True

    def _open_bag(self) -> Rosbag2Writer:
        """The bag being written (the writer thread runs only while it is open)."""
        if self._bag is None:
            raise ScanBagError(f"bag {self.folder} is not open")
        return self._bag

    def _connection(self, topic: str, msgtype: str) -> Connection:
        key = (topic, msgtype)
        conn = self._connections.get(key)
        if conn is None:
            try:
                qos = list(self._offered_qos(topic)) if self._offered_qos is not None else []
            except Exception:  # a failed graph query must not cost the recording: record no profile
                qos = []
            conn = self._open_bag().add_connection(topic, msgtype, typestore=self._typestore, offered_qos_profiles=qos)
            self._connections[key] = conn
        return conn

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait()
                if self._queue:
                    topic, msgtype, stamp, data = self._queue.popleft()
                    # waiting behind this one, not counting what the reorder window holds
                    backlog = (self._queued_bytes - self._held_bytes - len(data)) / self.queue_bytes
                    self._held_bytes += len(data)
                elif not self._held:
                    return  # closing and drained
                else:
                    data = None
            if data is not None:
                heapq.heappush(self._held, (stamp, self._sequence, topic, msgtype, data))
                self._sequence += 1
                self._newest_ns = max(self._newest_ns, stamp)
            # closing: everything held goes out; else what the window no longer needs to hold
            horizon = None if data is None else self._newest_ns - self.reorder_window_ns
            while self._held and (horizon is None or self._held[0][0] <= horizon):
                stamp, _, topic, msgtype, held = heapq.heappop(self._held)
                self._write_one(topic, msgtype, stamp, held, backlog if data is not None else 0.0)

    def _write_one(self, topic: str, msgtype: str, stamp: int, data: bytes | memoryview, backlog: float) -> None:
        """Write one message in log-time order (writer thread only), then account for it."""
        retimed = stamp < self._last_written_ns
        stamp = max(stamp, self._last_written_ns)
        if self.adaptive and self._zstd is not None:
            if not self._raw and backlog > BACKLOG_HIGH:
                self._set_raw(True)
            elif self._raw and backlog < BACKLOG_LOW:
                self._set_raw(False)
        t0 = time.perf_counter()
        try:
            if self._error is None:
                bag = self._open_bag()
                bag.write(self._connection(topic, msgtype), stamp, data)
                self._last_written_ns = stamp
                if topic == VIEWS_TOPIC:  # a completed view: on disk now, not when the chunk fills
                    bag.mcap_storage.flush_chunk()
        except BaseException as exc:  # disk full, unknown type...: stop writing, report at close
            self._error = exc
        busy = time.perf_counter() - t0
        with self._cond:
            self._queued_bytes -= len(data)
            self._held_bytes -= len(data)
            counts = self.stats.per_topic[topic]
            if self._error is None:
                self.stats.retimed += retimed
                self.stats.written += 1
                self.stats.written_uncompressed += self._raw
                self.stats.bytes_written += len(data)
                self.stats.write_seconds += busy
                counts[1] += 1
            else:
                self.stats.dropped += 1
                counts[2] += 1

    def _set_raw(self, raw: bool) -> None:
        """Store the following chunks uncompressed (raw) or zstd-compressed again (writer thread only)."""
        if self._zstd is None:
            raise ScanBagError(f"bag {self.folder}: chunks are not compressed, nothing to switch")
        storage = self._open_bag().mcap_storage
        # rosbags' MCAP writer reads these two attributes for every chunk it closes.
        storage.compression, storage.compressor = ("", _identity) if raw else self._zstd
        self._raw = raw

    def pending_bytes(self) -> int:
        """Bytes queued and not yet written."""
        with self._cond:
            return self._queued_bytes

    def close(self) -> RecorderStats:
        """Write everything queued, then the MCAP summary and metadata.yaml; idempotent."""
        if self._closed or self._bag is None:
            return self.stats
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join()
        self._closed = True
        self.stats.wall_seconds = time.monotonic() - self._opened_at
        if self._error is not None and STATUS_KEY not in self._custom():
            self.set_status("failed", f"writing stopped: {self._error}")
        try:
            self._bag.close()
        except Exception as exc:
            raise ScanBagError(f"closing bag {self.folder} failed: {exc}") from exc
        if self._error is not None:
            raise ScanBagError(f"writing bag {self.folder} failed after {self.stats.written} messages: "
                               f"{self._error}") from self._error
        return self.stats


# ---------------------------------------------------------------------------------------------
# Reader
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ScanViewRecord:
    """One `ScanView` from the bag; angles in radians, stamp in nanoseconds."""

    stamp_ns: int
    trial_id: str
    keyframe_name: str
    view_index: int
    view_count: int
    target_angle: float
    angle: float
    settled: bool
    frames_recorded: int


@dataclass
class ScanFrame:
    """A colour + aligned depth pair; `view_index` is None for frames of a view that did not complete."""

    stamp_ns: int
    view_index: int | None
    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) uint16 millimetres aligned to colour, 0 = no depth
    intrinsics: Intrinsics | None  # colour camera (depth is aligned to it)
    depth_intrinsics: Intrinsics | None
    color_frame_id: str = ""

    @property
    def depth_m(self) -> np.ndarray:
        """Depth in metres (float32, 0 where unknown)."""
        scale = self.intrinsics.depth_scale if self.intrinsics is not None else DEPTH_SCALE_M
        return self.depth.astype(np.float32) * np.float32(scale)


@dataclass
class JointStateSeries:
    """The turntable's recorded joint states (joint 'turntable'): stamps ns, radians, rad/s."""

    stamps_ns: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray

    def position_at(self, stamp_ns: int) -> float:
        """Turntable angle (radians) linearly interpolated at a stamp."""
        if len(self.stamps_ns) == 0:
            raise ScanBagError("the bag holds no turntable joint states")
        return float(np.interp(stamp_ns, self.stamps_ns, self.positions))


class ScanBagReader:
    """Read a scan bag without ROS: views, colour + depth frames with intrinsics, joint states."""

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ScanBagError(f"no scan bag folder {self.folder}")
        meta = self.folder / "metadata.yaml"
        if not meta.is_file():
            raise ScanBagError(f"{self.folder} has no metadata.yaml: not a closed rosbag2 bag (if its scanner "
                               f"was killed, `ct-bag-recover {self.folder}` rebuilds it beside it)")
        with meta.open() as fh:
            self.metadata = (yaml.safe_load(fh) or {}).get("rosbag2_bagfile_information", {})
        self.typestore = typestore()
        try:
            self._reader = Reader(self.folder)
            self._reader.open()
        except Exception as exc:
            raise ScanBagError(f"cannot open scan bag {self.folder}: {exc}") from exc

    def __enter__(self) -> ScanBagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the bag's files."""
        self._reader.close()

    # -- metadata -------------------------------------------------------------------------------
    @property
    def custom_data(self) -> dict[str, str]:
        """metadata.yaml custom_data (includes ct.status and ct.message)."""
        return dict(self.metadata.get("custom_data") or {})

    @property
    def status(self) -> str:
        """How the scan ended: complete, cancelled, aborted, interrupted, failed ('' if unknown)."""
        return self.custom_data.get(STATUS_KEY, "")

    def view_timings(self) -> list[ViewTiming]:
        """Seconds each view spent rotating, settling and capturing (recorded by the scanner)."""
        try:
            rows = json.loads(self.custom_data.get("ct.view_timings", "[]"))
        except json.JSONDecodeError as exc:
            raise ScanBagError(f"{self.folder}: ct.view_timings in metadata.yaml is not JSON: {exc}") from exc
        return [ViewTiming(int(r["view"]), float(r["rotate"]), float(r["settle"]), float(r["capture"])) for r in rows]

    @property
    def storage_identifier(self) -> str:
        """rosbag2 storage plugin name (mcap)."""
        return str(self.metadata.get("storage_identifier", ""))

    def topics(self) -> dict[str, tuple[str, int]]:
        """topic -> (type, message count)."""
        return {c.topic: (c.msgtype, c.msgcount) for c in self._reader.connections}

    def _messages(self, *topics: str) -> Iterator[tuple[Connection, int, bytes]]:
        conns = [c for c in self._reader.connections if c.topic in topics]
        # rosbags reads every connection when given none: a topic absent from the bag yields nothing.
        return self._reader.messages(connections=conns) if conns else iter(())

    def _conns(self, *topics: str) -> list[Connection]:
        return [c for c in self._reader.connections if c.topic in topics]

    def _decode(self, conn: Connection, raw: bytes | memoryview) -> Any:
        return decode_cdr(self.typestore, raw, conn.msgtype)

    # -- content --------------------------------------------------------------------------------
    def views(self) -> list[ScanViewRecord]:
        """The ScanView records, in recording order."""
        out = []
        for conn, _, raw in self._messages(VIEWS_TOPIC):
            m = self._decode(conn, raw)
            out.append(ScanViewRecord(
                stamp_ns=m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, trial_id=m.trial_id,
                keyframe_name=m.keyframe_name, view_index=int(m.view_index), view_count=int(m.view_count),
                target_angle=float(m.target_angle), angle=float(m.angle), settled=bool(m.settled),
                frames_recorded=int(m.frames_recorded)))
        return out

    def camera_info(self, topic: str = COLOR_INFO_TOPIC) -> Intrinsics:
        """The first CameraInfo on `topic` as intrinsics."""
        for conn, _, raw in self._messages(topic):
            return intrinsics_from_camera_info(self._decode(conn, raw))
        raise ScanBagError(f"scan bag {self.folder} has no {topic}")

    def joint_states(self) -> JointStateSeries:
        """The turntable joint's position and velocity over the scan."""
        stamps, pos, vel = [], [], []
        for conn, _, raw in self._messages(JOINT_STATES_TOPIC):
            m = self._decode(conn, raw)
            names = list(m.name)
            i = names.index(TURNTABLE_JOINT) if TURNTABLE_JOINT in names else 0
            if len(m.position) <= i:
                continue
            stamps.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
            pos.append(float(m.position[i]))
            vel.append(float(m.velocity[i]) if len(m.velocity) > i else 0.0)
        order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
        return JointStateSeries(np.asarray(stamps, dtype=np.int64)[order], np.asarray(pos)[order],
                                np.asarray(vel)[order])

    def frame_count(self) -> int:
        """Colour images in the bag (each written with its depth)."""
        return sum(c.msgcount for c in self._conns(COLOR_TOPIC))

    def frames(self, view_index: int | None = None, pair_tolerance_ns: int = 1_000_000) -> Iterator[ScanFrame]:
        """Colour + depth pairs in stamp order (lazily decoded); only one view's if `view_index` is given."""
        views = sorted(self.views(), key=lambda v: v.stamp_ns)
        claimed = [0] * len(views)
        starts = [v.stamp_ns for v in views]
        # CameraInfo is small: load it all, then give each frame the latest one recorded before it.
        infos: dict[str, tuple[list[int], list[Intrinsics]]] = {}
        for conn, ts, raw in self._messages(COLOR_INFO_TOPIC, DEPTH_INFO_TOPIC):
            times, values = infos.setdefault(conn.topic, ([], []))
            times.append(ts)
            values.append(intrinsics_from_camera_info(self._decode(conn, raw)))

        def info_at(topic: str, ts: int) -> Intrinsics | None:
            if topic not in infos:
                return None
            times, values = infos[topic]
            return values[max(0, int(np.searchsorted(times, ts, side="right")) - 1)]

        colors: dict[int, tuple] = {}
        depths: dict[int, tuple] = {}

        def assign(stamp: int) -> int | None:
            k = int(np.searchsorted(starts, stamp, side="right")) - 1
            if k >= 0 and claimed[k] < views[k].frames_recorded:
                claimed[k] += 1
                return views[k].view_index
            return None

        for conn, ts, raw in self._messages(COLOR_TOPIC, DEPTH_TOPIC):
            stamp = cdr_header_stamp(raw)
            is_color = conn.topic == COLOR_TOPIC
            mine, other = (colors, depths) if is_color else (depths, colors)
            match = next((s for s in other if abs(s - stamp) <= pair_tolerance_ns), None)
            if match is None:
                mine[stamp] = (conn, ts, raw)
                continue
            partner = other.pop(match)
            pair = ((conn, ts, raw), partner) if is_color else (partner, (conn, ts, raw))
            (c_conn, c_ts, c_raw), (d_conn, _, d_raw) = pair
            c_stamp = stamp if is_color else match
            view = assign(c_stamp)
            if view_index is not None and view != view_index:
                continue
            color_msg = self._decode(c_conn, c_raw)
            yield ScanFrame(stamp_ns=c_stamp, view_index=view, color=color_from_image(color_msg),
                            depth=depth_from_image(self._decode(d_conn, d_raw)),
                            intrinsics=info_at(COLOR_INFO_TOPIC, c_ts),
                            depth_intrinsics=info_at(DEPTH_INFO_TOPIC, c_ts),
                            color_frame_id=str(color_msg.header.frame_id))


def describe(folder: str | os.PathLike) -> str:
    """A human-readable summary of a scan bag: status, topics, views, intrinsics, timings."""
    import math

    with ScanBagReader(folder) as bag:
        custom = bag.custom_data
        lines = [f"scan bag {bag.folder}", f"  status: {bag.status or 'unknown'}: {custom.get(MESSAGE_KEY, '')}",
                 f"  storage: {bag.storage_identifier}, {bag.metadata.get('message_count', 0)} messages", "  topics:"]
        for topic, (kind, count) in sorted(bag.topics().items()):
            lines.append(f"    {topic:45s} {kind:32s} {count:6d}")
        timings = {t.view_index: t for t in bag.view_timings()}
        views = bag.views()
        lines.append(f"  views: {len(views)}")
        for v in views:
            t = timings.get(v.view_index)
            times = f"  rotate {t.rotate:.2f} s, settle {t.settle:.2f} s, capture {t.capture:.2f} s" if t else ""
            lines.append(f"    {v.view_index:3d}  target {math.degrees(v.target_angle):7.2f} deg  measured "
                         f"{math.degrees(v.angle):7.2f} deg  {'settled' if v.settled else 'NOT settled'}  "
                         f"{v.frames_recorded} pairs{times}")
        if bag.topics().get(COLOR_INFO_TOPIC, ("", 0))[1]:
            i = bag.camera_info()
            lines.append(f"  colour camera: {i.width}x{i.height} fx={i.fx:.1f} fy={i.fy:.1f} cx={i.cx:.1f} "
                         f"cy={i.cy:.1f} {i.distortion_model}")
        lines.append(f"  frame pairs: {bag.frame_count()}, rig time {custom.get('ct.rig_time', '?')} s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """`python -m ct_capture.bag FOLDER...`: print each scan bag's summary (no ROS needed)."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m ct_capture.bag", description=describe.__doc__)
    parser.add_argument("folders", nargs="+", type=Path, help="scan bag folders")
    args = parser.parse_args(argv)
    code = 0
    for folder in args.folders:
        try:
            print(describe(folder))
        except ScanBagError as exc:
            print(f"error: {exc}", file=sys.stderr)
            code = 1
    return code


if __name__ == "__main__":
    sys.exit(main())
