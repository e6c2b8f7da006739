"""`ct-bench-robot`: the robot targets (docs/benchmarks.md, "Robot hands").

Tables: the model-based tracker on the example trial and on the two-finger roll with both hands
(fingertip-to-target distance, reach, achieved contact IoU and centroid distance per label,
controller step CPU time, frames lost at the series' rate), then PPO on the two-finger roll within
a step budget against a random policy and the tracker in the same environment (same reward),
with the learning curve. Each table names the CPU, the load and a yardstick (a fixed numpy
workload and MuJoCo step), so figures from loaded or different machines can be compared.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from ct_eval.robot_trials import EXAMPLE_TRIAL, TWO_FINGER_ROLL, write_trial_series


def cpu_model() -> str:
    """The CPU model name (from /proc/cpuinfo), else the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def yardstick() -> dict[str, float]:
    """CPU seconds of a fixed numpy workload and microseconds per mj_step of the bare Shadow hand."""
    import mujoco

    from ct_robot.scene import hand_model, load_hand_spec

    rng = np.random.default_rng(0)
    a = rng.normal(size=(200, 200))
    t0 = time.process_time()
    for _ in range(50):
        a = np.tanh(a @ a.T / 200.0)
    numpy_s = time.process_time() - t0
    model, _ = hand_model(load_hand_spec("shadow"))
    data = mujoco.MjData(model)
    t0 = time.process_time()
    mujoco.mj_step(model, data, nstep=2000)
    return {"numpy_s": numpy_s, "mj_step_us": (time.process_time() - t0) / 2000 * 1e6}


def machine_line(stick: dict[str, float]) -> str:
    """One line: CPU, cores, 1-minute load, yardstick."""
    return (f"{cpu_model()}, {os.cpu_count()} cores, load avg {os.getloadavg()[0]:.1f}; yardstick: numpy "
            f"{stick['numpy_s']:.2f} s CPU, Shadow hand mj_step {stick['mj_step_us']:.0f} us CPU")


def bench_tracker(series_dirs: dict[str, Path], hands: list[str]) -> list[dict]:
    """Tracker figures per (trial, hand)."""
    from ct_robot.cli import figures_of, prepare
    from ct_robot.tracker import DlsTracker, track

    rows = []
    for trial, folder in series_dirs.items():
        for hand in hands:
            series, scene, reach = prepare(folder, hand)
            result = track(scene, series, DlsTracker(scene))
            figs = figures_of(result, reach)
            per_label = {lab: np.array([f.distance[lab] for f in result.frames if lab in f.distance]) * 1e3
                         for lab in result.labels}
            steps = result.step_seconds * 1e6
            rows.append({"trial": trial, "hand": hand, "frames": figs.frames, "lost": figs.frames_lost,
                         "lost_cpu": result.late_frames_cpu,
                         "step_us_median": float(np.median(steps)), "step_us_p99": float(np.percentile(steps, 99)),
                         "step_us_max": float(steps.max()), "steps_over_1ms": int((steps > 1000).sum()),
                         "steps": int(len(steps)),
                         "realtime_factor": (len(result.frames) * result.frame_period) / result.sim_seconds,
                         "distance_mm": figs.mean_distance_mm, "reach": figs.reach_fraction,
                         "not_followed": figs.not_followed,
                         "distance_p95_mm": {lab: float(np.percentile(v, 95)) for lab, v in per_label.items()},
                         "distance_max_mm": {lab: float(v.max()) for lab, v in per_label.items()},
                         "iou": figs.mean_iou, "centroid_mm": figs.mean_centroid_distance_mm})
    return rows


