"""Series export round trip and the ct-interpolate command end to end (in a subprocess)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from interp_test_helpers import disk
from PIL import Image

from ct_interpolate.cli import main
from ct_interpolate.core import InterpolationOptions, PatchEvent, interpolate
from ct_interpolate.export import FORMAT_NAME, SeriesFileError, export_series, load_series, sheet_frames
from ct_mesh.keyframe import Keyframe, save_keyframe
from ct_mesh.mesh import load_mesh, save_mesh
from ct_mesh.objects import make_object


@pytest.fixture(scope="module")
def mesh():
    return make_object("sphere", edge_length=0.003)


def trial(mesh):
    k0 = Keyframe.from_masks({"thumb": disk(mesh, [1, 0, 0], 0.009), "index": disk(mesh, [0, 0, 1], 0.008)},
                             0.0, mesh_hash=mesh.content_hash)
    k1 = Keyframe.from_masks({"thumb": disk(mesh, [1, 1, 0], 0.01), "index": disk(mesh, [0, 1, 1], 0.008),
                              "palm": disk(mesh, [-1, 0, -0.2], 0.013)}, 1.2, mesh_hash=mesh.content_hash)
    return k0, k1


def test_export_round_trip(mesh, tmp_path):
    k0, k1 = trial(mesh)
    it = interpolate(mesh, [k0, k1], InterpolationOptions(events=[PatchEvent("palm", "create", 0.4)]))
    written = export_series(it, tmp_path / "series")
    assert sorted(p.name for p in (tmp_path / "series" / "frames").iterdir()) == [
        f"frame_{i:05d}.ply" for i in range(it.frame_count)]
    s = load_series(tmp_path / "series")
    assert s.labels == it.labels == ["thumb", "index", "palm"]
    assert s.frame_count == it.frame_count == 13
    assert np.allclose(s.times, it.times)
    meta = s.metadata
    assert meta["format"] == FORMAT_NAME and meta["mesh"]["content_hash"] == mesh.content_hash
    assert meta["mesh"]["vertex_count"] == len(mesh.vertices) and meta["frame_rate"] == 10.0
    assert meta["keyframe_times"] == [0.0, 1.2]
    assert meta["events"] == [{"label": "palm", "kind": "create", "time": pytest.approx(0.4)}]
    for i in range(it.frame_count):
        frame = it.frame(i)
        got = s.membership(i)
        assert set(got) == {p.label for p in frame.patches}
        for p in frame.patches:
            j = s.labels.index(p.label)
            assert np.array_equal(s.vertices(i, p.label), p.vertices)
            assert np.array_equal(s.boundary(i, p.label), p.boundary_vertices)
            assert s.arrays["root_vertex"][i, j] == p.root_vertex
            assert s.arrays["root_only"][i, j] == p.root_only
            assert np.allclose(s.arrays["centroid"][i, j], p.centroid)
            assert np.allclose(s.arrays["normal"][i, j], p.normal)
            assert s.arrays["area"][i, j] == pytest.approx(p.area)
            jp = meta["frames"][i]["patches"][[q.label for q in frame.patches].index(p.label)]
            assert jp["area"] == pytest.approx(p.area) and jp["root_vertex"] == p.root_vertex
            assert np.allclose(jp["centroid"], p.centroid)
    assert not s.arrays["present"][:4, 2].any() and s.arrays["root_only"][4, 2]
    # A frame PLY is the mesh itself, coloured by patch.
    ply = load_mesh(written["frames"] / "frame_00005.ply")
    assert np.array_equal(ply.faces, mesh.faces) and np.allclose(ply.vertices, mesh.vertices)
    with pytest.raises(SeriesFileError, match="series.json"):
        load_series(tmp_path / "nothing")


def test_sheet_frames_keep_every_keyframe(mesh):
    k0, k1 = trial(mesh)
    it = interpolate(mesh, [k0, k1])
    picks = sheet_frames(it, count=4)
    assert picks[0] == 0 and picks[-1] == it.frame_count - 1 and len(picks) == 4


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ct_interpolate.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=120, cwd=cwd)


def test_cli_end_to_end_and_bad_input(mesh, tmp_path, capsys):
    k0, k1 = trial(mesh)
    mp = tmp_path / "sphere.ply"
    save_mesh(mesh, mp)
    save_keyframe(k0, tmp_path / "k0.npz")
    save_keyframe(k1, tmp_path / "k1.ply", mesh=mesh)
    out = tmp_path / "out"
    r = run_cli(mp, tmp_path / "k0.npz", tmp_path / "k1.ply", "--out", out, "--fps", 5,
                "--create", "palm@0.6", "--boundary-points", 20)
    assert r.returncode == 0, r.stderr
    assert "geodesic paths" in r.stderr and "frames" in r.stderr  # tqdm progress bars
    for name in ("series.json", "series.npz", "contact_sheet.png", "areas.png"):
        assert (out / name).is_file() and str((out / name).resolve()) in r.stdout
    meta = json.loads((out / "series.json").read_text())
    assert meta["frame_count"] == 7 and meta["labels"] == ["thumb", "index", "palm"]
    assert meta["boundary_point_counts"] == {"thumb": 20, "index": 20, "palm": 20}
    assert meta["events"][0]["time"] == pytest.approx(0.6)
    assert len(list((out / "frames").glob("frame_*.ply"))) == 7
    sheet = np.asarray(Image.open(out / "contact_sheet.png"))
    assert sheet.ndim == 3 and sheet.shape[0] > 200
    # Patch colours are in the sheet (not only grey shading and white background).
    rgb = sheet.reshape(-1, 3).astype(int)
    assert (np.ptp(rgb, axis=1) > 60).sum() > 100
    # Bad input: one line on stderr, exit code 2, no traceback, nothing overwritten.
    again = run_cli(mp, tmp_path / "k0.npz", tmp_path / "k1.ply", "--out", out)
    assert again.returncode == 2 and "already holds a series" in again.stderr
    other = make_object("sphere", edge_length=0.004)
    op = tmp_path / "other.ply"
    save_mesh(other, op)
    cases = [
        ([op, tmp_path / "k0.npz", tmp_path / "k1.ply"], "k0.npz"),  # keyframe for another mesh
        ([mp, tmp_path / "missing.npz", tmp_path / "k1.ply"], "missing.npz: keyframe file does not exist"),
        ([tmp_path / "nomesh.ply", tmp_path / "k0.npz", tmp_path / "k1.ply"], "nomesh.ply"),
        ([mp, tmp_path / "k1.ply", tmp_path / "k0.npz"], "keyframe times must increase"),
        ([mp, tmp_path / "k0.npz", tmp_path / "k1.ply", "--fps", "0"], "zero frames"),
        ([mp, tmp_path / "k0.npz", tmp_path / "k1.ply", "--delete", "palm@0.5"], "delete event for 'palm'"),
        ([mp, tmp_path / "k0.npz", tmp_path / "k1.ply", "--times", "0,1,2"], "--times gives 3 times"),
        # Limits, checked before any work (the CLI used to hang on --times 0,1e6 and trace back on these).
        ([mp, tmp_path / "k0.npz", tmp_path / "k1.ply", "--times", "0,1e6"], "10000001 frames, limit 10000"),
        ([mp, tmp_path / "k0.npz", tmp_path / "k1.ply", "--boundary-points", "1000000"],
         "boundary_point_count 1000000: must be 0 (from spacing) or 3..2048"),
        ([mp, tmp_path / "k0.npz", tmp_path / "k1.ply", "--boundary-spacing", "1e-12"], "at least 1e-06 m"),
        ([mp, tmp_path / "k0.npz", tmp_path / "k1.ply", "--fps", "1e9"], "up to 1000"),
        ([mp, tmp_path / "k0.npz", tmp_path / "k1.ply", "--events", tmp_path / "bad.json"],
         "bad.json: expected a JSON list"),
        ([mp, tmp_path / "k0.npz", tmp_path / "k1.ply", "--events", tmp_path / "none.json"], "none.json: cannot read"),
    ]
    (tmp_path / "bad.json").write_text('[{"label": "palm"}]')
    # The same main() in-process (the subprocess route is covered above), to keep the test fast.
    for k, (argv, message) in enumerate(cases):
        assert main([*map(str, argv), "--out", str(tmp_path / f"bad{k}"), "--quiet"]) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err
        assert err.startswith("ct-interpolate: error: ") and err.strip().count("\n") == 0, err
        assert not (tmp_path / f"bad{k}" / "series.json").exists()
    # Events from a JSON file (the synthetic example trial writes one).
    (tmp_path / "events.json").write_text(json.dumps([{"label": "palm", "kind": "create", "time": 0.8}]))
    assert main([str(mp), str(tmp_path / "k0.npz"), str(tmp_path / "k1.ply"), "--out", str(tmp_path / "ev"),
                 "--events", str(tmp_path / "events.json"), "--quiet", "--no-frame-ply"]) == 0
    capsys.readouterr()
    assert json.loads((tmp_path / "ev" / "series.json").read_text())["events"][0]["time"] == pytest.approx(0.8)
    assert not (tmp_path / "ev" / "frames").exists()
    # Baseline path method, spacing and keyframe-time override reach the core.
    assert main([str(mp), str(tmp_path / "k0.npz"), str(tmp_path / "k1.ply"), "--out", str(tmp_path / "dj"),
                 "--path-method", "dijkstra", "--boundary-spacing", "0.004", "--times", "0,2",
                 "--quiet", "--no-frame-ply"]) == 0
    capsys.readouterr()
    dj = json.loads((tmp_path / "dj" / "series.json").read_text())
    assert dj["options"]["path_method"] == "dijkstra" and dj["options"]["boundary_point_spacing"] == 0.004
    assert dj["keyframe_times"] == [0.0, 2.0] and dj["frame_count"] == 21
    with pytest.raises(SystemExit) as exc:
        main([str(mp), str(tmp_path / "k0.npz"), "--out", str(tmp_path / "x"), "--create", "palm"])
    assert exc.value.code == 2 and "LABEL@SECONDS" in capsys.readouterr().err
