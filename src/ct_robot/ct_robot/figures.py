"""Pictures of a run: the paper's Fig. 6 time sequence (hand + target markers) as PNG and a short
animated GIF (MuJoCo's offscreen renderer; headless it uses EGL, chosen in ct_robot/__init__.py),
the tracking error and reward over time, and the PPO learning curve.
"""
from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

TARGET_RADIUS = 0.004  # m, drawn target marker


def _label_rgb(label: str) -> tuple[float, float, float]:
    from ct_interpolate.convert import label_color

    return label_color(label)


def _camera(scene) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    tips = np.array(list(scene.fingertips().values()) + [scene.pose.position])
    cam.lookat[:] = tips.mean(axis=0)
    cam.distance = 0.32
    cam.azimuth, cam.elevation = -120.0, -20.0
    return cam


def render_frame(renderer: mujoco.Renderer, scene, targets: dict[str, np.ndarray]) -> np.ndarray:
    """(H,W,3) uint8 image of the scene's current state with a sphere at each label's target."""
    renderer.update_scene(scene.data, camera=_camera(scene))
    vs = renderer.scene
    for label, p in targets.items():
        if vs.ngeom >= vs.maxgeom:
            break
        rgba = np.array([*_label_rgb(label), 0.9], np.float32)
        mujoco.mjv_initGeom(vs.geoms[vs.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, TARGET_RADIUS),
                            np.asarray(p, float), np.eye(3).reshape(-1), rgba)
        vs.ngeom += 1
    return renderer.render().copy()


def render_run(scene, result, out_dir: str | Path, panels: int = 6, size: tuple[int, int] = (240, 320),
               video_frames: int = 40) -> dict[str, Path]:
    """time_sequence.png (panels across the run) and run.gif (short video; video_frames=0: none) of a TrackResult."""
    from PIL import Image, ImageDraw

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    renderer = mujoco.Renderer(scene.model, size[0], size[1])
    saved_qpos = scene.data.qpos.copy()

    def image_of(rec) -> np.ndarray:
        scene.data.qpos[:] = rec.qpos
        mujoco.mj_forward(scene.model, scene.data)
        return render_frame(renderer, scene, rec.targets)

    try:
        n = len(result.frames)
        picks = sorted(set(int(round(x)) for x in np.linspace(0, n - 1, min(panels, n))))
        tiles = []
        for i in picks:
            img = Image.fromarray(image_of(result.frames[i]))
            ImageDraw.Draw(img).text((6, 4), f"t={result.frames[i].time:.2f}s", fill=(255, 255, 255))
            tiles.append(img)
        sheet = Image.new("RGB", (size[1] * len(tiles), size[0]))
        for k, t in enumerate(tiles):
            sheet.paste(t, (k * size[1], 0))
        png = out / "time_sequence.png"
        sheet.save(png)
        if video_frames < 1:
            return {"time_sequence": png}
        vids = sorted(set(int(round(x)) for x in np.linspace(0, n - 1, min(video_frames, n))))
        gif_frames = [Image.fromarray(image_of(result.frames[i])) for i in vids]
        gif = out / "run.gif"
        duration_ms = int(1000 * result.frame_period * max(1, n / max(1, len(vids))))
        gif_frames[0].save(gif, save_all=True, append_images=gif_frames[1:], duration=duration_ms, loop=0)
    finally:
        renderer.close()
        scene.data.qpos[:] = saved_qpos
        mujoco.mj_forward(scene.model, scene.data)
    return {"time_sequence": png, "video": gif}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_tracking(result, path: str | Path) -> Path:
    """PNG: fingertip-to-target distance per label (mm) and the reward over time."""
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5), dpi=110, sharex=True)
    t = np.array([f.time for f in result.frames])
    for label in result.labels:
        dist = np.array([f.distance.get(label, np.nan) for f in result.frames]) * 1e3
        ax1.plot(t, dist, label=label, color=_label_rgb(label), lw=1.6)
    ax1.set_ylabel("fingertip to target (mm)")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.plot(t, [f.reward * 1e6 for f in result.frames], color="0.2", lw=1.4)
    ax2.set_ylabel("reward (mm²)")
    ax2.set_xlabel("time (s)")
    ax2.grid(alpha=0.3)
    fig.suptitle(f"{result.hand} hand tracking {result.series_id}")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_learning_curve(steps: list[int], rewards: list[float], path: str | Path,
                        baselines: dict[str, float] | None = None) -> Path:
    """PNG: PPO mean episode reward against environment steps, with reference lines."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=110)
    ax.plot(steps, rewards, marker="o", ms=3, lw=1.6, label="PPO (deterministic eval)")
    for name, value in (baselines or {}).items():
        ax.axhline(value, ls="--", lw=1.0, color="0.4" if "random" in name else "tab:green", label=name)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode reward (m²)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
