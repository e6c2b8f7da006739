"""Core dataclasses <-> ct_interfaces messages, and the RViz MarkerArray of a frame."""
from __future__ import annotations

import array
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker, MarkerArray

from ct_interfaces.msg import PatchEvent as PatchEventMsg
from ct_interpolate import convert
from ct_interpolate.core import ContactFrame, ContactPatch, PatchEvent
from ct_mesh.mesh import ObjectMesh


def octahedron() -> ObjectMesh:
    """A closed, outward-oriented octahedron of radius 1 cm (6 vertices, 8 faces)."""
    r = 0.01
    v = np.array([[r, 0, 0], [-r, 0, 0], [0, r, 0], [0, -r, 0], [0, 0, r], [0, 0, -r]], dtype=float)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return ObjectMesh(v, f, uri="/tmp/octahedron.ply")


def top_patch(mesh: ObjectMesh, label: str = "thumb") -> ContactPatch:
    """The four faces around the top vertex (4) as a patch: vertices 0..4, boundary 0-2-1-3."""
    cycle = np.array([0, 2, 1, 3])
    return ContactPatch(
        label=label, root_only=False, vertices=np.array([0, 1, 2, 3, 4]),
        boundary_points=mesh.vertices[cycle], boundary_vertices=cycle, root_vertex=4,
        root_point=mesh.vertices[4].copy(), centroid=np.array([0.0, 0.0, 0.0033]),
        normal=np.array([0.0, 0.0, 1.0]), area=2.0e-4)


def root_only_patch(mesh: ObjectMesh, label: str = "palm") -> ContactPatch:
    """A patch being created: only its root PR at vertex 5."""
    return ContactPatch(
        label=label, root_only=True, vertices=np.array([5]), boundary_points=np.zeros((0, 3)),
        boundary_vertices=np.zeros(0, dtype=np.int64), root_vertex=5, root_point=mesh.vertices[5].copy(),
        centroid=mesh.vertices[5].copy(), normal=np.array([0.0, 0.0, -1.0]), area=0.0)


