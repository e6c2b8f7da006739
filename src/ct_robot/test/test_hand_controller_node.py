"""hand_controller_node across processes, fed by ct-replay from recorded series bags."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from robot_test_helpers import sphere, write_hand

from ct_interfaces.msg import TrackingError
from ct_interpolate import convert
from ct_interpolate.core import InterpolationOptions, interpolate
from ct_interpolate.series_bag import write_series_bag
from ct_mesh.keyframe import Keyframe
from ct_mesh.mesh import ObjectMesh, save_mesh

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def record(root: Path, name: str, scale: float, index_too: bool) -> Path:
    """A series bag on a sphere scaled by `scale`: a thumb disk sliding over 1 s (11 frames at 10 fps);
    with index_too an index patch created mid-way (absent from the first frames)."""
    base = sphere()
    mesh_path = root / f"{name}.ply"
    mesh = ObjectMesh(base.vertices * scale, base.faces, uri=str(mesh_path))
    save_mesh(mesh, mesh_path)

    def disk(d, r=0.012):
        c = np.asarray(d, float) / np.linalg.norm(d) * 0.03 * scale
        return np.linalg.norm(mesh.vertices - c, axis=1) < r

    first = {"thumb": disk((0.2, -1, 0.0))}
    last = {"thumb": disk((0.2, -1, 0.4))}
    if index_too:
        last["index"] = disk((0.2, 1, 0.2), 0.010)
    keyframes = [Keyframe.from_masks(first, 0.0, mesh_hash=mesh.content_hash),
                 Keyframe.from_masks(last, 1.0, mesh_hash=mesh.content_hash)]
    interp = interpolate(mesh, keyframes, InterpolationOptions(frame_rate=10.0))
    msg = convert.series_to_msg(interp, frame_id="object", mesh_uri=str(mesh_path))
    return write_series_bag(msg, root / "bags", name)


def test_node_follows_recorded_series_in_order_and_switches_series(processes, ros, tmp_path):
    first = record(tmp_path, "first", 1.0, index_too=True)
    second = record(tmp_path, "second", 1.2, index_too=False)
    hand = write_hand(tmp_path / "hand")
    got: list[TrackingError] = []
    ros.node.create_subscription(TrackingError, "/tracking_error", got.append, 100)
    node = processes.start([sys.executable, "-m", "ct_robot.node", "--ros-args", "-p", f"hand:={hand}"],
                           name="hand_controller")
    processes.wait_for_output(node, r"waiting for contact_frames", timeout=60)

    def replay(bag: Path):
        proc = processes.start([sys.executable, "-m", "ct_interpolate.replay", str(bag), "--wait-subscribers", "1",
                                "--start-delay", "0.5"], name="ct-replay")
        assert proc.wait(timeout=60) == 0, processes.output(proc)

    replay(first)
    try:
        ros.wait_until(lambda: sum(m.series_id == "first" for m in got) >= 11, timeout=60,
                       what="11 errors of 'first'")
    except AssertionError as e:
        raise AssertionError(f"{e}; got {[(m.series_id, m.frame_index) for m in got]}; node log:\n"
                             f"{processes.output(node)}") from None
    replay(second)
    ros.wait_until(lambda: sum(m.series_id == "second" for m in got) >= 11, timeout=60,
                   what="11 errors of 'second'")
    log = processes.output(node)
    assert "following series 'first'" in log and "following series 'second'" in log, log
    for sid in ("first", "second"):
        frames = [m for m in got if m.series_id == sid]
        assert [m.frame_index for m in frames] == list(range(11)), sid  # every frame, in order
        assert all(m.hand == "two_finger" for m in frames)
        for m in frames:
            assert len(m.distance) == len(m.labels) == len(m.contact_iou)
            assert np.all(np.isfinite(m.distance)) and m.reward == pytest.approx(-np.sum(np.square(m.distance)))
    # The index patch is missing from the first frames of 'first': only the thumb is followed there.
    labels = [tuple(m.labels) for m in got if m.series_id == "first"]
    assert labels[0] == ("thumb",) and ("thumb", "index") in labels, labels
    # Errors of 'second' come after every error of 'first' (the series changed mid-run).
    order = [m.series_id for m in got]
    assert order.index("second") > max(i for i, s in enumerate(order) if s == "first")
    assert processes.stop(node) == 0, processes.output(node)


def test_plain_entry_point_runs_replay_and_controller_together(processes, ros, tmp_path):
    bag = record(tmp_path, "plain", 1.0, index_too=False)
    hand = write_hand(tmp_path / "hand")
    got: list[TrackingError] = []
    ros.node.create_subscription(TrackingError, "/tracking_error", got.append, 100)
    proc = processes.start([sys.executable, "-m", "ct_robot.run", "--bag", str(bag), "--hand", str(hand), "--loop"],
                           name="ct-robot")
    ros.wait_until(lambda: len(got) >= 3, timeout=60, what="tracking errors from ct-robot")
    assert {m.series_id for m in got} == {"plain"}
    assert processes.stop(proc) == 0, processes.output(proc)


def test_files_outside_the_data_roots_are_refused_parameters_and_series_alike(processes, ros, tmp_path):
    # A file parameter outside the roots: exit 2 naming it, before the file is read.
    proc = processes.start([sys.executable, "-m", "ct_robot.node", "--ros-args", "-p", "controller:=policy",
                            "-p", "policy_path:=/etc/shadow"], name="hand_controller_bad")
    assert proc.wait(timeout=60) == 2, processes.output(proc)
    assert "parameter policy_path '/etc/shadow': outside the node's data roots" in processes.output(proc)

    # A series whose mesh URI lies outside the roots (anyone can publish one) is not followed.
    roots = tmp_path / "roots"
    hand = write_hand(roots / "hand")
    bag = record(tmp_path, "outside", 1.0, index_too=False)  # its mesh: tmp_path/outside.ply
    got: list[TrackingError] = []
    ros.node.create_subscription(TrackingError, "/tracking_error", got.append, 100)
    node = processes.start([sys.executable, "-m", "ct_robot.node", "--ros-args", "-p", f"hand:={hand}",
                            "-p", f"data_roots:=[{roots}]"], name="hand_controller")
    processes.wait_for_output(node, r"waiting for contact_frames", timeout=60)
    replay = processes.start([sys.executable, "-m", "ct_interpolate.replay", str(bag), "--wait-subscribers", "1"],
                             name="ct-replay")
    assert replay.wait(timeout=60) == 0, processes.output(replay)
    processes.wait_for_output(node, r"series 'outside': cannot follow it: series 'outside': its mesh URI "
                                    r"'.*outside\.ply': outside the node's data roots", timeout=20)
    assert not got and node.poll() is None
    assert processes.stop(node) == 0, processes.output(node)
