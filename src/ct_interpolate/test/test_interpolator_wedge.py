"""One request cannot wedge the interpolator: serving goes on, the queue is bounded, SIGINT/SIGTERM stop it in 2 s.

More Interpolates run or wait than the node has executor threads (4): each waits as a coroutine,
holding no thread, so GetContactFrame and play/stop keep answering (before, each waiting request
held a thread and four of them stalled GetContactFrame for seconds).
"""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from ct_interfaces.srv import GetContactFrame

sys.path.insert(0, str(Path(__file__).parent))
from test_interpolation_node import Case, call, clients, start_node  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture(scope="module")
def case(tmp_path_factory) -> Case:
    return Case(tmp_path_factory.mktemp("wedge_case"))


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_huge_interpolate_neither_blocks_serving_nor_outlives_a_stop_signal(processes, ros, case, tmp_path, stop):
    queued_count = 6  # with the running one: 7 Interpolates waiting, more than the node's 4 executor threads
    proc = start_node(processes, "publish_markers:=false", "autostart:=false", f"max_queued:={queued_count}")
    interp, get = clients(ros)
    play_client, stop_client = (ros.node.create_client(Trigger, f"/interpolator/{name}") for name in ("play", "stop"))
    ros.wait_answering(stop_client, Trigger.Request())  # nothing plays (autostart false): changes nothing
    assert call(ros, interp, case.request(series_id="small")).success

    # Parameters that redirect files or widen limits are read-only after start.
    params = ros.parameter_client("/interpolator")
    for name, value in (("series_bag_dir", str(tmp_path)), ("data_roots", ["/"]), ("max_frames", 10**7),
                        ("memory_budget_mb", 10**6), ("mesh_path", "/etc/shadow")):
        future = params.set_parameters([Parameter(name, value=value)])
        ros.wait_until(future.done, 10.0, f"set {name}")
        result = future.result().results[0]
        assert not result.successful and "read-only" in result.reason, (name, result.reason)

    # ~10,000 frames: allowed by the limits, and long (tens of seconds) on this machine.
    huge = interp.call_async(case.request(series_id="huge", keyframe_times=[0.0, 999.0]))
    time.sleep(1.0)
    queued = [interp.call_async(case.request(series_id=f"queued{i}", frame_rate=5.0)) for i in range(queued_count)]
    time.sleep(1.0)
    busy = call(ros, interp, case.request(series_id="one_too_many"), timeout=10.0)
    limit = queued_count + 1
    assert not busy.success and busy.message.startswith(
        f"busy: {limit} Interpolate requests running or queued (limit {limit}"), busy.message

    latencies = []
    for i in range(40):
        t0 = time.monotonic()
        r = call(ros, get, GetContactFrame.Request(series_id="small", by_index=True, frame_index=3), timeout=10.0)
        latencies.append(time.monotonic() - t0)
        assert r.success and r.frame.frame_index == 3, r.message
        if i % 10 == 0:  # the control services too
            assert call(ros, play_client if i % 20 == 0 else stop_client, Trigger.Request(), timeout=10.0).success
        time.sleep(0.02)
    assert not huge.done() and not any(q.done() for q in queued), "the Interpolates finished too soon to show anything"
    latencies.sort()
    print(f"GetContactFrame with {limit} Interpolates running or queued: median {latencies[20] * 1000:.1f} ms, "
          f"max {latencies[-1] * 1000:.1f} ms")
    assert latencies[-1] < 0.5, latencies

    t0 = time.monotonic()
    proc.send_signal(stop)
    code = proc.wait(timeout=10.0)
    stopped = time.monotonic() - t0
    print(f"stopped {stopped:.2f} s after {stop.name} with exit code {code}")
    assert stopped <= 2.0, processes.output(proc)
    assert code == 0, processes.output(proc)
    assert all(not q.done() or not q.result().success for q in queued)


def test_a_burst_of_interpolates_gets_every_answer(processes, ros, case):
    # 16 requests sent at once: rclpy's default service history (10) dropped 6 of them unanswered.
    start_node(processes, "publish_markers:=false", "autostart:=false")
    interp, _ = clients(ros)
    futures = [interp.call_async(case.request(series_id=f"burst{i}")) for i in range(16)]
    ros.wait_until(lambda: all(f.done() for f in futures), 90.0, "16 answers")
    answers = [f.result() for f in futures]
    ok = [a for a in answers if a.success]
    busy = [a for a in answers if not a.success]
    assert len(ok) >= 9, [a.message for a in busy]  # one running + max_queued (8) at least
    assert all(a.message.startswith("busy: ") for a in busy), [a.message for a in busy]
