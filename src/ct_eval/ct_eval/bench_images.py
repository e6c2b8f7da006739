"""`python -m ct_eval.bench_images`: building and serialising the camera's messages at 1280x720."""
from __future__ import annotations

import os
import time
from collections.abc import Callable

import numpy as np

from ct_capture.camera import Intrinsics
from ct_capture.images import (
    camera_info_message,
    color_from_image,
    color_message,
    depth_from_image,
    depth_message,
    pointcloud_message,
)


def benchmark(width: int = 1280, height: int = 720, repeats: int = 20) -> list[tuple[str, float]]:
    """(step, ms) rows: building and serialising one colour + depth (+ camera info, point cloud) frame."""
    from rclpy.serialization import serialize_message

    rng = np.random.default_rng(0)
    color = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    depth = rng.integers(300, 900, (height, width), dtype=np.uint16)
    intr = Intrinsics(width, height, 915.0 * width / 1280, 915.0 * height / 720, width / 2, height / 2)

    def best(fn: Callable[[], object]) -> float:
        fn()  # warm up (imports, allocations)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return 1e3 * float(np.median(times))

    cm, dm = color_message(color), depth_message(depth)
    return [
        ("build colour + depth Image", best(lambda: (color_message(color), depth_message(depth)))),
        ("build CameraInfo", best(lambda: camera_info_message(intr))),
        ("serialise colour + depth (as publish does)", best(lambda: (serialize_message(cm), serialize_message(dm)))),
        ("decode colour + depth back to numpy", best(lambda: (color_from_image(cm), depth_from_image(dm)))),
        ("build PointCloud2 (every pixel valid)", best(lambda: pointcloud_message(depth, color, intr))),
    ]


def main() -> int:
    """Print the message timings at 1280x720."""
    rows = benchmark()
    print(f"camera messages at 1280x720 (load average {os.getloadavg()[0]:.1f})")
    print(f"{'step':45s} {'ms':>8s}")
    for name, ms in rows:
        print(f"{name:45s} {ms:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
