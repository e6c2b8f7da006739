"""The example trial: its files load, match each other, are deterministic and never replace a user's."""
from __future__ import annotations

import json

import numpy as np
import pytest

from ct_mesh.example_trial import write_example_trial
from ct_mesh.keyframe import PatchEvent, load_keyframe
from ct_mesh.mesh import load_mesh

EDGE = 0.004  # coarse meshes keep these tests fast


def test_example_trial_files_are_written_deterministic_and_never_replaced(tmp_path):
    mesh_path, kf_paths, events = write_example_trial(tmp_path, edge_length=EDGE)
    mesh = load_mesh(mesh_path)  # validates: closed, manifold, oriented
    keyframes = [load_keyframe(p) for p in kf_paths]
    assert [k.time for k in keyframes] == [0.0, 1.5, 3.0]
    for k in keyframes:
        k.check_mesh(mesh)
    fingers = ["thumb", "index", "middle", "ring"]
    assert [k.present_names() for k in keyframes] == [fingers, fingers, fingers + ["palm"]]
    assert events == [PatchEvent("palm", "create", 2.0)]
    assert json.loads((tmp_path / "events.json").read_text()) == [
        {"label": "palm", "kind": "create", "time": 2.0}]
    truth = np.load(tmp_path / "truth.npz")
    assert truth["labels"].shape == (31, len(mesh.vertices))
    assert np.array_equal(truth["labels"][15], keyframes[1].labels)  # names are in the same order
    # Never replaces files silently; deterministic when asked to.
    with pytest.raises(FileExistsError, match="box.ply"):
        write_example_trial(tmp_path, edge_length=EDGE)
    _, again, _ = write_example_trial(tmp_path, edge_length=EDGE, overwrite=True)
    assert all(np.array_equal(load_keyframe(a).labels, b.labels) for a, b in zip(again, keyframes))


def test_module_command_writes_the_example_trial(tmp_path):
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "ct_mesh.example_trial", str(tmp_path / "trial"),
                           "--edge-length", str(EDGE), "--format", "npz"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("keyframe:") == 3 and "event:     create palm at 2 s" in proc.stdout
    assert len(list((tmp_path / "trial").glob("keyframe_*.npz"))) == 3
