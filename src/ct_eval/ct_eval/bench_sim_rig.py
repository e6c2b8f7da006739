"""`python -m ct_eval.bench_sim_rig`: render timings of the simulated D415 (rig load, new angles, settled frames)."""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Sequence

import numpy as np

from ct_capture.sim_rig import SimRig


def benchmark(width: int = 1280, height: int = 720, angles: int = 3, frames: int = 20) -> list[tuple[str, float]]:
    """Time the sim camera: rig load, first and further new-angle geometry, settled frames; (name, ms) rows."""
    if angles < 1:  # the frames are rendered at the last new angle
        raise ValueError(f"benchmark: angles must be at least 1, got {angles}")
    rows = []
    t = time.perf_counter()
    rig = SimRig.from_yaml(None, width=width, height=height)
    rows.append(("load rig + object mesh", 1e3 * (time.perf_counter() - t)))
    times = []
    for k in range(angles):
        t = time.perf_counter()
        settled = rig.geometry(0.1 + k * 2 * math.pi / max(angles, 1))
        times.append(1e3 * (time.perf_counter() - t))
    rows.append(("geometry, first angle (scene build)", times[0]))
    if len(times) > 1:
        rows.append(("geometry, new angle (median)", float(np.median(times[1:]))))
    rig.render(settled.angle, 0)  # noise bank
    times = []
    for i in range(frames):
        t = time.perf_counter()
        rig.render(settled.angle, i + 1)
        times.append(1e3 * (time.perf_counter() - t))
    rows.append(("frame at a settled angle (median)", float(np.median(times))))
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """Print the sim camera's render timings."""
    parser = argparse.ArgumentParser(prog="python -m ct_eval.bench_sim_rig", description=main.__doc__)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--frames", type=int, default=20)
    args = parser.parse_args(argv)
    rows = benchmark(args.width, args.height, frames=args.frames)
    print(f"sim camera at {args.width}x{args.height} (load average {os.getloadavg()[0]:.1f})")
    print(f"{'step':40s} {'ms':>9s}")
    for name, ms in rows:
        print(f"{name:40s} {ms:9.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
