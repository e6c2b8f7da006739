"""Segmentation isolates the object; ICP recovers the pose from a perturbed start."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from recon_helpers import depth_m, true_camera_from_object  # noqa: E402

from ct_mesh.render import raycast  # noqa: E402
from ct_reconstruct.register import RegisterOptions, check_mesh_size, invert, pose_error, register_view  # noqa: E402
from ct_reconstruct.segment import ReconstructionError, SegmentOptions, segment_view  # noqa: E402


def _seg_opts(prior, disk=True) -> SegmentOptions:
    return SegmentOptions(expected_up=prior.world_from_camera[:3, :3].T[:, 2], max_normal_angle_deg=25.0,
                          disk_height=prior.turntable_height if disk else None)


@pytest.mark.parametrize("known_disk", [True, False])
def test_segmentation_keeps_only_the_object(rig, prior, known_disk):
    angle = 0.7
    fr = rig.render(angle, 0)
    sv = segment_view(fr.color, depth_m(fr), rig.intrinsics, _seg_opts(prior, known_disk), view_index=3)
    # every kept point is on the placed object (within noise), none on table, disk or wall
    world = np.asarray(sv.object_cloud.points) @ rig.world_from_camera[:3, :3].T + rig.world_from_camera[:3, 3]
    obj = rig.object_in_world(angle)
    dist, _ = obj.kdtree.query(world)
    assert np.percentile(dist, 99) < 0.006
    assert sv.counts["object_points"] > 500
    # the table normal is the world's +z seen from the camera, pointing toward it
    up_cam = invert(np.asarray(rig.world_from_camera))[:3, :3] @ np.array([0, 0, 1.0])
    assert np.degrees(np.arccos(sv.table.normal @ up_cam)) < 1.0
    cam_height = rig.world_from_camera[2, 3]
    assert abs(sv.table.offset - cam_height) < 0.003
    assert sv.disk_height == pytest.approx(rig.turntable_height, abs=0.003)
    # most of the visible object's pixels are kept
    visible = raycast(rig.object_in_world(angle), rig.camera).hit
    assert (sv.object_mask & visible).sum() >= 0.5 * visible.sum()


def test_object_not_in_view_is_a_clear_error(rig, prior):
    # the same scene without the object: table, turntable and wall only
    res = raycast(rig.props, rig.camera)
    color = np.full((rig.intrinsics.height, rig.intrinsics.width, 3), 120, np.uint8)
    with pytest.raises(ReconstructionError, match=r"object not in view: \d+ points above the table in view 4"):
        segment_view(color, res.depth.astype(np.float32), rig.intrinsics, _seg_opts(prior), view_index=4)


def test_empty_depth_is_a_clear_error(rig, prior):
    fr = rig.render(0.0, 0)
    with pytest.raises(ReconstructionError, match="depth culling"):
        segment_view(fr.color, np.zeros(fr.depth.shape, np.float32), rig.intrinsics, _seg_opts(prior), 2)


@pytest.mark.parametrize("angle_error_deg", [0.0, 8.0, -8.0])
def test_icp_recovers_the_pose_from_a_perturbed_turntable_angle(rig, prior, box, angle_error_deg):
    angle = 2.1
    fr = rig.render(angle, 0)
    sv = segment_view(fr.color, depth_m(fr), rig.intrinsics, _seg_opts(prior), 0)
    reg = register_view(box, sv, rig.intrinsics, angle + np.radians(angle_error_deg), prior)
    truth = true_camera_from_object(rig, angle)
    t0, r0 = pose_error(reg.initial_camera_from_object, truth, box.vertices)
    t, r = pose_error(reg.camera_from_object, truth, box.vertices)
    assert reg.converged and reg.fitness > 0.6
    assert t < 0.002 and np.degrees(r) < 1.0, (t, np.degrees(r), "from", t0, np.degrees(r0))
    if angle_error_deg:
        assert np.degrees(r0) > 7.0  # the start really was off


def test_icp_that_cannot_reach_reports_not_converged(rig, prior, box):
    angle = 0.3
    fr = rig.render(angle, 0)
    sv = segment_view(fr.color, depth_m(fr), rig.intrinsics, _seg_opts(prior), 0)
    # a 35 deg wrong start and correspondences limited to 0.5 mm: ICP cannot pull it in
    reg = register_view(box, sv, rig.intrinsics, angle + np.radians(35), prior,
                        RegisterOptions(distances=(0.0005,)))
    assert not reg.converged and reg.fitness < 0.5


def test_a_mesh_of_another_size_is_refused(rig, prior, box):
    from ct_mesh.objects import make_object

    views = []
    for angle in (0.0, 1.5):
        fr = rig.render(angle, 0)
        views.append(segment_view(fr.color, depth_m(fr), rig.intrinsics, _seg_opts(prior), 0))
    check_mesh_size(box, views, prior)  # the right mesh passes
    with pytest.raises(ReconstructionError, match="the mesh does not match the scanned object"):
        check_mesh_size(make_object("sphere", 0.006), views, prior)


def test_rotation_about_a_symmetry_axis_follows_the_turntable(prior):
    # a flashlight standing upright is a surface of revolution about the turntable axis: ICP cannot
    # see that rotation and would drift; it is kept from the recorded turntable angle
    from ct_capture.sim_rig import SimRig
    from ct_mesh.objects import make_object

    torch = make_object("flashlight", 0.004)
    rig = SimRig.from_yaml(None, object_mesh=torch, width=320, height=180)
    for angle in (0.4, 2.9):
        fr = rig.render(angle, 0)
        sv = segment_view(fr.color, depth_m(fr), rig.intrinsics, _seg_opts(prior), 0)
        reg = register_view(torch, sv, rig.intrinsics, angle, prior)
        t, r = pose_error(reg.camera_from_object, true_camera_from_object(rig, angle), torch.vertices)
        assert reg.twist_locked and reg.converged
        assert t < 0.002 and np.degrees(r) < 1.0, (t, np.degrees(r))


def test_a_lying_flashlight_keeps_its_roll_from_the_placement(prior):
    # lying lengthwise (the paper's flashlight case) its own axis is horizontal: the roll about it
    # is what ICP cannot see now, and it is kept from the placement and turntable angle
    import yaml

    from ct_capture.sim_rig import SimRig, default_rig_file
    from ct_mesh.objects import make_object
    from ct_reconstruct.rig import load_rig_prior

    cfg = yaml.safe_load(default_rig_file().read_text())
    cfg["object"]["rotation_deg"] = [90.0, 0.0, 20.0]
    torch = make_object("flashlight", 0.004)
    rig = SimRig(cfg, torch, width=320, height=180)
    import tempfile
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as fh:
        yaml.safe_dump(cfg, fh)
    lying = load_rig_prior(fh.name)
    Path(fh.name).unlink()
    for angle in (0.0, 2.0):
        fr = rig.render(angle, 0)
        sv = segment_view(fr.color, depth_m(fr), rig.intrinsics, _seg_opts(lying), 0)
        reg = register_view(torch, sv, rig.intrinsics, angle, lying)
        t, r = pose_error(reg.camera_from_object, true_camera_from_object(rig, angle), torch.vertices)
        assert reg.twist_locked and any(abs(a[2]) > 0.99 for a in reg.locked_axes)  # the torch's own z axis
        assert t < 0.002 and np.degrees(r) < 1.0, (t, np.degrees(r))


def test_a_box_is_not_twist_locked(rig, prior, box):
    fr = rig.render(1.2, 0)
    sv = segment_view(fr.color, depth_m(fr), rig.intrinsics, _seg_opts(prior), 0)
    assert not register_view(box, sv, rig.intrinsics, 1.2, prior).twist_locked


def test_a_mesh_in_millimetres_is_named(rig, prior, box):
    fr = rig.render(0.0, 0)
    views = [segment_view(fr.color, depth_m(fr), rig.intrinsics, _seg_opts(prior), 0)]
    mm = box.transformed(np.diag([1000.0, 1000.0, 1000.0, 1.0]))
    with pytest.raises(ReconstructionError, match="is the mesh in millimetres"):
        check_mesh_size(mm, views, prior)
