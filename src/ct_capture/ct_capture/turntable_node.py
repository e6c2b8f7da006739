"""ROS 2 node `turntable`: the Dynamixel XM430 turntable as the `/turntable/rotate` action and
`/turntable/joint_states`.

The node only converts parameters and messages; `ct_capture.turntable.Turntable` does the work over
`ct_capture.dynamixel.DynamixelBus`. With `sim:=true` it starts an in-process XM430 emulator on a
pseudo-terminal and connects to it, so the simulated rig runs the same node and driver code as hardware.
"""
from __future__ import annotations

import math
import sys
import time

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ct_capture.dynamixel import OPERATING_MODES, DynamixelBus
from ct_capture.topics import JOINT_STATES_TOPIC, REBOOT_SERVICE, ROTATE_ACTION, TURNTABLE_JOINT
from ct_capture.turntable import RotationCanceled, Turntable, TurntableError
from ct_capture.xm430_emulator import Xm430Emulator
from ct_interfaces.action import Rotate
from ct_ros.goals import Finished, GoalContext, Outcome
from ct_ros.params import Param, ParameterError, ParameterTable, at_least, finite, non_negative, positive
from ct_ros.runtime import CtNode, run_node

FEEDBACK_PERIOD = 0.05  # seconds between Rotate feedback messages
HEALTH_PERIOD = 1.0  # seconds between Hardware Error Status polls
MAX_GOAL_TIMEOUT = 600.0  # seconds: a turn takes about a second; 1e9 would wait until cancelled

# Read-only: the bus and the servo's setup are fixed while the node runs.
PARAMETERS = [
    Param("port", "/dev/ttyUSB0", "serial port of the U2D2 / USB2Dynamixel adapter (ignored when sim)", read_only=True),
    Param("baud_rate", 57600, "bus baud rate, the servo's Baud Rate setting (XM430 default 57600)", positive, True),
    Param("servo_id", 1, "Dynamixel id of the turntable servo", at_least(0), True),
    Param("operating_mode", "position", f"one of {sorted(OPERATING_MODES)}", read_only=True),
    Param("profile_velocity", 3.0, "profile velocity, rad/s (XM430-W210 limit 7.9)", positive, True),
    Param("profile_acceleration", 10.0, "profile acceleration, rad/s^2", positive, True),
    Param("position_tolerance", 0.01, "a rotation is done within this many radians of the goal", positive, True),
    Param("settle_time", 0.1, "seconds the plate must rest within tolerance before a rotation is done",
          non_negative, True),
    Param("rotate_timeout", 10.0, "seconds before a rotation is given up (goal timeout 0 uses this)", positive, True),
    Param("comm_retries", 3, "retries of a failed bus transaction before it is an error", at_least(0), True),
    Param("packet_timeout", 0.05, "seconds to wait for a status packet (raise for slow USB adapters or emulators)",
          positive, True),
    Param("zero_offset", 0.0, "servo angle, radians, that is the plate's zero", finite, True),
    Param("joint_state_rate", 30.0, "joint state publishing rate, Hz", positive, True),
    Param("sim", False, "start an in-process XM430 emulator and connect to its pseudo-terminal", None, True),
]


