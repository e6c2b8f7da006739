"""scan.launch.py and ct-scan-rig: every executable, parameter file and parameter name they use exists.

`launch` / `launch_ros` are not installable here (no ROS 2 install), so the launch file is checked
from its source; test_launch_files_run.py runs it where ROS 2 launch is installed.
"""
from __future__ import annotations

import ast
import re
import shutil
import sys
import time
from pathlib import Path

import yaml

from ct import launch_args, run
from ct.paths import config_file

ROOT = Path(__file__).resolve().parents[2]
LAUNCH_FILE = ROOT / "launch" / "launch" / "scan.launch.py"


def _const(node: ast.AST):
    return node.value if isinstance(node, ast.Constant) else None


# Launch file -> (its override arguments, its node specs with no argument given, the ct.launch_args names it uses).
LAUNCH_TABLES = {
    "scan.launch.py": (launch_args.SCAN_ARGUMENTS, lambda f: launch_args.scan_nodes(f, {}),
                       ("SCAN_ARGUMENTS", "scan_nodes")),
    "reconstruct.launch.py": (launch_args.RECONSTRUCT_ARGUMENTS, lambda f: launch_args.reconstruct_nodes(f, {}),
                              ("RECONSTRUCT_ARGUMENTS", "reconstruct_nodes")),
    "interpolate.launch.py": (launch_args.INTERPOLATE_ARGUMENTS, lambda f: launch_args.interpolate_nodes(f, {}),
                              ("INTERPOLATE_ARGUMENTS", "interpolate_nodes")),
}


def launch_nodes() -> list[dict]:
    """Each node the launch file starts (camera_driver:=ct): package, executable, name, overridable parameters.

    The launch file makes its nodes with ct.launch_args (checked here from its source); the specs
    come from there, with its own parameter file.
    """
    arguments, specs, names = LAUNCH_TABLES[LAUNCH_FILE.name]
    used = {node.attr for node in ast.walk(ast.parse(LAUNCH_FILE.read_text()))
            if isinstance(node, ast.Attribute) and getattr(node.value, "id", None) == "launch_args"}
    assert set(names) <= used, f"{LAUNCH_FILE.name} does not use ct.launch_args.{set(names) - used}"
    (params,) = launch_params_files()
    return [dict(package=s.package, executable=s.executable, name=s.name, namespace=s.namespace,
                 overrides={a.parameter for a in arguments if a.node == s.name}, parameters=s.parameters)
            for s in specs(str(params))]


def launch_params_files() -> list[Path]:
    """Parameter files the launch file names: given_only_overrides(CONFIG, ...) -> the share's config/CONFIG."""
    tree = ast.parse(LAUNCH_FILE.read_text())
    files = []
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and getattr(call.func, "id", None) == "given_only_overrides":
            files.append(ROOT / "launch" / "config" / _const(call.args[0]))
    return files


def assert_installed_copy(installed: Path, source: Path) -> None:
    """The config file the code finds is the source file (editable or symlink install) or a same-content copy."""
    if installed.resolve() != source.resolve():  # a plain colcon install copies the share files
        assert installed.read_bytes() == source.read_bytes(), \
            f"{installed} differs from {source}: rebuild the install (colcon build) or use the source tree"


def console_scripts(package: str) -> dict[str, str]:
    """name -> 'module:function' from a package's setup.py."""
    setup = ROOT / ("launch" if package == "ct" else f"src/{package}") / "setup.py"
    tree = ast.parse(setup.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values):
                if _const(k) == "console_scripts":
                    return dict(_const(e).replace(" ", "").split("=", 1) for e in v.elts)
    return {}


