"""reconstruct_node across processes: the Reconstruct action on a simulated scan bag (conftest's fixtures).

The node runs as a child process (`python -m ct_reconstruct.node`); goals come from the `ros`
fixture's in-test node. The bag is conftest.py's `scan_bag` (12 views of a coarse box at 320x180).
"""
from __future__ import annotations

import json
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ct_capture.sim_rig import default_rig_file
from ct_capture.sim_scan import write_sim_scan
from ct_capture.topics import COLOR_INFO_TOPIC, COLOR_TOPIC, DEPTH_TOPIC, VIEWS_TOPIC
from ct_mesh.keyframe import load_keyframe
from ct_mesh.mesh import load_mesh, load_vertex_colors, save_mesh
from ct_mesh.objects import make_object

ACTION = "/reconstructor/reconstruct"
STAGES = ["reading", "segmenting", "registering", "coloring", "labelling", "writing", "done"]
OUTPUT_SUFFIXES = ("_colored.ply", "_keyframe.npz", "_keyframe.ply", "_report.png", "_quality.json")


class ReconstructClient:
    """Send Reconstruct goals from the `ros` fixture's node; collect feedback per goal."""

    def __init__(self, ros) -> None:
        from ct_interfaces.action import Reconstruct
        from ct_ros.action_client import ActionClient

        self.ros = ros
        self.Reconstruct = Reconstruct
        self.client = ActionClient(ros.node, Reconstruct, ACTION)
        self.feedback: list = []

    def wait_ready(self, timeout: float = 60.0) -> None:
        assert self.client.wait_until_answering(timeout), f"no {ACTION} action server answering"

    def send(self, **goal):
        self.feedback = feedback = []
        future = self.client.send_goal_async(self.Reconstruct.Goal(**goal),
                                             feedback_callback=lambda f: feedback.append(f.feedback))
        self.ros.wait_until(future.done, 10.0, "goal response")
        return future.result()

    def result(self, handle, timeout: float = 120.0):
        future = handle.get_result_async()
        self.ros.wait_until(future.done, timeout, "reconstruct result")
        return future.result()

    def run(self, timeout: float = 120.0, **goal):
        handle = self.send(**goal)
        assert handle.accepted, "reconstruct goal rejected"
        return self.result(handle, timeout)


