"""Tiny scenes for the ct_robot tests: a two-finger planar hand, a sphere and hand-made series."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ct_mesh.mesh import ObjectMesh
from ct_mesh.objects import make_object
from ct_robot.series import RobotSeries

# Two planar fingers of two hinges each (about x, links along +z), joint servos, no gravity.
# Finger a at the origin, finger b 0.1 m along x. At q = 0 tip a is at (0, 0, 0.09).
TWO_FINGER_XML = """<mujoco model="two_finger_test">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 0" integrator="implicitfast"/>
  <default>
    <joint type="hinge" axis="1 0 0" range="-1.5 1.5" damping="0.05"/>
    <geom type="capsule" size="0.006" density="500"/>
    <position kp="5" kv="0.1" ctrlrange="-1.5 1.5"/>
  </default>
  <worldbody>
    <body name="a0"><joint name="a0"/><geom fromto="0 0 0 0 0 0.05"/>
      <body name="a1" pos="0 0 0.05"><joint name="a1"/><geom fromto="0 0 0 0 0 0.035"/>
        <geom name="a_pad" type="sphere" size="0.005" pos="0 0 0.04"/><site name="a_tip" pos="0 0 0.04"/>
      </body>
    </body>
    <body name="b0" pos="0.1 0 0"><joint name="b0"/><geom fromto="0 0 0 0 0 0.05"/>
      <body name="b1" pos="0 0 0.05"><joint name="b1"/><geom fromto="0 0 0 0 0 0.035"/>
        <geom name="b_pad" type="sphere" size="0.005" pos="0 0 0.04"/><site name="b_tip" pos="0 0 0.04"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position joint="a0"/><position joint="a1"/><position joint="b0"/><position joint="b1"/>
  </actuator>
</mujoco>
"""


def write_hand(folder: Path, pose: dict | None = None, name: str = "two_finger") -> Path:
    """The two-finger model and its mapping file (thumb: a_tip, index: b_tip) in folder; the mapping path."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "two_finger.xml").write_text(TWO_FINGER_XML)
    lines = [f"name: {name}", "model: two_finger.xml", "fingertips:", "  thumb: a_tip", "  index: b_tip",
             "tip_radius: 0.005"]
    if pose is not None:
        lines += ["object_pose:", f"  position: {list(pose['position'])}",
                  f"  quaternion: {list(pose.get('quaternion', [1, 0, 0, 0]))}"]
    path = folder / f"{name}.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def sphere() -> ObjectMesh:
    """A coarse 3 cm sphere."""
    return make_object("sphere", edge_length=0.008)


def hand_series(mesh: ObjectMesh, labels: list[str], centroids: np.ndarray, normals: np.ndarray,
                present: np.ndarray | None = None, series_id: str = "hand_made",
                frame_rate: float = 10.0) -> RobotSeries:
    """A RobotSeries with the given (N, L, 3) centroids and normals; each patch the vertex nearest its centroid."""
    n, nl = centroids.shape[:2]
    present = np.ones((n, nl), bool) if present is None else present
    verts = [[np.array([int(mesh.closest_vertices(centroids[i, j][None])[0])]) if present[i, j]
              else np.zeros(0, np.int64) for j in range(nl)] for i in range(n)]
    c = np.where(present[..., None], centroids, np.nan)
    nn = np.where(present[..., None], normals, np.nan)
    return RobotSeries(series_id=series_id, mesh_hash=mesh.content_hash, mesh_uri="", frame_rate=frame_rate,
                       times=np.arange(n) / frame_rate, labels=list(labels), centroid=c, normal=nn,
                       present=present, vertices=verts, source="test")
