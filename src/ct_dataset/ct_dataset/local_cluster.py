"""A Ray cluster of one or more nodes on this machine (loopback), for trying a cluster build, tests and benchmarks.

    with LocalCluster(cpus_per_node=1) as cluster:   # `ray start --head`, on 127.0.0.1
        cluster.add_node()                          # `ray start --address`: a second node
        build(dataset, address=cluster.address)

The nodes are started the way a user starts them (the `ray` command), in a session folder of their
own, with token authentication and a token of this cluster's own given through the environment
(nothing read from or written to ~/.ray). Stopping ends exactly the processes of that session folder:
`ray stop` would stop every Ray process on the machine, other users' clusters included.
"""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

#: The environment that selects Ray's authentication.
AUTH_VARIABLES = ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH")


def session_processes(session_dir: str) -> list[Any]:
    """Live processes whose command line names `session_dir` (a Ray session folder): its gcs_server,
    raylets, workers and monitors."""
    import psutil

    out = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            if any(session_dir in part for part in (p.info["cmdline"] or [])):
                out.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return out


def stop_session(session_dir: str, wait: float = 10.0, terminate: bool = True) -> list[str]:
    """End a session's processes: SIGTERM (if `terminate`), up to `wait` s to exit, then SIGKILL.

    Returns the command names of the processes that were running when called.
    """
    found = session_processes(session_dir)
    names = []
    for p in found:
        try:
            names.append(Path(p.cmdline()[0]).name)
            if terminate:
                p.terminate()
        except Exception:  # exited meanwhile
            continue
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline and session_processes(session_dir):
        time.sleep(0.2)
    for p in session_processes(session_dir):
        try:
            p.kill()
        except Exception:
            continue
    return names


def free_port() -> int:
    """A TCP port free on loopback now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LocalCluster:
    """A Ray cluster on loopback: a head node started at once, more with add_node()."""

    def __init__(self, cpus_per_node: int = 1, session_dir: str | None = None) -> None:
        self.cpus_per_node = cpus_per_node
        self.session_dir = session_dir or tempfile.mkdtemp(prefix="ctray-")  # short: socket paths < 108 bytes
        self.address = f"127.0.0.1:{free_port()}"
        self.nodes = 0
        env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS" and k not in AUTH_VARIABLES}
        self.env = {**env, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": uuid.uuid4().hex}
        self._start("--head", f"--port={self.address.split(':')[1]}", "--include-dashboard=false")

    def _start(self, *args: str) -> None:
        ray_bin = str(Path(sys.executable).parent / "ray")
        cmd = [ray_bin, "start", *args, f"--num-cpus={self.cpus_per_node}", "--node-ip-address=127.0.0.1",
               f"--temp-dir={self.session_dir}", "--disable-usage-stats"]
        try:
            subprocess.run(cmd, env=self.env, check=True, capture_output=True, text=True, timeout=180)
        except subprocess.CalledProcessError as exc:
            self.stop()
            raise RuntimeError(f"`ray start {' '.join(args)}` failed: {exc.stderr.strip()[-500:]}") from None
        self.nodes += 1

    def add_node(self) -> None:
        """Start one more node (`ray start --address`) with the same CPUs."""
        self._start(f"--address={self.address}")

    def driver_env(self) -> dict[str, str]:
        """The environment a driver process needs to join this cluster (RAY_ADDRESS and the token)."""
        return {**self.env, "RAY_ADDRESS": self.address}

    def stop(self, wait: float = 10.0) -> list[str]:
        """Stop every process of this cluster (only these) and remove its session folder."""
        names = stop_session(self.session_dir, wait=wait)
        shutil.rmtree(self.session_dir, ignore_errors=True)
        return names

    def __enter__(self) -> LocalCluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