def test_every_executable_exists_and_runs_the_declared_module() -> None:
    nodes = launch_nodes()
    assert [(n["executable"], n["name"]) for n in nodes] == [
        ("turntable_node", "turntable"), ("camera_node", "camera"), ("scan_node", "scanner")]
    for n in nodes:
        scripts = console_scripts(n["package"])
        assert n["executable"] in scripts, f"{n['executable']} is not a console script of {n['package']}"
        module = scripts[n["executable"]].split(":")[0]
        assert (ROOT / "src" / n["package"] / (module.replace(".", "/") + ".py")).is_file(), module
        assert shutil.which(n["executable"]) or (Path(sys.executable).parent / n["executable"]).is_file()
    # ct-scan-rig runs the same executables under the same node names.
    assert [(name, exe) for name, exe, _ in run.NODES] == [
        ("turntable", "turntable_node"), ("camera", "camera_node"), ("scanner", "scan_node")]
    assert console_scripts("ct")["ct-scan-rig"] == "ct.run:scan_rig"


def test_params_files_exist_with_a_section_per_node() -> None:
    files = launch_params_files()
    assert files == [ROOT / "launch" / "config" / "scan.yaml"]
    assert_installed_copy(config_file("scan.yaml"), files[0])
    data = yaml.safe_load(files[0].read_text())
    assert set(data) == {n["name"] for n in launch_nodes()}
    for name, section in data.items():
        assert set(section) == {"ros__parameters"}, name


def test_launch_and_rig_override_the_same_parameters(tmp_path) -> None:
    by_node = {n["name"]: n["overrides"] for n in launch_nodes()}
    assert by_node == {"turntable": {"sim", "port"}, "camera": {"backend", "playback_file", "serial_number"},
                       "scanner": {"output_dir"}}
    for n in launch_nodes():  # nothing given: the parameter file alone
        assert n["parameters"] == (str(launch_params_files()[0]),), n

    def names(argv: list[str]) -> set[str]:
        return {argv[i + 1].split(":=")[0] for i, a in enumerate(argv) if a == "-p"}

    params = config_file("scan.yaml")
    sim = run.node_commands(params, True, "/dev/x", "123", str(tmp_path))
    hw = run.node_commands(params, False, "/dev/x", "123", str(tmp_path))
    assert names(sim["turntable"]) == names(hw["turntable"]) == {"sim", "port"}
    # A given serial is passed on in sim too (the sim backend ignores it): only what is given is overridden.
    assert names(sim["camera"]) == names(hw["camera"]) == {"backend", "serial_number"}
    assert names(run.node_commands(params, True, None, None, None)["camera"]) == {"backend"}
    assert names(sim["scanner"]) == {"output_dir"}
    for argv in sim.values():
        assert argv[argv.index("--params-file") + 1] == str(params)
    assert "serial_number:='123'" in hw["camera"]  # a numeric serial stays a string


def _declared_parameters(ros, node_name: str) -> dict:
    from rclpy.parameter import parameter_value_to_python
    client = ros.parameter_client(node_name)
    future = client.list_parameters()
    ros.wait_until(future.done, 10.0, f"{node_name} parameters")
    names = list(future.result().result.names)
    values = client.get_parameters(names)
    ros.wait_until(values.done, 10.0, f"{node_name} parameter values")
    return {n: parameter_value_to_python(v) for n, v in zip(names, values.result().values)}


def test_every_parameter_in_scan_yaml_is_declared_by_its_node(tmp_path, processes, ros) -> None:
    """Start the three nodes from scan.yaml (as ct-scan-rig would) and read their declared parameters."""
    params = config_file("scan.yaml")
    commands = run.node_commands(params, True, None, None, str(tmp_path / "scans"))
    # The sim camera renders; a RealSense backend waiting for its device declares the same parameters.
    commands["camera"] = [a for a in commands["camera"] if a != "backend:=sim" and a != "-p"] + [
        "-p", "backend:=realsense", "-p", "wait_for_device:=true", "-p", "retry_period:=30.0"]
    for name, argv in commands.items():
        processes.start(argv, name=name)
    data = yaml.safe_load(params.read_text())
    for name, section in data.items():
        declared = _declared_parameters(ros, f"/{name}")
        wanted = section["ros__parameters"]
        undeclared = sorted(set(wanted) - set(declared))
        assert not undeclared, f"{params.name}: {name} does not declare {undeclared}"
        for key, value in wanted.items():
            if key in ("sim", "backend", "output_dir"):  # overridden above
                continue
            assert declared[key] == value, f"{name}.{key}: file says {value!r}, node has {declared[key]!r}"
    for n in launch_nodes():
        declared = _declared_parameters(ros, f"/{n['name']}")
        assert set(n["overrides"]) <= set(declared), n


