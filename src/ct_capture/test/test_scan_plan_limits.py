"""Scan goals beyond a limit are refused up front by make_plan, naming the field and the limit."""
from __future__ import annotations

import math
import tempfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ct_capture.scan import MAX_NAME_CHARS, ScanError, bag_folder, make_plan


@pytest.mark.parametrize("args,message", [
    (("t" * 300, "initial", 12, 3, 0.1), "trial_id: 300 characters, limit 100 (it names the bag folder)"),
    (("t1", "k" * 101, 12, 3, 0.1), "keyframe_name: 101 characters, limit 100"),
    (("t1", "initial", 12, 3, 1e9), "settle_time must be 0..60 seconds, got 1000000000.0"),
    (("t1", "initial", 12, 3, float("nan")), "settle_time must be 0..60 seconds, got nan"),
])
def test_over_long_names_and_endless_settle_times_are_refused(args, message):
    with pytest.raises(ScanError) as info:
        make_plan(*args)
    assert message in str(info.value)


def test_the_longest_names_allowed_still_make_a_bag_folder_the_file_system_takes(tmp_path):
    plan = make_plan("t" * MAX_NAME_CHARS, "k" * MAX_NAME_CHARS, 1, 1, 60.0)
    folder = bag_folder(tmp_path, plan.trial_id, plan.keyframe_name)
    folder.mkdir()  # 100 + 1 + 100 + 1 + 15 characters: within NAME_MAX (255)
    assert folder.is_dir()


@pytest.mark.ros
def test_the_scanner_refuses_an_output_dir_outside_its_data_roots_and_over_long_names(tmp_path, processes, ros):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from scan_helpers import ScanClient, scan_node_args

    proc = processes.start(scan_node_args(tmp_path / "scans", "-p", f"data_roots:=[{tmp_path / 'scans'}]"),
                           name="scan_node")
    processes.wait_for_output(proc, r"scan action ready")
    client = ScanClient(ros)
    client.wait_ready()
    res = client.run(trial_id="t" * 300, keyframe_name="initial")
    assert not res.result.success and "trial_id: 300 characters, limit 100" in res.result.message
    assert res.result.message.startswith("scan not started")
    res = client.run(trial_id="t1", keyframe_name="initial", settle_time=1e9)
    assert not res.result.success and "settle_time must be 0..60 seconds" in res.result.message
    processes.stop(proc)
    # The same node with its output folder outside the roots it is given: nothing is created there.
    proc = processes.start(scan_node_args(tmp_path / "elsewhere", "-p", f"data_roots:=[{tmp_path / 'scans'}]"),
                           name="scan_node")
    processes.wait_for_output(proc, r"scan action ready")
    client = ScanClient(ros)  # a client that discovers the new server
    client.wait_ready()
    res = client.run(trial_id="t1", keyframe_name="initial")
    assert not res.result.success
    assert f"parameter output_dir '{tmp_path / 'elsewhere'}': outside the node's data roots" in res.result.message
    assert not (tmp_path / "elsewhere").exists()


PLAN_FIELDS = ("trial_id", "keyframe_name", "view_count", "frames_per_view", "settle_time", "start_angle")
NAMES = st.one_of(st.text(max_size=130), st.text(alphabet="abc_.-19", min_size=95, max_size=105))


@settings(max_examples=80, deadline=None)
@given(trial=NAMES, keyframe=NAMES, views=st.integers(-5, 10**7), frames=st.integers(-5, 10**5),
       settle=st.floats(allow_nan=True, allow_infinity=True), start=st.floats(allow_nan=True, allow_infinity=True))
def test_fuzzed_scan_goals_give_a_plan_within_the_limits_or_a_refusal_naming_the_field(
        trial, keyframe, views, frames, settle, start):
    try:
        plan = make_plan(trial, keyframe, views, frames, settle, start)
    except ScanError as e:
        first = str(e).split()[0].rstrip(":")
        assert first in PLAN_FIELDS, str(e)
        assert len(str(e)) < 300, str(e)  # an over-long name is counted, not quoted
        return
    assert len(plan.trial_id) <= MAX_NAME_CHARS and len(plan.keyframe_name) <= MAX_NAME_CHARS
    assert 1 <= plan.view_count <= 3600 and 1 <= plan.frames_per_view <= 1000
    assert 0.0 <= plan.settle_time <= 60.0 and math.isfinite(plan.start_angle)
    with tempfile.TemporaryDirectory() as tmp:  # every accepted pair of names makes a bag folder
        folder = bag_folder(tmp, plan.trial_id, plan.keyframe_name)
        folder.mkdir()
        assert folder.parent == Path(tmp)