def tracker_table(rows: list[dict]) -> str:
    """Per trial, hand and label: distance (mean, p95, max), reach, IoU, centroid distance; per run: step time,
    lost frames."""
    out = ["trial                       hand    label    mean mm  p95 mm  max mm  reach %  IoU   centroid mm",
           "--------------------------  ------  -------  -------  ------  ------  -------  ----  -----------"]
    for r in rows:
        for label, d in r["distance_mm"].items():
            iou = r["iou"].get(label)
            cd = r["centroid_mm"].get(label)
            reach = 100 * r["reach"].get(label, 0)
            shown = label + ("*" if label in r.get("not_followed", ()) else "")
            out.append(f"{r['trial']:26s}  {r['hand']:6s}  {shown:7s}  {d:7.1f}  {r['distance_p95_mm'][label]:6.1f}  "
                       f"{r['distance_max_mm'][label]:6.1f}  {reach:7.0f}  "
                       f"{'-' if iou is None else f'{iou:.2f}':>4s}  {'-' if cd is None else f'{cd:.1f}':>11s}")
    out.append("* not followed: out of reach together with the other fingers at the fitted object pose (it holds)")
    out.append("")
    out.append("trial                       hand    frames  lost  lost CPU  us median   p99   max  steps > 1 ms  "
               "real-time x")
    out.append("--------------------------  ------  ------  ----  --------  ---------  ----  ----  ------------  "
               "-----------")
    for r in rows:
        over = f"{r['steps_over_1ms']}/{r['steps']}"
        out.append(f"{r['trial']:26s}  {r['hand']:6s}  {r['frames']:6d}  {r['lost']:4d}  {r['lost_cpu']:8d}  "
                   f"{r['step_us_median']:9.0f}  "
                   f"{r['step_us_p99']:4.0f}  {r['step_us_max']:4.0f}  {over:>12s}  {r['realtime_factor']:11.1f}")
    return "\n".join(out)


REACHABLE = 0.9  # a label whose target is in its finger's sampled workspace at >= 90 % of frames (and that
# the placement did not leave out as out of reach together with the other fingers)


def targets_table(rows: list[dict], ppo: dict | None) -> str:
    """The issue's targets next to the figures, MET / NOT MET."""
    lines = ["TARGETS", f"{'target':80s}  {'measured':>9s}  {'required':>8s}  status", "-" * 111]

    def row(name: str, measured: str, required: str, ok: bool) -> None:
        lines.append(f"{name:80s}  {measured:>9s}  {required:>8s}  {'MET' if ok else 'NOT MET'}")

    for r in rows:
        reach = [lab for lab, f in r["reach"].items() if f >= REACHABLE and lab not in r.get("not_followed", ())]
        worst = max(reach, key=lambda lab: r["distance_mm"][lab]) if reach else None
        if worst is not None:
            d = r["distance_mm"][worst]
            row(f"{r['trial']} {r['hand']}: fingertip-target mean, worst reachable ({worst})", f"{d:.1f} mm",
                "<= 3 mm", d <= 3.0)
        unreachable = [lab for lab in r["reach"] if lab not in reach]
        if unreachable:
            lines.append(f"  (cannot reach: {', '.join(unreachable)})")
        row(f"{r['trial']} {r['hand']}: frames lost at the series' rate", str(r["lost"]), "0", r["lost"] == 0)
        row(f"{r['trial']} {r['hand']}: frames over their period in CPU time (on a core of its own)",
            str(r["lost_cpu"]), "0", r["lost_cpu"] == 0)
        row(f"{r['trial']} {r['hand']}: controller step CPU, p99", f"{r['step_us_p99']:.0f} us", "<= 1 ms",
            r["step_us_p99"] <= 1000)
    if ppo is not None:
        better = ppo["random"] / ppo["ppo"]
        row(f"PPO ({ppo['hand']}, {ppo['steps']} steps): reward vs random", f"{better:.1f}x", ">= 5x", better >= 5)
        ratio = ppo["ppo"] / ppo["tracker"]
        row(f"PPO ({ppo['hand']}): cost vs the tracker's (same env)", f"{ratio:.2f}x", "<= 2x", ratio <= 2)
    return "\n".join(lines)