@pytest.fixture(scope="module")
def box_ply(box, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("meshes") / "box.ply"
    save_mesh(box, path)
    return path


def start_node(processes, *params: str):
    args = [sys.executable, "-m", "ct_reconstruct.node", "--ros-args", "-p", f"rig_file:={default_rig_file()}"]
    for p in params:
        args += ["-p", p]
    proc = processes.start(args, name="reconstruct_node")
    processes.wait_for_output(proc, r"reconstruct action ready", timeout=60.0)
    return proc


def outputs(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def test_goal_feedback_outputs_bad_goals_and_busy(tmp_path, processes, ros, scan_bag, rig, box, box_ply) -> None:
    from action_msgs.msg import GoalStatus

    out = tmp_path / "out"
    proc = start_node(processes)
    client = ReconstructClient(ros)
    client.wait_ready()

    # A good goal; a second goal sent while it runs is rejected.
    handle = client.send(scan_bag_path=str(scan_bag), cad_mesh_path=str(box_ply), output_dir=str(out),
                         view_count=6, keyframe_time=1.5)
    assert handle.accepted
    ros.wait_until(lambda: client.feedback, 60.0, "first feedback")
    first_feedback = client.feedback
    other = client.send(scan_bag_path=str(scan_bag), cad_mesh_path=str(box_ply), output_dir=str(out))
    assert not other.accepted, "a second goal was accepted while one runs"
    client.feedback = first_feedback
    res = client.result(handle)
    r = res.result
    assert res.status == GoalStatus.STATUS_SUCCEEDED and r.success, r.message

    # Feedback: the stages in order, fractions within 0..1, never decreasing, ending at 1.
    stages = [f.stage for f in first_feedback]
    order = [s for i, s in enumerate(stages) if i == 0 or stages[i - 1] != s]
    assert order == STAGES, order
    fractions = [f.fraction for f in first_feedback]
    assert all(0.0 <= x <= 1.0 for x in fractions)
    assert all(b >= a - 1e-6 for a, b in zip(fractions, fractions[1:])), fractions
    assert fractions[-1] == pytest.approx(1.0)
    assert any("view" in f.detail for f in first_feedback if f.stage == "registering")

    # Outputs exist and are what the result says.
    assert Path(r.colored_mesh_path) == out / "sim_initial_colored.ply"
    assert Path(r.keyframe_path) == out / "sim_initial_keyframe.npz"
    assert Path(r.report_path) == out / "sim_initial_report.png"
    saved = json.loads((out / "sim_initial_quality.json").read_text())
    assert outputs(out) == sorted(Path(p).name for p in saved["files"].values())  # and nothing else
    for suffix in OUTPUT_SUFFIXES:
        assert (out / f"sim_initial{suffix}").stat().st_size > 0
    assert load_mesh(r.colored_mesh_path).content_hash == box.content_hash
    assert load_vertex_colors(r.colored_mesh_path) is not None
    kf = load_keyframe(r.keyframe_path)
    assert kf.time == 1.5 and kf.mesh_hash == box.content_hash and len(kf.names) == 3
    q = r.quality
    assert len(q.view_indices) == 6 and len(set(q.view_indices)) == 6
    assert len(q.icp_fitness) == len(q.icp_rmse) == 6
    assert min(q.icp_fitness) > 0.5 and 0.0 < max(q.icp_rmse) < 0.004  # metres
    assert 0.75 < q.colored_vertex_fraction <= 1.0
    assert 0.0 < q.activated_fraction < 0.5
    assert q.patch_count == 3
    assert saved["view_indices"] == list(q.view_indices) and saved["patch_count"] == 3
    # Every file written has its result field: a client needs no message text to find one.
    assert Path(r.keyframe_ply_path) == out / "sim_initial_keyframe.ply"
    assert Path(r.patches_image_path) == out / "sim_initial_patches.png"
    assert Path(r.quality_path) == out / "sim_initial_quality.json"
    assert sorted(saved["files"].values()) == sorted([r.colored_mesh_path, r.keyframe_path, r.keyframe_ply_path,
                                                      r.report_path, r.patches_image_path, r.quality_path])
    assert list(q.patch_names) == saved["patch_names"] and len(q.patch_names) == 3
    assert "3 patches" in r.message

    # Bad goals abort with the core's message and leave the outputs as they were.
    before = {name: (out / name).read_bytes() for name in outputs(out)}
    res = client.run(scan_bag_path=str(tmp_path / "no_such_bag"), cad_mesh_path=str(box_ply), output_dir=str(out))
    assert res.status == GoalStatus.STATUS_ABORTED and not res.result.success
    assert "no scan bag folder" in res.result.message and "no_such_bag" in res.result.message
    wrong = tmp_path / "cylinder.ply"
    save_mesh(make_object("cylinder", 0.005), wrong)
    res = client.run(scan_bag_path=str(scan_bag), cad_mesh_path=str(wrong), output_dir=str(out), view_count=4)
    assert res.status == GoalStatus.STATUS_ABORTED and not res.result.success
    assert "the mesh does not match the scanned object" in res.result.message, res.result.message
    res = client.run(scan_bag_path=str(scan_bag), cad_mesh_path=str(tmp_path / "none.ply"), output_dir=str(out))
    assert res.status == GoalStatus.STATUS_ABORTED and "CAD mesh" in res.result.message
    no_depth = write_sim_scan(rig, tmp_path / "no_depth", 2, 1, topics=(COLOR_TOPIC, COLOR_INFO_TOPIC, VIEWS_TOPIC))
    res = client.run(scan_bag_path=str(no_depth), cad_mesh_path=str(box_ply), output_dir=str(out))
    assert res.status == GoalStatus.STATUS_ABORTED and f"lacks the topics {DEPTH_TOPIC}" in res.result.message
    (tmp_path / "a_file").write_text("in the way")
    res = client.run(scan_bag_path=str(scan_bag), cad_mesh_path=str(box_ply), output_dir=str(tmp_path / "a_file" / "o"),
                     view_count=4)
    assert res.status == GoalStatus.STATUS_ABORTED and "cannot create output folder" in res.result.message
    res = client.run(scan_bag_path="", cad_mesh_path=str(box_ply))
    assert res.status == GoalStatus.STATUS_ABORTED and "scan_bag_path is empty" in res.result.message
    assert {name: (out / name).read_bytes() for name in outputs(out)} == before

    res = client.run(scan_bag_path=str(scan_bag), cad_mesh_path=str(box_ply), output_dir=str(out),
                     labels_path=str(tmp_path / "no_labels.yaml"))
    assert res.status == GoalStatus.STATUS_ABORTED and "labels file" in res.result.message
    assert "no_labels.yaml" in res.result.message

    # The node still serves: the next good goal (with a labels file: a vertex in each true patch)
    # succeeds under new names, the first outputs untouched.
    names = ["thumb", "index", "middle"]
    inside = {}
    for i, name in enumerate(names):
        members = np.flatnonzero(rig.true_labels == i)
        centre = box.vertices[members].mean(axis=0)
        inside[name] = int(members[np.linalg.norm(box.vertices[members] - centre, axis=1).argmin()])
    labels = tmp_path / "labels.yaml"
    labels.write_text("".join(f"{name}: {v}\n" for name, v in inside.items()))
    res = client.run(scan_bag_path=str(scan_bag), cad_mesh_path=str(box_ply), output_dir=str(out), view_count=4,
                     labels_path=str(labels))
    assert res.result.success, res.result.message
    assert Path(res.result.keyframe_path).name == "sim_initial_1_keyframe.npz"
    kf = load_keyframe(res.result.keyframe_path)
    assert sorted(kf.names) == sorted(names)
    for name, v in inside.items():
        assert kf.names[kf.labels[v]] == name
    assert len(res.result.quality.view_indices) == 4
    assert all((out / name).read_bytes() == data for name, data in before.items())
    assert not [n for n in outputs(out) if ".tmp" in n]
    assert proc.poll() is None


def test_cancel_mid_run_leaves_no_output(tmp_path, processes, ros, scan_bag, box_ply) -> None:
    from action_msgs.msg import GoalStatus

    out = tmp_path / "out"
    proc = start_node(processes)
    client = ReconstructClient(ros)
    client.wait_ready()
    handle = client.send(scan_bag_path=str(scan_bag), cad_mesh_path=str(box_ply), output_dir=str(out),
                         view_count=12)
    assert handle.accepted
    ros.wait_until(lambda: any(f.stage == "segmenting" for f in client.feedback), 60.0, "segmenting feedback")
    cancel = handle.cancel_goal_async()
    ros.wait_until(cancel.done, 10.0, "cancel response")
    assert len(cancel.result().goals_canceling) == 1
    res = client.result(handle)
    assert res.status == GoalStatus.STATUS_CANCELED, (res.status, res.result.message)
    assert not res.result.success and "cancelled" in res.result.message
    assert all(f.stage not in ("writing", "done") for f in client.feedback)
    assert outputs(out) == []  # nothing written, not even temp files
    # Cancelled goals free the node: the next goal runs.
    res = client.run(scan_bag_path=str(scan_bag), cad_mesh_path=str(box_ply), output_dir=str(out), view_count=4)
    assert res.result.success, res.result.message
    assert proc.poll() is None
    assert processes.stop(proc) == 0  # Ctrl-C: clean exit


def test_ctrl_c_mid_run_stops_cleanly_without_output(tmp_path, processes, ros, scan_bag, box_ply) -> None:
    out = tmp_path / "out"
    proc = start_node(processes)
    client = ReconstructClient(ros)
    client.wait_ready()
    assert client.send(scan_bag_path=str(scan_bag), cad_mesh_path=str(box_ply), output_dir=str(out),
                       view_count=12).accepted
    ros.wait_until(lambda: any(f.stage == "segmenting" for f in client.feedback), 60.0, "segmenting feedback")
    t0, sent = time.monotonic(), time.time()
    assert processes.stop(proc) == 0, processes.output(proc)
    exited = time.monotonic() - t0
    log = processes.output(proc)
    m = re.search(r"\[ERROR\] \[(\d+\.\d+)\] \[reconstructor\]: reconstruction goal aborted: interrupted: "
                  r"the reconstruct node was shut down", log)
    assert m, log
    interrupted = float(m.group(1)) - sent
    print(f"SIGINT mid-run: goal interrupted after {interrupted:.2f} s, process exited after {exited:.2f} s")
    # Issue 10: stopped within 2 s whatever the node is doing. The goal is; the exit after it (executor
    # drain, thread join, interpreter teardown) took 1.7-1.9 s more at load 22-23 on 2 cores: 4 s allowed.
    assert interrupted <= 2.0 and exited <= 4.0, log
    assert outputs(out) == []


def test_parameters_default_to_the_core_and_bad_values_are_refused(tmp_path, processes, ros, box_ply,
                                                                    scan_bag) -> None:
    from rclpy.parameter import Parameter

    from ct_reconstruct.node import CORE_PARAMETERS, core_default

    start_node(processes)
    params = ros.parameter_client("/reconstructor")
    names = [p[0] for p in CORE_PARAMETERS]
    future = params.get_parameters(names)
    ros.wait_until(future.done, 10.0, "parameter values")
    from rclpy.parameter import parameter_value_to_python

    got = {n: parameter_value_to_python(v) for n, v in zip(names, future.result().values)}
    assert got == {n: core_default(s, f) for n, s, f, _ in CORE_PARAMETERS}
    for bad, reason in ((Parameter("segment.near", Parameter.Type.DOUBLE, 2.0), "segment.far"),
                        (Parameter("color.method", Parameter.Type.STRING, "paint"), "projection"),
                        (Parameter("register.min_fitness", Parameter.Type.DOUBLE, 1.5), "0..1")):
        future = params.set_parameters([bad])
        ros.wait_until(future.done, 10.0, "set parameter")
        result = future.result().results[0]
        assert not result.successful and reason in result.reason, result.reason
    # Files are read-only after start: a peer cannot point the node at another rig file or output folder.
    for name in ("rig_file", "output_dir", "data_roots"):
        value = ["/"] if name == "data_roots" else str(tmp_path / "no_rig.yaml")
        future = params.set_parameters([Parameter(name, value=value)])
        ros.wait_until(future.done, 10.0, "set parameter")
        result = future.result().results[0]
        assert not result.successful and "read-only" in result.reason, (name, result.reason)
    future = params.set_parameters([Parameter("segment.far", Parameter.Type.DOUBLE, 0.8)])
    ros.wait_until(future.done, 10.0, "set parameter")
    assert all(r.successful for r in future.result().results)
    # Outside the data roots: refused before any work, naming the field (not whether the file exists).
    client = ReconstructClient(ros)
    client.wait_ready()
    res = client.run(scan_bag_path="/etc/shadow", cad_mesh_path=str(box_ply), output_dir=str(tmp_path / "out"))
    assert not res.result.success and "scan_bag_path '/etc/shadow': outside the node's data roots" in res.result.message
    assert outputs(tmp_path / "out") == []


def test_bad_parameter_at_startup_is_named(processes) -> None:
    proc = processes.start([sys.executable, "-m", "ct_reconstruct.node", "--ros-args", "-p", "segment.near:=1.5"],
                           name="reconstruct_node")
    assert proc.wait(60) == 2
    assert "segment.near (1.5 m) must be less than segment.far" in processes.output(proc)
