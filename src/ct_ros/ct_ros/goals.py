"""One goal at a time: the action server every long-running node of the suite uses.

A goal sent while another runs (or while the node shuts down) is rejected; cancel requests are
accepted; the running goal sees cancel and shutdown through `GoalContext.check()` and its waits.
Whatever happens (success, cancel, shutdown, a bug in the work function), the client gets a
result with a message, and the terminal state is one of succeeded, cancelled or aborted.
"""
from __future__ import annotations

import contextlib
import enum
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import CallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node

from ct_ros.logs import log_outcome

POLL_PERIOD = 0.02  # seconds between cancel/shutdown checks while a goal waits


class Outcome(enum.Enum):
    """How a goal ended; the value is the word used in messages and bag metadata."""

    SUCCEEDED = "succeeded"
    CANCELED = "cancelled"  # the suite's one spelling in text and bag metadata (ROS API: canceled)
    ABORTED = "aborted"


class GoalStopped(Exception):
    """The running goal must end early: cancelled by its client, or interrupted by shutdown."""

    def __init__(self, outcome: Outcome, message: str, interrupted: bool = False) -> None:
        super().__init__(message)
        self.outcome = outcome
        self.interrupted = interrupted


ResultT = TypeVar("ResultT")


@dataclass
class Finished(Generic[ResultT]):
    """What a work function returns: the result message and how the goal ended."""

    outcome: Outcome
    result: ResultT


class GoalContext:
    """The running goal as the work function sees it: the request, feedback, cancel/shutdown checks."""

    def __init__(self, handle: ServerGoalHandle, server: SingleGoalServer) -> None:
        self._handle = handle
        self._server = server

    @property
    def request(self) -> Any:
        """The goal's request message."""
        return self._handle.request

    @property
    def cancel_requested(self) -> bool:
        """The client asked to cancel the goal."""
        return bool(self._handle.is_cancel_requested)

    def publish_feedback(self, feedback: Any) -> None:
        """Send a feedback message to the client."""
        self._handle.publish_feedback(feedback)

    def check(self) -> None:
        """Raise GoalStopped if the node is shutting down or the client asked to cancel."""
        reason = self._server.stop_reason
        if reason is not None:
            raise GoalStopped(Outcome.ABORTED, reason, interrupted=True)
        if self._handle.is_cancel_requested:
            raise GoalStopped(Outcome.CANCELED, f"{self._server.what} cancelled")

    def wait(self, done: Callable[[], bool], timeout: float) -> bool:
        """Wait up to `timeout` s for `done()`, checking cancel and shutdown; False on timeout."""
        deadline = time.monotonic() + timeout
        while not done():
            self.check()
            if time.monotonic() >= deadline:
                return False
            time.sleep(POLL_PERIOD)
        return True

    def sleep(self, seconds: float) -> None:
        """Sleep, raising GoalStopped as soon as the goal is cancelled or the node stops."""
        self.wait(lambda: False, seconds)


class SingleGoalServer:
    """An rclpy ActionServer that runs one goal at a time through a work function.

    `work(ctx)` returns Finished(outcome, result). `failed(message)` builds the result for a goal
    that ended by an exception the work function did not handle (success False, the message).
    `accept(request)` may return a reason to reject a goal before it starts.
    """

    def __init__(self, node: Node, action_type: Any, name: str, work: Callable[[GoalContext], Finished],
                 what: str, accept: Callable[[Any], str | None] | None = None,
                 callback_group: CallbackGroup | None = None) -> None:
        self._node = node
        self._type = action_type
        self._work = work
        self._accept = accept
        self.what = what
        self._lock = threading.Lock()
        self._busy = False
        self._stop_reason: str | None = None
        self._idle = threading.Event()
        self._idle.set()
        self._server = ActionServer(node, action_type, name, execute_callback=self._execute,
                                    goal_callback=self._on_goal, cancel_callback=lambda _: CancelResponse.ACCEPT,
                                    callback_group=callback_group or ReentrantCallbackGroup())

    @property
    def busy(self) -> bool:
        """A goal is accepted or running."""
        return self._busy

    @property
    def stop_reason(self) -> str | None:
        """Why the node stops (set by begin_shutdown), else None."""
        return self._stop_reason

    def _on_goal(self, request: Any) -> GoalResponse:
        log = self._node.get_logger()
        if self._accept is not None:
            reason = self._accept(request)
            if reason:
                log.warning(f"{self.what} goal rejected: {reason}")
                return GoalResponse.REJECT
        with self._lock:
            if self._stop_reason is not None:
                log.warning(f"{self.what} goal rejected: the node is shutting down")
                return GoalResponse.REJECT
            if self._busy:
                log.warning(f"{self.what} goal rejected: a {self.what} is already running")
                return GoalResponse.REJECT
            self._busy = True
            self._idle.clear()
        return GoalResponse.ACCEPT

    def failed(self, message: str) -> Any:
        """A result for a goal that failed with `message` (success False where the type has it)."""
        result = self._type.Result()
        if hasattr(result, "success"):
            result.success = False
        if hasattr(result, "message"):
            result.message = message
        return result

    def _execute(self, handle: ServerGoalHandle) -> Any:
        log = self._node.get_logger()
        try:
            try:
                finished = self._work(GoalContext(handle, self))
            except GoalStopped as exc:  # stopped before the work function built a result of its own
                finished = Finished(exc.outcome, self.failed(str(exc)))
            except Exception as exc:  # a bug or a library failure: the client still gets a result
                finished = Finished(Outcome.ABORTED, self.failed(f"{self.what} failed: {type(exc).__name__}: {exc}"))
            message = getattr(finished.result, "message", "")
            succeeded = finished.outcome is Outcome.SUCCEEDED
            log_outcome(log, succeeded, f"{self.what} goal {finished.outcome.value}: {message}")
            try:
                if finished.outcome is Outcome.SUCCEEDED:
                    handle.succeed()
                elif finished.outcome is Outcome.CANCELED:
                    handle.canceled()
                else:
                    handle.abort()
            except Exception as exc:  # noqa: BLE001 - the context may be gone when the node was interrupted
                log.warning(f"could not report the {self.what} result: {exc}")
            return finished.result
        finally:
            with self._lock:
                self._busy = False
            self._idle.set()

    @contextlib.contextmanager
    def reserved(self) -> Iterator[bool]:
        """Hold the server as a running goal would (True), for work that must not overlap a goal; False if busy."""
        with self._lock:
            free = not self._busy and self._stop_reason is None
            if free:
                self._busy = True
                self._idle.clear()
        try:
            yield free
        finally:
            if free:
                with self._lock:
                    self._busy = False
                self._idle.set()

    def begin_shutdown(self, reason: str) -> None:
        """Reject new goals; the running goal ends as aborted with `reason` at its next check."""
        with self._lock:
            self._stop_reason = reason

    def wait_idle(self, timeout: float) -> bool:
        """Wait until no goal runs; True if idle."""
        return self._idle.wait(timeout)

    def destroy(self) -> None:
        """Destroy the underlying rclpy ActionServer."""
        self._server.destroy()
