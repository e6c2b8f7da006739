"""The one `main` every node of the suite runs: start, spin, stop cleanly, one exit-code policy.

    def main(args=None) -> int:
        return run_node(TurntableNode, "turntable", args)

Exit codes: 0 after a normal stop (Ctrl-C, SIGTERM, external shutdown), 2 when the node's
parameters are invalid at start, 1 for any other fault.

Shutdown, whatever starts it: the node stops accepting goals, a running goal ends (aborted,
"interrupted") and its result goes out to the client while the executor still spins, then the
executor stops, the node is destroyed (hardware released: e.g. torque off) and rclpy shuts down.
Under `ros2 launch` a terminal Ctrl-C reaches every node twice (the terminal's process group and
launch's forward), so only the first SIGINT/SIGTERM starts the shutdown; later ones are noted and
never interrupt the clean-up. The handlers are Python's own, installed even when the process
inherited SIGINT ignored (a background job), so `kill -INT` always works.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

import rclpy
from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from ct_ros.goals import Finished, GoalContext, SingleGoalServer
from ct_ros.params import ParameterError

EXIT_OK, EXIT_FAULT, EXIT_BAD_PARAMETERS = 0, 1, 2
SPIN_PERIOD = 0.1  # seconds: the longest a signal waits to be seen by the spinning main thread
DRAIN_TIMEOUT = 4.0  # seconds for a running goal to stop and its result to go out (launch escalates at 5 s)
THREAD_GRACE = 2.0  # seconds for worker threads to finish after the executor stopped


class CtNode(Node):
    """Base of every node: owns its single-goal action servers so that shutdown can stop them."""

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._goal_servers: list[SingleGoalServer] = []
        self._stop_reason: str | None = None
        self._finished = threading.Event()

    def single_goal_server(self, action_type: object, name: str, work: Callable[[GoalContext], Finished],
                           what: str, accept: Callable[[object], str | None] | None = None,
                           callback_group: CallbackGroup | None = None) -> SingleGoalServer:
        """An action server that runs one goal at a time (see ct_ros.goals), stopped with the node."""
        server = SingleGoalServer(self, action_type, name, work, what, accept, callback_group)
        self._goal_servers.append(server)
        return server

    @property
    def stopping(self) -> bool:
        """begin_shutdown() was called."""
        return self._stop_reason is not None

    @property
    def busy(self) -> bool:
        """A goal is running on one of the node's servers."""
        return any(s.busy for s in self._goal_servers)

    @property
    def finished(self) -> bool:
        """The node's work is done (finish() was called): run_node stops it as after Ctrl-C."""
        return self._finished.is_set()

    def finish(self) -> None:
        """End the node's run (e.g. a replay that played its bag), from any thread."""
        self._finished.set()

    def begin_shutdown(self, reason: str) -> None:
        """Reject new goals and make running ones end as interrupted (override to stop more, call super)."""
        self._stop_reason = reason
        for server in self._goal_servers:
            server.begin_shutdown(reason)


class _Signals:
    """SIGINT/SIGTERM handlers: the first requests the stop, the later ones are only counted."""

    def __init__(self) -> None:
        self.first: str | None = None
        self.count = 0
        self._event = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.count += 1
        if self.first is None:
            self.first = signal.Signals(signum).name
            self._event.set()

    @property
    def requested(self) -> bool:
        """A stop signal arrived."""
        return self._event.is_set()


def _drain(executor: Executor, node: CtNode, timeout: float) -> bool:
    """Spin until no goal runs and the last results went out; False if a goal did not stop in time."""
    deadline = time.monotonic() + timeout
    try:
        while node.busy and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for _ in range(5):  # the result responses of goals that just ended
            executor.spin_once(timeout_sec=0.02)
    except Exception:  # noqa: BLE001 - the context is already gone: nothing left to deliver
        pass
    return not node.busy


def _stop_workers(executor: Executor, timeout: float) -> None:
    """Wait (bounded) for callbacks the executor dispatched, then stop it."""
    # rclpy 7.1's Executor.shutdown() does not wait for dispatched callbacks: wait for its worker
    # pool first, so that no callback touches the node once it is destroyed.
    pool = getattr(executor, "_executor", None)
    if pool is not None:
        waiter = threading.Thread(target=pool.shutdown, kwargs={"wait": True}, daemon=True)
        waiter.start()
        waiter.join(timeout)
    try:
        executor.shutdown(timeout_sec=timeout)
    except Exception:  # noqa: BLE001 - already shut down with the context
        pass


def run_node(factory: Callable[[], CtNode], name: str, args: list[str] | None = None,
             threads: int = 4) -> int:
    """Create the node, spin it until a signal or external shutdown, stop it cleanly; the exit code."""
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - e.g. SROS2 enforced without the node's enclave: one line
        print(f"[FATAL] [{name}]: cannot start ROS 2: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAULT
    signals = _Signals()
    log = rclpy.logging.get_logger(name)
    executor: Executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    node: CtNode | None = None
    code = EXIT_OK
    try:
        node = factory()
        executor.add_node(node)
        while not signals.requested and not node.finished and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_PERIOD)
    except (ParameterError, ParameterException) as exc:
        log.fatal(f"invalid parameters: {exc}")
        code = EXIT_BAD_PARAMETERS
    except (ExternalShutdownException, KeyboardInterrupt):
        pass
    except Exception as exc:  # noqa: BLE001 - one line naming the fault, then the same clean stop
        log.fatal(f"{type(exc).__name__}: {exc}")
        code = EXIT_FAULT
    if node is not None:
        why = f"signal {signals.first}" if signals.first else "shutdown"
        node.begin_shutdown(f"interrupted: the {name} node was shut down ({why})")
        if not _drain(executor, node, DRAIN_TIMEOUT):
            log.error(f"a running goal did not stop within {DRAIN_TIMEOUT:.0f} s")
    _stop_workers(executor, THREAD_GRACE)
    if node is not None:
        try:
            node.destroy_node()
        except Exception as exc:  # noqa: BLE001 - report, and still shut rclpy down
            log.error(f"while destroying the node: {type(exc).__name__}: {exc}")
            code = code or EXIT_FAULT
    rclpy.try_shutdown()
    # Stopped: a late signal (launch's forward of the terminal's Ctrl-C) must not kill the exit itself.
    # SIG_IGN, because Python resets its own handlers to the default (die) while it finalises.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    _exit_if_stuck(code)
    return code


def _exit_if_stuck(code: int) -> None:
    """Exit now if a thread still runs, so a stop never hangs on work that cannot be cut, nor aborts.

    A worker still inside a long core call (an interpolation) would keep a non-daemon interpreter
    alive, and a daemon one would be torn down mid-call by the interpreter's exit, which aborts in
    C++ ("terminate called without an active exception"); os._exit ends the process cleanly instead.
    Everything the node owns (bags, ports, devices) was closed by destroy_node before this point.
    """
    deadline = time.monotonic() + THREAD_GRACE
    while time.monotonic() < deadline:
        running = [t for t in threading.enumerate() if t is not threading.main_thread() and t.is_alive()]
        if not any(not t.daemon for t in running):
            break
        time.sleep(0.05)
    if running:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
