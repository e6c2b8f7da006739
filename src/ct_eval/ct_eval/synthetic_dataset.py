"""A synthetic ct-dataset of N trials, so a dataset build can be measured at scale here.

Objects: the bundled example objects (ct_mesh.objects) and, when their cache is given and holds them,
the real meshes the interpolation benchmark uses (ct_eval.real_meshes; skipped, saying so, when not).
Trials: random manipulations from the truth generator (ct_eval.synthetic.Scenario: 1-3 finger pads
sliding and growing or shrinking along surface geodesics, 2-3 keyframes, sometimes a pad created or
deleted mid-way), filed as annotated keyframes; the first `bag_trials` trials are filed as
simulated-rig scan bags instead (ct_capture.sim_scan), one per keyframe, to be reconstructed.
Seeded: the same arguments give the same trials.

    python -m ct_eval.synthetic_dataset DATASET --trials 1000 [--bag-trials 2] [--real-meshes CACHE]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ct_dataset.layout import Dataset, init_dataset
from ct_interpolate.patches import PatchError, extract_patches
from ct_mesh.keyframe import save_keyframe
from ct_mesh.mesh import ObjectMesh, save_mesh
from ct_mesh.pads import PadTrajectory, surface_fields, waypoint

from .synthetic import QUICK_EDGE_LENGTH, Scenario, scenario_mesh

#: The bundled objects every synthetic dataset uses.
BUNDLED_OBJECTS = ("box", "sphere", "ellipsoid", "cylinder", "lemon", "flashlight")
LABELS = ("thumb", "index", "middle", "ring", "palm")
#: Pad starts: the bounding-box directions, far enough apart that 1-3 pads never touch. The last is
#: on the bottom, which the turntable hides from the camera: scanned trials do not use it.
_STARTS = np.array([(1, 0, 0.2), (-1, 0, -0.2), (0, 1, 0.3), (0, -1, -0.3), (0.2, 0, 1), (-0.2, 0, -1)], float)


def random_manipulation(mesh: ObjectMesh, rng: np.random.Generator, name: str, scanned: bool = False) -> Scenario:
    """1-3 pads (5-10 mm radius) sliding 5-20 mm and changing size by up to 20 %, 2-3 keyframes, 1-3 s.

    Some trials have a pad created or deleted mid-way, unless `scanned` (a scanned trial names its
    patches with one labels file, so every pad is in every scan; and none starts on the bottom).
    """
    f = surface_fields(mesh)
    count = int(rng.integers(1, 4))
    duration = round(float(rng.uniform(1.0, 3.0)), 1)
    keyframe_times = [round(float(t), 1) for t in np.linspace(0.0, duration, int(rng.integers(2, 4)))]
    pads = []
    for k, start in enumerate(rng.choice(len(_STARTS) - int(scanned), size=count, replace=False)):
        v0 = f.vertex_at(_STARTS[start] + rng.uniform(-0.15, 0.15, 3))
        normal = mesh.vertex_normals[v0]
        d = rng.normal(size=3)
        d -= normal * (d @ normal)  # along the surface
        d *= float(rng.uniform(0.005, 0.020)) / max(float(np.linalg.norm(d)), 1e-12)
        r0 = float(rng.uniform(0.005, 0.010))
        r1 = r0 * float(rng.uniform(0.8, 1.2))
        pad = PadTrajectory(LABELS[k], [waypoint(0.0, v0, r0), waypoint(duration, f.trace(v0, d.tolist()), r1)])
        if not scanned and k == 1 and count > 1 and len(keyframe_times) == 2 and rng.random() < 0.3:
            # a pad created (or deleted) mid-way, present in one keyframe only (paper III.C)
            mid = round(duration / 2, 1)
            pad = (PadTrajectory(pad.label, [pad.waypoints[-1]], create_time=mid) if rng.random() < 0.5
                   else PadTrajectory(pad.label, [pad.waypoints[0]], delete_time=mid))
        pads.append(pad)
    return Scenario(name, mesh, pads, duration, keyframe_times, description="random manipulation")


DRAWS = 20  # manipulations drawn per trial before giving up on valid keyframes


def _valid_manipulation(mesh: ObjectMesh, rng: np.random.Generator, name: str,
                        scanned: bool) -> tuple[Scenario, list]:
    """A random manipulation whose keyframes the core accepts, and those keyframes.

    A small pad on a coarse mesh can cover a few vertices and no whole triangle at a keyframe (17 of
    1,000 trials at 4 mm edges): no boundary cycle. Such a draw is drawn again, so the dataset holds
    valid trials only and stays a function of the seed.
    """
    for _ in range(DRAWS):
        scenario = random_manipulation(mesh, rng, name, scanned=scanned)
        keyframes = scenario.keyframes()
        try:
            for kf in keyframes:
                extract_patches(mesh, kf)
        except PatchError:
            continue
        return scenario, keyframes
    raise ValueError(f"trial {name}: no valid manipulation in {DRAWS} draws on this mesh (too coarse?)")


def dataset_objects(edge_length: float, real_cache: Path | None,
                    bundled: Sequence[str] = BUNDLED_OBJECTS) -> tuple[dict[str, ObjectMesh], str]:
    """The objects (name -> mesh) and a note on the real meshes (used, or why skipped)."""
    objects = {name: scenario_mesh(name, edge_length) for name in bundled}
    if real_cache is None:
        return objects, "real meshes skipped: no cache given (--real-meshes CACHE)"
    from .real_meshes import load_real_meshes

    try:
        real = load_real_meshes(real_cache)
    except FileNotFoundError as exc:
        return objects, f"real meshes skipped: {exc}"
    if not real:
        return objects, f"real meshes skipped: none normalised in {real_cache}"
    for m in real:
        objects[m.name] = m.load()
    return objects, f"real meshes used: {', '.join(m.name for m in real)} (from {real_cache})"


def write_synthetic_dataset(root: str | Path, trials: int, seed: int = 0, edge_length: float = QUICK_EDGE_LENGTH,
                            bag_trials: int = 0, real_cache: Path | None = None, bag_size: tuple[int, int] = (320, 180),
                            bag_views: int = 12, bundled: Sequence[str] = BUNDLED_OBJECTS) -> tuple[Dataset, str]:
    """Write a new dataset of `trials` random manipulations; returns it and the real-mesh note."""
    meshes, note = dataset_objects(edge_length, real_cache, bundled)
    ds = init_dataset(root)
    with tempfile.TemporaryDirectory() as tmp:
        for name, mesh in meshes.items():
            path = Path(tmp) / f"{name}.ply"
            save_mesh(mesh, path)
            ds.add_object(name, path)
    rng = np.random.default_rng(seed)
    names = list(meshes)
    for i in range(trials):
        obj = names[i % len(names)]
        trial_id = f"t{i:05d}_{obj}"
        scenario, keyframes = _valid_manipulation(meshes[obj], rng, trial_id, scanned=i < bag_trials)
        events = [{"label": lab, "kind": kind, "time": t} for lab, kind, t in scenario.events()]
        if i < bag_trials:
            _file_bags(ds, trial_id, obj, scenario, bag_size, bag_views)
            continue
        with tempfile.TemporaryDirectory() as tmp:
            files = []
            for k, kf in enumerate(keyframes):
                files.append(Path(tmp) / f"keyframe_{k}.npz")
                save_keyframe(kf, files[-1])
            ds.add_keyframes(trial_id, obj, files, events)
    return Dataset(ds.root), note  # read again: filing bags set reconstruct.rig in dataset.json


def _file_bags(ds: Dataset, trial_id: str, obj: str, scenario: Scenario, size: tuple[int, int], views: int) -> None:
    """Scan each keyframe on the simulated rig into a bag and file the bags as the trial's keyframes,
    with a labels file naming each patch by its pad's centre half-way through (object frame, m)."""
    import yaml

    from ct_capture.sim_rig import SimRig, default_rig_file
    from ct_capture.sim_scan import write_sim_scan

    rig_file = ds.root / "rig.yaml"
    if not rig_file.exists():  # the rig prior the reconstruction uses (the simulated rig's own file)
        rig_file.write_text(yaml.safe_dump(yaml.safe_load(default_rig_file().read_text())))
        from ct_dataset.cli import main as dataset_cli

        dataset_cli(["set", str(ds.root), "reconstruct.rig=rig.yaml"])
    mesh = scenario.mesh
    middle = scenario.truth_labels(scenario.duration / 2)
    labels = {}
    for i, name in enumerate(scenario.names):
        x = mesh.vertices[middle == i]
        labels[name] = [round(float(c), 6) for c in mesh.vertices[mesh.closest_vertices(x.mean(axis=0)[None])[0]]]
    with tempfile.TemporaryDirectory() as tmp:
        labels_file = Path(tmp) / "labels.yaml"
        labels_file.write_text(yaml.safe_dump(labels))
        for k, kf in enumerate(scenario.keyframes()):
            rig = SimRig.from_yaml(None, object_mesh=mesh, keyframe=kf, width=size[0], height=size[1])
            bag = write_sim_scan(rig, Path(tmp) / f"k{k}", views, 1, trial_id=trial_id, keyframe_name=f"k{k}")
            ds.add_bag(bag, obj, time=kf.time, labels=labels_file)


def main(argv: list[str] | None = None) -> int:
    """`python -m ct_eval.synthetic_dataset DATASET --trials N`: write a synthetic dataset."""
    from ct_mesh.commands import run_command

    p = argparse.ArgumentParser(prog="python -m ct_eval.synthetic_dataset", description=__doc__.split("\n")[0])
    p.add_argument("dataset", type=Path, help="a new folder")
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--edge-length", type=float, default=QUICK_EDGE_LENGTH, help="bundled meshes' edge, m")
    p.add_argument("--bag-trials", type=int, default=0, help="the first N trials as simulated-rig scan bags")
    p.add_argument("--real-meshes", type=Path, help="real-mesh cache (python -m ct_eval.real_meshes CACHE)")
    a = p.parse_args(argv)

    def body() -> int:
        ds, note = write_synthetic_dataset(a.dataset, a.trials, a.seed, a.edge_length, a.bag_trials, a.real_meshes)
        print(f"{ds.root}: {a.trials} trials on {len(ds.object_names())} objects; {note}")
        return 0

    return run_command("synthetic_dataset", body)


if __name__ == "__main__":
    sys.exit(main())
