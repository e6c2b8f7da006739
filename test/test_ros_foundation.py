"""The ROS 2 plumbing every stage relies on: ct_interfaces messages, services and actions across
processes, with large patches intact."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from ct_interfaces.action import Rotate  # noqa: E402
from ct_interfaces.msg import ContactFrame  # noqa: E402
from ct_interfaces.srv import GetContactFrame  # noqa: E402
from ct_ros.action_client import ActionClient  # noqa: E402

PEERS = str(Path(__file__).with_name("ros_peers.py"))
sys.path.insert(0, str(Path(__file__).parent))
from ros_peers import BOUNDARY, VERTICES, make_frame  # noqa: E402

pytestmark = pytest.mark.ros


def assert_frames_equal(got: ContactFrame, want: ContactFrame) -> None:
    """Field-by-field equality, arrays included."""
    assert got.frame_index == want.frame_index
    assert got.header.frame_id == want.header.frame_id
    assert got.mesh_hash == want.mesh_hash
    assert ((got.time_from_start.sec, got.time_from_start.nanosec)
            == (want.time_from_start.sec, want.time_from_start.nanosec))
    assert len(got.patches) == len(want.patches)
    for g, w in zip(got.patches, want.patches):
        assert g.label == w.label and g.root_only == w.root_only and g.root_vertex == w.root_vertex
        assert list(g.vertex_indices) == list(w.vertex_indices)
        assert list(g.boundary_vertices) == list(w.boundary_vertices)
        assert [(p.x, p.y, p.z) for p in g.boundary_points] == [(p.x, p.y, p.z) for p in w.boundary_points]
        assert (g.centroid.x, g.normal.z, g.area) == (w.centroid.x, w.normal.z, w.area)


def test_large_contact_frame_crosses_processes_intact(processes, ros):
    peer = processes.start([sys.executable, PEERS, "publisher"], name="publisher")
    processes.wait_for_output(peer, "publisher ready")
    received: list[ContactFrame] = []
    ros.node.create_subscription(ContactFrame, "contact_frames", received.append,
                                 QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE))
    ros.wait_until(lambda: len(received) >= 2, timeout=20, what="two ContactFrames")
    frame = received[-1]
    assert len(frame.patches[0].vertex_indices) == VERTICES
    assert len(frame.patches[0].boundary_points) == BOUNDARY
    assert_frames_equal(frame, make_frame(frame.frame_index))


def test_service_server_process_answers_get_contact_frame(processes, ros):
    peer = processes.start([sys.executable, PEERS, "service"], name="service")
    processes.wait_for_output(peer, "service ready")
    client = ros.node.create_client(GetContactFrame, "get_contact_frame")
    ros.wait_answering(client, GetContactFrame.Request(by_index=True, frame_index=0), 20.0)

    def call(**fields) -> GetContactFrame.Response:
        future = client.call_async(GetContactFrame.Request(**fields))
        ros.wait_until(future.done, timeout=20, what="GetContactFrame response")
        return future.result()

    by_index = call(by_index=True, frame_index=7)
    assert by_index.success
    assert_frames_equal(by_index.frame, make_frame(7))
    by_time = call(by_index=False, time=1.21)
    assert by_time.success and by_time.frame.frame_index == 12
    bad = call(by_index=True, frame_index=99)
    assert not bad.success and "out of range" in bad.message
    assert call(by_index=True, frame_index=0).success  # still serving after a bad request


def test_action_server_process_gives_feedback_succeeds_and_honours_cancel(processes, ros):
    peer = processes.start([sys.executable, PEERS, "action"], name="action")
    processes.wait_for_output(peer, "action ready")
    client = ActionClient(ros.node, Rotate, "rotate")
    assert client.wait_until_answering(20.0), "Rotate action server did not answer"  # rmw_fastrtps#842

    feedback: list[float] = []
    sent = client.send_goal_async(Rotate.Goal(angle=0.5),
                                  feedback_callback=lambda f: feedback.append(f.feedback.current_angle))
    ros.wait_until(sent.done, what="goal acceptance")
    handle = sent.result()
    assert handle.accepted
    result_future = handle.get_result_async()
    ros.wait_until(result_future.done, timeout=20, what="Rotate result")
    result = result_future.result()
    assert result.status == 4  # STATUS_SUCCEEDED
    assert result.result.success and result.result.final_angle == pytest.approx(0.5)
    assert len(feedback) >= 5 and feedback == sorted(feedback)

    sent = client.send_goal_async(Rotate.Goal(angle=100.0))
    ros.wait_until(sent.done, what="second goal acceptance")
    handle = sent.result()
    time.sleep(0.3)
    cancel = handle.cancel_goal_async()
    ros.wait_until(cancel.done, what="cancel response")
    assert len(cancel.result().goals_canceling) == 1
    result_future = handle.get_result_async()
    ros.wait_until(result_future.done, timeout=20, what="cancelled result")
    assert result_future.result().status == 5  # STATUS_CANCELED
    assert result_future.result().result.final_angle < 100.0



class PausingHandle:
    """rclpy's action client handle, pausing after each goal request is sent, as a preempted thread would."""

    def __init__(self, handle) -> None:
        self._handle = handle

    def __getattr__(self, name):
        return getattr(self._handle, name)

    def __enter__(self):
        return self._handle.__enter__()

    def __exit__(self, *exc):
        return self._handle.__exit__(*exc)

    def send_goal_request(self, request):
        sequence_number = self._handle.send_goal_request(request)
        time.sleep(0.3)  # the response arrives and an executor thread takes it meanwhile
        return sequence_number


def test_goal_response_taken_while_the_request_is_recorded_still_completes(processes, ros):
    """rclpy 7.1 drops such a response ("Ignoring unexpected goal response") and the goal hangs."""
    peer = processes.start([sys.executable, PEERS, "action"], name="action")
    processes.wait_for_output(peer, "action ready")
    client = ActionClient(ros.node, Rotate, "rotate")
    # a first response lost to discovery (rmw_fastrtps#842) would look like the race tested here
    assert client.wait_until_answering(20.0), "Rotate action server did not answer"
    client._client_handle = PausingHandle(client._client_handle)
    for i in range(3):
        sent = client.send_goal_async(Rotate.Goal(angle=0.0))  # already there: the server answers at once
        ros.wait_until(sent.done, timeout=10, what=f"goal response {i}")
        result = sent.result().get_result_async()
        ros.wait_until(result.done, timeout=10, what=f"result {i}")
        assert result.result().result.success
