"""Ray casting against analytic depth, shading and contact sheets."""

import numpy as np
import pytest

from ct_mesh.objects import box, sphere
from ct_mesh.render import (
    PinholeCamera,
    RaycastResult,
    contact_sheet,
    look_at,
    orbit_camera,
    raycast,
    render,
    save_png,
    shade,
)


def cam(eye, target=(0, 0, 0), up=(0, 1, 0), w=160, h=120, f=150.0):
    return PinholeCamera(w, h, f, f, (w - 1) / 2, (h - 1) / 2, look_at(eye, target, up))


def test_look_at_axes_follow_opencv():
    m = look_at([1, 0, 0], [0, 0, 0], [0, 0, 1])
    assert np.allclose(m[:3, 2], [-1, 0, 0])  # z forward
    assert np.allclose(m[:3, 1], [0, 0, -1])  # y down
    assert np.allclose(m[:3, 0], [0, 1, 0])  # x right (facing -x with z up)
    with pytest.raises(ValueError):
        look_at([0, 0, 1], [0, 0, 0], [0, 0, 1])


def test_plane_depth_is_analytic():
    slab = box(size=(0.3, 0.3, 0.01), edge_length=0.02)
    c = cam([0.01, -0.02, 0.4], [0.01, -0.02, 0.0], up=(0, 1, 0), f=400.0)
    r = raycast(slab, c)
    assert r.hit.all()
    assert np.allclose(r.depth, 0.4 - 0.005, atol=1e-6)  # depth along z, not along the ray
    assert np.allclose(r.normals, [0, 0, 1], atol=1e-6)
    assert np.allclose(r.points[..., 2], 0.005, atol=1e-6)


def test_tilted_plane_depth():
    slab = box(size=(0.4, 0.4, 0.01), edge_length=0.02)
    eye = np.array([0.0, -0.3, 0.3])
    c = cam(eye, [0, 0, 0.005], up=(0, 0, 1))
    r = raycast(slab, c)
    v, u = np.nonzero(r.hit)
    # Analytic: ray eye + t*d hits z = 0.005 at t = (0.005 - eye_z) / d_z; depth is t (d has camera z = 1).
    d = (np.stack([(u - c.cx) / c.fx, (v - c.cy) / c.fy, np.ones_like(u, dtype=float)], 1)
         @ c.world_from_camera[:3, :3].T)
    t = (0.005 - eye[2]) / d[:, 2]
    assert np.allclose(r.depth[v, u], t, atol=1e-5)
    uv, z = c.project(r.points[v, u])
    assert np.allclose(uv, np.stack([u, v], 1), atol=1e-2) and np.allclose(z, t, atol=1e-5)


