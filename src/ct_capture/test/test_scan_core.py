"""The Scan action's ROS-free core: view plan, folder naming, colour/depth pairing."""
from __future__ import annotations

import math
from datetime import UTC, datetime

import numpy as np
import pytest

from ct_capture.scan import FramePairer, ScanError, angle_error, bag_folder, make_plan, view_angles


def test_view_angles_are_equal_steps_in_one_turn() -> None:
    a = view_angles(12, start_angle=0.1)
    assert len(a) == 12 and np.all((a >= 0) & (a < 2 * math.pi))
    steps = np.diff(np.unwrap(a))
    np.testing.assert_allclose(steps, 2 * math.pi / 12)
    assert view_angles(1)[0] == 0.0
    np.testing.assert_allclose(view_angles(4, -math.pi / 2), [1.5 * math.pi, 0, 0.5 * math.pi, math.pi])


def test_angle_error_wraps() -> None:
    assert angle_error(0.01, 2 * math.pi - 0.01) == pytest.approx(0.02)
    assert angle_error(2 * math.pi - 0.01, 0.01) == pytest.approx(-0.02)
    assert angle_error(1.0, 1.0) == 0.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(trial_id=""), "trial_id"),
    (dict(trial_id="a/b"), "trial_id"),
    (dict(keyframe_name="../x"), "keyframe_name"),
    (dict(view_count=0), "view_count"),
    (dict(frames_per_view=0), "frames_per_view"),
    (dict(settle_time=-1.0), "settle_time"),
    (dict(settle_time=float("nan")), "settle_time"),
])
def test_bad_plans_name_the_input(kwargs, match) -> None:
    args = dict(trial_id="t1", keyframe_name="initial", view_count=12, frames_per_view=3, settle_time=0.1)
    args.update(kwargs)
    with pytest.raises(ScanError, match=match):
        make_plan(**args)


def test_bag_folder_follows_the_contract(tmp_path) -> None:
    when = datetime(2026, 12, 12, 9, 5, 7, tzinfo=UTC)
    assert bag_folder(tmp_path, "t1", "initial", when) == tmp_path / "t1_initial_20261212T090507"


def test_pairer_pairs_matching_stamps_in_either_order_and_ignores_stale() -> None:
    p = FramePairer(needed=3, not_before_ns=1000, tolerance_ns=10)
    assert p.offer("color", 900, "c-old") is None  # before the settle moment
    assert p.offer("depth", 900, "d-old") is None
    assert p.offer("color", 1000, "c0") is None
    pair = p.offer("depth", 1002, "d0")
    assert pair is not None and (pair.stamp_ns, pair.color, pair.depth) == (1000, "c0", "d0")
    assert p.offer("depth", 2000, "d1") is None
    assert p.offer("color", 2000, "c1").depth == "d1"
    assert p.offer("color", 3000, "c2") is None
    assert p.offer("depth", 3500, "d-unmatched") is None  # beyond tolerance
    assert not p.done
    assert p.offer("depth", 3001, "d2").color == "c2"
    assert p.done
    assert p.offer("color", 4000, "c3") is None  # done: no more pairs
    assert [x.stamp_ns for x in p.pairs] == [1000, 2000, 3000]
    assert p.colors_seen == 5 and p.depths_seen == 5


def test_pairer_forgets_partnerless_messages() -> None:
    p = FramePairer(needed=1, not_before_ns=0, keep=2)
    for s in range(5):
        p.offer("color", s * 100_000_000, s)
    assert len(p._colors) == 2


def test_pairer_discards_the_first_pairs_when_asked() -> None:
    p = FramePairer(needed=1, not_before_ns=0, discard=2)
    for s in (100, 200):
        p.offer("color", s, f"c{s}")
        assert p.offer("depth", s, f"d{s}") is None
    p.offer("color", 300, "c300")
    assert p.offer("depth", 300, "d300").color == "c300"
    assert p.done and p.discarded == 2
