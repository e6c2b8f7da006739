"""The ROS 2 install route: the whole workspace builds with colcon against the venv's ROS (the
same way it builds against /opt/ros/jazzy), and the install tree holds what `ros2 run` and
`ros2 launch` look for."""
from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["ct_interfaces", "ct_ros", "ct_mesh", "ct_capture", "ct_reconstruct", "ct_interpolate", "ct_eval", "ct"]

pytestmark = pytest.mark.slow


def console_scripts(setup_py: Path) -> list[str]:
    """Executable names a package's setup.py declares."""
    tree = ast.parse(setup_py.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    return [ast.literal_eval(e).split("=")[0].strip() for e in value.elts]
    return []


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("colcon_ws")
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "install", "log", "test")
    shutil.copytree(ROOT / "src", ws / "src", ignore=ignore)
    shutil.copytree(ROOT / "launch", ws / "launch", ignore=ignore)
    prefix = sys.prefix
    env = dict(os.environ, AMENT_PREFIX_PATH=prefix, CMAKE_PREFIX_PATH=prefix,
               PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")
    proc = subprocess.run(
        [sys.executable, "-m", "colcon", "build", "--base-paths", "src", "launch",
         "--event-handlers", "console_cohesion+",
         "--cmake-args", "-DBUILD_TESTING=OFF", f"-DPython3_EXECUTABLE={sys.executable}"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return ws / "install"


def test_every_package_is_built_and_indexed(colcon_install):
    for pkg in PACKAGES:
        assert (colcon_install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg).exists(), pkg
        assert (colcon_install / pkg / "share" / pkg / "package.xml").exists(), pkg


def test_node_executables_are_where_ros2_run_looks(colcon_install):
    for pkg, src in [("ct_capture", "src/ct_capture"), ("ct_reconstruct", "src/ct_reconstruct"),
                     ("ct_interpolate", "src/ct_interpolate"), ("ct_mesh", "src/ct_mesh"), ("ct_eval", "src/ct_eval"),
                     ("ct", "launch")]:
        for exe in console_scripts(ROOT / src / "setup.py"):
            assert (colcon_install / pkg / "lib" / pkg / exe).exists(), f"{pkg}/{exe} not installed"


def test_launch_and_parameter_files_are_installed(colcon_install):
    share = colcon_install / "ct" / "share" / "ct"
    for path in (ROOT / "launch" / "launch").glob("*.launch.py"):
        assert (share / "launch" / path.name).exists(), path.name
    for path in (ROOT / "launch" / "config").glob("*.yaml"):
        assert (share / "config" / path.name).exists(), path.name


def test_installed_interfaces_import_from_the_install_tree(colcon_install):
    site = colcon_install / "ct_interfaces" / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    lib = colcon_install / "ct_interfaces" / "lib"
    env = dict(os.environ, PYTHONPATH=str(site), LD_LIBRARY_PATH=f"{lib}:{os.environ.get('LD_LIBRARY_PATH', '')}")
    code = ("import ct_interfaces, ct_interfaces.msg as m; assert ct_interfaces.__file__.startswith(%r); "
            "f = m.ContactFrame(); f.patches = [m.ContactPatch(label='thumb')]; "
            "from rclpy.serialization import serialize_message, deserialize_message; "
            "b = serialize_message(f); assert deserialize_message(b, m.ContactFrame).patches[0].label == 'thumb'; print('ok')"
            % str(site))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr
    for kind, names in {"msg": ["ContactPatch", "ContactFrame", "ContactTimeSeries"], "srv": ["Interpolate", "GetContactFrame"],
                        "action": ["Rotate", "Scan", "Reconstruct"]}.items():
        for name in names:
            assert (colcon_install / "ct_interfaces" / "share" / "ct_interfaces" / kind / f"{name}.{kind}").exists()
