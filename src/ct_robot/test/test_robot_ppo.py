"""PPO on a tiny scene with a tiny budget: checkpoints, resume, the learning curve, the commands."""
from __future__ import annotations

import json

import numpy as np
import pytest
from robot_test_helpers import hand_series, sphere, write_hand

from ct_robot.env import ContactTraceEnv
from ct_robot.scene import build_scene
from ct_robot.train import CHECKPOINT, CURVE, TrainError, load_policy, policy_reward, train_ppo

pytestmark = pytest.mark.slow


def tiny(tmp_path, hand_name="two_finger"):
    mesh = sphere()
    ang = np.linspace(0.0, 0.3, 3)
    c = 0.03 * np.stack([np.zeros_like(ang), -np.cos(ang), np.sin(ang)], -1)[:, None]
    series = hand_series(mesh, ["thumb"], c, c / 0.03)
    hand = write_hand(tmp_path / hand_name, name=hand_name)
    make = lambda: ContactTraceEnv(build_scene(hand, series, mesh), series, steps_per_frame=2, settle_steps=4)  # noqa: E731
    return make(), make()


def test_train_checkpoint_and_resume(tmp_path):
    env, eval_env = tiny(tmp_path)
    folder = tmp_path / "ppo"
    first = train_ppo(env, eval_env, folder, budget=128, eval_every=64, checkpoint_every=64, n_steps=64,
                      progress=False)
    assert first.steps == 128 and (folder / CHECKPOINT).is_file()
    curve = json.loads((folder / CURVE).read_text())
    assert curve["steps"] == [64, 128] and len(curve["rewards"]) == 2
    # Training again into the folder resumes at 128 steps and appends to the curve.
    second = train_ppo(env, eval_env, folder, budget=256, eval_every=64, checkpoint_every=64, n_steps=64,
                       progress=False)
    assert second.steps == 256
    assert second.curve_steps[:2] == [64, 128] and second.curve_steps[-1] == 256
    model = load_policy(folder)
    assert model.num_timesteps == 256
    assert np.isfinite(policy_reward(model, eval_env))
    # A budget already reached trains nothing.
    assert train_ppo(env, eval_env, folder, budget=200, progress=False).steps == 256


def test_resume_refuses_another_hand(tmp_path):
    env, eval_env = tiny(tmp_path)
    train_ppo(env, eval_env, tmp_path / "ppo", budget=64, n_steps=64, progress=False)
    other, other_eval = tiny(tmp_path, "other_hand")
    with pytest.raises(TrainError, match="its checkpoint has hand 'two_finger', this run 'other_hand'"):
        train_ppo(other, other_eval, tmp_path / "ppo", budget=128, n_steps=64, progress=False)
    with pytest.raises(TrainError, match="no checkpoint"):
        load_policy(tmp_path / "nothing")
