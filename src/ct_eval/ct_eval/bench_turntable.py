"""`python -m ct_eval.bench_turntable`: seconds per scan view on the emulated XM430-W210 (real time)."""
from __future__ import annotations

import math
import time

from ct_capture.dynamixel import (
    OPERATING_MODES,
    DynamixelBus,
    acceleration_units_to_rad_s2,
    rad_s2_to_acceleration_units,
    rad_s_to_velocity_units,
    velocity_units_to_rad_s,
)
from ct_capture.turntable import TWO_PI, Turntable
from ct_capture.xm430_emulator import Xm430Emulator


def benchmark_views(view_count: int = 12, mode: str = "position", profile_velocity: float = 3.0,
                    profile_acceleration: float = 10.0, settle_time: float = 0.1,
                    position_tolerance: float = 0.01) -> list[float]:
    """Seconds per view to turn through `view_count` equal steps on the emulated XM430 (real time)."""
    with Xm430Emulator() as emulator:
        turntable = Turntable(DynamixelBus(emulator.port), mode=mode, profile_velocity=profile_velocity,
                              profile_acceleration=profile_acceleration, settle_time=settle_time,
                              position_tolerance=position_tolerance)
        turntable.connect()
        times = []
        for view in range(view_count):
            start = time.monotonic()
            turntable.rotate_to(view * TWO_PI / view_count)
            times.append(time.monotonic() - start)
        turntable.close()
    return times[1:]  # view 0 is where the plate already is


def profile_time(distance: float, velocity: float, acceleration: float) -> float:
    """Seconds of a trapezoidal (or triangular) move over `distance` radians from rest to rest."""
    if velocity * velocity / acceleration >= distance:
        return 2.0 * math.sqrt(distance / acceleration)
    return distance / velocity + velocity / acceleration


def main(argv: list[str] | None = None) -> int:
    """Print the time per scan view at a motion profile on the emulated servo."""
    import argparse

    parser = argparse.ArgumentParser(description="Turntable time per scan view on the emulated XM430-W210")
    parser.add_argument("--views", type=int, default=12)
    parser.add_argument("--mode", default="position", choices=sorted(OPERATING_MODES))
    parser.add_argument("--profile-velocity", type=float, default=3.0, help="rad/s")
    parser.add_argument("--profile-acceleration", type=float, default=10.0, help="rad/s^2")
    parser.add_argument("--settle-time", type=float, default=0.1, help="s")
    args = parser.parse_args(argv)
    step = TWO_PI / args.views
    v = velocity_units_to_rad_s(rad_s_to_velocity_units(args.profile_velocity))  # as the servo quantises it
    a = acceleration_units_to_rad_s2(rad_s2_to_acceleration_units(args.profile_acceleration))
    times = benchmark_views(args.views, args.mode, args.profile_velocity, args.profile_acceleration,
                            args.settle_time)
    print(f"| views | step deg | v rad/s | a rad/s^2 | settle s | profile s | per view mean s | max s "
          f"| {args.views} views s |")
    print("|---|---|---|---|---|---|---|---|---|")
    print(f"| {args.views} | {math.degrees(step):.1f} | {v:.3f} | {a:.3f} | {args.settle_time:.2f} "
          f"| {profile_time(step, v, a):.3f} | {sum(times) / len(times):.3f} | {max(times):.3f} "
          f"| {sum(times) * args.views / len(times):.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
