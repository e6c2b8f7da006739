"""The synthetic dataset generator: seeded random manipulations filed as a ct-dataset (no build here)."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from ct_dataset.layout import Dataset
from ct_eval.synthetic_dataset import BUNDLED_OBJECTS, random_manipulation, write_synthetic_dataset
from ct_mesh.keyframe import load_keyframe
from ct_mesh.objects import make_object


def test_a_small_dataset_is_laid_out_over_its_objects(tmp_path):
    assert {"box", "sphere"} <= set(BUNDLED_OBJECTS)
    ds, note = write_synthetic_dataset(tmp_path / "ds", trials=3, seed=3, bundled=("box", "sphere"))
    assert "real meshes skipped" in note
    assert Dataset(ds.root).object_names() == ["box", "sphere"]
    assert ds.trial_ids() == ["t00000_box", "t00001_sphere", "t00002_box"]
    for tid in ds.trial_ids():
        trial = ds.trial(tid)
        assert 2 <= len(trial.keyframes) <= 3
        for k in trial.keyframes:
            kf = load_keyframe(trial.folder / str(k.keyframe))
            assert kf.time == k.time and 1 <= len(kf.present_names()) <= 3


def test_manipulations_are_seeded_and_vary(tmp_path):
    mesh = make_object("sphere", 0.004)
    a = random_manipulation(mesh, np.random.default_rng(1), "a")
    b = random_manipulation(mesh, np.random.default_rng(1), "b")
    c = random_manipulation(mesh, np.random.default_rng(2), "c")
    assert a.pads == b.pads and a.keyframe_times == b.keyframe_times
    assert a.pads != c.pads
    assert all(0.005 <= w.radius <= 0.012 for p in a.pads for w in p.waypoints)


def test_a_missing_real_mesh_cache_is_said_not_fatal(tmp_path):
    _, note = write_synthetic_dataset(tmp_path / "ds", trials=1, real_cache=tmp_path / "no_cache", bundled=("box",))
    assert "real meshes skipped" in note and "no_cache" in note


@pytest.mark.slow
def test_bag_trials_are_simulated_rig_scans_with_a_labels_file(tmp_path):
    ds, _ = write_synthetic_dataset(tmp_path / "ds", trials=2, seed=4, bag_trials=1, bag_size=(64, 36),
                                    bag_views=2, bundled=("box",))
    assert ds.options["reconstruct"]["rig"] == "rig.yaml" and (ds.root / "rig.yaml").is_file()
    scanned, given = ds.trial("t00000_box"), ds.trial("t00001_box")
    assert all(k.bag is not None and k.keyframe is None for k in scanned.keyframes)
    assert all(k.keyframe is not None for k in given.keyframes)
    labels = yaml.safe_load((scanned.folder / str(scanned.labels)).read_text())
    assert 1 <= len(labels) <= 3 and all(len(p) == 3 for p in labels.values())
    for k in scanned.keyframes:
        bag = scanned.folder / str(k.bag)
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["message_count"] > 0


def test_every_keyframe_is_one_the_core_accepts(tmp_path):
    """Seed 0's trial 78 drew a 5-vertex pad with no whole triangle on the box: it is drawn again."""
    from ct_interpolate.patches import extract_patches
    from ct_mesh.mesh import load_mesh

    ds, _ = write_synthetic_dataset(tmp_path / "ds", trials=80, seed=0)
    meshes = {name: load_mesh(ds.mesh_path(name)) for name in ds.object_names()}
    for tid in ds.trial_ids():
        trial = ds.trial(tid)
        for k in trial.keyframes:
            extract_patches(meshes[tid.split("_", 1)[1]], load_keyframe(trial.folder / str(k.keyframe)))
