"""rclpy's ActionClient, safe to call from a thread other than the one spinning it.

rclpy 7.1 (Jazzy) sends a goal, cancel or result request and only afterwards records its sequence
number. A response that an executor thread takes in between is dropped ("Ignoring unexpected goal
response. There may be more than one action server ...") and the caller waits forever. This
subclass records each request under a lock that response handling waits for.
"""
from __future__ import annotations

import threading
from typing import Any

from rclpy.action import ActionClient as _RclpyActionClient
from rclpy.task import Future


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
