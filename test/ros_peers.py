"""Peer processes for the foundation tests: a ContactFrame publisher, a GetContactFrame server and
a Rotate action server, each a small node run as `python ros_peers.py ROLE`."""
from __future__ import annotations

import array
import sys
import time

import rclpy
from geometry_msgs.msg import Point
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from ct_interfaces.action import Rotate
from ct_interfaces.msg import ContactFrame, ContactPatch
from ct_interfaces.srv import GetContactFrame

VERTICES = 50_000
BOUNDARY = 2_000


def make_frame(index: int) -> ContactFrame:
    """A deterministic frame with one large patch (50k vertex indices, 2k boundary points)."""
    frame = ContactFrame()
    frame.header.frame_id = "object"
    frame.frame_index = index
    frame.time_from_start.sec = index // 10
    frame.time_from_start.nanosec = (index % 10) * 100_000_000
    frame.mesh_hash = "sha256:" + "ab" * 32
    patch = ContactPatch()
    patch.label = "palm"
    patch.vertex_indices = array.array("I", range(index, index + 3 * VERTICES, 3))
    patch.boundary_points = [Point(x=0.001 * i, y=-0.002 * i, z=0.5 + index) for i in range(BOUNDARY)]
    patch.boundary_vertices = array.array("I", range(7, 7 + BOUNDARY))
    patch.root_vertex = 12345 + index
    patch.root_point = Point(x=0.1, y=0.2, z=0.3)
    patch.centroid = Point(x=0.01, y=0.02, z=0.03)
    patch.normal.z = 1.0
    patch.area = 1.5e-3
    frame.patches = [patch, ContactPatch(label="thumb", root_only=True, root_vertex=3)]
    return frame


class FramePublisher(Node):
    """Publishes make_frame(i) twice a second."""

    def __init__(self) -> None:
        super().__init__("frame_publisher")
        qos = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(ContactFrame, "contact_frames", qos)
        self.index = 0
        self.create_timer(0.5, self.tick)
        print("publisher ready", flush=True)

    def tick(self) -> None:
        self.pub.publish(make_frame(self.index))
        self.index += 1


class FrameServer(Node):
    """Answers GetContactFrame for a series of 20 frames at 10 fps."""

    def __init__(self) -> None:
        super().__init__("frame_server")
        self.create_service(GetContactFrame, "get_contact_frame", self.on_request)
        print("service ready", flush=True)

    def on_request(self, request: GetContactFrame.Request,
                   response: GetContactFrame.Response) -> GetContactFrame.Response:
        index = request.frame_index if request.by_index else round(request.time * 10)
        if not 0 <= index < 20:
            response.success = False
            response.message = f"frame {index} out of range [0, 20)"
            return response
        response.success = True
        response.frame = make_frame(index)
        return response


class RotateServer(Node):
    """A Rotate action that moves at 1 rad/s with feedback, and honours cancel."""

    def __init__(self) -> None:
        super().__init__("rotate_server")
        self.angle = 0.0
        self.server = ActionServer(self, Rotate, "rotate", self.execute,
                                   goal_callback=lambda goal: GoalResponse.ACCEPT,
                                   cancel_callback=lambda handle: CancelResponse.ACCEPT,
                                   callback_group=ReentrantCallbackGroup())
        print("action ready", flush=True)

    def execute(self, handle) -> Rotate.Result:
        target = handle.request.angle
        result = Rotate.Result()
        step = 0.05
        while abs(target - self.angle) > 1e-9:
            if handle.is_cancel_requested:
                handle.canceled()
                result.message = "cancelled"
                result.final_angle = self.angle
                return result
            self.angle += max(-step, min(step, target - self.angle))
            handle.publish_feedback(Rotate.Feedback(current_angle=self.angle, moving=True))
            time.sleep(0.05)
        handle.succeed()
        result.success = True
        result.final_angle = self.angle
        return result


ROLES = {"publisher": FramePublisher, "service": FrameServer, "action": RotateServer}


def main() -> None:
    """Run the node named by argv[1] until Ctrl-C or external shutdown."""
    rclpy.init()
    node = ROLES[sys.argv[1]]()
    executor = MultiThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