def bench_ppo(folder: Path, hand: str, budget: int, out: Path, seed: int = 0) -> dict:
    """PPO on the series in `folder` within `budget` steps: wall time, rewards, learning curve."""
    from ct_robot.cli import prepare
    from ct_robot.env import ContactTraceEnv, run_episode, tracker_policy
    from ct_robot.figures import plot_learning_curve
    from ct_robot.train import random_reward, train_ppo

    series, scene, _ = prepare(folder, hand)
    _, eval_scene, _ = prepare(folder, hand)
    env, eval_env = ContactTraceEnv(scene, series), ContactTraceEnv(eval_scene, series)
    rand = random_reward(eval_env)
    tracker = run_episode(eval_env, tracker_policy(eval_env))[0]
    result = train_ppo(env, eval_env, out / "ppo", budget, eval_every=max(budget // 10, 512),
                       checkpoint_every=max(budget // 4, 1024), seed=seed, progress=False)
    plot = plot_learning_curve(result.curve_steps, result.curve_rewards, out / "learning_curve.png",
                               {"random policy": rand, "model-based tracker (same env)": tracker})
    return {"hand": hand, "budget": budget, "steps": result.steps, "wall_s": result.wall_seconds,
            "ppo": result.curve_rewards[-1], "random": rand, "tracker": tracker,
            "curve": list(zip(result.curve_steps, result.curve_rewards)), "plot": str(plot),
            "episode_steps": env.episode_steps}


def ppo_table(r: dict) -> str:
    """PPO against random and tracker, and the learning curve."""
    out = [f"PPO on the two-finger roll, {r['hand']} hand: {r['steps']} steps ({r['episode_steps']} per episode) "
           f"in {r['wall_s']:.0f} s wall",
           f"episode reward (m^2): PPO {r['ppo']:.4f}  random {r['random']:.4f}  tracker {r['tracker']:.4f}",
           f"PPO vs random: {r['random'] / r['ppo']:.1f}x better; PPO vs tracker: {r['ppo'] / r['tracker']:.2f}x "
           "the tracker's (squared-distance) cost",
           "learning curve (steps: deterministic episode reward)",
           "  " + ", ".join(f"{s}: {v:.4f}" for s, v in r["curve"])]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its tables (JSON with --json)."""
    p = argparse.ArgumentParser(prog="ct-bench-robot", description=__doc__.splitlines()[0])
    p.add_argument("--out", help="folder for the series, pictures and PPO run (default: a temporary folder)")
    p.add_argument("--ppo-steps", type=int, default=40000, help="PPO step budget (default 40000)")
    p.add_argument("--ppo-hand", default="shadow", help="hand PPO trains (default shadow)")
    p.add_argument("--no-ppo", action="store_true", help="tracker tables only")
    p.add_argument("--json", help="also write the figures to this JSON file")
    a = p.parse_args(argv)
    out = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="ct-bench-robot-"))
    stick = yardstick()
    print(machine_line(stick), flush=True)
    series = {}
    for trial in (EXAMPLE_TRIAL, TWO_FINGER_ROLL):
        folder = out / trial.replace("/", "_")
        series[trial] = folder if (folder / "series.json").is_file() else write_trial_series(trial, folder)
    rows = bench_tracker(series, ["foam", "shadow"])
    print("\nModel-based tracker (DLS IK)\n" + tracker_table(rows), flush=True)
    report: dict = {"machine": machine_line(stick), "yardstick": stick, "tracker": rows}
    if not a.no_ppo:
        r = bench_ppo(series[TWO_FINGER_ROLL], a.ppo_hand, a.ppo_steps, out)
        print("\n" + ppo_table(r))
        report["ppo"] = r
        print(machine_line(yardstick()))
    print("\n" + targets_table(rows, report.get("ppo")))
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1, default=str) + "\n")
    print(f"\noutputs: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
