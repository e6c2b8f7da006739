"""The simulated rig: geometry against analytic values, paint colours, noise, dropouts, fade, playback round trip."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from ct_capture.camera import EndOfRecording, PlaybackBackend
from ct_capture.sim_rig import RigError, SimRig, default_rig_file, record_sim_to_realsense_file

W, H = 320, 180  # a quarter of 1280x720 each way: same field of view, 16x fewer rays


@pytest.fixture(scope="module")
def rig() -> SimRig:
    return SimRig.from_yaml(None, width=W, height=H)


@pytest.fixture(scope="module")
def config() -> dict:
    return yaml.safe_load(default_rig_file().read_text())


def _object_pixels(rig: SimRig, angle: float) -> np.ndarray:
    geo = rig.geometry(angle)
    return geo.result.mesh_ids == len(rig.props)


def test_camera_pose_matches_the_rig_file(rig, config):
    cam = config["camera"]
    eye = rig.world_from_camera[:3, 3]
    target = np.array([0.0, 0.0, cam["target_height"]])
    assert np.linalg.norm(eye - target) == pytest.approx(cam["distance"])
    optical_axis = rig.world_from_camera[:3, 2]
    assert math.degrees(math.asin(-optical_axis[2])) == pytest.approx(cam["tilt_deg"])
    assert rig.intrinsics.fx == pytest.approx(cam["fx"] * W / cam["width"])
    assert (rig.intrinsics.width, rig.intrinsics.height) == (W, H)


def test_object_stands_on_the_turntable_and_turns_about_z(rig):
    for angle in (0.0, 1.0, 2.5):
        placed = rig.object_in_world(angle).vertices
        assert placed[:, 2].min() == pytest.approx(rig.turntable_height, abs=1e-12)
        pose = rig.object_pose(angle)
        assert np.allclose(pose, _rot_z(angle) @ rig.object_pose(0.0))


def _rot_z(a: float) -> np.ndarray:
    m = np.eye(4)
    m[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return m


@pytest.mark.parametrize("angle", [0.0, 2.2])
def test_windowed_object_cast_equals_casting_the_whole_scene(rig, angle):
    """Props are cast once and the object only inside its projected window: same as one full cast."""
    from ct_mesh.render import raycast, shade

    geo = rig.geometry(angle)
    full = raycast(rig.props + [rig.object_mesh], rig.camera, poses=[None] * len(rig.props) + [rig.object_pose(angle)])
    assert np.array_equal(geo.result.mesh_ids, full.mesh_ids)
    assert np.array_equal(geo.result.triangle_ids, full.triangle_ids)
    assert np.allclose(geo.result.depth, full.depth, atol=1e-6)
    assert np.allclose(geo.dropout_probability, rig._dropout_probability(rig._in_range(full.depth)), atol=1e-6)
    black = np.tile(rig._black, (rig.object_mesh.vertex_count, 1))
    want = shade(full, rig._prop_colors + [black], rig.light_direction, rig.ambient, rig.background)
    assert np.abs(geo.base - want).max() <= 1.0


def test_rendered_object_points_lie_on_the_posed_mesh(rig):
    """object_pose is what the renderer used: hit points mapped back to the object frame are on its surface."""
    angle = 0.7
    geo = rig.geometry(angle)
    sel = _object_pixels(rig, angle)
    assert sel.sum() > 500
    pts = geo.result.points[sel].astype(np.float64)
    inv = np.linalg.inv(rig.object_pose(angle))
    local = pts @ inv[:3, :3].T + inv[:3, 3]
    dist, _ = rig.object_mesh.kdtree.query(local)
    assert np.percentile(dist, 99) < 1.5 * rig.object_mesh.mean_edge_length


def test_table_depth_matches_the_analytic_plane(rig):
    """Below the turntable the image shows the table top z = 0: depth vs the ray-plane intersection."""
    i = rig.intrinsics
    r, t = rig.world_from_camera[:3, :3], rig.world_from_camera[:3, 3]
    rows = np.arange(H - 12, H - 2)
    cols = np.arange(W // 2 - 20, W // 2 + 20)
    vv, uu = np.meshgrid(rows, cols, indexing="ij")
    d_world = np.stack([(uu - i.cx) / i.fx, (vv - i.cy) / i.fy, np.ones_like(uu, dtype=float)], -1) @ r.T
    analytic = -t[2] / d_world[..., 2]  # ray parameter with camera z = 1 is depth along z
    frames = [rig.render(0.0, k) for k in range(12)]
    depth_m = np.stack([f.depth[vv, uu] for f in frames]).astype(np.float64) / 1000.0
    valid = depth_m > 0
    assert valid.mean() > 0.95
    err = np.where(valid, depth_m - analytic, np.nan)
    assert abs(np.nanmedian(err)) < 0.0005  # no bias beyond quantisation
    z = float(analytic.mean())
    expected_sigma = rig.depth_sigma_ref * (z / rig.ref_distance) ** 2
    sigma = float(np.nanstd(err))
    # D415-like: ~1-2 mm at 0.35 m, growing with z^2 (mm quantisation adds ~0.3 mm).
    assert 0.7 * expected_sigma < sigma < 1.5 * expected_sigma + 0.0003


def test_depth_noise_grows_with_distance(rig):
    frames = [rig.render(0.0, k) for k in range(8)]
    clean = rig.geometry(0.0).depth
    stack = np.stack([f.depth for f in frames]).astype(np.float64) / 1000.0
    ok = np.all(stack > 0, axis=0) & (clean > 0)
    err_std = np.std(stack - clean, axis=0)
    near = ok & (clean < 0.33)
    far = ok & (clean > 0.6)
    assert near.sum() > 100 and far.sum() > 100
    assert np.median(err_std[far]) > 2.5 * np.median(err_std[near])


def test_paint_is_pink_on_patches_and_black_elsewhere(rig):
    angle = 0.0
    geo = rig.geometry(angle)
    frame = rig.render(angle, 0)
    sel = _object_pixels(rig, angle)
    faces = rig.object_mesh.faces[geo.result.triangle_ids[sel]]
    contact = rig.true_labels[faces] >= 0
    rgb = frame.color[sel].astype(int)
    pink = rgb[contact.all(axis=1)]
    black = rgb[~contact.any(axis=1)]
    assert len(pink) > 20 and len(black) > 200, "the default view must show patches and bare paint"
    assert np.median(pink[:, 0]) > 120 and np.median(pink[:, 0] - pink[:, 1]) > 60
    assert np.percentile(black.max(axis=1), 95) < 50
    # Away from the object: the table's own colour.
    table = geo.result.mesh_ids == 0
    assert np.abs(np.median(frame.color[table].astype(int), axis=0) - rig._prop_colors[0]).max() < 60


def test_dropouts_at_depth_edges_and_not_elsewhere(rig):
    frame = rig.render(0.0, 3)
    geo = rig.geometry(0.0)
    edge = geo.dropout_probability >= rig.edge_dropout
    valid_geometry = geo.depth > 0
    assert edge.sum() > 100
    edge_missing = np.mean(frame.depth[edge & valid_geometry] == 0)
    interior = valid_geometry & (geo.dropout_probability <= rig.random_dropout)
    interior_missing = np.mean(frame.depth[interior] == 0)
    assert edge_missing > 0.4 and interior_missing < 0.01
    assert np.all(frame.depth[~valid_geometry] == 0)


def test_grazing_angles_from_depth_match_the_mesh_normals(rig):
    geo = rig.geometry(0.4)
    cos = rig.view_cosines(geo.depth)
    rays = geo.result.points - rig.world_from_camera[:3, 3]
    mesh_cos = np.abs(np.sum(rays * geo.result.normals, axis=2)) / np.maximum(np.linalg.norm(rays, axis=2), 1e-9)
    smooth = (geo.depth > 0) & (geo.dropout_probability < rig.edge_dropout)
    smooth[[0, -1], :] = smooth[:, [0, -1]] = False
    assert np.percentile(np.abs(cos - mesh_cos)[smooth], 95) < 0.05
    # The turntable's rim and the box's side faces are seen obliquely: some pixels are grazing.
    assert np.sum(smooth & (mesh_cos < rig.grazing_cos)) > 20
    assert np.mean((geo.dropout_probability > rig.random_dropout)[smooth & (mesh_cos < rig.grazing_cos - 0.05)]) > 0.5


def test_stereo_shadow_left_of_the_object(rig):
    """D4xx-like invalid band left of near objects, fx * baseline * (1/z_near - 1/z_far) wide."""
    geo = rig.geometry(0.0)
    obj = _object_pixels(rig, 0.0)
    shadow = rig.stereo_shadow(geo.depth)
    widths = []
    for row in range(H // 3, H // 2, 4):
        cols = np.flatnonzero(obj[row])
        if cols.size == 0 or cols[0] < 40:
            continue
        left = cols[0]
        z_near = geo.depth[row, left + 1]
        band = np.flatnonzero(shadow[row, :left])
        assert band.size and band.max() == left - 1, f"row {row}: shadow touches the object's left edge"
        start = band.min()
        z_far = geo.depth[row, start - 1]
        expected = rig.intrinsics.fx * rig.baseline * (1 / z_near - 1 / z_far)
        widths.append((left - start, expected))
    assert len(widths) >= 3
    for got, want in widths:
        assert abs(got - want) <= 2.0 + 0.1 * want
    assert np.all(geo.dropout_probability[shadow] == 1.0)
    assert not shadow[obj].any() or shadow[obj].mean() < 0.01  # the object itself faces both imagers


def test_fade_lowers_pink_saturation():
    faded = SimRig.from_yaml(None, width=W, height=H, color_fade=0.02)
    geo = faded.geometry(0.0)
    sel = geo.result.mesh_ids == len(faded.props)
    faces = faded.object_mesh.faces[geo.result.triangle_ids[sel]]
    patch = (faded.true_labels[faces] >= 0).all(axis=1)

    def saturation(frame):
        rgb = frame.color[sel][patch].astype(float)
        return float(np.mean(rgb.max(axis=1) - rgb.min(axis=1)))

    early, late = saturation(faded.render(0.0, 0, time_s=0.0)), saturation(faded.render(0.0, 1, time_s=60.0))
    assert late < 0.45 * early  # exp(-0.02 * 60) = 0.30 of the pink contrast left
    assert faded.signature_strength(60.0) == pytest.approx(math.exp(-1.2))


def test_frames_are_reproducible_and_vary(rig):
    a, b, c = rig.render(0.3, 5), rig.render(0.3, 5), rig.render(0.3, 6)
    assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)
    assert not np.array_equal(a.depth, c.depth) and not np.array_equal(a.color, c.color)
    assert a.frame_number == 5 and a.timestamp == pytest.approx(5 / rig.fps)


def test_turning_changes_the_view(rig):
    assert np.mean(_object_pixels(rig, 0.0) != _object_pixels(rig, math.pi / 2)) > 0.005


def test_true_labels_cover_the_mesh(rig):
    assert rig.true_labels.shape == (rig.object_mesh.vertex_count,)
    assert rig.patch_names == ["thumb", "index", "middle"]
    assert sorted(set(rig.true_labels.tolist())) == [-1, 0, 1, 2]


def test_keyframe_file_paints_its_patches(tmp_path, config):
    """object.keyframe (relative to the rig file) decides the pink vertices and the true labels."""
    from ct_mesh import make_object, save_keyframe
    from ct_mesh.keyframe import Keyframe

    box = make_object("box", edge_length=0.004)
    labels = np.where(box.vertices[:, 2] > 0.03, 0, -1).astype(np.int32)  # the top 2 cm: "palm"
    save_keyframe(Keyframe(labels, ["palm"], 1.5, box.content_hash), tmp_path / "grasp.npz")
    edited = yaml.safe_load(yaml.safe_dump(config))
    edited["object"]["keyframe"] = "grasp.npz"
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(edited))
    rig = SimRig.from_yaml(tmp_path / "rig.yaml", object_mesh=box, width=W, height=H)
    assert np.array_equal(rig.true_labels, labels) and rig.patch_names == ["palm"]
    geo, frame = rig.geometry(0.0), rig.render(0.0, 0)
    sel = geo.result.mesh_ids == len(rig.props)
    top = rig.object_in_world(0.0).vertices[:, 2].max()
    z = geo.result.points[..., 2]
    high, low = sel & (z > top - 0.015), sel & (z < top - 0.03)
    assert np.median(frame.color[high][:, 0]) > 120 and np.median(frame.color[low][:, 0]) < 50
    with pytest.raises(Exception, match="vertices"):  # a keyframe of another mesh is refused
        SimRig.from_yaml(tmp_path / "rig.yaml", object_mesh="sphere", width=W, height=H)


def test_rig_file_errors_name_the_key(tmp_path, config):
    broken = dict(config)
    broken["camera"] = {k: v for k, v in config["camera"].items() if k != "tilt_deg"}
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(broken))
    with pytest.raises(RigError, match=r"rig.yaml: missing key 'camera.tilt_deg'"):
        SimRig.from_yaml(path, width=W, height=H)
    with pytest.raises(RigError, match="neither a ct_mesh object"):
        SimRig.from_yaml(None, object_mesh="teapot")


def test_sim_recording_plays_back_bit_exactly(rig, tmp_path):
    angles = [0.0, math.pi / 2, math.pi]
    written = record_sim_to_realsense_file(rig, tmp_path / "sim.db3", angles, frames_per_view=2)
    backend = PlaybackBackend(tmp_path / "sim.db3")
    backend.start()
    try:
        intr = backend.intrinsics()
        played = []
        with pytest.raises(EndOfRecording):
            while True:
                played.append(backend.wait_for_frame(timeout=3.0))
    finally:
        backend.stop()
    ri = rig.intrinsics
    assert (intr.width, intr.height, intr.distortion_model) == (ri.width, ri.height, ri.distortion_model)
    assert np.allclose([intr.fx, intr.fy, intr.cx, intr.cy], [ri.fx, ri.fy, ri.cx, ri.cy], atol=1e-4)
    assert len(played) == len(written) == 6
    for want, have in zip(written, played):
        assert have.frame_number == want.frame_number
        assert np.array_equal(have.color, want.color)
        assert np.array_equal(have.depth, want.depth)


def test_files_a_rig_file_names_lie_under_the_roots(tmp_path, config):
    """With data roots, the rig file and the mesh and keyframe files it names are checked before any is read."""
    from ct_ros.paths import PathRefused

    roots = [str(tmp_path), str(default_rig_file().parent)]
    for key, target in (("mesh", "/etc/hostname"), ("keyframe", "/etc/ct-no-such-file.npz")):
        edited = yaml.safe_load(yaml.safe_dump(config))
        edited["object"][key] = target
        (tmp_path / f"rig_{key}.yaml").write_text(yaml.safe_dump(edited))
        with pytest.raises(PathRefused, match=rf"rig file .*rig_{key}.yaml: object.{key} '{target}': outside"):
            SimRig.from_yaml(tmp_path / f"rig_{key}.yaml", width=W, height=H, roots=roots)
    with pytest.raises(PathRefused, match=r"^rig_file '/etc/hostname': outside the node's data roots"):
        SimRig.from_yaml("/etc/hostname", roots=roots)
    with pytest.raises(PathRefused, match=r"^object_mesh '/etc/hostname': outside"):
        SimRig.from_yaml(None, object_mesh="/etc/hostname", roots=roots)
    with pytest.raises(PathRefused, match=r"^object_keyframe '/etc/hostname': outside"):
        SimRig.from_yaml(None, keyframe="/etc/hostname", roots=roots)
    # the packaged rig file (under the ct share folder) and object names still work
    assert SimRig.from_yaml(None, object_mesh="box", width=W, height=H, roots=roots).intrinsics.width == W
