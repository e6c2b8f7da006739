"""A newcomer finds each paper stage by its paper name in one step: the table in ct_interpolate's
docstring names a real function for every stage, and creation / deletion are functions of their own."""
from __future__ import annotations

import importlib
import re

import numpy as np
import pytest
from interp_test_helpers import disk

import ct_interpolate
from ct_interpolate.core import InterpolationError, create_patch, delete_patch, subdivide_keyframes
from ct_interpolate.geodesics import PathTracer
from ct_interpolate.interpolation_boundary import interpolation_boundary
from ct_interpolate.patches import extract_patch
from ct_mesh.keyframe import Keyframe
from ct_mesh.objects import make_object

STAGES = ["patch boundary PB", "patch root PR", "interpolation boundary IB", "correspondence IB_i -> IB_f",
          "geodesic paths, the B x T matrix M", "boundary BFS", "flood fill", "creation", "deletion",
          "keyframe subdivision"]


def table() -> dict[str, list[str]]:
    """stage -> the dotted names in its row of the docstring table."""
    rows = {}
    for line in ct_interpolate.__doc__.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and "`" in cells[2]:
            rows[cells[1]] = re.findall(r"`([\w.]+)`", cells[2])
    return rows


def test_every_paper_stage_has_a_row_naming_real_functions():
    rows = table()
    for stage in STAGES:
        assert any(stage in name for name in rows), f"no row for {stage!r}: {list(rows)}"
    for names in rows.values():
        for dotted in names:
            module, *attrs = dotted.split(".")
            obj = importlib.import_module(f"ct_interpolate.{module}")
            for a in attrs:
                obj = getattr(obj, a)
            assert callable(obj), dotted


@pytest.fixture(scope="module")
def sphere():
    return make_object("sphere", edge_length=0.004)


def test_creation_grows_from_the_root_and_deletion_collapses_into_it(sphere):
    patch = extract_patch(sphere, "palm", disk(sphere, [1, 0, 0], 0.012))
    tracer = PathTracer(sphere)
    timings: dict[str, float] = {}
    ib = interpolation_boundary(sphere, patch.boundary, 16)
    grown = create_patch(sphere, tracer, patch, 16, None, 0, 3, 9, timings)
    assert (grown.kind, grown.first_frame, grown.last_frame, grown.interval) == ("create", 3, 9, 0)
    assert np.all(grown.ib[:, 0] == patch.root) and np.array_equal(grown.ib[:, -1], ib)
    assert np.all(grown.root == patch.root) and grown.area_start == 0.0 < grown.area_end
    gone = delete_patch(sphere, tracer, patch, 16, None, 1, 10, 14, timings)
    assert (gone.kind, gone.first_frame, gone.last_frame, gone.interval) == ("delete", 10, 14, 1)
    assert np.array_equal(gone.ib[:, 0], ib) and np.all(gone.ib[:, -1] == patch.root)
    assert gone.area_end == 0.0 < gone.area_start
    assert timings["correspondence"] > 0 and timings["paths"] > 0


def test_keyframe_subdivision_numbers_the_frames_and_refuses_empty_intervals(sphere):
    labels = np.full(len(sphere.vertices), -1, dtype=np.int32)
    kfs = [Keyframe(labels, [], t) for t in (1.0, 2.5, 4.0)]
    assert subdivide_keyframes(kfs, 10.0) == [0, 15, 30]
    with pytest.raises(InterpolationError, match="less than one frame apart"):
        subdivide_keyframes([kfs[0], Keyframe(labels, [], 1.04)], 10.0)
