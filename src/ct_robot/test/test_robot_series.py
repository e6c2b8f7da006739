"""Series files and bags as the robot reads them, and ct-robot-track end to end on a tiny scene."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from robot_test_helpers import sphere, write_hand

from ct_interpolate import convert
from ct_interpolate.core import InterpolationOptions, interpolate
from ct_interpolate.export import export_series
from ct_interpolate.series_bag import write_series_bag
from ct_mesh.keyframe import Keyframe
from ct_mesh.mesh import ObjectMesh, save_mesh
from ct_robot.cli import track_main, track_series
from ct_robot.series import SeriesError, load_robot_series


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> dict[str, Path]:
    """A thumb disk sliding over 1 s at 10 fps on a coarse sphere, as an export folder and a series bag."""
    root = tmp_path_factory.mktemp("series")
    base = sphere()
    mesh_path = root / "sphere.ply"
    save_mesh(base, mesh_path)
    mesh = ObjectMesh(base.vertices, base.faces, uri=str(mesh_path))

    def disk(d):
        c = np.asarray(d, float) / np.linalg.norm(d) * 0.03
        return np.linalg.norm(mesh.vertices - c, axis=1) < 0.012

    keyframes = [Keyframe.from_masks({"thumb": disk((0.2, -1, 0.0))}, 0.0, mesh_hash=mesh.content_hash),
                 Keyframe.from_masks({"thumb": disk((0.2, -1, 0.4))}, 1.0, mesh_hash=mesh.content_hash)]
    interp = interpolate(mesh, keyframes, InterpolationOptions(frame_rate=10.0))
    export_series(interp, root / "export", frame_ply=False)
    msg = convert.series_to_msg(interp, frame_id="object", mesh_uri=str(mesh_path))
    bag = write_series_bag(msg, root / "bags", "slide")
    return {"export": root / "export", "bag": bag, "root": root}


def test_export_and_bag_give_the_same_series(recorded):
    a = load_robot_series(recorded["export"])
    b = load_robot_series(recorded["bag"])
    assert a.frame_count == b.frame_count == 11
    assert a.labels == b.labels == ["thumb"]
    assert a.mesh_hash == b.mesh_hash and a.mesh_hash.startswith("sha256:")
    np.testing.assert_allclose(a.times, b.times, atol=1e-9)
    np.testing.assert_allclose(a.centroid, b.centroid, atol=1e-9)
    np.testing.assert_allclose(a.normal, b.normal, atol=1e-9)
    for i in range(a.frame_count):
        np.testing.assert_array_equal(a.frame_vertices(i, "thumb"), b.frame_vertices(i, "thumb"))
    assert b.series_id == "slide"


def test_not_a_series_is_refused(tmp_path):
    with pytest.raises(SeriesError, match="neither a ct-interpolate export folder"):
        load_robot_series(tmp_path)


@pytest.mark.slow
def test_track_series_writes_figures_and_pictures(recorded, tmp_path):
    hand = write_hand(tmp_path / "hand")
    figs = track_series(recorded["bag"], hand=str(hand), out_dir=tmp_path / "out")
    assert figs.frames == 11 and figs.hand == "two_finger" and figs.series_id == "slide"
    assert set(figs.mean_distance_mm) == {"thumb"} and figs.mean_distance_mm["thumb"] < 10.0  # follows (planar finger)
    assert figs.reach_fraction["thumb"] == 1.0
    for key in ("time_sequence", "video", "tracking_plot", "figures"):
        assert Path(figs.files[key]).stat().st_size > 200, key
    from PIL import Image

    with Image.open(figs.files["time_sequence"]) as im:
        assert im.size[0] > im.size[1] and np.asarray(im.convert("L")).std() > 5  # rendered, not blank
    with Image.open(figs.files["video"]) as im:
        # One picture per series frame (the GIF writer merges identical neighbours, adding their durations).
        durations = []
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
        assert im.n_frames > 5 and sum(durations) == 11 * 100
    saved = json.loads(Path(figs.files["figures"]).read_text())
    assert saved["mean_distance_mm"]["thumb"] == pytest.approx(figs.mean_distance_mm["thumb"])


def test_track_command_exit_codes(recorded, tmp_path, capsys):
    assert track_main([str(tmp_path / "none")]) == 2
    assert "neither a ct-interpolate export folder" in capsys.readouterr().err
    other = sphere()
    moved = ObjectMesh(other.vertices * 1.1, other.faces)
    save_mesh(moved, tmp_path / "other.ply")
    hand = write_hand(tmp_path / "hand")
    assert track_main([str(recorded["export"]), "--hand", str(hand), "--mesh", str(tmp_path / "other.ply"),
                       "--no-pictures"]) == 2
    assert "refers to mesh sha256:" in capsys.readouterr().err
    assert track_main([str(recorded["export"]), "--hand", str(hand), "--no-pictures"]) == 0
    assert "two_finger hand on export: 11 frames" in capsys.readouterr().out
