"""Gymnasium environment of the paper's learning setup (section III.H), episodes driven by a contact series.

State s_t = (o_t, x_t,i, d_t,j, g_t,i): the object pose o_t (position m, quaternion w x y z), the
fingertip positions x_t,i (m, world), the actuator contractions d_t,j (m: a tendon's shortening
from its rest length for the foam hand's 2N tendons; for the Shadow hand, whose servos drive
joints and coupling tendons, the negated actuator length in rad or m) and the vectors g_t,i = c_t,i -
x_t,i from each fingertip to its target. Labels are the series' labels the hand maps, in series
order; a label without a patch at a frame has g = 0 and no reward term. Units stay SI (the paper
states d in mm).
Action a_t in [-1, 1]^nu: each actuator's command, scaled onto its control range (for the foam
hand that is the paper's tendon contraction zeta in [-1, 1]).
Reward r_t = -sum_i ||x_t,i - c_t,i||^2 (m^2), no contact term: touching is what following the
targets on the surface produces, and the achieved contact is measured separately (contact.py).
An episode is `settle_steps` steps reaching for the first frame's targets, then every series
frame for `steps_per_frame` steps; each step holds the action for `physics_steps` MuJoCo steps.
"""
from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from .scene import Scene
from .series import RobotSeries
from .tracker import DlsTracker, reward


def observe(scene: Scene, labels: list[str], targets: dict[str, np.ndarray]) -> np.ndarray:
    """s_t = (o_t, x_t,i, d_t,j, g_t,i) of a scene for `labels` (g = 0 for a label without a target)."""
    tips = scene.fingertips()
    x = np.concatenate([tips[lab] for lab in labels])
    g = np.concatenate([targets[lab] - tips[lab] if lab in targets else np.zeros(3) for lab in labels])
    o = np.concatenate([scene.pose.position, scene.pose.quaternion])
    d = -scene.data.actuator_length
    return np.concatenate([o, x, d, g]).astype(np.float64)


class ContactTraceEnv(gym.Env):
    """Follow a contact series' targets with a simulated hand."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, scene: Scene, series: RobotSeries, steps_per_frame: int = 5, settle_steps: int = 25,
                 render_mode: str | None = None) -> None:
        if steps_per_frame < 1 or settle_steps < 0:
            raise ValueError(f"steps_per_frame {steps_per_frame} must be >= 1, settle_steps {settle_steps} >= 0")
        self.scene, self.series = scene, series
        self.labels = [lab for lab in series.labels if lab in scene.site]
        if not self.labels:
            raise ValueError(f"series {series.series_id!r}: no label is mapped by hand {scene.hand.name}")
        self.steps_per_frame, self.settle_steps = steps_per_frame, settle_steps
        period = 1.0 / series.frame_rate if series.frame_rate > 0 else 0.1
        self.physics_steps = max(1, int(round(period / steps_per_frame / scene.dt)))
        self.episode_steps = settle_steps + steps_per_frame * series.frame_count
        self.render_mode = render_mode
        nu, n = scene.model.nu, len(self.labels)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(nu,), dtype=np.float32)
        size = 7 + 3 * n + nu + 3 * n
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float64)
        self._mid = (scene.ctrl_high + scene.ctrl_low) / 2
        self._half = (scene.ctrl_high - scene.ctrl_low) / 2
        self._t = 0
        self._renderer = None

    def frame_index(self, step: int | None = None) -> int:
        """Series frame whose targets are followed at env step `step` (default: the current one)."""
        s = self._t if step is None else step
        return min(self.series.frame_count - 1, max(0, (s - self.settle_steps) // self.steps_per_frame))

    def targets(self) -> dict[str, np.ndarray]:
        """World targets c_t,i of the current frame."""
        return self.scene.targets(self.series, self.frame_index())

    def observation(self) -> np.ndarray:
        """s_t = (o_t, x_t,i, d_t,j, g_t,i) as one vector."""
        return observe(self.scene, self.labels, self.targets())

    def action_to_ctrl(self, action: np.ndarray) -> np.ndarray:
        """Scale an action in [-1, 1]^nu onto the actuators' control ranges."""
        return self._mid + self._half * np.clip(np.asarray(action, float), -1.0, 1.0)

    def ctrl_to_action(self, ctrl: np.ndarray) -> np.ndarray:
        """The action whose scaled control is `ctrl` (the inverse of action_to_ctrl)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.where(self._half > 0, (np.asarray(ctrl) - self._mid) / self._half, 0.0)
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Hand at rest, first step; info carries the frame index."""
        super().reset(seed=seed)
        self.scene.reset()
        self._t = 0
        return self.observation(), {"frame": 0}

    def step(self, action: np.ndarray):
        """Apply the action for physics_steps MuJoCo steps; reward at the new state."""
        sc = self.scene
        sc.data.ctrl[:] = self.action_to_ctrl(action)
        mujoco.mj_step(sc.model, sc.data, nstep=self.physics_steps)
        targets = self.targets()
        r = reward(sc.fingertips(), targets)
        self._t += 1
        truncated = self._t >= self.episode_steps
        return self.observation(), r, False, truncated, {"frame": self.frame_index(self._t - 1)}

    def render(self) -> np.ndarray | None:
        """rgb_array of the scene (MuJoCo offscreen renderer)."""
        if self.render_mode != "rgb_array":
            return None
        from .figures import render_frame

        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.scene.model, 240, 320)
        return render_frame(self._renderer, self.scene, self.targets())

    def close(self) -> None:
        """Release the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def tracker_policy(env: ContactTraceEnv, tracker: DlsTracker | None = None):
    """The model-based tracker as a policy of this env: obs -> action (for the same-reward comparison)."""
    tracker = tracker or DlsTracker(env.scene)

    def act(_obs: np.ndarray) -> np.ndarray:
        if env._t == 0:
            tracker.reset()
        targets = env.targets()
        normals = env.scene.target_normals(env.series, env.frame_index())
        # As many IK iterations as the tracker gets at its 500 Hz rate during one env step.
        tracker.solve_ik(targets, iterations=env.physics_steps - 1, normals=normals)
        return env.ctrl_to_action(tracker.step(targets, normals))

    return act


def run_episode(env: ContactTraceEnv, policy) -> tuple[float, list[float]]:
    """Total reward and per-step rewards of one episode under `policy(obs) -> action`."""
    obs, _ = env.reset()
    rewards = []
    done = False
    while not done:
        obs, r, term, trunc, _ = env.step(policy(obs))
        rewards.append(float(r))
        done = term or trunc
    return float(sum(rewards)), rewards