class TurntableNode(CtNode):
    """Serves Rotate goals one at a time and publishes the plate's joint state."""

    def __init__(self) -> None:
        super().__init__("turntable")
        p = ParameterTable(self, PARAMETERS).values()

        self._emulator: Xm430Emulator | None = None
        port = p["port"]
        if p["sim"]:
            self._emulator = Xm430Emulator(servo_id=p["servo_id"], baud_rate=p["baud_rate"])
            port = self._emulator.start()
            self.get_logger().info(f"sim: XM430 emulator (id {p['servo_id']}) on {port}")
        try:
            self.turntable = Turntable(
                DynamixelBus(port, baud_rate=p["baud_rate"], retries=p["comm_retries"],
                             packet_timeout=p["packet_timeout"]),
                servo_id=p["servo_id"], mode=p["operating_mode"], profile_velocity=p["profile_velocity"],
                profile_acceleration=p["profile_acceleration"], position_tolerance=p["position_tolerance"],
                settle_time=p["settle_time"], zero_offset=p["zero_offset"], rotate_timeout=p["rotate_timeout"])
        except ValueError as exc:  # the turntable's own checks (operating mode, limits) name the parameter
            if self._emulator is not None:
                self._emulator.stop()
            raise ParameterError(str(exc)) from exc
        self._last_fault = ""

        self._joint_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, 10)
        self._action = self.single_goal_server(Rotate, ROTATE_ACTION, self._rotate, "rotate",
                                               accept=self._check_goal, callback_group=ReentrantCallbackGroup())
        polling = MutuallyExclusiveCallbackGroup()
        self.create_timer(1.0 / p["joint_state_rate"], self._publish_joint_state, callback_group=polling)
        self.create_timer(HEALTH_PERIOD, self._poll_health, callback_group=polling)
        self.create_service(Trigger, REBOOT_SERVICE, self._reboot)

        try:
            self.turntable.connect()
            self.get_logger().info(
                f"turntable ready on {port} ({self.turntable.model.name}, id {p['servo_id']}, "
                f"{p['operating_mode']} mode, {p['profile_velocity']} rad/s, "
                f"{p['profile_acceleration']} rad/s^2): torque on")
        except TurntableError as exc:
            # keep serving: the next goal tries to connect again (servo powered later, cable replugged)
            self._report_fault(str(exc))

    def _report_fault(self, message: str) -> None:
        """Log a fault once (the same fault is not repeated every poll)."""
        if message != self._last_fault:
            self.get_logger().error(message)
            self._last_fault = message

    def _check_goal(self, goal: Rotate.Goal) -> str | None:
        """Why a goal cannot run (outside the operating mode's range, a timeout not finite or too long), else None."""
        if not math.isfinite(goal.timeout) or goal.timeout > MAX_GOAL_TIMEOUT:
            return (f"timeout {goal.timeout} s: expected up to {MAX_GOAL_TIMEOUT:g} s (0 or less: parameter "
                    "rotate_timeout)")
        try:
            self.turntable.check_angle(goal.angle)
        except ValueError as exc:
            return str(exc)
        return None

    def _rotate(self, ctx: GoalContext) -> Finished:
        """Run one rotation; feedback while it moves; succeed, cancel or abort with a message."""
        goal = ctx.request
        result = Rotate.Result()
        last_feedback = [0.0]

        def feedback(angle: float, moving: bool) -> None:
            now = time.monotonic()
            if now - last_feedback[0] >= FEEDBACK_PERIOD:
                last_feedback[0] = now
                ctx.publish_feedback(Rotate.Feedback(current_angle=angle, moving=moving))

        outcome = Outcome.ABORTED
        try:
            result.final_angle = self.turntable.rotate_to(
                goal.angle, timeout=goal.timeout if goal.timeout > 0 else None, feedback_cb=feedback,
                should_cancel=lambda: ctx.cancel_requested or self.stopping)
            result.success = True
            result.message = f"reached {result.final_angle:.4f} rad (goal {goal.angle:.4f} rad)"
            self._last_fault = ""
            outcome = Outcome.SUCCEEDED
        except RotationCanceled as exc:
            result.final_angle = exc.angle
            result.message = str(exc)
            if ctx.cancel_requested:
                outcome = Outcome.CANCELED
            else:
                result.message += " (node shutting down)"
        except (TurntableError, ValueError) as exc:
            result.message = str(exc)
            result.final_angle = self._angle_or_nan()
            self._report_fault(result.message)
        return Finished(outcome, result)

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
        with self._action.reserved() as free:
            if not free:
                response.success = False
                response.message = "not rebooted: the node is shutting down" if self.stopping \
                    else "not rebooted: a rotation is running"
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
        self.get_logger().info(f"reboot: {response.message}")
        return response

    def _publish_joint_state(self) -> None:
        if not self.turntable.connected or self.stopping:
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
        if not self.turntable.connected or self.stopping:
            return
        try:
            self.turntable.check_health()
        except TurntableError as exc:
            self._report_fault(str(exc))

    def destroy_node(self) -> None:
        """Torque off, close the port, stop the emulator, then destroy the node."""
        if not self.stopping:
            self.begin_shutdown("the turntable node is destroyed")
        torque_off = self.turntable.torque_off()
        self.turntable.close()
        self.get_logger().info("shutdown: torque off" if torque_off
                               else "shutdown: could not confirm torque off (servo not answering)")
        if self._emulator is not None:
            self._emulator.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the turntable node until Ctrl-C (exit codes: ct_ros.runtime)."""
    return run_node(TurntableNode, "turntable", args)


if __name__ == "__main__":
    sys.exit(main())
