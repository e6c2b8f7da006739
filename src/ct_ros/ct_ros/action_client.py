"""rclpy's ActionClient, safe to call from a thread other than the one spinning it.

rclpy 7.1 (Jazzy) sends a goal, cancel or result request and only afterwards records its sequence
number. A response that an executor thread takes in between is dropped ("Ignoring unexpected goal
response. There may be more than one action server ...") and the caller waits forever. This
subclass records each request under a lock that response handling waits for.

`wait_until_answering` covers a second race, in rmw_fastrtps (ros2/rmw_fastrtps#842; see
`ct_ros.answering`): a server drops its response when it has not yet matched the client's response
reader, although `server_is_ready()` is already true on the client's side. Seen in 2 of 800 first
goals of the capture node tests (a goal response that never came).
"""
from __future__ import annotations

import os
import threading
import time
from typing import Any

from rclpy.action import ActionClient as _RclpyActionClient
from rclpy.action.client import ClientGoalHandle
from rclpy.task import Future
from unique_identifier_msgs.msg import UUID

from ct_ros.answering import Wait, poll, remaining


class ActionClient(_RclpyActionClient):
    """A drop-in rclpy ActionClient whose requests are recorded before their responses are matched."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._request_lock = threading.RLock()

    def send_goal_async(self, *args: Any, **kwargs: Any) -> Future:
        """Send a goal (see rclpy); its response cannot overtake the bookkeeping."""
        with self._request_lock:
            return super().send_goal_async(*args, **kwargs)

    def _cancel_goal_async(self, goal_handle):
        with self._request_lock:
            return super()._cancel_goal_async(goal_handle)

    def _get_result_async(self, goal_handle):
        with self._request_lock:
            return super()._get_result_async(goal_handle)

    async def execute(self, taken_data):
        """Match taken responses once any request being sent has been recorded."""
        with self._request_lock:
            pass
        return await super().execute(taken_data)

    def wait_until_answering(self, timeout: float, probe_period: float = 1.0, wait: Wait = poll) -> bool:
        """Wait until the server has answered this client once; False on timeout.

        The probe asks the result of a goal nobody sent, which an rclpy server answers at once
        (status unknown) and which changes nothing, so a lost probe is simply asked again. rcl_action
        creates the goal service's endpoints before the result service's, and discovery announces
        them in that order, so once a result response arrives the goal responses reach us too.
        `wait` as in `ct_ros.answering` (the default needs an executor spinning in another thread).
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not wait(self.server_is_ready, remaining(deadline)):
                return False
            probe = ClientGoalHandle(self, UUID(uuid=list(os.urandom(16))),
                                     self._action_type.Impl.SendGoalService.Response())
            future = self._get_result_async(probe)
            if wait(future.done, min(probe_period, remaining(deadline))):
                return True
            self._remove_pending_result_request(future)
        return False
