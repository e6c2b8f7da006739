"""The turntable node across processes: the node (child process) drives the emulator (another child,
controlled over its socket: it does not share this process's GIL with the ROS harness)."""
from __future__ import annotations

import math
import sys
import threading
import time

import pytest
from emulator_process import start_emulator

pytestmark = pytest.mark.ros

TOLERANCE = 0.005
FAST = ["-p", "profile_velocity:=6.0", "-p", "profile_acceleration:=40.0", "-p", f"position_tolerance:={TOLERANCE}",
        "-p", "settle_time:=0.02", "-p", "joint_state_rate:=50.0",
        # 2 shared cores: a status packet can be late even from an emulator in its own process
        "-p", "packet_timeout:=0.25"]


@pytest.fixture
def emulator(processes, tmp_path):
    return start_emulator(processes, tmp_path)


class Client:
    """Rotate action client + joint state recorder on the test's ROS node."""

    def __init__(self, ros) -> None:
        from sensor_msgs.msg import JointState

        from ct_interfaces.action import Rotate
        from ct_ros.action_client import ActionClient

        self.ros = ros
        self.Rotate = Rotate
        self.action = ActionClient(ros.node, Rotate, "/turntable/rotate")
        self.joint_states: list[tuple[float, float, float]] = []  # (receive time, position, velocity)
        self._lock = threading.Lock()
        ros.node.create_subscription(JointState, "/turntable/joint_states", self._on_joint_state, 10)
        from std_srvs.srv import Trigger

        # Created now, so discovery has matched it by the time a test reboots (rmw_fastrtps#842).
        self._reboot = ros.node.create_client(Trigger, "/turntable/reboot")
        assert self.action.wait_until_answering(20.0), "/turntable/rotate server not answering"

    def _on_joint_state(self, msg) -> None:
        assert list(msg.name) == ["turntable"]
        with self._lock:
            self.joint_states.append((time.monotonic(), msg.position[0], msg.velocity[0]))

    def send(self, angle: float, timeout: float = 0.0, feedback=None):
        """Send a goal; returns the goal handle (accepted or not)."""
        future = self.action.send_goal_async(self.Rotate.Goal(angle=angle, timeout=timeout), feedback_callback=feedback)
        self.ros.wait_until(future.done, what=f"goal {angle} response")
        return future.result()

    def result(self, handle, timeout: float = 15.0):
        future = handle.get_result_async()
        self.ros.wait_until(future.done, timeout=timeout, what="rotate result")
        return future.result()

    def reboot(self, timeout: float = 15.0):
        """Call /turntable/reboot; returns the Trigger response."""
        from std_srvs.srv import Trigger

        client = self._reboot
        self.ros.wait_until(client.service_is_ready, what="/turntable/reboot service")
        future = client.call_async(Trigger.Request())
        self.ros.wait_until(future.done, timeout=timeout, what="reboot response")
        return future.result()


def start_node(processes, *params: str):
    proc = processes.start([sys.executable, "-m", "ct_capture.turntable_node", "--ros-args", *FAST, *params],
                           name="turntable_node")
    return proc


def test_node_rotates_tracks_cancels_refuses_and_turns_torque_off(processes, ros, emulator):
    from action_msgs.msg import GoalStatus

    # the default profile (3 rad/s, 10 rad/s^2): slow enough that a cancel lands mid-motion on a busy host
    proc = start_node(processes, "-p", f"port:={emulator.port}", "-p", "profile_velocity:=3.0",
                      "-p", "profile_acceleration:=10.0")
    processes.wait_for_output(proc, r"turntable ready .*3.0 rad/s, 10.0 rad/s\^2\): torque on")
    assert emulator.state.torque_enabled
    client = Client(ros)

    # a rotation lands within tolerance; joint states follow it; feedback arrives
    feedback = []
    handle = client.send(2.0, feedback=lambda msg: feedback.append(msg.feedback.current_angle))
    assert handle.accepted
    t_goal = time.monotonic()
    res = client.result(handle)
    assert res.status == GoalStatus.STATUS_SUCCEEDED and res.result.success, res.result.message
    assert abs(res.result.final_angle - 2.0) <= TOLERANCE
    assert emulator.state.position * 2 * math.pi / 4096 == pytest.approx(2.0, abs=TOLERANCE)
    assert feedback and any(0.1 < a < 1.9 for a in feedback)
    # Joint states sampled in motion may still be in flight after the result on a loaded host: wait for
    # one at rest at the goal (never arriving fails), then check the motion was seen on the way.
    ros.wait_until(lambda: client.joint_states and abs(client.joint_states[-1][1] - 2.0) <= TOLERANCE
                   and client.joint_states[-1][2] == 0.0, what="joint states at rest at the goal")
    with client._lock:
        during = [(p, v) for t, p, v in client.joint_states if t >= t_goal]
    assert any(0.2 < p < 1.8 and v > 0.5 for p, v in during)  # seen in motion, with velocity

    # out of the position mode's range: refused; the node keeps serving
    assert not client.send(7.0).accepted
    assert not client.send(-0.5).accepted
    # a timeout that would wait until cancelled: refused (issue 10, like Scan's settle_time)
    for timeout in (1e9, float("nan"), float("inf")):
        assert not client.send(1.0, timeout=timeout).accepted, timeout

    # a second goal while one runs is refused; cancel stops the plate where it is
    handle = client.send(5.5)
    assert handle.accepted
    assert not client.send(1.0).accepted
    ros.wait_until(lambda: emulator.state.moving, what="motion start")
    time.sleep(0.15)
    cancel = handle.cancel_goal_async()
    ros.wait_until(cancel.done, what="cancel response")
    res = client.result(handle)
    assert res.status == GoalStatus.STATUS_CANCELED and not res.result.success
    assert 2.0 < res.result.final_angle < 5.5 and "canceled" in res.result.message
    assert not emulator.state.moving and emulator.state.torque_enabled

    # and it serves the next goal
    res = client.result(client.send(0.25))
    assert res.result.success and abs(res.result.final_angle - 0.25) <= TOLERANCE

    # Ctrl-C during a rotation: the plate stops, the goal is aborted (the client hears it), torque off
    handle = client.send(5.0)
    result = handle.get_result_async()  # asked before the node goes away
    ros.wait_until(lambda: emulator.state.moving, what="motion start")
    assert processes.stop(proc) == 0
    ros.wait_until(result.done, timeout=5, what="aborted result")
    res = result.result()
    assert res.status == GoalStatus.STATUS_ABORTED and "node shutting down" in res.result.message
    assert not emulator.state.torque_enabled and not emulator.state.moving
    assert "shutdown: torque off" in processes.output(proc)
    assert "never retrieved" not in processes.output(proc) and "Traceback" not in processes.output(proc)


