"""Logging helpers for rclpy loggers.

rclpy binds a severity to each call site: one line that logs at info on one call and at error on
the next raises "Logger severity cannot be changed between calls" (seen with
`(log.info if ok else log.error)(text)`), so a message whose severity depends on the outcome goes
through here, where each severity has its own call site.
"""
from __future__ import annotations

from typing import Any


def log_outcome(logger: Any, ok: bool, message: str) -> None:
    """Log `message` at info when `ok`, else at error."""
    if ok:
        logger.info(message)
    else:
        logger.error(message)

