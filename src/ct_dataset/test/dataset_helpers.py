"""Small datasets and Ray hygiene for the ct_dataset tests."""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

from ct_dataset.layout import Dataset, init_dataset

from ct_mesh.example_trial import write_example_trial

#: The example box at this edge length (m): 1.3k vertices, each trial interpolated in about 0.2 s.
EDGE = 0.005


def tiny_dataset(root: Path, copies: int = 1) -> Dataset:
    """Keyframe-only trials of the example trial on a coarse box: whole, first half, second half (x copies)."""
    ds = init_dataset(root)
    with tempfile.TemporaryDirectory() as tmp:
        mesh_path, keyframes, events = write_example_trial(tmp, edge_length=EDGE, keyframe_format="npz")
        ds.add_object("box", mesh_path)
        ev = [{"label": e.label, "kind": e.kind, "time": e.time} for e in events]
        for c in range(copies):
            tag = f"_{c}" if copies > 1 else ""
            ds.add_keyframes(f"example{tag}", "box", keyframes, ev)
            ds.add_keyframes(f"first_half{tag}", "box", keyframes[:2], [e for e in ev if e["time"] < 1.5])
            ds.add_keyframes(f"second_half{tag}", "box", keyframes[1:], [e for e in ev if e["time"] > 1.5])
    return ds


def store_bytes(root: Path) -> dict[str, bytes]:
    """Every file of a dataset's store, by relative path: what 'the same outputs' compares."""
    store = Path(root) / "store"
    return {p.relative_to(store).as_posix(): p.read_bytes() for p in sorted(store.rglob("*")) if p.is_file()}


def ray_processes(marker: str) -> list:
    """Live processes whose command line mentions `marker` (a Ray session's temp folder)."""
    import psutil

    out = []
    for p in psutil.process_iter(["pid", "cmdline"]):
        try:
            if any(marker in part for part in (p.info["cmdline"] or [])):
                out.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return out


def stop_processes(marker: str, wait: float = 10.0, terminate: bool = False) -> list[str]:
    """End the processes mentioning `marker`: SIGTERM them first if `terminate`, wait up to `wait`
    seconds for them to exit, SIGKILL the rest; returns those that were running at the start."""
    found = ray_processes(marker)
    names = []
    for p in found:
        try:
            names.append(" ".join(p.cmdline()[:2]))
            if terminate:
                p.terminate()
        except Exception:
            continue
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline and ray_processes(marker):
        time.sleep(0.2)
    for p in ray_processes(marker):
        try:
            p.kill()
        except Exception:
            continue
    return names


_AUTH = ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def ray_cluster() -> Iterator[SimpleNamespace]:
    """A quiet local Ray cluster on loopback, started like a user's (`ray start --head`, 1 CPU, its own
    temp folder), this process connected; `add_node()` starts a second node (`ray start --address`).
    Afterwards its processes are stopped (only its own: `ray stop` would stop every Ray on the machine)
    and none may be left."""
    temp = tempfile.mkdtemp(prefix="ctray-")
    address = f"127.0.0.1:{_free_port()}"
    ray_bin = str(Path(sys.executable).parent / "ray")
    # Token authentication (Ray's default) with a token of this cluster's own, given to every process
    # through the environment: nothing is read from or written to ~/.ray.
    saved = {k: os.environ.get(k) for k in _AUTH}
    os.environ.update({"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": uuid.uuid4().hex})
    os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
    env = env_without_ray_address()
    import ray  # after the environment is set: Ray reads its auth settings once, at import
    from ct_dataset.build import init_ray

    common = ["--num-cpus=1", "--node-ip-address=127.0.0.1", f"--temp-dir={temp}", "--disable-usage-stats"]

    def start(*args: str) -> None:
        subprocess.run([ray_bin, "start", *args, *common], env=env, check=True, capture_output=True, timeout=120)

    try:
        start("--head", f"--port={address.split(':')[1]}", "--include-dashboard=false")
        init_ray(address=address)
        yield SimpleNamespace(address=address, temp_dir=temp, add_node=lambda: start(f"--address={address}"))
    finally:
        ray.shutdown()
        stop_processes(temp, wait=5, terminate=True)
        left = [" ".join(p.cmdline()[:2]) for p in ray_processes(temp)]
        shutil.rmtree(temp, ignore_errors=True)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        assert not left, f"Ray processes left running: {left}"


def env_without_ray_address() -> dict[str, str]:
    """This process's environment without RAY_ADDRESS (a child driver starts or joins what it is told)."""
    env = dict(os.environ)
    env.pop("RAY_ADDRESS", None)
    return env
