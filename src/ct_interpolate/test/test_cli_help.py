"""ct-interpolate --help states the defaults the code applies (issue 11: it said 2 edges, code used 1)."""
from __future__ import annotations

import re

from ct_interpolate.cli import build_parser
from ct_interpolate.core import InterpolationOptions
from ct_interpolate.interpolation_boundary import boundary_point_count


def _help(parser, dest: str) -> str:
    action = next(a for a in parser._actions if a.dest == dest)
    return " ".join((action.help or "").split())


def test_boundary_spacing_help_matches_the_default_count():
    text = _help(build_parser(), "boundary_spacing")
    m = re.search(r"default: one point per ([\d.]+) mean edge length\(s\), (\d+)\.\.(\d+) points", text)
    assert m, text
    edges, lo, hi = float(m.group(1)), int(m.group(2)), int(m.group(3))
    edge = 0.0015
    # What the help promises, computed from its numbers, against what the core does by default.
    for perimeter in (0.005, 0.03, 0.06, 0.09, 0.5):
        promised = min(max(round(perimeter / (edges * edge)), lo), hi)
        assert boundary_point_count(perimeter, edge) == promised, (perimeter, text)


def test_other_defaults_in_help_match_the_options():
    parser = build_parser()
    defaults = InterpolationOptions()
    assert parser.get_default("fps") == defaults.frame_rate
    assert f"default {defaults.frame_rate:g}" in _help(parser, "fps")
    assert parser.get_default("path_method") == defaults.path_method
    assert f"{defaults.path_method} = " in _help(parser, "path_method")
    assert "(default)" in _help(parser, "path_method").split(";")[0]
    assert parser.get_default("boundary_motion") == defaults.boundary_motion
    assert f"{defaults.boundary_motion} = " in _help(parser, "boundary_motion")
    assert "(default)" in _help(parser, "boundary_motion").split(";")[0]
