"""The interpolator node across processes: services, the ContactFrame stream, markers, bad input."""
from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import Marker, MarkerArray

from ct_interfaces.msg import ContactFrame, ContactTimeSeries, PatchEvent
from ct_interfaces.srv import GetContactFrame, Interpolate
from ct_interpolate.series_bag import read_series_bag
from ct_mesh.keyframe import Keyframe, save_keyframe
from ct_mesh.mesh import save_mesh
from ct_mesh.objects import make_object

pytestmark = pytest.mark.ros

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
CONFIG = Path(__file__).resolve().parents[3] / "launch" / "config" / "interpolate.yaml"


class Case:
    """A coarse sphere (361 vertices) with a thumb disk that moves, plus broken inputs."""

    def __init__(self, root: Path) -> None:
        root.mkdir(parents=True, exist_ok=True)
        self.root = root
        mesh = make_object("sphere", edge_length=0.006)
        self.mesh = mesh
        self.mesh_path = root / "sphere.ply"
        save_mesh(mesh, self.mesh_path)
        self.kf0_mask = self.disk((1.0, 0.0, 0.2))
        self.kf0 = self.keyframe("kf0.npz", {"thumb": self.kf0_mask}, 0.0)
        self.kf1 = self.keyframe("kf1.npz", {"thumb": self.disk((0.6, 0.6, 0.5))}, 2.0)
        self.kf_empty = self.keyframe("kf_empty.npz", {"thumb": self.disk((0.6, 0.6, 0.5)),
                                                       "index": np.zeros(len(mesh.vertices), bool)}, 2.0)
        self.kf_two = self.keyframe("kf_two.npz", {"thumb": self.disk((0.6, 0.6, 0.5), 0.009)
                                                   | self.disk((-1.0, 0.0, 0.0), 0.009)}, 2.0)
        other = make_object("sphere", edge_length=0.008)
        self.kf_other = root / "kf_other_mesh.npz"
        save_keyframe(Keyframe.from_masks({"thumb": np.arange(10)}, 2.0, vertex_count=len(other.vertices),
                                          mesh_hash=other.content_hash), self.kf_other, mesh=other)
        self.garbage_kf = root / "garbage.npz"
        self.garbage_kf.write_bytes(b"this is not an npz file")
        self.garbage_mesh = root / "garbage.ply"
        self.garbage_mesh.write_bytes(b"ply\nformat nonsense\nend_header\n")

    def disk(self, direction, radius: float = 0.012) -> np.ndarray:
        c = np.asarray(direction, float)
        c = c / np.linalg.norm(c) * 0.03
        return np.linalg.norm(self.mesh.vertices - c, axis=1) < radius

    def keyframe(self, name: str, masks: dict, t: float) -> Path:
        path = self.root / name
        save_keyframe(Keyframe.from_masks(masks, t, mesh_hash=self.mesh.content_hash), path, mesh=self.mesh)
        return path

    def request(self, **fields) -> Interpolate.Request:
        req = Interpolate.Request()
        req.mesh_path = str(self.mesh_path)
        req.keyframe_paths = [str(self.kf0), str(self.kf1)]
        for k, v in fields.items():
            setattr(req, k, v)
        return req


@pytest.fixture(scope="module")
def case(tmp_path_factory) -> Case:
    return Case(tmp_path_factory.mktemp("interp_case"))


def call(ros, client, request, timeout: float = 60.0):
    """Call a service from the harness node and return the response."""
    assert client.wait_for_service(timeout_sec=20.0), f"service {client.srv_name} not available"
    future = client.call_async(request)
    ros.wait_until(future.done, timeout=timeout, what=f"response of {client.srv_name}")
    return future.result()


def start_node(processes, *params: str, console_script: bool = False):
    if console_script:  # the installed entry point (setup.py console_scripts), not just the module
        script = Path(sys.executable).parent / "interpolation_node"
        assert script.is_file(), f"{script} missing: pip install -e src/ct_interpolate"
        args = [str(script), "--ros-args"]
    else:
        args = [sys.executable, "-m", "ct_interpolate.node", "--ros-args"]
    for p in params:
        args += ["-p", p] if ":=" in p else ["--params-file", p]
    proc = processes.start(args, name="interpolation_node")
    processes.wait_for_output(proc, r"ready: services /interpolator/interpolate")
    return proc