def test_sphere_depth_against_ray_sphere_intersection():
    R, D = 0.03, 0.2
    m = sphere(R, 0.002)
    c = cam([0, 0, D], up=(0, 1, 0))
    r = raycast(m, c)
    v, u = np.nonzero(r.hit)
    d = (np.stack([(u - c.cx) / c.fx, (v - c.cy) / c.fy, np.ones_like(u, dtype=float)], 1)
         @ c.world_from_camera[:3, :3].T)
    o = np.array([0, 0, D])
    a, b, cc = np.sum(d * d, 1), 2 * d @ o, o @ o - R * R
    disc = b * b - 4 * a * cc
    # Away from the silhouette (grazing rays amplify the facet error): ray passes within 0.8 R.
    miss = np.linalg.norm(np.cross(d, o), axis=1) / np.linalg.norm(d, axis=1)
    inside = (disc > 0) & (miss < 0.8 * R)
    t = (-b[inside] - np.sqrt(disc[inside])) / (2 * a[inside])
    # Chordal error of the inscribed mesh: at most edge^2 / (8 R) plus a little.
    err = np.abs(r.depth[v, u][inside] - t)
    assert err.max() < 0.002 ** 2 / (8 * R) * 3 + 1e-5
    assert abs(r.depth[c.height // 2, c.width // 2] - (D - R)) < 1e-4
    assert np.all(np.sum(r.normals[r.hit] * (r.points[r.hit] - o), axis=1) < 0)  # facing the camera


def test_several_meshes_ids_and_poses():
    a, b = sphere(0.02, 0.005), box(size=(0.03, 0.03, 0.03), edge_length=0.005)
    pose = np.eye(4)
    pose[0, 3] = 0.05
    c = cam([0.025, 0, 0.3], [0.025, 0, 0], w=200, h=100, f=200)
    r = raycast([a, b], c, poses=[None, pose])
    assert set(np.unique(r.mesh_ids).tolist()) == {-1, 0, 1}
    assert np.all(r.depth[~r.hit] == 0) and np.all(r.triangle_ids[~r.hit] == -1)
    assert np.all(r.points[r.mesh_ids == 1][:, 0] > 0.05 - 0.015 - 1e-6)
    img = shade(r, [(255, 0, 0), np.tile([0, 0, 255], (b.vertex_count, 1)).astype(np.uint8)],
                ambient=1.0, background=(10, 20, 30))
    assert np.all(img[~r.hit] == [10, 20, 30])
    assert np.all(img[r.mesh_ids == 0] == [255, 0, 0]) and np.all(img[r.mesh_ids == 1] == [0, 0, 255])


def test_barycentric_colour_interpolation():
    m = sphere(0.03, 0.006)
    colors = np.zeros((m.vertex_count, 3))
    colors[:, 0] = (m.vertices[:, 0] > 0)  # red half
    r = raycast(m, cam([0, 0, 0.25]))
    img = shade(r, [colors], ambient=1.0)
    x = r.points[..., 0]
    assert np.all(img[r.hit & (x > 0.01)][:, 0] == 255)
    assert np.all(img[r.hit & (x < -0.01)][:, 0] == 0)
    mid = r.hit & (np.abs(x) < 0.002)
    assert ((img[mid][:, 0] > 0) & (img[mid][:, 0] < 255)).any()  # blended across the edge


def test_render_contact_sheet_png(tmp_path):
    m = box(edge_length=0.006)
    ims = [render(m, orbit_camera(m, azimuth=a, size=64)) for a in (0.3, 1.2, 2.0)]
    assert all(im.shape == (64, 64, 3) and im.dtype == np.uint8 for im in ims)
    sheet = contact_sheet(ims, cols=2, labels=["a", "b", "c"])
    assert sheet.shape[1] == 2 * 64 + 3 * 4 and sheet.shape[0] > 2 * 64
    save_png(sheet, tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 100
    # Faces facing the headlight are brighter than grazing ones: the image is not flat.
    assert ims[0][ims[0].sum(2) < 765].std() > 5


def test_directional_light_and_smooth_shading_agree_on_a_plane():
    slab = box(size=(0.3, 0.3, 0.01), edge_length=0.02)
    r = raycast(slab, cam([0, 0, 0.4], up=(0, 1, 0), f=400.0))
    light = np.array([0.0, 0.6, 0.8])  # cos = 0.8 with the +z face normal
    flat = shade(r, [(200, 100, 50)], light_dir=light, ambient=0.25)
    smooth = shade(r, [(200, 100, 50)], light_dir=light, ambient=0.25, smooth=True)
    expect = np.round(np.array([200, 100, 50]) * (0.25 + 0.75 * 0.8))
    assert np.all(np.abs(flat[r.hit].astype(int) - expect) <= 1)
    # Vertex normals on the top face interior equal the face normal; rims blend with the sides.
    inner = r.hit & (np.abs(r.points[..., 0]) < 0.1) & (np.abs(r.points[..., 1]) < 0.1)
    assert np.all(np.abs(smooth[inner].astype(int) - expect) <= 1)


def test_a_result_without_rays_names_what_is_missing():
    camera = cam((0.0, 0.0, 0.3), w=16, h=12, f=40.0)
    full = raycast(box(), camera)
    assert full.hit.any()
    bare = RaycastResult(full.depth, full.hit, full.mesh_ids, full.triangle_ids, full.barycentrics,
                         full.meshes, full.poses, camera)  # built by hand, without the rays
    with pytest.raises(ValueError, match="no rays"):
        _ = bare.points
    with pytest.raises(ValueError, match="no rays"):
        shade(bare)  # headlight shading reads the rays too
    assert np.array_equal(full.world_rays(), full.rays)
