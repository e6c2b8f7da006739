"""ct_ros: parameter tables, the single-goal server, run_node's exit codes and stop, package resources."""
from __future__ import annotations

import signal
import sys
import textwrap
import time

import pytest

from ct_ros import resources


# -- resources (ROS-free) --------------------------------------------------------------------------
def test_share_files_and_interfaces_are_found_on_this_install() -> None:
    assert (resources.share_dir("ct_interfaces") / "package.xml").is_file()
    assert resources.share_file("ct", "config/scan.yaml").name == "scan.yaml"
    names = [p.stem for p in resources.interface_files("msg")]
    assert "ContactFrame" in names and "ScanView" in names
    assert resources.interface_file("action", "Scan").read_text().count("---") == 2


def test_a_missing_resource_names_the_package_and_where_it_looked() -> None:
    with pytest.raises(resources.ResourceError, match=r"config/nope.yaml of package 'ct': looked in"):
        resources.share_file("ct", "config/nope.yaml")
    with pytest.raises(resources.ResourceError, match="cannot find package 'no_such_pkg'"):
        resources.share_dir("no_such_pkg")


def test_one_typestore_knows_every_ct_interfaces_message() -> None:
    store = resources.typestore()
    assert store is resources.typestore()  # built once
    for path in resources.interface_files("msg"):
        assert f"ct_interfaces/msg/{path.stem}" in store.types
    assert "sensor_msgs/msg/Image" in store.types


# -- parameter tables -----------------------------------------------------------------------------
@pytest.fixture
def node(ros):
    return ros.node


def test_a_table_refuses_bad_values_at_set_time_and_keeps_the_old_one(node) -> None:
    from rclpy.parameter import Parameter

    from ct_ros.params import Param, ParameterTable, in_range, one_of, positive

    table = ParameterTable(node, [Param("rate", 2.0, "Hz", positive), Param("mode", "a", "mode", one_of("ab")),
                                  Param("count", 3, "n", in_range(1, 10))],
                           check=lambda v: [] if v["count"] < 9 or v["mode"] == "b" else ["count 9+ needs mode b"])
    assert table.values() == {"rate": 2.0, "mode": "a", "count": 3}
    result = node.set_parameters([Parameter("rate", value=-1.0)])[0]
    assert not result.successful and result.reason == "parameter rate -1.0: expected a finite number > 0"
    assert table["rate"] == 2.0
    assert not node.set_parameters([Parameter("mode", value="c")])[0].successful
    assert not node.set_parameters([Parameter("count", value=9)])[0].successful  # the table-wide check
    assert node.set_parameters([Parameter("count", value=5)])[0].successful and table["count"] == 5
    described = node.describe_parameter("count")
    assert described.integer_range[0].from_value == 1 and described.integer_range[0].to_value == 10


def test_a_table_with_a_bad_start_value_raises_parameter_error(node) -> None:
    from ct_ros.params import Param, ParameterError, ParameterTable, non_negative

    with pytest.raises(ParameterError, match=r"parameter gap -0.5: expected a finite number >= 0"):
        ParameterTable(node, [Param("gap", -0.5, "s", non_negative)])


# -- run_node and the single-goal server, across processes ----------------------------------------------
NODE = textwrap.dedent('''
    import sys, time
    from ct_interfaces.action import Rotate
    from ct_ros.goals import Finished, Outcome
    from ct_ros.params import Param, ParameterTable, positive
    from ct_ros.runtime import CtNode, run_node

    class Demo(CtNode):
        def __init__(self):
            super().__init__("demo")
            self.p = ParameterTable(self, [Param("speed", 1.0, "rad/s", positive)])
            if self.p["speed"] == 13.0:
                raise RuntimeError("unlucky speed")
            self.single_goal_server(Rotate, "~/rotate", self.work, "rotation",
                                    accept=lambda g: "angle too big" if g.angle > 10 else None)
            self.get_logger().info("demo ready")

        def work(self, ctx):
            if ctx.request.angle < 0:
                raise ZeroDivisionError("negative")
            ctx.sleep(ctx.request.timeout)
            return Finished(Outcome.SUCCEEDED, Rotate.Result(success=True, message="done",
                                                             final_angle=ctx.request.angle))

    sys.exit(run_node(Demo, "demo"))
''')


def _start(processes, *params: str):
    args = ["--ros-args"] + [a for p in params for a in ("-p", p)]
    return processes.start([sys.executable, "-c", NODE, *args], name="demo")


@pytest.mark.parametrize("param,code,text", [("speed:=-2.0", 2, "parameter speed -2.0: expected a finite number > 0"),
                                             ("speed:=13.0", 1, "RuntimeError: unlucky speed")])
def test_exit_codes(processes, param, code, text) -> None:
    proc = _start(processes, param)
    assert proc.wait(timeout=30) == code
    out = processes.output(proc)
    assert text in out and "Traceback" not in out


def test_one_goal_at_a_time_cancel_faults_and_shutdown(processes, ros) -> None:
    from action_msgs.msg import GoalStatus

    from ct_interfaces.action import Rotate
    from ct_ros.action_client import ActionClient

    proc = _start(processes)
    processes.wait_for_output(proc, "demo ready")
    client = ActionClient(ros.node, Rotate, "/demo/rotate")
    nobody = ActionClient(ros.node, Rotate, "/nobody/rotate")
    assert client.wait_until_answering(20.0)  # the probe: a result request for a goal nobody sent
    assert not nobody.wait_until_answering(0.5)  # no server: False once the timeout is over
    assert not client._pending_result_requests  # the answered probe left nothing pending

    def send(angle: float, seconds: float):
        future = client.send_goal_async(Rotate.Goal(angle=angle, timeout=seconds))
        ros.wait_until(future.done, 10, "goal response")
        return future.result()

    def result(handle, timeout=20.0):
        future = handle.get_result_async()
        ros.wait_until(future.done, timeout, "result")
        return future.result()

    assert not send(11.0, 0.0).accepted  # the accept check
    quick = result(send(1.0, 0.0))
    assert quick.status == GoalStatus.STATUS_SUCCEEDED and quick.result.final_angle == 1.0
    failed = result(send(-1.0, 0.0))  # a bug in the work function: aborted, with a message
    assert failed.status == GoalStatus.STATUS_ABORTED
    assert failed.result.message == "rotation failed: ZeroDivisionError: negative" and not failed.result.success
    long = send(1.0, 30.0)
    assert not send(2.0, 0.0).accepted  # busy
    ros.wait_until(long.cancel_goal_async().done, 10, "cancel response")
    cancelled = result(long)
    assert cancelled.status == GoalStatus.STATUS_CANCELED and cancelled.result.message == "rotation cancelled"
    running = send(1.0, 30.0)
    waiting = running.get_result_async()
    time.sleep(0.3)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0 and time.monotonic() - t0 < 5.0
    ros.wait_until(waiting.done, 5, "the interrupted goal's result")
    res = waiting.result()
    assert res.status == GoalStatus.STATUS_ABORTED
    assert res.result.message == "interrupted: the demo node was shut down (signal SIGTERM)"
    assert "Traceback" not in processes.output(proc)
