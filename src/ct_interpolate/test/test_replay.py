"""ct-replay across processes: a recorded series bag republished on the interpolator's topics."""
from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import Marker, MarkerArray

from ct_interfaces.msg import ContactFrame, ContactTimeSeries
from ct_interpolate import convert
from ct_interpolate.core import InterpolationOptions, interpolate
from ct_interpolate.series_bag import write_series_bag
from ct_mesh.keyframe import Keyframe
from ct_mesh.mesh import save_mesh
from ct_mesh.objects import make_object

pytestmark = pytest.mark.ros

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """A series bag of a thumb disk moving over 1 s at 10 fps (11 frames) on a coarse sphere."""
    root = tmp_path_factory.mktemp("replay")
    mesh = make_object("sphere", edge_length=0.006)
    mesh_path = root / "sphere.ply"
    save_mesh(mesh, mesh_path)

    def disk(d):
        c = np.asarray(d, float) / np.linalg.norm(d) * 0.03
        return np.linalg.norm(mesh.vertices - c, axis=1) < 0.012

    keyframes = [Keyframe.from_masks({"thumb": disk((1, 0, 0.2))}, 0.0, mesh_hash=mesh.content_hash),
                 Keyframe.from_masks({"thumb": disk((0.6, 0.6, 0.5))}, 1.0, mesh_hash=mesh.content_hash)]
    result = interpolate(mesh, keyframes, InterpolationOptions(frame_rate=10.0))
    series = convert.series_to_msg(result, frame_id="object", mesh_uri=str(mesh_path))
    return write_series_bag(series, root / "bags", "replayed")


def subscribe(ros):
    got = {"frames": [], "markers": [], "series": []}
    ros.node.create_subscription(ContactFrame, "/contact_frames",
                                 lambda m: got["frames"].append((time.monotonic(), m)), 50)
    ros.node.create_subscription(MarkerArray, "/contact_markers", got["markers"].append, 50)
    ros.node.create_subscription(ContactTimeSeries, "/contact_series", got["series"].append, LATCHED)
    return got


def replay(processes, *args: str, console_script: bool = False):
    if console_script:  # the installed entry point
        script = Path(sys.executable).parent / "ct-replay"
        assert script.is_file(), f"{script} missing: pip install -e src/ct_interpolate"
        return processes.start([str(script), *args], name="ct-replay")
    return processes.start([sys.executable, "-m", "ct_interpolate.replay", *args], name="ct-replay")


def test_replay_once_at_double_rate(processes, ros, recorded):
    got = subscribe(ros)
    proc = replay(processes, str(recorded), "--rate", "2", "--wait-subscribers", "1",
                  "--start-delay", "0.5")
    processes.wait_for_output(proc, r"replaying .* series 'replayed': 11 frames")
    assert proc.wait(timeout=30) == 0, processes.output(proc)
    assert "replayed 11 frames (1 pass)" in processes.output(proc)
    ros.wait_until(lambda: len(got["frames"]) >= 11 and got["markers"] and got["series"],
                   timeout=5.0, what="all replayed messages")
    assert [m.frame_index for _, m in got["frames"]] == list(range(11))
    assert {m.series_id for _, m in got["frames"]} == {"replayed"}
    # Recorded timing (0.1 s between frames) divided by --rate 2.
    gaps = np.diff([t for t, _ in got["frames"]])
    assert 0.025 < float(np.median(gaps)) < 0.1, gaps
    assert got["series"] and len(got["series"][0].frames) == 11
    series = got["series"][0]
    assert [m.patches for _, m in got["frames"]] == [f.patches for f in series.frames]
    # Markers rebuilt from the recorded mesh file, one array per frame (the first few may go out
    # before the markers publisher has matched: replay waits for contact_frames subscribers only).
    assert 1 <= len(got["markers"]) <= 11
    last = got["markers"][-1].markers
    assert last[0].action == Marker.DELETEALL
    assert {m.type for m in last[1:]} == {Marker.TRIANGLE_LIST, Marker.SPHERE, Marker.LINE_STRIP}


def test_replay_loop_until_interrupted_and_without_mesh(processes, ros, recorded, tmp_path):
    # A copy of the bag whose mesh file is gone: frames and series still replay, markers do not.
    copy = tmp_path / recorded.name
    shutil.copytree(recorded, copy)
    got = subscribe(ros)
    proc = replay(processes, str(copy), "--loop", "--rate", "5", "--wait-subscribers", "1",
                  "--start-delay", "0.5",
                  "--mesh", str(tmp_path / "gone.ply"))
    processes.wait_for_output(proc, r"no contact_markers: mesh file .*gone.ply.* not found")
    ros.wait_until(lambda: [m.frame_index for _, m in got["frames"]].count(0) >= 2, timeout=20.0,
                   what="the looped replay to start over")
    assert proc.poll() is None
    assert processes.stop(proc) == 0
    indices = [m.frame_index for _, m in got["frames"]]
    assert indices[:12] == list(range(11)) + [0]
    assert not got["markers"]
    assert got["series"]


def test_replay_of_a_missing_bag_fails_clearly(processes, tmp_path):
    proc = replay(processes, str(tmp_path / "no_bag"), console_script=True)
    assert proc.wait(timeout=30) == 2
    assert "no_bag': no such bag folder" in processes.output(proc)