def test_node_survives_unplug_and_hardware_error(processes, ros, emulator):
    from action_msgs.msg import GoalStatus

    proc = start_node(processes, "-p", f"port:={emulator.port}", "-p", "comm_retries:=3")
    processes.wait_for_output(proc, r"turntable ready")
    client = Client(ros)

    # the USB adapter vanishes mid-goal (the kernel hangs its tty up: the pty's master side closes):
    # the goal is aborted with the driver's clear error; the node is still there and still serving
    handle = client.send(5.0)
    ros.wait_until(lambda: emulator.state.moving, what="motion start")
    emulator.vanish()
    res = client.result(handle)
    assert res.status == GoalStatus.STATUS_ABORTED and not res.result.success
    assert "port error: [Errno 5] Input/output error" in res.result.message, res.result.message
    assert emulator.port in res.result.message and math.isnan(res.result.final_angle)
    processes.wait_for_output(proc, r"\[ERROR\].*communication failed")
    assert proc.poll() is None
    res = client.result(client.send(1.0))  # no adapter yet: aborted, not crashed
    assert res.status == GoalStatus.STATUS_ABORTED and "cannot" in res.result.message, res.result.message
    emulator.reappear()  # plugged in again (a new tty behind the same link): the next goal reconnects
    res = client.result(client.send(1.0))
    assert res.result.success, res.result.message
    assert emulator.state.torque_enabled

    # hardware error: polled and logged, torque off, goals aborted with the decoded bits
    emulator.inject_hardware_error(0x20)
    processes.wait_for_output(proc, r"\[ERROR\].*overload error \(0x20\)", timeout=5)
    res = client.result(client.send(2.0))
    assert res.status == GoalStatus.STATUS_ABORTED and "overload error" in res.result.message
    assert not emulator.state.torque_enabled
    n = len(client.joint_states)
    ros.wait_until(lambda: len(client.joint_states) > n + 5, what="joint states during the hardware error")
    assert proc.poll() is None

    # /turntable/reboot (std_srvs/Trigger) clears it: the reboot instruction, then the servo is set up again
    response = client.reboot()
    assert response.success, response.message
    assert "torque on" in response.message and emulator.state.hardware_error_status == 0
    assert emulator.state.torque_enabled
    res = client.result(client.send(2.0))
    assert res.result.success and abs(res.result.final_angle - 2.0) <= TOLERANCE, res.result.message
    assert processes.stop(proc) == 0
    assert "Traceback" not in processes.output(proc)


def test_sim_parameter_runs_an_in_process_emulator(processes, ros):
    proc = start_node(processes, "-p", "sim:=true", "-p", "operating_mode:=extended_position")
    processes.wait_for_output(proc, r"sim: XM430 emulator .* on /dev/")
    processes.wait_for_output(proc, r"turntable ready .*extended_position mode")
    client = Client(ros)
    res = client.result(client.send(7.0))  # beyond one turn: fine in extended position mode
    assert res.result.success and abs(res.result.final_angle - 7.0) <= TOLERANCE
    ros.wait_until(lambda: client.joint_states and abs(client.joint_states[-1][1] - 7.0) <= TOLERANCE,
                   what="joint state at 7 rad")
    assert processes.stop(proc) == 0
    assert "shutdown: torque off" in processes.output(proc)


def test_bad_parameter_exits_with_a_clear_error(processes):
    proc = start_node(processes, "-p", "sim:=true", "-p", "operating_mode:=velocity")
    assert proc.wait(20) == 2  # ct_ros exit-code policy: 2 = bad parameters
    assert "operating mode 'velocity' is not one of" in processes.output(proc)


def test_node_against_a_standalone_emulator_process(processes, ros, tmp_path):
    """The sim rig's other route: `python -m ct_capture.xm430_emulator` in its own process."""
    from ct_capture.dynamixel import DynamixelBus, Xm430

    emu = processes.start([sys.executable, "-m", "ct_capture.xm430_emulator", "--port-file",
                           str(tmp_path / "port")], name="emulator")
    port = processes.wait_for_output(emu, r"on (/dev/\S+)").group(1)
    proc = start_node(processes, "-p", f"port:={port}")
    processes.wait_for_output(proc, r"turntable ready")
    client = Client(ros)
    res = client.result(client.send(math.pi / 6))
    assert res.result.success and abs(res.result.final_angle - math.pi / 6) <= TOLERANCE
    assert processes.stop(proc) == 0
    # ask the servo itself, over the protocol, what the node left behind
    bus = DynamixelBus(port)
    bus.open()
    servo = Xm430(bus, 1)
    assert not servo.torque_enabled()
    assert abs(servo.present_position() - round(4096 / 12)) <= 1
    bus.close()