def clients(ros):
    """Interpolate and GetContactFrame clients, each answered once by the running node (a refused
    empty Interpolate, an unknown series; ros2/rmw_fastrtps#842)."""
    interp = ros.node.create_client(Interpolate, "/interpolator/interpolate")
    get = ros.node.create_client(GetContactFrame, "/interpolator/get_contact_frame")
    ros.wait_answering(interp, Interpolate.Request())
    ros.wait_answering(get, GetContactFrame.Request(series_id="no-such-series", by_index=True))
    return interp, get


def test_interpolate_stream_get_frame_markers_and_bag(processes, ros, case, tmp_path):
    bags = tmp_path / "series_bags"
    proc = start_node(processes, f"series_bag_dir:={bags}", "frame_id:=box")
    interp, get = clients(ros)
    frames, markers = [], []
    ros.node.create_subscription(ContactFrame, "/contact_frames", lambda m: frames.append((time.monotonic(), m)), 10)
    ros.node.create_subscription(MarkerArray, "/contact_markers", markers.append, 10)
    ros.wait_until(lambda: ros.node.count_publishers("/contact_frames") > 0, what="contact_frames publisher")
    time.sleep(0.5)  # let the subscriptions match before frame 0 goes out

    res = call(ros, interp, case.request(series_id="moving_thumb"))
    assert res.success, res.message
    assert "21 frames at 10 fps" in res.message and "recorded to" in res.message
    series = res.series
    assert len(series.frames) == 2 * 10 + 1  # duration x fps + 1
    assert series.frame_rate == 10.0 and list(series.keyframe_times) == [0.0, 2.0]
    assert list(series.labels) == ["thumb"]
    assert series.header.frame_id == "box" and series.mesh.content_hash == case.mesh.content_hash
    assert series.mesh.vertex_count == len(case.mesh.vertices)
    assert [f.frame_index for f in series.frames] == list(range(21))
    assert series.series_id == "moving_thumb" and {f.series_id for f in series.frames} == {"moving_thumb"}
    assert res.series_bag and res.series_bag in res.message
    # The keyframe comes back exactly at its own time.
    np.testing.assert_array_equal(np.asarray(series.frames[0].patches[0].vertex_indices),
                                  np.flatnonzero(case.kf0_mask))

    # GetContactFrame by index, by time (nearest), for the named and the latest series.
    r = call(ros, get, GetContactFrame.Request(series_id="moving_thumb", by_index=True, frame_index=5))
    assert r.success, r.message
    assert r.frame.frame_index == 5 and r.frame.patches == series.frames[5].patches
    assert r.frame_count == 21 and r.frame.series_id == "moving_thumb"
    assert r.frame.header.frame_id == "box"
    r = call(ros, get, GetContactFrame.Request(by_index=False, time=0.73))
    assert r.success and r.frame.frame_index == 7, r.message
    r = call(ros, get, GetContactFrame.Request(by_index=False, time=99.0))
    assert r.success and r.frame.frame_index == 20

    # Frames streamed once (loop false by default) at about the frame rate, in order.
    ros.wait_until(lambda: len(frames) >= 21, timeout=15.0, what="21 streamed frames")
    time.sleep(0.5)
    indices = [m.frame_index for _, m in frames]
    assert indices == list(range(21))
    gaps = np.diff([t for t, _ in frames])
    assert 0.05 < float(np.median(gaps)) < 0.2, gaps
    assert frames[10][1].patches == series.frames[10].patches

    # Markers: DELETEALL first, then the thumb's triangles, target sphere and boundary line.
    # (Built on their own thread: arrays for frames that came while one was being built are skipped,
    # the newest is always drawn.)
    ros.wait_until(lambda: markers, timeout=10.0, what="marker arrays")
    time.sleep(0.5)
    last = markers[-1].markers
    assert last[0].action == Marker.DELETEALL
    kinds = {(m.ns, m.type) for m in last[1:]}
    assert kinds == {("contact_patch", Marker.TRIANGLE_LIST), ("contact_target", Marker.SPHERE),
                     ("patch_boundary", Marker.LINE_STRIP)}
    assert all(m.header.frame_id == "box" for m in last)

    # contact_series is latched: a subscriber that arrives now still gets the series.
    late = []
    ros.node.create_subscription(ContactTimeSeries, "/contact_series", late.append, LATCHED)
    ros.wait_until(lambda: late, timeout=10.0, what="latched contact_series")
    assert len(late[0].frames) == 21

    # The series was recorded as a bag named after the series.
    recorded = list(bags.iterdir())
    assert len(recorded) == 1 and recorded[0].name.startswith("moving_thumb_")
    bag = read_series_bag(recorded[0])
    assert bag.series_id == "moving_thumb" and len(bag.frames) == 21
    assert bag.series.frames == series.frames
    assert proc.poll() is None
    # ... readable by rosbags with the registered types, and by the independent mcap reader.
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader

    from ct_ros.resources import typestore

    with Reader(recorded[0]) as reader:
        decoded = [typestore().deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert [m.frame_index for m in decoded[1:]] == list(range(21)) and len(decoded[0].frames) == 21
    with open(next(recorded[0].glob("*.mcap")), "rb") as f:
        topics = [ch.topic for _, ch, _, _ in make_reader(f, decoder_factories=[DecoderFactory()])
                  .iter_decoded_messages()]
    assert topics == ["/contact_series"] + ["/contact_frames"] * 21

    # ct-replay republishes the recorded series on the same topics (the node is stopped first).
    assert processes.stop(proc) == 0
    frames.clear()
    markers.clear()
    replay = processes.start([sys.executable, "-m", "ct_interpolate.replay", str(recorded[0]),
                              "--rate", "4", "--wait-subscribers", "1", "--start-delay", "0.3"], name="ct-replay")
    assert replay.wait(timeout=30) == 0, processes.output(replay)
    ros.wait_until(lambda: len(frames) >= 21 and markers, timeout=5.0, what="replayed frames and markers")
    assert [m.frame_index for _, m in frames] == list(range(21))
    assert [m.patches for _, m in frames] == [f.patches for f in series.frames]
    assert all(m.header.frame_id == "box" for _, m in frames)


def bad_requests(case: Case) -> list[tuple[str, Interpolate.Request, str]]:
    """(what, request, expected message regex) for every invalid Interpolate input."""
    ev = PatchEvent(label="pinky", kind=PatchEvent.CREATE, time=1.0)
    return [
        ("mesh path outside the data roots", case.request(mesh_path="/no/such/mesh.ply"),
         r"mesh_path '/no/such/mesh.ply': outside the node's data roots \(data_roots: "),
        ("an existing file outside the data roots: the same refusal, nothing read",
         case.request(mesh_path="/etc/passwd"), r"^mesh_path '/etc/passwd': outside the node's data roots"),
        ("unknown mesh path", case.request(mesh_path=str(case.root / "no_such_mesh.ply")),
         r"mesh_path '.*no_such_mesh.ply': no such file"),
        ("unreadable mesh", case.request(mesh_path=str(case.garbage_mesh)), r"mesh_path '.*garbage.ply'"),
        ("one keyframe", case.request(keyframe_paths=[str(case.kf0)]), r"need two or more keyframes, got 1"),
        ("keyframe outside the data roots", case.request(keyframe_paths=[str(case.kf0), "/no/kf.npz"]),
         r"keyframe_paths\[1\] '/no/kf.npz': outside the node's data roots"),
        ("missing keyframe", case.request(keyframe_paths=[str(case.kf0), str(case.root / "no_kf.npz")]),
         r"keyframe_paths\[1\] '.*no_kf.npz': no such file"),
        ("unreadable keyframe", case.request(keyframe_paths=[str(case.kf0), str(case.garbage_kf)]),
         r"keyframe_paths\[1\] '.*garbage.npz': unreadable keyframe"),
        ("keyframe of another mesh", case.request(keyframe_paths=[str(case.kf0), str(case.kf_other)]),
         r"keyframe 1 .*labels but mesh .* has 361 vertices.*1 = '.*kf_other_mesh.npz'"),
        ("label set mismatch: event for a patch no keyframe has", case.request(events=[ev]),
         r"create event for 'pinky': no keyframe has that patch"),
        ("label set mismatch: create event for a patch on both sides",
         case.request(events=[PatchEvent(label="thumb", kind=PatchEvent.CREATE, time=1.0)]),
         r"create event for 'thumb' at t=1 s: no keyframe interval"),
        ("patch over two components", case.request(keyframe_paths=[str(case.kf0), str(case.kf_two)]),
         r"patch 'thumb' covers 2 separate components.*kf_two.npz"),
        ("times not increasing", case.request(keyframe_times=[1.0, 0.5]),
         r"keyframe times must increase: keyframe_times\[1\] \(0.5 s\) is not later than keyframe_times\[0\] "
         r"\(1 s\)"),
        ("negative time", case.request(keyframe_times=[-1.0, 1.0]),
         r"keyframe_times\[0\] -1: must be a finite number of seconds within 0..1e\+06"),
        ("ten million frames", case.request(keyframe_times=[0.0, 1e6]),
         r"keyframe_times 0..1e\+06 s at 10 fps: 10000001 frames, limit 10000 \(parameter max_frames\)"),
        ("frame rate beyond the limit", case.request(frame_rate=1e9), r"frame_rate 1e\+09: .* up to 1000"),
        ("a million boundary points", case.request(boundary_point_count=1_000_000),
         r"boundary_point_count 1000000: must be 0 \(from spacing\) or 3..2048"),
        ("spacing 1e-12", case.request(boundary_point_spacing=1e-12),
         r"boundary_point_spacing 1e-12: .*at least 1e-06 m"),
        ("spacing finer than the mesh allows", case.request(boundary_point_spacing=1e-5),
         r"boundary_point_spacing 1e-05 m: up to \d+ boundary points per patch on this mesh .*limit 2048"),
        ("series beyond the memory budget", case.request(keyframe_times=[0.0, 999.0]),
         r"about \d+ MiB, limit 16 MiB \(parameter memory_budget_mb\)"),
        ("over-long series_id", case.request(series_id="s" * 300), r"series_id: 300 characters, limit 255"),
        ("wrong number of times", case.request(keyframe_times=[0.0, 1.0, 2.0]),
         r"keyframe_times: 3 times for 2 keyframe_paths"),
        ("zero frames", case.request(keyframe_times=[0.0, 0.01]), r"zero frames"),
        ("negative frame rate", case.request(frame_rate=-5.0), r"frame_rate -5:"),
        ("bad event kind", case.request(events=[PatchEvent(label="thumb", kind=9, time=1.0)]),
         r"events\[0\]: .*kind 9 is neither CREATE"),
    ]


def test_bad_requests_fail_clearly_and_the_node_keeps_serving(processes, ros, case):
    proc = start_node(processes, "publish_markers:=false", "memory_budget_mb:=16")
    interp, get = clients(ros)
    r = call(ros, get, GetContactFrame.Request(by_index=True, frame_index=0))
    assert not r.success and "no series prepared yet" in r.message
    for what, request, pattern in bad_requests(case):
        res = call(ros, interp, request)
        assert not res.success, f"{what}: accepted ({res.message})"
        assert re.search(pattern, res.message), f"{what}: {res.message!r} !~ {pattern!r}"
        assert len(res.series.frames) == 0
    assert proc.poll() is None, processes.output(proc)
    # A good request afterwards still succeeds: the node survived every bad one.
    res = call(ros, interp, case.request(frame_rate=5.0))
    assert res.success, res.message
    assert len(res.series.frames) == 2 * 5 + 1
    r = call(ros, get, GetContactFrame.Request(by_index=True, frame_index=11))
    assert not r.success and r.message == "frame_index 11 out of range: series 'default' has 11 frames (0..10)"
    r = call(ros, get, GetContactFrame.Request(series_id="nope", by_index=True, frame_index=0))
    assert not r.success and "series_id 'nope': unknown" in r.message and "'default'" in r.message
    r = call(ros, get, GetContactFrame.Request(by_index=False, time=float("nan")))
    assert not r.success and "not a finite number" in r.message
    r = call(ros, get, GetContactFrame.Request(by_index=True, frame_index=10))
    assert r.success and r.frame.frame_index == 10
    # Far beyond the series: the last frame (not frame 0, as argmin over rounded differences said).
    r = call(ros, get, GetContactFrame.Request(by_index=False, time=1e17))
    assert r.success and r.frame.frame_index == 10, r.message
    r = call(ros, get, GetContactFrame.Request(by_index=False, time=-1e17))
    assert r.success and r.frame.frame_index == 0, r.message
    out = processes.output(proc)
    assert "refused" in out and "Traceback" not in out
    assert proc.poll() is None
    assert processes.stop(proc) == 0  # Ctrl-C ends it cleanly


@pytest.mark.parametrize("param,message", [
    ("path_method:=bogus", "parameter path_method 'bogus': expected one of flip, dijkstra, euclidean"),
    ("publish_rate_scale:=0.0", "publish_rate_scale out of range"),
])
def test_invalid_startup_parameter_exits_with_a_clear_message(processes, param, message):
    proc = processes.start([sys.executable, "-m", "ct_interpolate.node", "--ros-args", "-p", param],
                           name="interpolation_node")
    assert proc.wait(timeout=30) == 2
    out = processes.output(proc)
    assert message in out and "Traceback" not in out


def test_startup_series_loops_from_the_parameter_file(processes, ros, case):
    frames = []
    ros.node.create_subscription(ContactFrame, "/contact_frames", lambda m: frames.append(m.frame_index), 50)
    proc = start_node(processes, str(CONFIG), f"mesh_path:={case.mesh_path}",
                      f"keyframe_paths:=[{case.kf0}, {case.kf1}]", "keyframe_times:=[0.0, 1.0]",
                      "loop:=true", "publish_rate_scale:=4.0", "series_id:=startup", console_script=True)
    processes.wait_for_output(proc, r"startup series 'startup': 11 frames")
    # 11 frames at 10 fps x 4: a pass takes ~0.3 s, so frame 0 comes back again and again.
    ros.wait_until(lambda: frames.count(0) >= 3, timeout=20.0, what="three passes of the looped series")
    first = frames.index(0)
    assert frames[first:first + 11] == list(range(11))
    _, get = clients(ros)
    r = call(ros, get, GetContactFrame.Request(series_id="startup", by_index=False, time=1.0))
    assert r.success and r.frame.frame_index == 10, r.message
    assert proc.poll() is None


@pytest.fixture(scope="module")
def example_trial(tmp_path_factory):
    from ct_mesh.example_trial import write_example_trial

    return write_example_trial(tmp_path_factory.mktemp("example_trial"))


def test_get_contact_frame_and_stream_keep_going_during_a_long_interpolate(processes, ros, case, example_trial):
    mesh_path, keyframe_paths, events = example_trial
    proc = start_node(processes, "loop:=true", "publish_markers:=false")
    interp, get = clients(ros)
    frames = []
    ros.node.create_subscription(ContactFrame, "/contact_frames", lambda m: frames.append(time.monotonic()), 50)
    assert call(ros, interp, case.request()).success  # a quick series that now plays in a loop
    ros.wait_until(lambda: len(frames) > 3, what="looped frames")

    from ct_interpolate.convert import event_to_msg

    big = Interpolate.Request(mesh_path=str(mesh_path), keyframe_paths=[str(p) for p in keyframe_paths],
                              events=[event_to_msg(e) for e in events], series_id="example")
    started = time.monotonic()
    pending = interp.call_async(big)
    answered = []
    while not pending.done():
        r = call(ros, get, GetContactFrame.Request(series_id="default", by_index=True, frame_index=3))
        assert r.success
        if not pending.done():
            answered.append(time.monotonic())
        time.sleep(0.05)
    ended = time.monotonic()
    res = pending.result()
    assert res.success, res.message
    assert len(res.series.frames) == 31 and "palm" in res.series.labels
    # The request's creation event reached the core: the palm appears (root-only) at its time,
    # 2.0 s, not at the default midpoint of its keyframe interval (2.25 s).
    (event,) = events
    first = next(f for f in res.series.frames if any(p.label == "palm" for p in f.patches))
    palm = next(p for p in first.patches if p.label == "palm")
    assert first.time_from_start.sec + first.time_from_start.nanosec * 1e-9 == pytest.approx(event.time)
    assert palm.root_only and palm.area == 0.0
    # GetContactFrame answered and frames kept flowing while Interpolate was running.
    assert answered, f"no GetContactFrame answer during the {ended - started:.2f} s Interpolate"
    during = [t for t in frames if started < t < ended]
    assert ended - started < 0.3 or during, "the stream stopped during Interpolate"
    assert proc.poll() is None


def test_unrecordable_series_is_still_served_and_a_changed_mesh_is_reloaded(processes, ros, case, tmp_path):
    from ct_mesh.mesh import ObjectMesh

    blocker = tmp_path / "bags_is_a_file"
    blocker.write_text("not a folder")
    mesh_path = tmp_path / "sphere.ply"
    save_mesh(case.mesh, mesh_path)
    proc = start_node(processes, f"series_bag_dir:={blocker}", "publish_markers:=false")
    interp, get = clients(ros)
    res = call(ros, interp, case.request(mesh_path=str(mesh_path)))
    # The series is prepared and served; the answer says loudly that it was not recorded.
    assert res.success, res.message
    assert "WARNING: not recorded" in res.message and "bags_is_a_file" in res.message
    assert call(ros, get, GetContactFrame.Request(by_index=True, frame_index=20)).success
    # Same path, new content (same size): the cache must not serve the old mesh, so the keyframes,
    # annotated on the old mesh, are now refused.
    time.sleep(0.01)
    save_mesh(ObjectMesh(case.mesh.vertices * 1.01, case.mesh.faces), mesh_path)
    res = call(ros, interp, case.request(mesh_path=str(mesh_path)))
    assert not res.success
    assert f"annotated on mesh {case.mesh.content_hash}" in res.message, res.message
    assert proc.poll() is None


def test_series_ids_eviction_play_and_stop(processes, ros, case):
    from std_srvs.srv import Trigger

    proc = start_node(processes, "max_series:=2", "autostart:=false", "loop:=true", "publish_rate_scale:=5.0")
    interp, get = clients(ros)
    play = ros.node.create_client(Trigger, "/interpolator/play")  # matched during the Interpolates below
    stop = ros.node.create_client(Trigger, "/interpolator/stop")
    ros.wait_answering(stop, Trigger.Request())  # nothing plays yet (autostart false): changes nothing
    frames = []
    ros.node.create_subscription(ContactFrame, "/contact_frames", lambda m: frames.append(m.frame_index), 50)
    for series_id, fps in (("a", 5.0), ("b", 10.0), ("c", 2.0)):
        res = call(ros, interp, case.request(series_id=series_id, frame_rate=fps))
        assert res.success, res.message
    # Only the newest two are kept; empty series_id means the latest ("c": 2 s at 2 fps = 5 frames).
    r = call(ros, get, GetContactFrame.Request(series_id="a", by_index=True, frame_index=0))
    assert not r.success and "series_id 'a': unknown; prepared series: ['b', 'c']" in r.message
    r = call(ros, get, GetContactFrame.Request(series_id="b", by_index=True, frame_index=20))
    assert r.success and r.frame.frame_index == 20
    r = call(ros, get, GetContactFrame.Request(by_index=True, frame_index=5))
    assert not r.success and "series 'c' has 5 frames" in r.message
    # autostart false: nothing streams until ~/play; ~/stop ends the loop.
    time.sleep(0.5)
    assert frames == []
    r = call(ros, play, Trigger.Request())
    assert r.success and "playing series 'c' (5 frames)" in r.message
    ros.wait_until(lambda: frames.count(0) >= 2, timeout=15.0, what="two passes of series 'c'")
    assert frames[:6] == [0, 1, 2, 3, 4, 0]
    r = call(ros, stop, Trigger.Request())
    assert r.success and r.message == "stopped"
    time.sleep(0.3)
    count = len(frames)
    time.sleep(0.6)  # five frames' worth at 2 fps x 5
    assert len(frames) == count
    assert call(ros, stop, Trigger.Request()).message == "nothing was playing"
    assert proc.poll() is None
