"""Interpolate and GetContactFrame request checking, in-process: limits, data roots, every field fuzzed.

The node's request-checking code (`check_interpolate_request`, `frame_index_for`) is plain
functions over the request messages, so hypothesis can throw thousands of requests at it without
ROS calls. A request is either refused with a RequestError naming a field, or accepted within the
limits; nothing else (no other exception, no hang) may come out.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ct_interfaces.msg import PatchEvent
from ct_interfaces.srv import GetContactFrame, Interpolate
from ct_interpolate.limits import LimitError, Limits, check_budget, estimate_bytes
from ct_interpolate.node import (
    RequestError,
    RequestSettings,
    check_interpolate_request,
    evict_lru,
    frame_index_for,
    mesh_bytes,
)
from ct_mesh.objects import make_object

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
FIELDS = ("frame_rate", "boundary_point_count", "boundary_point_spacing", "keyframe_times", "keyframe_paths",
          "mesh_path", "series_id", "events")


@pytest.fixture
def roots(tmp_path) -> RequestSettings:
    return RequestSettings((str(tmp_path),), 10.0, "flip", Limits())


def request(root: Path, **fields) -> Interpolate.Request:
    req = Interpolate.Request(mesh_path=str(root / "m.ply"), keyframe_paths=[str(root / "a.npz"), str(root / "b.npz")])
    for k, v in fields.items():
        setattr(req, k, v)
    return req


@pytest.mark.parametrize("fields,message", [
    ({"keyframe_times": [0.0, 1e6]}, "keyframe_times 0..1e+06 s at 10 fps: 10000001 frames, limit 10000"),
    ({"frame_rate": 1e9}, "frame_rate 1e+09: must be 0 (default) or a positive number of frames per second up to 1000"),
    ({"frame_rate": float("nan")}, "frame_rate nan"),
    ({"boundary_point_count": 1_000_000}, "boundary_point_count 1000000: must be 0 (from spacing) or 3..2048"),
    ({"boundary_point_spacing": 1e-12}, "boundary_point_spacing 1e-12: must be 0 (automatic) or a distance of at "
                                        "least 1e-06 m"),
    ({"boundary_point_spacing": float("inf")}, "boundary_point_spacing inf"),
    ({"keyframe_times": [0.0, float("nan")]}, "keyframe_times[1] nan: must be a finite number of seconds"),
    ({"keyframe_times": [2.0, 1.0]}, "keyframe times must increase: keyframe_times[1] (1 s) is not later than "
                                     "keyframe_times[0] (2 s)"),
    ({"keyframe_times": [0.0, 1e17]}, "keyframe_times[1] 1e+17: must be a finite number of seconds within 0..1e+06"),
    ({"mesh_path": "/etc/shadow"}, "mesh_path '/etc/shadow': outside the node's data roots"),
    ({"mesh_path": "~/../../etc/shadow"}, "mesh_path '~/../../etc/shadow': outside the node's data roots"),
    ({"keyframe_paths": ["/etc/shadow", "/etc/passwd"]}, "keyframe_paths[0] '/etc/shadow': outside"),
    ({"series_id": "x" * 300}, "series_id: 300 characters, limit 255"),
    ({"events": [PatchEvent(label="a", kind=PatchEvent.CREATE, time=0.5)] * 1001}, "events: 1001 events, limit 1000"),
])
def test_requests_beyond_a_limit_are_refused_naming_field_value_and_limit(tmp_path, roots, fields, message):
    with pytest.raises(RequestError) as info:
        check_interpolate_request(request(tmp_path, **fields), roots)
    assert message in str(info.value)


def test_a_symlink_out_of_the_roots_is_refused_and_one_inside_resolved(tmp_path, roots):
    (tmp_path / "out.ply").symlink_to("/etc/passwd")
    with pytest.raises(RequestError, match="mesh_path '.*out.ply': outside the node's data roots"):
        check_interpolate_request(request(tmp_path, mesh_path=str(tmp_path / "out.ply")), roots)
    (tmp_path / "real.ply").write_text("ply")
    (tmp_path / "link.ply").symlink_to(tmp_path / "real.ply")
    checked = check_interpolate_request(request(tmp_path, mesh_path=str(tmp_path / "link.ply")), roots)
    assert checked.mesh_path == (tmp_path / "real.ply").resolve()


def test_memory_budget_is_estimated_from_frames_patch_sizes_and_boundary_points():
    mesh = make_object("sphere", edge_length=0.006)
    labels = np.full(len(mesh.vertices), -1)
    labels[:40] = 0
    limits = Limits(memory_budget_bytes=16 * 2**20)
    need = check_budget(mesh.vertices, [labels, labels], [["thumb"], ["thumb"]], 21, 0, 0.0, limits)
    assert need == estimate_bytes(21, [40], 128)
    with pytest.raises(LimitError, match=r"series of 9991 frames x 1 patches .*about \d+ MiB, limit 16 MiB"):
        check_budget(mesh.vertices, [labels, labels], [["thumb"], ["thumb"]], 9991, 0, 0.0, limits)
    with pytest.raises(LimitError, match="boundary_point_spacing 1e-05 m: up to .* limit 2048; use at least"):
        check_budget(mesh.vertices, [labels], [["thumb"]], 21, 0, 1e-5, limits)


def test_get_contact_frame_far_beyond_the_series_gives_its_last_or_first_frame():
    times = np.arange(21) / 10.0
    assert frame_index_for(GetContactFrame.Request(time=1e17), times, "s")[0] == 20
    assert frame_index_for(GetContactFrame.Request(time=-1e17), times, "s")[0] == 0
    assert frame_index_for(GetContactFrame.Request(time=1.04), times, "s")[0] == 10
    with pytest.raises(RequestError, match="frame_index 21 out of range: series 's' has 21 frames"):
        frame_index_for(GetContactFrame.Request(by_index=True, frame_index=21), times, "s")


def test_the_mesh_cache_drops_least_recently_used_meshes_beyond_count_and_bytes():
    mesh = make_object("sphere", edge_length=0.01)
    size = mesh_bytes(mesh)
    assert size >= mesh.vertices.nbytes + mesh.faces.nbytes
    cache = OrderedDict((f"m{i}", (0, 0, size, mesh)) for i in range(5))
    cache.move_to_end("m0")  # used recently: kept
    evict_lru(cache, max_count=3, max_bytes=1 << 40)
    assert list(cache) == ["m3", "m4", "m0"]
    evict_lru(cache, max_count=10, max_bytes=2 * size)
    assert list(cache) == ["m4", "m0"]
    evict_lru(cache, max_count=10, max_bytes=1)  # the newest stays even when alone over the budget
    assert list(cache) == ["m0"]


# -- fuzzing every field ----------------------------------------------------------------------
floats = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, 1e-12, 1e-6, 1e6, 1e9, 1e17, -1.0])
names = st.text(max_size=40) | st.sampled_from(["", "a.npz", "/etc/shadow", "~/x", "../../etc/passwd", "a\x00b"])
events = st.builds(PatchEvent, label=st.text(max_size=10), kind=st.integers(0, 255), time=floats)


@FUZZ
@given(rate=floats, count=st.integers(0, 2**32 - 1), spacing=floats,
       times=st.lists(floats, max_size=4), paths=st.lists(names, max_size=4), mesh=names,
       series_id=st.text(max_size=300), evs=st.lists(events, max_size=3))
def test_fuzzed_interpolate_requests_are_refused_by_field_or_within_the_limits(
        tmp_path, roots, rate, count, spacing, times, paths, mesh, series_id, evs):
    req = Interpolate.Request(mesh_path=mesh, keyframe_paths=[p if p.startswith(("/", "~")) else str(tmp_path / p)
                                                               for p in paths],
                              keyframe_times=times, frame_rate=rate, boundary_point_count=count,
                              boundary_point_spacing=spacing, series_id=series_id, events=evs)
    try:
        checked = check_interpolate_request(req, roots)
    except RequestError as e:
        text = str(e)
        assert text
        assert any(f in text for f in FIELDS + ("give one of them",)), text
        return
    limits = roots.limits
    assert 0 < checked.options.frame_rate <= limits.max_frame_rate
    assert checked.options.boundary_point_count is None or 3 <= checked.options.boundary_point_count <= 2048
    assert checked.options.boundary_point_spacing is None or checked.options.boundary_point_spacing >= 1e-6
    for p in [checked.mesh_path, *checked.keyframe_paths]:
        assert p.is_relative_to(Path(roots.roots[0]).resolve())
    if checked.keyframe_times:
        span = checked.keyframe_times[-1] - checked.keyframe_times[0]
        assert round(span * checked.options.frame_rate) + 1 <= limits.max_frames
        assert all(math.isfinite(t) and t >= 0 for t in checked.keyframe_times)


@FUZZ
@given(by_index=st.booleans(), index=st.integers(0, 2**32 - 1), t=floats, n=st.integers(1, 50))
def test_fuzzed_get_contact_frame_requests_give_a_frame_of_the_series_or_a_refusal(by_index, index, t, n):
    times = np.arange(n) / 10.0
    try:
        i, _ = frame_index_for(GetContactFrame.Request(by_index=by_index, frame_index=index, time=t), times, "s")
    except RequestError as e:
        assert ("frame_index" in str(e)) if by_index else ("not a finite number" in str(e))
        return
    assert 0 <= i < n
    if not by_index and t >= times[-1]:
        assert i == n - 1
