"""Series of the suite's synthetic trials written as ct-interpolate exports, for benchmarks and tests.

`write_trial_series("rolling/flashlight", out)` builds the scenario, interpolates its keyframes and
exports series.json + series.npz next to the mesh PLY the series' mesh URI names. The scenarios
come from the interpolation benchmark's synthetic trials (ct_eval.synthetic).
"""
from __future__ import annotations

from pathlib import Path

from ct_mesh.mesh import ObjectMesh, save_mesh

EXAMPLE_TRIAL = "precision_to_extension/box"  # the README's example trial (paper Fig. 5)
TWO_FINGER_ROLL = "rolling/flashlight"  # the paper's robot demonstration (V.B)


def write_trial_series(name: str, out_dir: str | Path, edge_length: float = 0.004,
                       frame_rate: float = 10.0) -> Path:
    """Interpolate the named synthetic trial and export it into out_dir (which must not hold a series)."""
    from ct_eval import synthetic
    from ct_interpolate.core import InterpolationOptions, interpolate
    from ct_interpolate.export import JSON_NAME, export_series

    out = Path(out_dir)
    if (out / JSON_NAME).exists():
        raise FileExistsError(f"{out}: already holds a series; not overwriting it")
    scenario = synthetic.make_scenario(name, edge_length)
    out.mkdir(parents=True, exist_ok=True)
    mesh_path = out / "mesh.ply"
    save_mesh(scenario.mesh, mesh_path)
    mesh = ObjectMesh(scenario.mesh.vertices, scenario.mesh.faces, uri=str(mesh_path.resolve()))
    interp = interpolate(mesh, scenario.keyframes(),
                         InterpolationOptions(frame_rate=frame_rate, events=scenario.patch_events()))
    export_series(interp, out, frame_ply=False)
    return out
