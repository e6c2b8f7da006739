"""Data roots (ct_ros.paths): a path from a request lies under the node's roots, resolved, or is refused."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

from ct_ros.paths import PathRefused, check_roots, default_data_roots, resolve_under


def test_paths_under_a_root_resolve_and_all_others_are_refused_alike(tmp_path):
    root = tmp_path / "data"
    (root / "sub").mkdir(parents=True)
    (root / "sub" / "m.ply").write_text("ply")
    roots = [str(root)]
    assert resolve_under(str(root / "sub" / "m.ply"), roots, "mesh_path") == (root / "sub" / "m.ply").resolve()
    assert resolve_under(str(root / "new" / "out"), roots, "output_dir") == (root / "new" / "out").resolve()
    assert resolve_under(str(root), roots, "output_dir") == root.resolve()
    # Outside: an existing file and a missing one get the same answer, naming the field, not looked at.
    refusals = []
    for outside in ("/etc/passwd", "/etc/no_such_file", str(root / ".." / "elsewhere"), str(tmp_path / "data2" / "x")):
        with pytest.raises(PathRefused) as info:
            resolve_under(outside, roots, "mesh_path")
        refusals.append(str(info.value).replace(repr(outside), "<path>"))
    assert len(set(refusals)) == 1 and refusals[0].startswith("mesh_path <path>: outside the node's data roots")


def test_symlinks_are_followed_before_the_check(tmp_path):
    root = tmp_path / "data"
    root.mkdir()
    (root / "escape").symlink_to("/etc")
    (root / "shadow").symlink_to("/etc/shadow")
    for p in (root / "escape" / "passwd", root / "shadow"):
        with pytest.raises(PathRefused, match="outside the node's data roots"):
            resolve_under(str(p), [str(root)], "labels_path")
    (tmp_path / "real.yaml").write_text("a: 1")
    (root / "inside").symlink_to(tmp_path / "real.yaml")
    with pytest.raises(PathRefused):  # its target is outside the root
        resolve_under(str(root / "inside"), [str(root)], "rig_file")
    assert resolve_under(str(root / "inside"), [str(tmp_path)], "rig_file") == (tmp_path / "real.yaml").resolve()


@pytest.mark.parametrize("bad,message", [("", "labels_path is empty"), ("a\x00b", "NUL byte"),
                                         ("x" * 5000, "longer than 4096")])
def test_non_paths_are_refused(tmp_path, bad, message):
    with pytest.raises(PathRefused, match=message):
        resolve_under(bad, [str(tmp_path)], "labels_path")


def test_default_roots_are_home_and_temp_and_checked():
    roots = default_data_roots()
    assert str(Path("~").expanduser()) in roots and tempfile.gettempdir() in roots
    assert check_roots(roots) is None
    assert check_roots([]) and check_roots(["relative/dir"]) and check_roots("not a list")
    assert all(os.path.isabs(r) for r in roots)
