"""Test-wide ROS isolation and process hygiene.

Every test gets its own ROS_DOMAIN_ID, localhost-only discovery and a temporary ROS_LOG_DIR, so
tests neither see each other's graphs nor write to ~/.ros. Processes started through the
`processes` fixture are killed (whole process group) when the test ends, pass or fail.
"""
from __future__ import annotations

import itertools
import random
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

# ROS 2 documents domain ids 0..101 for Linux hosts (higher ones collide with ephemeral ports); ros2's own
# domain_coordinator reserves one of 1..100 per test with a local port, so concurrent runs never share one.
# A random start makes the first free id quick to find.
_domain_seed = itertools.count(random.SystemRandom().randrange(100))


# Fixtures that start ROS 2: a test using one is a `ros` test (`pytest -m "not ros"` is the fast core lane).
_ROS_FIXTURES = {"ros", "processes"}


# The longest test files (measured with --durations), run first: with `make test`'s two workers taking
# whole files in collection order, starting the longest first lets both workers finish together.
_LONGEST_FIRST = ("src/ct_dataset/test/test_build.py", "test/test_colcon_build.py", "launch/test/test_demo.py")


def _run_order(item: pytest.Item) -> int:
    """Sort key: the longest files first (in their listed order), then the other `slow` ones, then the rest."""
    path = item.nodeid.split("::", 1)[0]
    if path in _LONGEST_FIRST:
        return _LONGEST_FIRST.index(path) - len(_LONGEST_FIRST)
    return 1 if item.get_closest_marker("slow") else 2


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test that starts ROS 2 processes or an in-test ROS node with `ros`; longest files first."""
    for item in items:
        if _ROS_FIXTURES & set(getattr(item, "fixturenames", ())) and not item.get_closest_marker("ros"):
            item.add_marker(pytest.mark.ros)
    items.sort(key=_run_order)  # stable: each file's tests keep their order


@pytest.fixture(scope="session", autouse=True)
def no_process_left_behind() -> Iterator[None]:
    """At the end of the run, kill (and name) any child process a test failed to clean up."""
    yield
    try:
        import psutil
    except ImportError:
        return
    left = psutil.Process().children(recursive=True)
    for child in left:
        print(f"\nkilling leftover test process {child.pid}: {' '.join(child.cmdline()[:4])}", file=sys.stderr)
        child.kill()


@pytest.fixture(autouse=True)
def ros_isolation(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """Give the test a private ROS 2 domain, localhost discovery and a temp log dir."""
    from domain_coordinator import domain_id

    with domain_id(selector=lambda: 1 + next(_domain_seed) % 100) as domain:
        yield from _isolated(domain, tmp_path, monkeypatch)


def _isolated(domain: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    (tmp_path / "ros_log").mkdir(exist_ok=True)
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_log"))
    monkeypatch.setenv("ROS_HOME", str(tmp_path / "ros_home"))
    monkeypatch.setenv("PYTHONUNBUFFERED", "1")
    yield domain


class ProcessGroup:
    """Processes a test started; each in its own session so its children die with it."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: list[tuple[subprocess.Popen, Path]] = []

    def start(self, args: list[str], name: str | None = None, **kwargs) -> subprocess.Popen:
        """Start `args` with output to a log file; returns the Popen."""
        name = name or Path(args[0]).name
        log = self.log_dir / f"{name}-{len(self.procs)}.log"
        out = open(log, "wb")
        proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, **kwargs)
        out.close()
        self.procs.append((proc, log))
        return proc

    def start_python(self, code_or_module: str, *args: str, module: bool = False, **kwargs) -> subprocess.Popen:
        """Start a Python child running a module (`module=True`) or a code string."""
        argv = [sys.executable, "-m", code_or_module] if module else [sys.executable, "-c", code_or_module]
        return self.start(argv + list(args), name=code_or_module.split()[0] if module else "python", **kwargs)

    def output(self, proc: subprocess.Popen) -> str:
        """Everything the process printed so far."""
        for p, log in self.procs:
            if p is proc:
                return log.read_text(errors="replace")
        raise KeyError("not one of this group's processes")

    def wait_for_output(self, proc: subprocess.Popen, pattern: str, timeout: float = 20.0) -> re.Match:
        """Wait until the process prints a line matching `pattern`; fail with its output otherwise."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            text = self.output(proc)
            m = re.search(pattern, text)
            if m:
                return m
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"no output matching {pattern!r} (exit code {proc.poll()}):\n{self.output(proc)}")

    def stop(self, proc: subprocess.Popen, timeout: float = 10.0) -> int:
        """SIGINT like Ctrl-C, then SIGTERM, then SIGKILL (also to what it left in its session)."""
        from ct.run import stop_process

        return stop_process(proc, timeout)

    def stop_all(self) -> None:
        """Stop every process of the group."""
        for proc, _ in self.procs:
            self.stop(proc, timeout=5.0)


@pytest.fixture
def processes(tmp_path: Path) -> Iterator[ProcessGroup]:
    """Start processes that are always cleaned up at the end of the test."""
    (tmp_path / "proc_logs").mkdir(exist_ok=True)
    group = ProcessGroup(tmp_path / "proc_logs")
    yield group
    group.stop_all()


class RosHarness:
    """An rclpy context with a node spun by a background executor, for talking to other processes."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import MultiThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("test_harness", context=self.context)
        # Tests host fake servers whose callbacks block (a Rotate goal sleeps while "turning"): the default
        # of one thread per core (2 here) let those starve the fake camera's timers.
        self.executor = MultiThreadedExecutor(num_threads=8, context=self.context)
        self.executor.add_node(self.node)
        self._closing = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        """Spin until close(). A task still running while the executor shuts down can meet the
        executor's destroyed guard condition (rclpy 7.1: InvalidHandle); that is closing, not a fault."""
        from rclpy._rclpy_pybind11 import InvalidHandle

        try:
            self.executor.spin()
        except InvalidHandle:
            if not self._closing:
                raise

    def wait_until(self, predicate, timeout: float = 20.0, what: str = "condition") -> None:
        """Poll `predicate` until true or fail naming `what`."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def wait_answering(self, client, request, timeout: float = 30.0) -> None:
        """Wait until `client`'s service has answered `request` (harmless, answered at once) once:
        rmw_fastrtps drops a response to a client whose reader the server has not matched yet
        (ros2/rmw_fastrtps#842; `ct_ros.answering`)."""
        from ct_ros.answering import wait_until_service_answers

        assert wait_until_service_answers(client, request, timeout), \
            f"timed out after {timeout} s waiting for {client.srv_name} to answer"

    def parameter_client(self, node_name: str, timeout: float = 30.0):
        """An AsyncParameterClient of `node_name` whose get, list and set services have each answered
        once (empty requests, answered at once and changing nothing; ros2/rmw_fastrtps#842)."""
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, node_name)
        assert client.wait_for_services(timeout_sec=timeout), f"no parameter services of {node_name}"
        for service in (client._get_parameter_client, client._list_parameter_client, client._set_parameter_client):
            self.wait_answering(service, service.srv_type.Request(), timeout)
        return client

    def close(self) -> None:
        """Shut down in the order that does not abort (executor, thread, node, context)."""
        import rclpy

        self._closing = True
        self.executor.shutdown()
        self._thread.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    """An in-test rclpy node with a spinning executor, torn down safely."""
    harness = RosHarness()
    yield harness
    harness.close()
