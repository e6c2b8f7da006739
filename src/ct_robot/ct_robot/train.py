"""PPO (stable-baselines3, torch CPU) on ContactTraceEnv: a step budget, a progress bar, resumable checkpoints.

A training folder holds `checkpoint.zip` (the latest policy, written every `checkpoint_every`
steps and at the end, via a temporary file so a crash never leaves half a checkpoint),
`curve.json` (the learning curve: deterministic episode reward at every evaluation) and
`train.json` (what was trained on). Training again into the same folder resumes from the
checkpoint and the step count it reached, up to the new budget.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .env import ContactTraceEnv, run_episode

CHECKPOINT = "checkpoint.zip"
CURVE = "curve.json"
INFO = "train.json"


class TrainError(ValueError):
    """A training folder that does not fit the run (the message names it)."""


@dataclass
class TrainResult:
    """Where training ended."""

    folder: Path
    steps: int
    wall_seconds: float
    curve_steps: list[int]
    curve_rewards: list[float]


def random_reward(env: ContactTraceEnv, episodes: int = 3, seed: int = 0) -> float:
    """Mean episode reward of uniformly random actions."""
    rng = np.random.default_rng(seed)
    return float(np.mean([run_episode(env, lambda _o: rng.uniform(-1, 1, env.action_space.shape))[0]
                          for _ in range(episodes)]))


def policy_reward(model, env: ContactTraceEnv) -> float:
    """Episode reward of a PPO model acting deterministically."""
    return run_episode(env, lambda o: model.predict(o, deterministic=True)[0])[0]


def _save(model, folder: Path) -> None:
    tmp = folder / (CHECKPOINT + ".tmp.zip")
    model.save(tmp)
    os.replace(tmp, folder / CHECKPOINT)


def train_ppo(env: ContactTraceEnv, eval_env: ContactTraceEnv, folder: str | Path, budget: int,
              eval_every: int = 2048, checkpoint_every: int = 4096, seed: int = 0, progress: bool = True,
              n_steps: int = 512, series_source: str = "") -> TrainResult:
    """Train (or resume) PPO in `folder` until `budget` environment steps in total."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    if budget < 1:
        raise TrainError(f"step budget {budget} must be >= 1")
    torch.set_num_threads(1)  # 2 shared cores: one thread is faster than contention for tiny MLPs
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    info = {"hand": env.scene.hand.name, "series_id": env.series.series_id, "series": series_source,
            "labels": env.labels, "obs_size": int(env.observation_space.shape[0]),
            "action_size": int(env.action_space.shape[0])}
    curve = {"steps": [], "rewards": []}
    ckpt = folder / CHECKPOINT
    if ckpt.is_file():
        old = json.loads((folder / INFO).read_text()) if (folder / INFO).is_file() else {}
        for key in ("hand", "obs_size", "action_size"):
            if key in old and old[key] != info[key]:
                raise TrainError(f"training folder {folder}: its checkpoint has {key} {old[key]!r}, this run "
                                 f"{info[key]!r}; use another folder")
        model = PPO.load(ckpt, env=env, device="cpu")
        if (folder / CURVE).is_file():
            curve = json.loads((folder / CURVE).read_text())
    else:
        model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=min(128, n_steps), learning_rate=3e-4, gamma=0.98,
                    seed=seed, device="cpu", verbose=0, policy_kwargs={"net_arch": [64, 64]})
    (folder / INFO).write_text(json.dumps(info, indent=1) + "\n")
    start = int(model.num_timesteps)
    if start >= budget:
        return TrainResult(folder, start, 0.0, curve["steps"], curve["rewards"])

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=budget, initial=start, unit="step", desc="PPO", dynamic_ncols=True)

    class Hooks(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.last_eval = start - start % eval_every
            self.last_ckpt = start

        def _on_step(self) -> bool:
            n = int(self.model.num_timesteps)
            if bar is not None:
                bar.update(n - bar.n)
            if n - self.last_eval >= eval_every:
                self.last_eval = n
                curve["steps"].append(n)
                curve["rewards"].append(policy_reward(self.model, eval_env))
                (folder / CURVE).write_text(json.dumps(curve) + "\n")
                if bar is not None:
                    bar.set_postfix(eval_reward=f"{curve['rewards'][-1]:.4g}")
            if n - self.last_ckpt >= checkpoint_every:
                self.last_ckpt = n
                _save(self.model, folder)
            return True

    t0 = time.perf_counter()
    try:
        model.learn(total_timesteps=budget - start, callback=Hooks(), reset_num_timesteps=False)
    finally:
        if bar is not None:
            bar.close()
        _save(model, folder)
    if not curve["steps"] or curve["steps"][-1] != int(model.num_timesteps):
        curve["steps"].append(int(model.num_timesteps))
        curve["rewards"].append(policy_reward(model, eval_env))
    (folder / CURVE).write_text(json.dumps(curve) + "\n")
    return TrainResult(folder, int(model.num_timesteps), time.perf_counter() - t0, curve["steps"], curve["rewards"])


def load_policy(path: str | Path):
    """A trained PPO policy from a checkpoint file or a training folder."""
    from stable_baselines3 import PPO

    p = Path(path)
    if p.is_dir():
        p = p / CHECKPOINT
    if not p.is_file():
        raise TrainError(f"policy {str(path)!r}: no checkpoint (expected a .zip or a folder with {CHECKPOINT})")
    return PPO.load(p, device="cpu")
