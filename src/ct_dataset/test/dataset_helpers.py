"""Small datasets and Ray hygiene for the ct_dataset tests."""
from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ct_dataset.layout import Dataset, init_dataset
from ct_dataset.local_cluster import AUTH_VARIABLES, LocalCluster, session_processes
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


@contextmanager
def ray_cluster() -> Iterator[LocalCluster]:
    """A quiet local Ray cluster on loopback (ct_dataset.local_cluster: `ray start --head`, 1 CPU, a
    session folder and a token of its own) with this process connected; afterwards none of its
    processes may be left."""
    cluster = LocalCluster(cpus_per_node=1)
    saved = {k: os.environ.get(k) for k in AUTH_VARIABLES}
    try:
        # The token goes into the environment before ray is imported (init_ray imports it): Ray reads
        # its auth settings once, at import.
        os.environ.update({k: cluster.env[k] for k in AUTH_VARIABLES if k in cluster.env})
        from ct_dataset.build import init_ray

        init_ray(address=cluster.address)
        yield cluster
    finally:
        if "ray" in sys.modules:
            sys.modules["ray"].shutdown()
        cluster.stop(wait=5)
        left = [" ".join(p.cmdline()[:2]) for p in session_processes(cluster.session_dir)]
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        assert not left, f"Ray processes left running: {left}"
