"""One label palette for every output: a patch has the same colour in the keyframe PLY, the series
frame PLY / contact sheet (export.frame_colors) and the RViz markers (convert.frame_markers)."""
from __future__ import annotations

import numpy as np
from interp_test_helpers import disk
from visualization_msgs.msg import Marker

from ct_interpolate import convert
from ct_interpolate.core import interpolate
from ct_interpolate.export import frame_colors
from ct_mesh.keyframe import Keyframe
from ct_mesh.objects import make_object


def test_a_patch_has_one_colour_in_keyframes_series_frames_and_markers():
    mesh = make_object("sphere", edge_length=0.004)
    thumb0, index0 = disk(mesh, [1, 0, 0], 0.010), disk(mesh, [0, 0, 1], 0.010)
    thumb1, index1 = disk(mesh, [1, 0.3, 0], 0.010), disk(mesh, [0, 0.3, 1], 0.010)
    # The second keyframe names the patches in the other order: label indices differ, names do not.
    k0 = Keyframe.from_masks({"thumb": thumb0, "index": index0}, 0.0, mesh_hash=mesh.content_hash)
    k1 = Keyframe.from_masks({"index": index1, "thumb": thumb1}, 0.5, mesh_hash=mesh.content_hash)
    it = interpolate(mesh, [k0, k1])
    for k, kf in ((0, k0), (it.frame_count - 1, k1)):
        frame = it.frame(k)
        colors = frame_colors(mesh, frame, it.labels)
        markers = convert.frame_markers(frame, mesh, frame_id="object")
        for patch in frame.patches:
            inner = np.setdiff1d(patch.vertices, patch.boundary_vertices)
            ply = colors[inner[0]]
            keyframe_ply = kf.colors()[inner[0]]
            (tri,) = [m for m in markers.markers if m.type == Marker.TRIANGLE_LIST and m.text == patch.label]
            rviz = 255 * np.array([tri.color.r, tri.color.g, tri.color.b])  # float32 in the message
            assert np.array_equal(ply, keyframe_ply), (patch.label, ply, keyframe_ply)
            assert np.abs(ply - rviz).max() <= 1.0, (patch.label, ply, rviz)