def assert_patch_equal(a: ContactPatch, b: ContactPatch) -> None:
    assert a.label == b.label and a.root_only == b.root_only and a.root_vertex == b.root_vertex
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.boundary_vertices, b.boundary_vertices)
    np.testing.assert_array_equal(np.asarray(a.boundary_points).reshape(-1, 3), b.boundary_points)
    for field in ("root_point", "centroid", "normal"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert a.area == b.area


def test_patch_round_trip_is_exact_and_uses_uint32_arrays():
    mesh = octahedron()
    for patch in (top_patch(mesh), root_only_patch(mesh)):
        msg = convert.patch_to_msg(patch)
        # The fast path: array.array('I'), not a list rclpy would check element by element.
        assert isinstance(msg.vertex_indices, array.array) and msg.vertex_indices.typecode == "I"
        assert isinstance(msg.boundary_vertices, array.array)
        assert list(msg.vertex_indices) == patch.vertices.tolist()
        assert len(msg.boundary_points) == len(patch.boundary_vertices)
        back = convert.patch_from_msg(msg)
        assert back.vertices.dtype == np.int64
        assert_patch_equal(back, patch)


def test_patch_vertices_come_out_ascending_and_unique():
    mesh = octahedron()
    patch = top_patch(mesh)
    patch.vertices = np.array([4, 2, 0, 3, 1, 2])
    msg = convert.patch_to_msg(patch)
    assert list(msg.vertex_indices) == [0, 1, 2, 3, 4]


def test_large_patch_index_arrays_survive():
    n = 200_000
    idx = np.arange(0, 2 * n, 2, dtype=np.int64)
    patch = ContactPatch("palm", False, idx, np.zeros((3, 3)), np.array([0, 2, 4]), 0, np.zeros(3),
                         np.zeros(3), np.array([0, 0, 1.0]), 1.0)
    back = convert.patch_from_msg(convert.patch_to_msg(patch))
    np.testing.assert_array_equal(back.vertices, idx)


def test_bad_patch_arrays_raise_naming_the_patch():
    mesh = octahedron()
    patch = top_patch(mesh, "index")
    patch.vertices = np.array([-1, 0, 1])
    with pytest.raises(ValueError, match="'index'.*0..2\\^32-1"):
        convert.patch_to_msg(patch)
    patch = top_patch(mesh, "middle")
    patch.boundary_vertices = np.array([0, 2])
    with pytest.raises(ValueError, match="'middle': 4 boundary points but 2 boundary vertices"):
        convert.patch_to_msg(patch)


def test_frame_round_trip_with_header_and_time():
    mesh = octahedron()
    frame = ContactFrame(index=7, time=0.7, patches=[top_patch(mesh), root_only_patch(mesh)])
    msg = convert.frame_to_msg(frame, frame_id="object", mesh_hash=mesh.content_hash)
    assert msg.header.frame_id == "object"
    assert msg.frame_index == 7
    assert (msg.time_from_start.sec, msg.time_from_start.nanosec) == (0, 700_000_000)
    assert msg.mesh_hash == mesh.content_hash
    back = convert.frame_from_msg(msg)
    assert back.index == 7 and back.time == pytest.approx(0.7, abs=1e-9)
    assert [p.label for p in back.patches] == ["thumb", "palm"]
    assert_patch_equal(back.patches[0], frame.patches[0])


@pytest.mark.parametrize("seconds,sec,nanosec", [(0.0, 0, 0), (1.25, 1, 250_000_000), (2.9999999999, 3, 0),
                                                  (12.1, 12, 100_000_000)])
def test_durations(seconds, sec, nanosec):
    d = convert.duration_from_seconds(seconds)
    assert (d.sec, d.nanosec) == (sec, nanosec)
    assert convert.duration_to_seconds(d) == pytest.approx(seconds, abs=1e-9)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_bad_durations_raise(bad):
    with pytest.raises(ValueError, match="non-negative"):
        convert.duration_from_seconds(bad)


def test_events_both_ways_and_bad_kind():
    for kind, code in (("create", PatchEventMsg.CREATE), ("delete", PatchEventMsg.DELETE)):
        msg = convert.event_to_msg(PatchEvent("palm", kind, 1.5))
        assert (msg.label, msg.kind, msg.time) == ("palm", code, 1.5)
        back = convert.event_from_msg(msg)
        assert (back.label, back.kind, back.time) == ("palm", kind, 1.5)
    with pytest.raises(ValueError, match="'palm': kind 7 is neither CREATE"):
        convert.event_from_msg(PatchEventMsg(label="palm", kind=7, time=1.0))
    with pytest.raises(ValueError, match="empty label"):
        convert.event_from_msg(PatchEventMsg(label="", kind=0, time=1.0))
    with pytest.raises(ValueError, match="'ring': kind 'grow'"):
        convert.event_to_msg(PatchEvent("ring", "grow", 1.0))


def test_mesh_identity():
    mesh = octahedron()
    ident = convert.mesh_identity_msg(mesh)
    assert (ident.uri, ident.vertex_count, ident.face_count) == ("/tmp/octahedron.ply", 6, 8)
    assert ident.content_hash == mesh.content_hash and ident.content_hash.startswith("sha256:")
    assert convert.mesh_identity_msg(mesh, uri="/elsewhere.ply").uri == "/elsewhere.ply"


class _TwoFrameInterpolation:
    """Just the Interpolation attributes series_to_msg reads: two frames on the octahedron."""

    def __init__(self, mesh: ObjectMesh) -> None:
        self.mesh = mesh
        self.frame_rate = 10.0
        self.frame_count = 2
        self.keyframe_times = np.array([0.0, 0.1])
        self.labels = ["palm", "thumb"]
        self._frames = [ContactFrame(0, 0.0, [top_patch(mesh)]),
                        ContactFrame(1, 0.1, [top_patch(mesh), root_only_patch(mesh)])]

    def frame(self, i: int) -> ContactFrame:
        return self._frames[i]


def test_series_to_msg():
    mesh = octahedron()
    series = convert.series_to_msg(_TwoFrameInterpolation(mesh), frame_id="box", mesh_uri="/data/box.ply")
    assert series.header.frame_id == "box"
    assert series.mesh.uri == "/data/box.ply" and series.mesh.content_hash == mesh.content_hash
    assert series.frame_rate == 10.0 and list(series.keyframe_times) == [0.0, 0.1]
    assert list(series.labels) == ["palm", "thumb"]
    assert [f.frame_index for f in series.frames] == [0, 1]
    assert all(f.header.frame_id == "box" and f.mesh_hash == mesh.content_hash for f in series.frames)
    frames = convert.frames_from_series_msg(series)
    assert [len(f.patches) for f in frames] == [1, 2]


def test_patch_faces_are_those_with_three_vertices_in_the_patch():
    mesh = octahedron()
    np.testing.assert_array_equal(convert.patch_faces(mesh, np.array([0, 1, 2, 3, 4])), [0, 1, 2, 3])
    np.testing.assert_array_equal(convert.patch_faces(mesh, np.array([0, 2, 4])), [0])
    assert convert.patch_faces(mesh, np.array([0, 1])).size == 0


def test_markers_of_a_frame():
    mesh = octahedron()
    frame = ContactFrame(3, 0.3, [top_patch(mesh, "thumb"), root_only_patch(mesh, "palm")])
    markers = convert.frame_markers(frame, mesh, frame_id="object").markers
    assert markers[0].action == Marker.DELETEALL
    by_kind = {}
    for m in markers[1:]:
        assert m.header.frame_id == "object" and m.action == Marker.ADD
        by_kind.setdefault((m.ns, m.text), m)
    tri = by_kind[(convert.NS_PATCH, "thumb")]
    assert tri.type == Marker.TRIANGLE_LIST and len(tri.points) == 4 * 3
    got = convert.points_to_numpy(tri.points).reshape(-1, 3, 3)
    np.testing.assert_array_equal(got, mesh.vertices[mesh.faces[:4]])
    target = by_kind[(convert.NS_TARGET, "thumb")]
    assert target.type == Marker.SPHERE
    assert (target.pose.position.x, target.pose.position.y, target.pose.position.z) == (0.0, 0.0, 0.0033)
    line = by_kind[(convert.NS_BOUNDARY, "thumb")]
    assert line.type == Marker.LINE_STRIP and len(line.points) == 5
    assert line.points[0] == line.points[-1]  # closed cycle
    # The root-only palm is only its target sphere: no empty triangle list, no boundary.
    assert (convert.NS_PATCH, "palm") not in by_kind and (convert.NS_BOUNDARY, "palm") not in by_kind
    assert by_kind[(convert.NS_TARGET, "palm")].type == Marker.SPHERE
    # Colour and id are per label: the same across markers of a patch, different between labels.
    def rgb(m):
        return (m.color.r, m.color.g, m.color.b)

    assert rgb(tri) == rgb(target) == rgb(line) and tri.id == target.id == line.id
    assert rgb(tri) != rgb(by_kind[(convert.NS_TARGET, "palm")])
    assert tri.id != by_kind[(convert.NS_TARGET, "palm")].id


def test_spliced_marker_bytes_decode_to_the_same_markers():
    from ct_mesh.objects import make_object

    mesh = make_object("sphere", edge_length=0.004)
    rng = np.random.default_rng(1)
    frames = [ContactFrame(0, 0.0, []),
              ContactFrame(1, 0.1, [root_only_patch(octahedron())]),
              ContactFrame(2, 0.2, [top_patch(octahedron())])]
    patches = []
    for k, label in enumerate(["thumb", "index", "a user label with spaces", "palm"]):
        centre = mesh.vertices[rng.integers(len(mesh.vertices))]
        inside = np.flatnonzero(np.linalg.norm(mesh.vertices - centre, axis=1) < 0.006 + 0.002 * k)
        ring = inside[:5 + k]  # boundary lengths 5..8: odd and even counts of points
        patches.append(ContactPatch(label, False, inside, mesh.vertices[ring], ring, int(inside[0]),
                                    mesh.vertices[inside[0]], centre, np.array([0, 0, 1.0]), 1e-4))
    frames.append(ContactFrame(3, 0.3, patches))
    frames.append(ContactFrame(4, 0.4, patches[1:2] + [root_only_patch(octahedron(), "pinky")]))
    points = 0
    for frame in frames:
        m = octahedron() if frame.index in (1, 2) else mesh
        stamp = Time(sec=17, nanosec=5)
        for frame_id in ("o", "object", "box_frame"):  # string lengths shift the alignment
            expected = deserialize_message(
                serialize_message(convert.frame_markers(frame, m, frame_id=frame_id, stamp=stamp)), MarkerArray)
            got = deserialize_message(convert.frame_markers_cdr(frame, m, frame_id=frame_id, stamp=stamp),
                                      MarkerArray)
            assert got == expected, (frame.index, frame_id)
            points += sum(len(mk.points) for mk in got.markers)
    assert points > 1000  # the splice was exercised on real triangle lists


def test_label_ids_are_stable():
    assert convert.label_marker_id("left_knuckle") == convert.label_marker_id("left_knuckle")
    assert 0 <= convert.label_marker_id("x") < 2**31


class _FakePublisher:
    def __init__(self) -> None:
        self.subscribers = 0
        self.sent: list = []

    def get_subscription_count(self) -> int:
        return self.subscribers

    def publish(self, msg) -> None:
        time.sleep(0.02)  # a slow transport: later submissions pile up behind this one
        assert isinstance(msg, bytes)  # pre-serialised by frame_markers_cdr
        self.sent.append(deserialize_message(msg, MarkerArray))


class _FakeClock:
    def now(self):
        class _Now:
            @staticmethod
            def to_msg():
                return Time(sec=5, nanosec=0)
        return _Now()


def _wait(predicate, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_marker_worker_draws_only_the_newest_frame_and_only_for_subscribers():
    mesh = octahedron()
    pub = _FakePublisher()
    worker = convert.MarkerWorker(pub, _FakeClock())
    try:
        frames = [convert.frame_to_msg(ContactFrame(i, i * 0.1, [top_patch(mesh, f"label{i}")]), frame_id="object",
                                       mesh_hash="") for i in range(30)]
        worker.submit(frames[0], mesh, "object")
        time.sleep(0.7)  # longer than the worker's re-check period
        assert pub.sent == []  # nobody listens: nothing built
        pub.subscribers = 1
        _wait(lambda: len(pub.sent) == 1)  # the subscriber gets the newest frame without a new submit
        assert pub.sent[0].markers[1].text == "label0"
        for f in frames[1:]:
            worker.submit(f, mesh, "object")
        _wait(lambda: pub.sent[-1].markers[1].text == "label29")
        assert len(pub.sent) < 30 and worker.replaced > 0  # frames that came during a build were skipped
        assert pub.sent[-1].markers[1].header.stamp == Time(sec=5, nanosec=0)
    finally:
        worker.stop()
    assert not worker._thread.is_alive()
