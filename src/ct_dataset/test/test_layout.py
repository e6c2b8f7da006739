"""The dataset layout and `ct-dataset init / add / set`, content hashes, atomic writes, shard bytes (no Ray)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from dataset_helpers import EDGE, tiny_dataset  # noqa: E402

from ct_dataset import cli  # noqa: E402
from ct_dataset.files import HashCache, atomic_folder, atomic_write_bytes  # noqa: E402
from ct_dataset.layout import Dataset, DatasetError, bag_folders  # noqa: E402
from ct_dataset.store import npz_bytes  # noqa: E402
from ct_mesh.example_trial import write_example_trial  # noqa: E402


def test_init_lays_out_the_folders_and_refuses_a_used_folder(tmp_path, capsys):
    root = tmp_path / "ds"
    assert cli.main(["init", str(root)]) == 0
    assert {p.name for p in root.iterdir()} == {"dataset.json", "objects", "trials", "outputs", "store", "reports"}
    assert Dataset(root).options["interpolate"]["fps"] == 10.0
    assert cli.main(["init", str(root)]) == 2
    assert "already a dataset" in capsys.readouterr().err
    assert cli.main(["build", str(tmp_path / "nothing")]) == 2
    assert "not a dataset" in capsys.readouterr().err


def test_add_files_keyframes_with_their_times_and_an_object_once(tmp_path, capsys):
    root = tmp_path / "ds"
    cli.main(["init", str(root)])
    mesh, keyframes, _ = write_example_trial(tmp_path / "ex", edge_length=EDGE, keyframe_format="npz")
    (tmp_path / "events.json").write_text(json.dumps([{"label": "palm", "kind": "create", "time": 2.0}]))
    args = ["add", str(root), *map(str, keyframes), "--object", "box", "--trial", "t1",
            "--events", str(tmp_path / "events.json")]
    assert cli.main([*args, "--mesh", str(mesh)]) == 0
    trial = Dataset(root).trial("t1")
    assert [k.time for k in trial.keyframes] == [0.0, 1.5, 3.0] and trial.events[0]["label"] == "palm"
    assert all((trial.folder / str(k.keyframe)).is_file() for k in trial.keyframes)
    assert cli.main(["add", str(root), str(keyframes[0]), "--object", "cup", "--trial", "t2"]) == 2
    assert "object 'cup' is not in the dataset" in capsys.readouterr().err
    assert cli.main([*args, "--mesh", str(mesh)]) == 0  # the same mesh again: kept
    assert cli.main(["add", str(root), str(keyframes[0]), "--object", "box", "--trial", "bad name!"]) == 2
    assert "trial 'bad name!'" in capsys.readouterr().err


def test_a_folder_of_scan_bags_is_filed_per_trial_in_recording_order(tmp_path):
    from ct_capture.sim_rig import SimRig
    from ct_capture.sim_scan import write_sim_scan
    from ct_mesh.objects import make_object

    box = make_object("box", 0.01)
    rig = SimRig.from_yaml(None, object_mesh=box, width=64, height=36)
    day = tmp_path / "ct_scans"
    # the scanner's names: <trial>_<keyframe>_<UTC stamp>; 'final' sorts before 'initial' by name
    write_sim_scan(rig, day / "t7_initial_20261222T090000", 2, 1, trial_id="t7", keyframe_name="initial")
    write_sim_scan(rig, day / "t7_final_20261222T091500", 2, 1, trial_id="t7", keyframe_name="final")
    assert [p.name for p in bag_folders(day)] == ["t7_initial_20261222T090000", "t7_final_20261222T091500"]
    root = tmp_path / "ds"
    cli.main(["init", str(root)])
    box_file = tmp_path / "box.ply"
    from ct_mesh.mesh import save_mesh

    save_mesh(box, box_file)
    assert cli.main(["add", str(root), str(day), "--object", "box", "--mesh", str(box_file), "--time-step", "2.5"]) == 0
    trial = Dataset(root).trial("t7")
    assert [(k.name, k.time, k.bag) for k in trial.keyframes] == [("initial", 0.0, "scans/initial"),
                                                                    ("final", 2.5, "scans/final")]
    assert (trial.folder / "scans" / "final" / "metadata.yaml").is_file()
    with pytest.raises(DatasetError, match="already has a scan"):
        Dataset(root).add_bag(day / "t7_final_20261222T091500", "box")


def test_set_changes_options_and_names_the_known_ones(tmp_path, capsys):
    ds = tiny_dataset(tmp_path / "ds")
    assert cli.main(["set", str(ds.root), "interpolate.path_method=dijkstra", "reconstruct.views=6"]) == 0
    again = Dataset(ds.root)
    assert again.options["interpolate"]["path_method"] == "dijkstra" and again.options["reconstruct"]["views"] == 6
    assert cli.main(["set", str(ds.root), "interpolate.speed=3"]) == 2
    assert "interpolate.fps" in capsys.readouterr().err


def test_hashes_follow_content_not_names_and_writes_are_whole(tmp_path):
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    atomic_write_bytes(a, b"contact")
    atomic_write_bytes(b, b"contact")
    cache = HashCache(tmp_path / "hashes.json")
    assert cache.file(a) == cache.file(b)
    atomic_write_bytes(b, b"contacts")
    assert cache.file(a) != cache.file(b)  # size and mtime changed: hashed again
    cache.save()
    assert HashCache(tmp_path / "hashes.json").file(a) == cache.file(a)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp file left
    target = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with atomic_folder(target) as tmp:
            (tmp / "half.ply").write_text("x")
            raise RuntimeError("killed half-way")
    assert not target.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_shard_bytes_depend_only_on_the_arrays():
    arrays = {"times": np.arange(3) / 10, "labels": np.array(["thumb", "index"]), "member_vertices": np.arange(7)}
    first = npz_bytes(arrays)
    import time

    time.sleep(2.1)  # zip timestamps have 2 s resolution: a clock in the bytes would show
    assert npz_bytes(dict(reversed(list(arrays.items())))) == first
    with np.load(__import__("io").BytesIO(first)) as z:
        assert np.array_equal(z["member_vertices"], np.arange(7)) and list(z["labels"]) == ["thumb", "index"]
