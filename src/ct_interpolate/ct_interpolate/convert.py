"""Conversions between the ROS-free core dataclasses and ct_interfaces messages, and RViz markers.

Only this module (and the node layer above it) knows about messages; the core stays ROS-free.
Integer arrays go into `uint32[]` fields as `array.array('I')` built from numpy bytes, because
rclpy checks every element of a list or numpy array it is given (see docs/ros-graph-interpolation.md).
"""
from __future__ import annotations

import array
import math
import struct
import threading
import zlib
from collections.abc import Iterable, Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Vector3
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ct_interfaces.msg import ContactFrame as ContactFrameMsg
from ct_interfaces.msg import ContactPatch as ContactPatchMsg
from ct_interfaces.msg import ContactTimeSeries as ContactTimeSeriesMsg
from ct_interfaces.msg import MeshIdentity as MeshIdentityMsg
from ct_interfaces.msg import PatchEvent as PatchEventMsg
from ct_interpolate.core import ContactFrame, ContactPatch, PatchEvent

# Markers use the one label palette of every output (PLY, contact sheets, reports).
from ct_mesh.keyframe import label_color

_NS_PER_S = 1_000_000_000

# Topics shared by the interpolator and ct-replay (relative names: they follow the node's namespace).
FRAMES_TOPIC = "contact_frames"
MARKERS_TOPIC = "contact_markers"
SERIES_TOPIC = "contact_series"
# contact_frames: a reliable stream (best-effort subscribers are compatible too).
FRAMES_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# contact_series and contact_markers: latched, so late joiners get the latest state.
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Marker namespaces: one per kind of drawing, so RViz can toggle them separately.
NS_PATCH = "contact_patch"
NS_TARGET = "contact_target"
NS_BOUNDARY = "patch_boundary"


# ---------------------------------------------------------------------------------------------
# Scalars and small types
# ---------------------------------------------------------------------------------------------

