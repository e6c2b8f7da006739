"""ct_eval.bench_sim_rig argument checks."""
from __future__ import annotations

import pytest

from ct_eval.bench_sim_rig import benchmark


def test_benchmark_needs_an_angle_to_render_at():
    with pytest.raises(ValueError, match="angles must be at least 1"):
        benchmark(width=64, height=48, angles=0, frames=1)
