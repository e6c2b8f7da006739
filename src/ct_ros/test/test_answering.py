"""ct_ros.answering with plain fakes: the probe is re-sent when its answer is lost (rmw_fastrtps#842)."""
from __future__ import annotations

import time

from ct_ros.answering import poll, spinning, wait_until_service_answers


class _Future:
    def __init__(self) -> None:
        self.answered = False

    def done(self) -> bool:
        return self.answered


class _LossyClient:
    """A service client whose server drops the first `lost` answers, then answers each request."""

    def __init__(self, lost: int, ready: bool = True) -> None:
        self.lost, self.ready = lost, ready
        self.sent: list[_Future] = []
        self.removed: list[_Future] = []

    def service_is_ready(self) -> bool:
        return self.ready

    def call_async(self, request: object) -> _Future:
        future = _Future()
        future.answered = len(self.sent) >= self.lost
        self.sent.append(future)
        return future

    def remove_pending_request(self, future: _Future) -> None:
        self.removed.append(future)


def test_a_lost_answer_is_asked_again_and_forgotten() -> None:
    client = _LossyClient(lost=2)
    assert wait_until_service_answers(client, object(), timeout=5.0, probe_period=0.05)
    assert len(client.sent) == 3 and client.removed == client.sent[:2]  # no pending request left behind


def test_no_answer_or_no_server_is_false_after_the_timeout() -> None:
    for client in (_LossyClient(lost=10**6), _LossyClient(lost=0, ready=False)):
        t0 = time.monotonic()
        assert not wait_until_service_answers(client, object(), timeout=0.3, probe_period=0.1)
        assert 0.25 <= time.monotonic() - t0 < 2.0
    assert _LossyClient(lost=0, ready=False).sent == []  # nothing is sent to a server not yet discovered


def test_spinning_spins_the_callers_executor_until_done() -> None:
    class Executor:
        spins = 0

        def spin_once(self, timeout_sec: float) -> None:
            Executor.spins += 1

    assert spinning(Executor())(lambda: Executor.spins >= 3, 5.0) and Executor.spins == 3
    assert not spinning(Executor())(lambda: False, 0.1)
    assert poll(lambda: True, 0.0) and not poll(lambda: False, 0.05)