def test_scan_rig_stops_every_node_when_one_dies(tmp_path, processes) -> None:
    """Hardware mode without a camera: camera_node exits, so ct-scan-rig stops the others and fails."""
    proc = processes.start([sys.executable, "-m", "ct.run", "--port", str(tmp_path / "no-such-port"),
                            "--output-dir", str(tmp_path)], name="ct-scan-rig")
    deadline = time.monotonic() + 60
    while proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    out = processes.output(proc)
    assert proc.returncode == 1, out
    assert re.search(r"camera exited with code 1: stopping the rig", out), out
    assert "starting turntable" in out and "starting scanner" in out
    assert not _node_processes(tmp_path), "ct-scan-rig left nodes running"


def test_scan_rig_sim_scan_writes_a_bag(tmp_path, processes) -> None:
    """`ct-scan-rig --sim --scan TRIAL KEYFRAME`: the README's route to a scan bag without ROS 2 launch."""
    from ct_capture.bag import ScanBagReader

    proc = processes.start([sys.executable, "-m", "ct.run", "--sim", "--scan", "t1", "initial", "--views", "3",
                            "--frames", "1", "--camera-arg", "width:=128", "--camera-arg", "height:=72",
                            "--output-dir", str(tmp_path)], name="ct-scan-rig")
    proc.wait(180)
    out = processes.output(proc)
    assert proc.returncode == 0, out
    bag = Path(re.search(r"bag: (\S+)", out).group(1))
    assert bag.parent == tmp_path and "scan complete: 3/3 views" in out
    assert "views: 3" in out and "status: complete" in out  # the bag read back and summarised
    with ScanBagReader(bag) as reader:
        assert len(reader.views()) == 3 and reader.frame_count() == 3


def _node_processes(marker: Path) -> list:
    """Live processes whose command line mentions `marker` (the scanner gets it as output_dir)."""
    import psutil

    found = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            if any(str(marker) in part for part in (p.info["cmdline"] or [])):
                found.append(p)
        except psutil.Error:
            pass
    return found


def test_scan_rig_ctrl_c_cancels_the_scan_and_keeps_the_bag(tmp_path, processes) -> None:
    """Ctrl-C during `ct-scan-rig --scan`: the goal is cancelled, the bag closed readable, every node stopped."""
    from ct_capture.bag import ScanBagReader

    proc = processes.start([sys.executable, "-m", "ct.run", "--sim", "--scan", "t1", "initial", "--views", "24",
                            "--frames", "2", "--camera-arg", "width:=128", "--camera-arg", "height:=72",
                            "--output-dir", str(tmp_path)], name="ct-scan-rig")
    processes.wait_for_output(proc, r"view 1 at", timeout=120)
    code = processes.stop(proc, timeout=60)
    out = processes.output(proc)
    assert code == 1, out  # the scan did not complete
    assert "scan cancelled" in out and "closed and readable" in out, out
    assert not _node_processes(tmp_path), "ct-scan-rig left nodes running"
    bag = Path(re.search(r"bag: (\S+)", out).group(1))
    with ScanBagReader(bag) as reader:
        assert reader.status == "cancelled"
        n = len(reader.views())
        assert 2 <= n < 24
        assert sum(f.view_index is not None for f in reader.frames()) == 2 * n
