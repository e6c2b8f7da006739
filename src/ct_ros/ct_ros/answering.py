"""Waiting until a server has answered a client once, the only proof that its responses reach us.

rmw_fastrtps drops a response to a client whose response reader the server has not matched yet,
although `service_is_ready()` / `server_is_ready()` are already true on the client's side
(ros2/rmw_fastrtps#842): a first request sent too early waits forever. A probe, a request the
server answers at once and harmlessly, sent again when its answer is lost, closes that window.

Every wait takes a `wait(done, seconds) -> bool` callable: `poll` (the default) sleeps while an
executor spins in another thread; a caller that spins in its own thread passes its spin loop.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

Wait = Callable[[Callable[[], bool], float], bool]


def poll(done: Callable[[], bool], seconds: float) -> bool:
    """Sleep-poll `done` for up to `seconds` (an executor spins elsewhere); True once it is true."""
    deadline = time.monotonic() + seconds
    while not done():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.02)
    return True


def spinning(executor: Any) -> Wait:
    """A `wait` that spins `executor` in the calling thread until `done` or the time is up."""
    def wait(done: Callable[[], bool], seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while not done():
            if time.monotonic() >= deadline:
                return False
            executor.spin_once(timeout_sec=min(0.05, remaining(deadline)))
        return True
    return wait


def remaining(deadline: float) -> float:
    """Seconds left until `deadline` (time.monotonic), never negative."""
    return max(0.0, deadline - time.monotonic())


def wait_until_service_answers(client: Any, request: Any, timeout: float, probe_period: float = 1.0,
                               wait: Wait = poll) -> bool:
    """Wait until `client`'s service has answered `request` once (sent again when lost); False on timeout.

    `request` must be one the server answers at once and harmlessly (an unknown id, an empty
    request it refuses): it may be sent several times.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not wait(client.service_is_ready, remaining(deadline)):
            return False
        future = client.call_async(request)
        if wait(future.done, min(probe_period, remaining(deadline))):
            return True
        client.remove_pending_request(future)
    return False