def duration_from_seconds(seconds: float) -> Duration:
    """A builtin_interfaces/Duration for a non-negative time in seconds (nanosecond rounding)."""
    if not math.isfinite(seconds) or seconds < 0.0:
        raise ValueError(f"time {seconds!r} s: expected a finite, non-negative number of seconds")
    ns = int(round(seconds * _NS_PER_S))
    return Duration(sec=ns // _NS_PER_S, nanosec=ns % _NS_PER_S)


def duration_to_seconds(duration: Duration) -> float:
    """Seconds of a builtin_interfaces/Duration."""
    return duration.sec + duration.nanosec * 1e-9


def duration_to_ns(duration: Duration) -> int:
    """Nanoseconds of a builtin_interfaces/Duration."""
    return duration.sec * _NS_PER_S + duration.nanosec


def time_from_ns(ns: int) -> Time:
    """A builtin_interfaces/Time from nanoseconds since the epoch."""
    return Time(sec=ns // _NS_PER_S, nanosec=ns % _NS_PER_S)


def time_to_ns(stamp: Time) -> int:
    """Nanoseconds since the epoch of a builtin_interfaces/Time."""
    return stamp.sec * _NS_PER_S + stamp.nanosec


def uint32_array(values: Iterable[int] | np.ndarray, what: str = "indices") -> array.array:
    """An array.array('I') for a uint32[] field, via one numpy copy (no per-element checks)."""
    arr = np.asarray(values)
    if arr.size == 0:
        return array.array("I")
    if arr.ndim != 1:
        raise ValueError(f"{what}: expected a 1-D index array, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{what}: expected integers, got dtype {arr.dtype}")
    if arr.min() < 0 or arr.max() > np.iinfo(np.uint32).max:
        raise ValueError(f"{what}: values must be in 0..2^32-1, got {arr.min()}..{arr.max()}")
    return array.array("I", np.ascontiguousarray(arr, dtype=np.uint32).tobytes())


def uint32_to_numpy(values: Sequence[int]) -> np.ndarray:
    """An int64 numpy copy of a uint32[] field (array.array or list)."""
    if isinstance(values, array.array) and values.typecode == "I":
        return np.frombuffer(values, dtype=np.uint32).astype(np.int64)
    return np.asarray(values, dtype=np.int64).reshape(-1)


def point_msg(p: Sequence[float]) -> Point:
    """A geometry_msgs/Point from three coordinates (metres)."""
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def points_msg(points: np.ndarray) -> list[Point]:
    """geometry_msgs/Point list of an (N,3) array (metres)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return [Point(x=x, y=y, z=z) for x, y, z in pts.tolist()]


def points_to_numpy(points: Sequence[Point]) -> np.ndarray:
    """(N,3) float64 array of a geometry_msgs/Point list."""
    if len(points) == 0:
        return np.zeros((0, 3))
    return np.array([(p.x, p.y, p.z) for p in points], dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# Core <-> messages
# ---------------------------------------------------------------------------------------------

def mesh_identity_msg(mesh, uri: str | None = None) -> MeshIdentityMsg:
    """MeshIdentity of a ct_mesh ObjectMesh (uri defaults to the mesh's own)."""
    return MeshIdentityMsg(
        uri=str(uri if uri is not None else getattr(mesh, "uri", "")),
        vertex_count=int(len(mesh.vertices)),
        face_count=int(len(mesh.faces)),
        content_hash=str(mesh.content_hash),
    )


def patch_to_msg(patch: ContactPatch) -> ContactPatchMsg:
    """ct_interfaces/ContactPatch of a core ContactPatch."""
    boundary_points = np.asarray(patch.boundary_points, dtype=np.float64).reshape(-1, 3)
    boundary_vertices = np.asarray(patch.boundary_vertices).reshape(-1)
    if len(boundary_points) != len(boundary_vertices):
        raise ValueError(f"patch {patch.label!r}: {len(boundary_points)} boundary points but "
                         f"{len(boundary_vertices)} boundary vertices")
    vertices = np.asarray(patch.vertices).reshape(-1)
    if vertices.size > 1 and np.any(np.diff(vertices) <= 0):
        vertices = np.unique(vertices)  # the message promises ascending, unique indices
    msg = ContactPatchMsg()
    msg.label = str(patch.label)
    msg.root_only = bool(patch.root_only)
    msg.vertex_indices = uint32_array(vertices, f"patch {patch.label!r} vertices")
    msg.boundary_points = points_msg(boundary_points)
    msg.boundary_vertices = uint32_array(boundary_vertices, f"patch {patch.label!r} boundary vertices")
    msg.root_vertex = int(patch.root_vertex)
    msg.root_point = point_msg(patch.root_point)
    msg.centroid = point_msg(patch.centroid)
    n = np.asarray(patch.normal, dtype=np.float64)
    msg.normal = Vector3(x=float(n[0]), y=float(n[1]), z=float(n[2]))
    msg.area = float(patch.area)
    return msg


def patch_from_msg(msg: ContactPatchMsg) -> ContactPatch:
    """Core ContactPatch of a ct_interfaces/ContactPatch."""
    return ContactPatch(
        label=msg.label,
        root_only=bool(msg.root_only),
        vertices=uint32_to_numpy(msg.vertex_indices),
        boundary_points=points_to_numpy(msg.boundary_points),
        boundary_vertices=uint32_to_numpy(msg.boundary_vertices),
        root_vertex=int(msg.root_vertex),
        root_point=np.array([msg.root_point.x, msg.root_point.y, msg.root_point.z]),
        centroid=np.array([msg.centroid.x, msg.centroid.y, msg.centroid.z]),
        normal=np.array([msg.normal.x, msg.normal.y, msg.normal.z]),
        area=float(msg.area),
    )


def frame_to_msg(frame: ContactFrame, *, frame_id: str, mesh_hash: str,
                 stamp: Time | None = None, series_id: str = "") -> ContactFrameMsg:
    """ct_interfaces/ContactFrame of a core ContactFrame, in the object frame `frame_id`."""
    msg = ContactFrameMsg()
    msg.header = Header(frame_id=frame_id, stamp=stamp if stamp is not None else Time())
    msg.series_id = series_id
    msg.frame_index = int(frame.index)
    msg.time_from_start = duration_from_seconds(float(frame.time))
    msg.mesh_hash = mesh_hash
    msg.patches = [patch_to_msg(p) for p in frame.patches]
    return msg


def frame_from_msg(msg: ContactFrameMsg) -> ContactFrame:
    """Core ContactFrame of a ct_interfaces/ContactFrame."""
    return ContactFrame(index=int(msg.frame_index), time=duration_to_seconds(msg.time_from_start),
                        patches=[patch_from_msg(p) for p in msg.patches])


def event_to_msg(event: PatchEvent) -> PatchEventMsg:
    """ct_interfaces/PatchEvent of a core PatchEvent."""
    kinds = {"create": PatchEventMsg.CREATE, "delete": PatchEventMsg.DELETE}
    if event.kind not in kinds:
        raise ValueError(f"patch event for {event.label!r}: kind {event.kind!r} is not 'create' or 'delete'")
    return PatchEventMsg(label=str(event.label), kind=kinds[event.kind], time=float(event.time))


def event_from_msg(msg: PatchEventMsg) -> PatchEvent:
    """Core PatchEvent of a ct_interfaces/PatchEvent; raises ValueError naming a bad kind or time."""
    kinds = {PatchEventMsg.CREATE: "create", PatchEventMsg.DELETE: "delete"}
    if msg.kind not in kinds:
        raise ValueError(f"patch event for {msg.label!r}: kind {msg.kind} is neither CREATE (0) nor DELETE (1)")
    if not msg.label:
        raise ValueError("patch event with an empty label")
    if not math.isfinite(msg.time):
        raise ValueError(f"patch event for {msg.label!r}: time {msg.time} is not finite")
    return PatchEvent(label=msg.label, kind=kinds[msg.kind], time=float(msg.time))


def series_to_msg(interpolation, *, frame_id: str, mesh_uri: str | None = None,
                  stamp: Time | None = None, series_id: str = "") -> ContactTimeSeriesMsg:
    """ct_interfaces/ContactTimeSeries of a core Interpolation: every frame reconstructed once."""
    mesh = interpolation.mesh
    identity = mesh_identity_msg(mesh, mesh_uri)
    stamp = stamp if stamp is not None else Time()
    msg = ContactTimeSeriesMsg()
    msg.header = Header(frame_id=frame_id, stamp=stamp)
    msg.series_id = series_id
    msg.mesh = identity
    msg.frame_rate = float(interpolation.frame_rate)
    msg.keyframe_times = array.array("d", np.asarray(interpolation.keyframe_times, dtype=np.float64).tobytes())
    msg.labels = [str(label) for label in interpolation.labels]
    msg.frames = [frame_to_msg(interpolation.frame(i), frame_id=frame_id, mesh_hash=identity.content_hash,
                               stamp=stamp, series_id=series_id)
                  for i in range(interpolation.frame_count)]
    return msg


def frames_from_series_msg(msg: ContactTimeSeriesMsg) -> list[ContactFrame]:
    """Core ContactFrames of every frame of a ct_interfaces/ContactTimeSeries."""
    return [frame_from_msg(f) for f in msg.frames]


# ---------------------------------------------------------------------------------------------
# RViz markers
# ---------------------------------------------------------------------------------------------

def label_marker_id(label: str) -> int:
    """A stable, non-negative int32 marker id for a label (the same in every frame and process)."""
    return zlib.crc32(label.encode("utf-8")) & 0x7FFFFFFF


def patch_faces(mesh, vertices: np.ndarray) -> np.ndarray:
    """Indices of the mesh faces whose three vertices are all in the patch."""
    mask = np.zeros(len(mesh.vertices), dtype=bool)
    vertices = np.asarray(vertices, dtype=np.int64)
    if vertices.size:
        mask[vertices] = True
    return np.flatnonzero(mask[np.asarray(mesh.faces)].all(axis=1))


def _marker(header: Header, ns: str, marker_id: int, kind: int, rgb, alpha: float) -> Marker:
    m = Marker()
    m.header = header
    m.ns = ns
    m.id = marker_id
    m.type = kind
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 1.0
    m.color = ColorRGBA(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(alpha))
    return m


def _marker_parts(frame: ContactFrame, mesh, frame_id: str, stamp: Time | None, patch_alpha: float,
                  target_diameter: float, boundary_width: float) -> list[tuple[Marker, np.ndarray | None]]:
    """The markers of frame_markers, each with its points as an (N,3) array (not yet set)."""
    header = Header(frame_id=frame_id, stamp=stamp if stamp is not None else Time())
    clear = Marker()
    clear.header = header
    clear.action = Marker.DELETEALL
    parts: list[tuple[Marker, np.ndarray | None]] = [(clear, None)]
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    for patch in frame.patches:
        rgb = label_color(patch.label)
        mid = label_marker_id(patch.label)
        face_ids = patch_faces(mesh, patch.vertices) if not patch.root_only else np.zeros(0, dtype=np.int64)
        if face_ids.size:
            tri = _marker(header, NS_PATCH, mid, Marker.TRIANGLE_LIST, rgb, patch_alpha)
            tri.text = patch.label
            parts.append((tri, verts[faces[face_ids]].reshape(-1, 3)))
        target = _marker(header, NS_TARGET, mid, Marker.SPHERE, rgb, 1.0)
        target.text = patch.label
        target.pose.position = point_msg(patch.centroid)
        target.scale.x = target.scale.y = target.scale.z = float(target_diameter)
        parts.append((target, None))
        boundary = np.asarray(patch.boundary_points, dtype=np.float64).reshape(-1, 3)
        if len(boundary) >= 2:
            line = _marker(header, NS_BOUNDARY, mid, Marker.LINE_STRIP, rgb, 1.0)
            line.text = patch.label
            line.scale.x = float(boundary_width)
            line.scale.y = line.scale.z = 0.0
            parts.append((line, np.vstack([boundary, boundary[:1]])))  # close the cycle
    return parts


def frame_markers(frame: ContactFrame, mesh, *, frame_id: str, stamp: Time | None = None,
                  patch_alpha: float = 0.85, target_diameter: float = 0.004,
                  boundary_width: float = 0.0008) -> MarkerArray:
    """MarkerArray drawing a frame's patches in the object frame.

    A DELETEALL first (patches that vanished disappear), then per patch: a TRIANGLE_LIST of the mesh
    faces inside it, a SPHERE at its centroid (the contact target) and a closed LINE_STRIP along its
    boundary. Sizes in metres; colours are stable per label.
    """
    parts = _marker_parts(frame, mesh, frame_id, stamp, patch_alpha, target_diameter, boundary_width)
    for marker, points in parts:
        if points is not None:
            marker.points = points_msg(points)
    return MarkerArray(markers=[m for m, _ in parts])


_ONE = struct.pack("<I", 1)


def frame_markers_cdr(frame: ContactFrame, mesh, *, frame_id: str, stamp: Time | None = None,
                      patch_alpha: float = 0.85, target_diameter: float = 0.004,
                      boundary_width: float = 0.0008) -> bytes:
    """The serialised (CDR) MarkerArray of frame_markers, byte-identical to rclpy's serialize_message.

    rclpy serialises a Point[] by reading every Point object (microseconds each, holding the GIL:
    ~50 ms and a stalled frame stream for a 40k-vertex mesh). Here each points sequence is serialised
    with one placeholder point, and the real points are spliced in as one float64 block: every
    sequence grows by a multiple of 8 bytes, so the alignment of everything after it is unchanged.
    """
    parts = _marker_parts(frame, mesh, frame_id, stamp, patch_alpha, target_diameter, boundary_width)
    splices = []
    for k, (marker, points) in enumerate(parts):
        if points is not None and len(points):
            # A placeholder no real coordinate can equal: huge magnitudes, distinct per marker.
            placeholder = np.array([1.2345e300 + k * 1e287, -9.8765e299, 7.777e298 + k * 1e285])
            marker.points = [Point(x=float(placeholder[0]), y=float(placeholder[1]), z=float(placeholder[2]))]
            splices.append((placeholder.astype("<f8").tobytes(), np.ascontiguousarray(points, dtype="<f8")))
    raw = serialize_message(MarkerArray(markers=[m for m, _ in parts]))
    if raw[:2] != b"\x00\x01":  # not little-endian CDR (a big-endian host): take the slow, sure way
        for (marker, points), _ in zip([p for p in parts if p[1] is not None and len(p[1])], splices):
            marker.points = points_msg(points)
        return serialize_message(MarkerArray(markers=[m for m, _ in parts]))
    out: list[bytes] = []
    pos = 0
    for needle, points in splices:
        at = raw.find(needle, pos)
        # The sequence length (uint32) precedes the first point, maybe with 4 bytes of padding.
        if at >= 4 and raw[at - 4:at] == _ONE:
            count_at, pad = at - 4, b""
        elif at >= 8 and raw[at - 8:at - 4] == _ONE:
            count_at, pad = at - 8, raw[at - 4:at]
        else:
            raise RuntimeError("marker serialisation layout not recognised")  # a CDR we do not know
        out += [raw[pos:count_at], struct.pack("<I", len(points)), pad, points.tobytes()]
        pos = at + len(needle)
    out.append(raw[pos:])
    return b"".join(out)


class MarkerWorker:
    """Builds and publishes the MarkerArray of the latest submitted frame on its own thread.

    Markers are built with frame_markers_cdr (a few ms even on a 40k-vertex mesh) but never on the
    stream's thread: frames submitted while a build runs replace each other (only the newest is
    drawn), and nothing is built while nobody subscribes (the newest frame is drawn as soon as
    someone does; the topic is latched).
    """

    def __init__(self, publisher, clock, logger=None, **marker_options) -> None:
        self._pub = publisher
        self._clock = clock
        self._logger = logger
        self._options = marker_options
        self._cv = threading.Condition()
        self._latest = None  # (frame message, mesh, frame_id) not yet drawn
        self._stopping = False
        self.published = 0
        self.replaced = 0
        self._thread = threading.Thread(target=self._run, name="contact_markers", daemon=True)
        self._thread.start()

    def submit(self, frame_msg, mesh, frame_id: str) -> None:
        """Ask for the markers of `frame_msg` (a ct_interfaces ContactFrame) on `mesh`."""
        with self._cv:
            if self._latest is not None:
                self.replaced += 1
            self._latest = (frame_msg, mesh, frame_id)
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._stopping and (self._latest is None or self._pub.get_subscription_count() == 0):
                    self._cv.wait(timeout=0.5)  # re-check for a subscriber now and then
                if self._stopping:
                    return
                (frame_msg, mesh, frame_id), self._latest = self._latest, None
            try:
                markers = frame_markers_cdr(frame_from_msg(frame_msg), mesh, frame_id=frame_id,
                                            stamp=self._clock.now().to_msg(), **self._options)
                self._pub.publish(markers)  # already serialised: rclpy publishes the bytes as they are
                self.published += 1
            except Exception as e:  # shutting down, or a frame that does not fit the mesh: keep going
                if self._logger is not None and not self._stopping:
                    self._logger.error(f"contact_markers of frame {frame_msg.frame_index} failed: {e}")

    def stop(self) -> None:
        """End the thread (waits for a build in progress)."""
        with self._cv:
            self._stopping = True
            self._cv.notify()
        self._thread.join(timeout=10.0)
