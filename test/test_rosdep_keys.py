"""The lab-PC route's dependencies: every package.xml key resolves for ROS 2 Jazzy on Ubuntu noble
(checked offline against a committed snapshot of rosdistro, test/data/rosdistro_jazzy_noble.yaml,
made by scripts/rosdep_snapshot.py), and what rosdep cannot give is on the README's pip line with
requirements.txt's pins."""
from __future__ import annotations

import importlib.util
import re
import shlex
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
SNAPSHOT = ROOT / "test" / "data" / "rosdistro_jazzy_noble.yaml"
INSTALLERS = {"apt", "pip", "source"}  # rosdep installers that may appear in place of a package list
PIP_ONLY = {"open3d-cpu", "potpourri3d", "rosbags", "pyrealsense2"}  # no noble rosdep key installs these

_spec = importlib.util.spec_from_file_location("rosdep_snapshot", ROOT / "scripts" / "rosdep_snapshot.py")
snapshot_script = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(snapshot_script)


def resolves(rule: dict, os_name: str, codename: str) -> bool:
    """Whether a rosdep rule installs something on os_name/codename (rosdep's own lookup order).

    The os entry (or the '*' one) is a package list, an installer map, or a map of codenames
    (or '*') to those; null means "not available there".
    """
    entry = rule.get(os_name, rule.get("*"))
    if isinstance(entry, dict) and not set(entry) <= INSTALLERS:
        entry = entry[codename] if codename in entry else entry.get("*")
    if entry is None:
        return False
    if isinstance(entry, dict):
        return any(entry.get(i) is not None for i in INSTALLERS)
    return isinstance(entry, (list, str))


def snapshot() -> dict:
    return yaml.safe_load(SNAPSHOT.read_text())


def test_the_snapshot_says_where_it_came_from() -> None:
    data = snapshot()
    assert re.fullmatch(r"[0-9a-f]{40}", data["commit"]), "the snapshot must record the rosdistro commit"
    assert (data["distro"], data["os"], data["codename"]) == ("jazzy", "ubuntu", "noble")
    assert data["unknown"] == []


def test_every_dependency_key_resolves_on_noble() -> None:
    data = snapshot()
    xmls = snapshot_script.package_xmls()
    assert {p.parent.name for p in xmls} >= {"ct_interfaces", "ct_mesh", "ct_capture", "ct_reconstruct",
                                            "ct_interpolate", "launch"}
    ours = {snapshot_script.ET.parse(p).getroot().findtext("name") for p in xmls}
    problems = []
    for path in xmls:
        for tag, keys in snapshot_script.dependency_keys(path).items():
            for key in keys:
                if key in ours or key in data["ros_packages"]:
                    continue
                if key not in data["rosdep"]:
                    problems.append(f"{path.relative_to(ROOT)} <{tag}>{key}: not in the snapshot (rerun "
                                    f"scripts/rosdep_snapshot.py on a rosdistro clone)")
                elif not resolves(data["rosdep"][key], data["os"], data["codename"]):
                    problems.append(f"{path.relative_to(ROOT)} <{tag}>{key}: rosdep has no {data['os']} "
                                    f"{data['codename']} package for it (put it on the README's pip line)")
    assert not problems, "\n".join(problems)


def test_the_resolver_reads_rosdep_rules() -> None:
    rules = snapshot()["rosdep"]
    assert not resolves(rules["python3-open3d"], "ubuntu", "noble")  # the key the README route tripped on
    assert resolves(rules["python3-open3d"], "ubuntu", "jammy")
    assert resolves(rules["python3-open3d-pip"], "ubuntu", "noble")
    assert resolves(rules["python3-numpy"], "ubuntu", "noble") and resolves(rules["python3-tqdm"], "ubuntu", "noble")
    assert not resolves({"debian": ["x"]}, "ubuntu", "noble")
    assert resolves({"*": {"pip": {"packages": ["x"]}}}, "ubuntu", "noble")
    assert not resolves({"ubuntu": {"jammy": ["x"]}}, "ubuntu", "noble")


def readme_pip_line() -> dict[str, str]:
    """name -> version of the README's lab-PC `pip install` line (version '' if unpinned)."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## With a ROS 2 install", 1)[1].split("\n## ", 1)[0]
    (line,) = [ln for ln in section.splitlines() if ln.startswith("pip install ")]
    words = [w for w in shlex.split(line.split("#", 1)[0])[2:] if not w.startswith("-")]
    return dict((w.split("==", 1) + [""])[:2] for w in words)


def test_the_readme_pip_line_carries_what_rosdep_cannot_with_the_pins() -> None:
    pip_line = readme_pip_line()
    assert set(pip_line) >= PIP_ONLY
    pins = dict(ln.split("==", 1) for ln in (ROOT / "requirements.txt").read_text().splitlines()
                if "==" in ln and not ln.startswith("#"))
    for name, version in pip_line.items():
        assert version == pins.get(name), f"README pip line: {name}=={version or '(unpinned)'}, " \
                                          f"requirements.txt: {pins.get(name)}"
