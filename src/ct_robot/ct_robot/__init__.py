"""Simulated robot hands that follow the contact series (paper III.H, V.B): ROS-free core + hand_controller_node."""
import os as _os

# MuJoCo picks its OpenGL backend when it is first imported: headless (no DISPLAY) use Mesa's EGL,
# unless the user chose one (MUJOCO_GL=osmesa / glfw).
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"
    _os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
