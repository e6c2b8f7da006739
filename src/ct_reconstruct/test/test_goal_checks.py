"""Reconstruct goals checked before any work, and labels/rig files read without quoting them (in-process)."""
from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ct_interfaces.action import Reconstruct
from ct_reconstruct.node import check_goal, options_from_parameters
from ct_reconstruct.patches import load_labels
from ct_reconstruct.rig import load_rig_prior
from ct_reconstruct.segment import ReconstructionError

SECRET = "SECRET-TOKEN-7f3a"
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture
def values(tmp_path) -> dict:
    return {"data_roots": [str(tmp_path)], "output_dir": "", "view_count": 12}


def goal(tmp_path, **fields) -> Reconstruct.Goal:
    g = Reconstruct.Goal(scan_bag_path=str(tmp_path / "bag"), cad_mesh_path=str(tmp_path / "box.ply"))
    for k, v in fields.items():
        setattr(g, k, v)
    return g


@pytest.mark.parametrize("fields,message", [
    ({"keyframe_time": float("nan")}, "keyframe_time nan: must be a finite number of seconds within 0..1e+06"),
    ({"keyframe_time": -1.0}, "keyframe_time -1"),
    ({"view_count": 1_000_000}, "view_count 1000000: limit 3600"),
    ({"labels_path": "/etc/shadow"}, "labels_path '/etc/shadow': outside the node's data roots"),
    ({"scan_bag_path": "/etc"}, "scan_bag_path '/etc': outside"),
    ({"cad_mesh_path": "/etc/passwd"}, "cad_mesh_path '/etc/passwd': outside"),
    ({"output_dir": "/root/.ssh"}, "output_dir '/root/.ssh': outside"),
    ({"scan_bag_path": ""}, "scan_bag_path is empty"),
])
def test_bad_goals_are_refused_before_any_work(tmp_path, values, fields, message):
    with pytest.raises(ReconstructionError) as info:
        check_goal(goal(tmp_path, **fields), values)
    assert message in str(info.value)


def test_a_good_goal_resolves_its_paths_and_defaults(tmp_path, values):
    checked = check_goal(goal(tmp_path, keyframe_time=2.5), values)
    assert checked.output_dir == tmp_path.resolve() and checked.view_count == 12 and checked.keyframe_time == 2.5
    values["output_dir"] = "/var/tmp/../../etc"
    with pytest.raises(ReconstructionError, match="parameter output_dir '/var/tmp/../../etc': outside"):
        check_goal(goal(tmp_path), values)


def test_a_rig_file_outside_the_roots_is_refused(tmp_path):
    from ct_reconstruct.node import CORE_PARAMETERS, core_default
    from ct_ros.paths import PathRefused

    values = {name: core_default(s, f) for name, s, f, _ in CORE_PARAMETERS}
    values.update(rig_file="/etc/shadow", data_roots=[str(tmp_path)])
    with pytest.raises(PathRefused, match="parameter rig_file '/etc/shadow': outside"):
        options_from_parameters(values, 12, 0.0)
    values["rig_file"] = str(tmp_path / "no_rig.yaml")
    with pytest.raises(ReconstructionError, match="rig file .*no_rig.yaml does not exist"):
        options_from_parameters(values, 12, 0.0)


@pytest.mark.parametrize("text,where", [
    (f"root:*:20228:0:99999:7:::\n{SECRET}: [1, 2\n", "not valid YAML at line"),
    (f"thumb: {SECRET}\n", "entry 1 needs a point [x, y, z] in metres or a vertex index, got a str"),
    (f"labels:\n  thumb: [0, 0, 0]\n  index: [{SECRET}, 1, 2]\n", "entry 2 needs a point"),
    ("root:*:20228:0:99999:7:::\n", "entry 1 needs a point"),
])
def test_labels_file_errors_never_quote_the_file(tmp_path, text, where):
    path = tmp_path / "labels.yaml"
    path.write_text(text)
    with pytest.raises(ReconstructionError) as info:
        load_labels(path)
    assert where in str(info.value) and SECRET not in str(info.value) and "root:*" not in str(info.value)


yaml_words = st.sampled_from([SECRET, ":", " ", "\n", "- ", "[", "]", "{", "}", "1", "0.5", "labels", "camera",
                              "distance", "tilt_deg", "azimuth_deg", "object", "rotation_deg", "turntable",
                              "height", "point", "vertex", '"', "'", "#", ",", "\t", "null", "true"])
yaml_texts = st.lists(yaml_words, max_size=30).map("".join)


@FUZZ
@given(text=yaml_texts)
def test_fuzzed_labels_files_give_specs_or_an_error_without_their_text(tmp_path, text):
    path = tmp_path / "labels.yaml"
    path.write_text(text)
    try:
        for spec in load_labels(path):
            assert spec.vertex is not None or (spec.point is not None and spec.point.shape == (3,))
    except ReconstructionError as exc:
        assert SECRET not in str(exc), str(exc)


@FUZZ
@given(text=yaml_texts)
def test_fuzzed_rig_files_give_a_prior_or_an_error_without_their_text(tmp_path, text):
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    try:
        prior = load_rig_prior(path)
    except ReconstructionError as exc:
        assert SECRET not in str(exc), str(exc)
        return
    assert prior.placement_rotation.shape == (3, 3)
    assert prior.turntable_height is None or isinstance(prior.turntable_height, float)


def test_rig_file_with_a_secret_where_a_number_goes(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text(f"camera: {{distance: {SECRET}, tilt_deg: 30, azimuth_deg: 0}}\n")
    with pytest.raises(ReconstructionError, match="not a number where one is expected") as info:
        load_rig_prior(path)
    assert SECRET not in str(info.value)


GOAL_FIELDS = ("scan_bag_path", "cad_mesh_path", "labels_path", "output_dir", "view_count", "keyframe_time")
# (inside the roots?, the rest of the path); text without lone surrogates, as a ROS string decodes
PATHS = st.tuples(st.booleans(), st.one_of(
    st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=40),
    st.sampled_from(["", "/etc/shadow", "../../etc/passwd", "~", "/tmp/../etc", "a/../../..", "x\x00y"])))


@FUZZ
@given(bag=PATHS, cad=PATHS, labels=PATHS, out=PATHS, view_count=st.integers(0, 2**32 - 1),
       keyframe_time=st.floats(allow_nan=True, allow_infinity=True))
def test_fuzzed_reconstruct_goals_are_refused_naming_a_field_or_resolved_under_the_roots(
        tmp_path, values, bag, cad, labels, out, view_count, keyframe_time):
    def path(spec):
        inside, rest = spec
        return str(tmp_path / rest) if inside and rest else rest

    g = Reconstruct.Goal(scan_bag_path=path(bag), cad_mesh_path=path(cad), labels_path=path(labels),
                         output_dir=path(out), view_count=view_count, keyframe_time=keyframe_time)
    try:
        checked = check_goal(g, values)
    except ReconstructionError as e:
        assert any(name in str(e) for name in GOAL_FIELDS), str(e)
        return
    root = str(tmp_path.resolve())
    for p in (checked.scan_bag, checked.cad_mesh, checked.labels, checked.output_dir):
        assert p is None or str(p) == root or str(p).startswith(root + "/"), (p, g)
    assert 1 <= checked.view_count <= 3600 and 0.0 <= checked.keyframe_time <= 1e6
