"""ct.steps against fake servers in the test process: every path and figure comes from result fields.

The fake servers answer with an empty `message`, so a step that took anything from message text
(as the demo once did: "recorded to", "; also written") would come back without it.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from ct import steps

pytestmark = pytest.mark.ros


@pytest.fixture
def client_and_children(tmp_path: Path):
    """The steps' own RosClient, and a stand-in node process (the steps check that their node is alive)."""
    children = steps.Children(tmp_path)
    node = children.start("stand_in", [sys.executable, "-c", "import time; time.sleep(120)"])
    ros = steps.RosClient("test_steps_client")
    yield ros, children, node
    ros.close()
    children.stop_all()


def test_reconstruct_step_reads_every_output_from_the_result(tmp_path: Path, ros, client_and_children) -> None:
    from rclpy.action import ActionServer

    from ct_interfaces.action import Reconstruct
    from ct_interfaces.msg import ReconstructionQuality

    client, children, node = client_and_children
    goals = []
    out = tmp_path / "rec"

    def execute(goal_handle):
        goals.append(goal_handle.request)
        goal_handle.publish_feedback(Reconstruct.Feedback(stage="reading", fraction=0.1, detail="opening"))
        goal_handle.succeed()
        return Reconstruct.Result(
            success=True, message="", colored_mesh_path=str(out / "c.ply"), keyframe_path=str(out / "k.npz"),
            report_path=str(out / "r.png"), keyframe_ply_path=str(out / "k.ply"), patches_image_path=str(out / "p.png"),
            quality_path=str(out / "q.json"),
            quality=ReconstructionQuality(view_indices=[0, 2, 4], icp_fitness=[0.9, 0.97, 0.95],
                                          icp_rmse=[0.001, 0.0012, 0.002], colored_vertex_fraction=0.8,
                                          activated_fraction=0.05, patch_count=2, patch_names=["thumb", "palm"]))

    server = ActionServer(ros.node, Reconstruct, steps.RECONSTRUCT_ACTION, execute)
    try:
        rec = steps.reconstruct_scan(client, children, node, "kf1", Path("/bags/b1"), Path("/m/box.ply"),
                                     Path("/l/labels.yaml"), out, 1.5)
    finally:
        server.destroy()
    assert len(goals) == 1
    g = goals[0]
    assert (g.scan_bag_path, g.cad_mesh_path, g.labels_path, g.output_dir, g.keyframe_time) == (
        "/bags/b1", "/m/box.ply", "/l/labels.yaml", str(out), 1.5)
    assert rec.via == "action" and rec.name == "kf1"
    assert (rec.keyframe_path, rec.keyframe_ply_path, rec.colored_mesh_path, rec.report_path,
            rec.patches_image_path, rec.quality_path) == (out / "k.npz", out / "k.ply", out / "c.ply", out / "r.png",
                                                          out / "p.png", out / "q.json")
    assert rec.patch_names == ["thumb", "palm"] and rec.view_count == 3
    assert rec.icp_fitness == pytest.approx([0.9, 0.97, 0.95]) and max(rec.icp_rmse) == pytest.approx(0.002)
    assert rec.colored_fraction == pytest.approx(0.8) and rec.activated_fraction == pytest.approx(0.05)


@pytest.mark.parametrize("bag", ["/bags/example_trial_20260101T000000", ""], ids=["recorded", "not-recorded"])
def test_interpolate_step_takes_the_series_bag_from_its_field(ros, client_and_children, bag: str) -> None:
    from ct_interfaces.msg import ContactFrame as ContactFrameMsg
    from ct_interfaces.srv import GetContactFrame, Interpolate
    from ct_interpolate.convert import FRAMES_QOS
    from ct_interpolate.series_bag import FRAMES_TOPIC

    client, children, node = client_and_children
    requests = []

    def interpolate(request, response):
        requests.append(request)
        response.success = True
        response.message = ""
        response.series_bag = bag
        response.series.frame_rate = 10.0
        response.series.labels = ["thumb", "index"]
        response.series.frames = [ContactFrameMsg(frame_index=i) for i in range(3)]
        return response

    services = [ros.node.create_service(Interpolate, steps.INTERPOLATE_SERVICE, interpolate),
                ros.node.create_service(GetContactFrame, steps.GET_FRAME_SERVICE, lambda req, res: res)]
    publisher = ros.node.create_publisher(ContactFrameMsg, FRAMES_TOPIC, FRAMES_QOS)
    t0 = time.monotonic()
    try:
        served = steps.interpolate_trial(client, children, node, Path("/m/box.ply"), [Path("/k/a.ply"),
                                         Path("/k/b.ply")], [0.0, 1.5], [], series_id="s1")
    finally:
        for s in services:
            ros.node.destroy_service(s)
        ros.node.destroy_publisher(publisher)
    assert served.series_bag == (Path(bag) if bag else None)
    assert (served.frame_count, served.frame_rate, served.series_id) == (3, 10.0, "s1")
    assert served.labels == ["thumb", "index"]
    assert 0.0 <= served.seconds <= time.monotonic() - t0
    # First the reachability probes (empty requests, which the real node refuses at once), then the trial.
    assert all(p.mesh_path == "" and p.series_id == "" for p in requests[:-1]) and len(requests) >= 2
    r = requests[-1]
    assert (r.mesh_path, list(r.keyframe_paths), list(r.keyframe_times), r.series_id) == (
        "/m/box.ply", ["/k/a.ply", "/k/b.ply"], [0.0, 1.5], "s1")


def test_a_dead_node_fails_the_step_naming_its_log(tmp_path: Path, client_and_children) -> None:
    client, children, _ = client_and_children
    dead = children.start("reconstruct_node", [sys.executable, "-c", "print('no bag here'); raise SystemExit(3)"])
    dead.wait(30)
    with pytest.raises(steps.StepError, match=r"reconstruct_node exited with code 3; its log .*reconstruct_node\.log"
                                              r" ends:\nno bag here"):
        steps.reconstruct_scan(client, children, dead, "kf0", Path("/b"), Path("/m.ply"), Path("/l.yaml"),
                               tmp_path, 0.0)
