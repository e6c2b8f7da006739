"""Commands: `ct-robot-track SERIES` (model-based), `ct-robot-train SERIES` (PPO), `ct-robot-eval POLICY SERIES`.

SERIES is a ct-interpolate export folder (series.json + series.npz) or a series bag folder. The
object mesh is the series' own (its recorded URI, or --mesh), checked against the series' mesh
identity. Outputs go to --out (default ./robot/<series id>_<hand>); nothing outside it is written.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .reach import ReachError, check_reach
from .scene import HAND_NAMES, Scene, SceneError, build_scene, load_series_mesh
from .series import RobotSeries, SeriesError, load_robot_series
from .tracker import DlsTracker, TrackResult, track

DEFAULT_HAND = "shadow"


@dataclass
class RobotFigures:
    """What a tracking run measured, and the pictures it made."""

    hand: str
    series_id: str
    frames: int
    mean_distance_mm: dict[str, float]
    reach_fraction: dict[str, float]
    mean_iou: dict[str, float]
    mean_centroid_distance_mm: dict[str, float]
    episode_reward: float
    controller_step_us: float  # median CPU time of one controller step
    frames_lost: int
    files: dict[str, str] = field(default_factory=dict)
    not_followed: list[str] = field(default_factory=list)  # mapped labels out of reach with the other fingers

    def lines(self) -> list[str]:
        """Human-readable summary, one label per line."""
        out = [f"{self.hand} hand on {self.series_id}: {self.frames} frames, {self.frames_lost} lost, "
               f"controller step {self.controller_step_us:.0f} us, episode reward {self.episode_reward:.3g} m^2"]
        for label, d in self.mean_distance_mm.items():
            reach = self.reach_fraction.get(label, 0.0)
            iou = self.mean_iou.get(label)
            cd = self.mean_centroid_distance_mm.get(label)
            out.append(f"  {label:7s} fingertip-target {d:6.1f} mm  reachable {100 * reach:5.1f} % of frames  "
                       f"contact IoU {'-' if iou is None else f'{iou:.2f}'}  "
                       f"contact centroid {'-' if cd is None else f'{cd:.1f} mm'}")
        if self.not_followed:
            out.append(f"  not followed (out of reach together with the other fingers): {', '.join(self.not_followed)}")
        for name, path in self.files.items():
            out.append(f"  {name}: {path}")
        return out


def figures_of(result: TrackResult, reach: dict[str, float], files: dict[str, str] | None = None) -> RobotFigures:
    """RobotFigures of a tracking run."""
    return RobotFigures(
        hand=result.hand, series_id=result.series_id, frames=len(result.frames),
        mean_distance_mm={k: v * 1e3 for k, v in result.mean_distance().items()}, reach_fraction=reach,
        mean_iou=result.mean_iou(),
        mean_centroid_distance_mm={k: v * 1e3 for k, v in result.mean_centroid_distance().items()},
        episode_reward=result.total_reward(),
        controller_step_us=float(np.median(result.step_seconds) * 1e6) if len(result.step_seconds) else 0.0,
        frames_lost=result.frames_lost(), files=dict(files or {}), not_followed=list(result.not_followed))


def prepare(series_path: str | Path, hand: str = DEFAULT_HAND, mesh_path: str | Path | None = None,
            ignore_labels: tuple[str, ...] = ()) -> tuple[RobotSeries, Scene, dict[str, float]]:
    """Series, scene (mesh identity and labels checked, object placed) and per-label reach fractions."""
    series = load_robot_series(series_path)
    mesh = load_series_mesh(series, mesh_path)
    scene = build_scene(hand, series, mesh, ignore_labels)
    return series, scene, check_reach(scene, series)


def default_out(series: RobotSeries, hand: str) -> Path:
    """./robot/<series id>_<hand>."""
    from ct_interpolate.series_bag import safe_name

    return Path("robot") / f"{safe_name(series.series_id)}_{Path(hand).stem}"


def track_series(series_path_or_bag: str | Path, hand: str = DEFAULT_HAND, out_dir: str | Path | None = None,
                 mesh_path: str | Path | None = None, ignore_labels: tuple[str, ...] = (),
                 pictures: bool = True, video: bool = True) -> RobotFigures:
    """Run the model-based tracker on a series file or bag; its figures (and pictures in out_dir; the GIF
    only with `video`)."""
    series, scene, reach = prepare(series_path_or_bag, hand, mesh_path, ignore_labels)
    result = track(scene, series, DlsTracker(scene))
    files: dict[str, str] = {}
    if pictures:
        from .figures import plot_tracking, render_run

        out = Path(out_dir) if out_dir else default_out(series, hand)
        out.mkdir(parents=True, exist_ok=True)
        files["tracking_plot"] = str(plot_tracking(result, out / "tracking.png"))
        files.update({k: str(v) for k, v in render_run(scene, result, out, video_frames=40 if video else 0).items()})
        figs = figures_of(result, reach, files)
        (out / "figures.json").write_text(json.dumps(figs.__dict__, indent=1) + "\n")
        files["figures"] = str(out / "figures.json")
    return figures_of(result, reach, files)


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hand", default=DEFAULT_HAND,
                        help=f"hand: {', '.join(HAND_NAMES)} or a mapping file (default {DEFAULT_HAND})")
    parser.add_argument("--mesh", help="object mesh file (default: the series' recorded mesh URI)")
    parser.add_argument("--ignore-label", action="append", default=[], metavar="LABEL",
                        help="a series label the hand does not map, to leave out (repeatable)")
    parser.add_argument("--out", help="output folder (default ./robot/<series id>_<hand>)")


def _fail(e: Exception) -> int:
    print(f"error: {e}", file=sys.stderr)
    return 2


def track_main(argv: list[str] | None = None) -> int:
    """ct-robot-track SERIES: follow the series with the model-based (DLS) tracker; print its figures."""
    p = argparse.ArgumentParser(prog="ct-robot-track", description=track_main.__doc__)
    p.add_argument("series", help="series export folder (series.json) or series bag folder")
    _common(p)
    p.add_argument("--no-pictures", action="store_true", help="skip the rendered sequence, video and plot")
    a = p.parse_args(argv)
    try:
        figs = track_series(a.series, a.hand, a.out, a.mesh, tuple(a.ignore_label), not a.no_pictures)
    except (SeriesError, SceneError, ReachError, OSError) as e:
        return _fail(e)
    print("\n".join(figs.lines()))
    return 0


def train_main(argv: list[str] | None = None) -> int:
    """ct-robot-train SERIES: train a PPO policy on the series (resumes from --out's checkpoint)."""
    from .env import ContactTraceEnv, run_episode, tracker_policy
    from .figures import plot_learning_curve
    from .train import TrainError, random_reward, train_ppo

    p = argparse.ArgumentParser(prog="ct-robot-train", description=train_main.__doc__)
    p.add_argument("series", help="series export folder (series.json) or series bag folder")
    _common(p)
    p.add_argument("--steps", type=int, default=60000, help="total environment step budget (default 60000)")
    p.add_argument("--eval-every", type=int, default=4096, help="steps between learning-curve points")
    p.add_argument("--checkpoint-every", type=int, default=8192, help="steps between checkpoints")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        series, scene, _ = prepare(a.series, a.hand, a.mesh, tuple(a.ignore_label))
        _, eval_scene, _ = prepare(a.series, a.hand, a.mesh, tuple(a.ignore_label))
        env, eval_env = ContactTraceEnv(scene, series), ContactTraceEnv(eval_scene, series)
        out = Path(a.out) if a.out else default_out(series, a.hand).with_name(default_out(series, a.hand).name + "_ppo")
        result = train_ppo(env, eval_env, out, a.steps, a.eval_every, a.checkpoint_every, a.seed,
                           progress=not a.no_progress, series_source=str(a.series))
    except (SeriesError, SceneError, ReachError, TrainError, OSError) as e:
        return _fail(e)
    rand = random_reward(eval_env)
    model_based = run_episode(eval_env, tracker_policy(eval_env))[0]
    plot = plot_learning_curve(result.curve_steps, result.curve_rewards, out / "learning_curve.png",
                               {"random policy": rand, "model-based tracker": model_based})
    print(f"PPO {result.steps} steps ({result.wall_seconds:.0f} s this run) -> {out}")
    print(f"  episode reward: PPO {result.curve_rewards[-1]:.4g}, random {rand:.4g}, tracker {model_based:.4g} m^2")
    print(f"  learning curve: {plot}")
    return 0


def eval_main(argv: list[str] | None = None) -> int:
    """ct-robot-eval POLICY SERIES: run a trained policy on a series; episode reward and distances."""
    from .env import ContactTraceEnv, run_episode
    from .train import TrainError, load_policy

    p = argparse.ArgumentParser(prog="ct-robot-eval", description=eval_main.__doc__)
    p.add_argument("policy", help="checkpoint .zip or training folder")
    p.add_argument("series", help="series export folder (series.json) or series bag folder")
    _common(p)
    a = p.parse_args(argv)
    try:
        series, scene, _ = prepare(a.series, a.hand, a.mesh, tuple(a.ignore_label))
        env = ContactTraceEnv(scene, series)
        model = load_policy(a.policy)
        if model.observation_space.shape != env.observation_space.shape:
            raise TrainError(f"policy {a.policy}: observation size {model.observation_space.shape} does not "
                             f"fit this hand and series ({env.observation_space.shape})")
    except (SeriesError, SceneError, ReachError, TrainError, OSError) as e:
        return _fail(e)
    total, rewards = run_episode(env, lambda o: model.predict(o, deterministic=True)[0])
    tips, targets = scene.fingertips(), env.targets()
    print(f"policy {a.policy} on {series.series_id}: episode reward {total:.4g} m^2 over {len(rewards)} steps")
    for label in env.labels:
        if label in targets:
            print(f"  {label:7s} final fingertip-target {np.linalg.norm(tips[label] - targets[label]) * 1e3:.1f} mm")
    return 0
