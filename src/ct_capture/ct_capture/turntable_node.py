"""ROS 2 node `turntable`: the Dynamixel XM430 turntable as the `/turntable/rotate` action and
`/turntable/joint_states`.

The node only converts parameters and messages; `ct_capture.turntable.Turntable` does the work over
`ct_capture.dynamixel.DynamixelBus`. With `sim:=true` it starts an in-process XM430 emulator on a
pseudo-terminal and connects to it, so the simulated rig runs the same node and driver code as hardware.
"""
from __future__ import annotations

import signal
import sys
import threading
import time

import rclpy
from ct_interfaces.action import Rotate
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ct_capture.dynamixel import OPERATING_MODES, DynamixelBus
from ct_capture.topics import JOINT_STATES_TOPIC, ROTATE_ACTION, TURNTABLE_JOINT
from ct_capture.turntable import RotationCanceled, Turntable, TurntableError
from ct_capture.xm430_emulator import Xm430Emulator

FEEDBACK_PERIOD = 0.05  # seconds between Rotate feedback messages
HEALTH_PERIOD = 1.0  # seconds between Hardware Error Status polls


class TurntableNode(Node):
    """Serves Rotate goals one at a time and publishes the plate's joint state."""

    def __init__(self) -> None:
        super().__init__("turntable")
        S, I, D, B = (ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_INTEGER,
                      ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_BOOL)
        params = {
            "port": ("/dev/ttyUSB0", S, "serial port of the U2D2 / USB2Dynamixel adapter (ignored when sim)"),
            "baud_rate": (57600, I, "bus baud rate, the servo's Baud Rate setting (XM430 default 57600)"),
            "servo_id": (1, I, "Dynamixel id of the turntable servo"),
            "operating_mode": ("position", S, f"one of {sorted(OPERATING_MODES)}"),
            "profile_velocity": (3.0, D, "profile velocity, rad/s (XM430-W210 limit 7.9)"),
            "profile_acceleration": (10.0, D, "profile acceleration, rad/s^2"),
            "position_tolerance": (0.01, D, "a rotation is done within this many radians of the goal"),
            "settle_time": (0.1, D, "seconds the plate must rest within tolerance before a rotation is done"),
            "rotate_timeout": (10.0, D, "seconds before a rotation is given up (goal timeout 0 uses this)"),
            "comm_retries": (3, I, "retries of a failed bus transaction before it is an error"),
            "packet_timeout": (0.05, D, "seconds to wait for a status packet (raise for slow USB adapters or emulators)"),
            "zero_offset": (0.0, D, "servo angle, radians, that is the plate's zero"),
            "joint_state_rate": (30.0, D, "joint state publishing rate, Hz"),
            "sim": (False, B, "start an in-process XM430 emulator and connect to its pseudo-terminal"),
        }
        for name, (default, kind, text) in params.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=text, type=kind, read_only=True))
        p = {name: self.get_parameter(name).value for name in params}
        if p["joint_state_rate"] <= 0:
            raise ValueError(f"parameter joint_state_rate must be > 0 Hz, got {p['joint_state_rate']}")

        self._emulator: Xm430Emulator | None = None
        port = p["port"]
        if p["sim"]:
            self._emulator = Xm430Emulator(servo_id=p["servo_id"], baud_rate=p["baud_rate"])
            port = self._emulator.start()
            self.get_logger().info(f"sim: XM430 emulator (id {p['servo_id']}) on {port}")
        self.turntable = Turntable(
            DynamixelBus(port, baud_rate=p["baud_rate"], retries=p["comm_retries"],
                         packet_timeout=p["packet_timeout"]),
            servo_id=p["servo_id"], mode=p["operating_mode"], profile_velocity=p["profile_velocity"],
            profile_acceleration=p["profile_acceleration"], position_tolerance=p["position_tolerance"],
            settle_time=p["settle_time"], zero_offset=p["zero_offset"], rotate_timeout=p["rotate_timeout"])
        self._busy = threading.Lock()
        self._stopping = threading.Event()
        self._last_fault = ""

        self._joint_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, 10)
        self._action = ActionServer(
            self, Rotate, ROTATE_ACTION, execute_callback=self._execute, goal_callback=self._on_goal,
            cancel_callback=lambda _: CancelResponse.ACCEPT, callback_group=ReentrantCallbackGroup())
        polling = MutuallyExclusiveCallbackGroup()
        self.create_timer(1.0 / p["joint_state_rate"], self._publish_joint_state, callback_group=polling)
        self.create_timer(HEALTH_PERIOD, self._poll_health, callback_group=polling)
        self.create_service(Trigger, "~/reboot", self._reboot)

        try:
            self.turntable.connect()
            self.get_logger().info(
                f"turntable ready on {port} ({self.turntable.model.name}, id {p['servo_id']}, {p['operating_mode']} mode, "
                f"{p['profile_velocity']} rad/s, {p['profile_acceleration']} rad/s^2): torque on")
        except TurntableError as exc:
            # keep serving: the next goal tries to connect again (servo powered later, cable replugged)
            self._report_fault(str(exc))

    def _report_fault(self, message: str) -> None:
        """Log a fault once (the same fault is not repeated every poll)."""
        if message != self._last_fault:
            self.get_logger().error(message)
            self._last_fault = message

    def _on_goal(self, goal: Rotate.Goal) -> GoalResponse:
        """Accept one goal at a time, inside the operating mode's range."""
        if self._stopping.is_set():
            return GoalResponse.REJECT
        try:
            self.turntable.check_angle(goal.angle)
        except ValueError as exc:
            self.get_logger().warning(f"rejected rotate goal: {exc}")
            return GoalResponse.REJECT
        if not self._busy.acquire(blocking=False):
            self.get_logger().warning(f"rejected rotate goal to {goal.angle:.4f} rad: a rotation is running")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _execute(self, goal_handle) -> Rotate.Result:
        """Run one rotation; feedback while it moves; succeed, cancel or abort with a message."""
        try:
            return self._rotate(goal_handle)
        finally:
            self._busy.release()

    def _rotate(self, goal_handle) -> Rotate.Result:
        goal = goal_handle.request
        result = Rotate.Result()
        last_feedback = [0.0]

        def feedback(angle: float, moving: bool) -> None:
            now = time.monotonic()
            if now - last_feedback[0] >= FEEDBACK_PERIOD:
                last_feedback[0] = now
                goal_handle.publish_feedback(Rotate.Feedback(current_angle=angle, moving=moving))

        try:
            result.final_angle = self.turntable.rotate_to(
                goal.angle, timeout=goal.timeout if goal.timeout > 0 else None, feedback_cb=feedback,
                should_cancel=lambda: goal_handle.is_cancel_requested or self._stopping.is_set())
            result.success = True
            result.message = f"reached {result.final_angle:.4f} rad (goal {goal.angle:.4f} rad)"
            self._last_fault = ""
            goal_handle.succeed()
        except RotationCanceled as exc:
            result.final_angle = exc.angle
            result.message = str(exc)
            if goal_handle.is_cancel_requested:
                goal_handle.canceled()
            else:
                result.message += " (node shutting down)"
                goal_handle.abort()
        except (TurntableError, ValueError) as exc:
            result.message = str(exc)
            result.final_angle = self._angle_or_nan()
            self._report_fault(result.message)
            goal_handle.abort()
        self.get_logger().info(f"rotate {goal.angle:.4f} rad: {result.message}")
        return result

    def _angle_or_nan(self) -> float:
        """The plate angle if the servo still answers, else NaN."""
        if not self.turntable.connected:
            return float("nan")
        try:
            return self.turntable.angle()
        except Exception:  # noqa: BLE001 - best effort after a fault
            return float("nan")

    def _reboot(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """`~/reboot`: the reboot instruction clears a hardware error; the turntable is set up again."""
        if self._stopping.is_set() or not self._busy.acquire(blocking=False):
            response.success = False
            response.message = "not rebooted: a rotation is running" if not self._stopping.is_set() \
                else "not rebooted: the node is shutting down"
            return response
        try:
            self.turntable.reboot()
            response.success = True
            response.message = f"servo rebooted ({self.turntable.model.name}): no hardware error, torque on"
            self._last_fault = ""
        except TurntableError as exc:
            response.success = False
            response.message = f"reboot did not clear the fault: {exc}"
            self._report_fault(str(exc))
        finally:
            self._busy.release()
        self.get_logger().info(f"reboot: {response.message}")
        return response

    def _publish_joint_state(self) -> None:
        if not self.turntable.connected or self._stopping.is_set():
            return  # nothing to read; a new goal reconnects
        try:
            angle, velocity, _ = self.turntable.state()
        except TurntableError as exc:
            self._report_fault(str(exc))
            return
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = [TURNTABLE_JOINT]
        msg.position = [angle]
        msg.velocity = [velocity]
        self._joint_pub.publish(msg)

    def _poll_health(self) -> None:
        if not self.turntable.connected or self._stopping.is_set():
            return
        try:
            self.turntable.check_health()
        except TurntableError as exc:
            self._report_fault(str(exc))

    @property
    def busy(self) -> bool:
        """A goal is accepted or running."""
        return self._busy.locked()

    def begin_shutdown(self) -> None:
        """Stop accepting goals; a running rotation stops where it is and its goal is aborted."""
        self._stopping.set()

    def destroy_node(self) -> None:
        """Torque off, close the port, stop the emulator, then destroy the node."""
        self._stopping.set()
        torque_off = self.turntable.torque_off()
        self.turntable.close()
        self.get_logger().info("shutdown: torque off" if torque_off
                               else "shutdown: could not confirm torque off (servo not answering)")
        if self._emulator is not None:
            self._emulator.stop()
        super().destroy_node()


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _drain(executor: MultiThreadedExecutor, node: TurntableNode, timeout: float = 5.0) -> None:
    """Spin until a running rotation has stopped and its aborted result has gone out to the client."""
    deadline = time.monotonic() + timeout
    try:
        while node.busy and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for _ in range(5):
            executor.spin_once(timeout_sec=0.02)
    except Exception:  # noqa: BLE001 - the context is already shut down: nothing left to deliver
        pass


def main(args=None) -> int:
    """Run the turntable node until Ctrl-C; exits 1 on bad parameters."""
    # SIGINT/SIGTERM arrive as KeyboardInterrupt (the timers wake the executor), so the context is still
    # valid while the node stops a running rotation, aborts its goal and turns torque off.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
    node = None
    executor = MultiThreadedExecutor()
    code = 0
    try:
        node = TurntableNode()
        executor.add_node(node)
        executor.spin()
    except (ValueError, TurntableError) as exc:
        rclpy.logging.get_logger("turntable").error(str(exc))
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.begin_shutdown()
            _drain(executor, node)
        # rclpy 7.1's Executor.shutdown() does not wait for dispatched callbacks (its wait is unreachable):
        # wait for the worker pool first, so no callback touches the executor or node once destroyed.
        pool = getattr(executor, "_executor", None)
        if pool is not None:
            pool.shutdown(wait=True)
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
