"""Shared fixtures: the simulated rig at 320x180 with a coarse box, and scan bags of it."""
from __future__ import annotations

from pathlib import Path

import pytest

from ct_capture.sim_rig import SimRig, default_rig_file
from ct_capture.sim_scan import write_sim_scan
from ct_mesh.objects import make_object
from ct_reconstruct.rig import load_rig_prior

W, H = 320, 180      # a quarter of 720p in each direction: fast tests, same optics
EDGE = 0.004         # coarse box (about 2k vertices)


@pytest.fixture(scope="session")
def box() -> object:
    return make_object("box", EDGE)


@pytest.fixture(scope="session")
def rig(box):
    return SimRig.from_yaml(None, object_mesh=box, width=W, height=H)


@pytest.fixture(scope="session")
def prior():
    return load_rig_prior(default_rig_file())


@pytest.fixture(scope="session")
def scan_bag(rig, tmp_path_factory) -> Path:
    """12 views, one still frame each plus a moving and a blurred decoy frame per view."""
    return write_sim_scan(rig, tmp_path_factory.mktemp("bags") / "sim_initial", 12, 1,
                          moving_frame=True, blurred_frame=True)


