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
PACKAGES = ["ct_interfaces", "ct_ros", "ct_mesh", "ct_capture", "ct_reconstruct", "ct_interpolate", "ct_robot",
            "ct_dataset", "ct_eval", "ct"]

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


def colcon_env() -> dict[str, str]:
    """colcon against the venv's ROS, as against a sourced /opt/ros/jazzy."""
    prefix = sys.prefix
    return dict(os.environ, AMENT_PREFIX_PATH=prefix, CMAKE_PREFIX_PATH=prefix,
                PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")


@pytest.fixture(scope="module")
def colcon_ws(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("colcon_ws")
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "install", "log", "test")
    shutil.copytree(ROOT / "src", ws / "src", ignore=ignore)
    shutil.copytree(ROOT / "launch", ws / "launch", ignore=ignore)
    return ws


@pytest.fixture(scope="module")
def colcon_install(colcon_ws) -> Path:
    """The README's plain `colcon build` (share files copied into the install tree)."""
    proc = subprocess.run(
        [sys.executable, "-m", "colcon", "build", "--base-paths", "src", "launch",
         "--event-handlers", "console_cohesion+",
         "--cmake-args", "-DBUILD_TESTING=OFF", f"-DPython3_EXECUTABLE={sys.executable}"],
        cwd=colcon_ws, env=colcon_env(), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return colcon_ws / "install"


@pytest.fixture(scope="module")
def symlink_install(colcon_ws) -> Path:
    """`colcon build --symlink-install` of the bringup package `ct` (the share files are symlinks)."""
    proc = subprocess.run(
        [sys.executable, "-m", "colcon", "build", "--symlink-install", "--base-paths", "launch",
         "--packages-select", "ct", "--build-base", "build_symlink", "--install-base", "install_symlink"],
        cwd=colcon_ws, env=colcon_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return colcon_ws / "install_symlink"


def test_every_package_is_built_and_indexed(colcon_install):
    for pkg in PACKAGES:
        assert (colcon_install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg).exists(), pkg
        assert (colcon_install / pkg / "share" / pkg / "package.xml").exists(), pkg


def test_node_executables_are_where_ros2_run_looks(colcon_install):
    for pkg, src in [("ct_capture", "src/ct_capture"), ("ct_reconstruct", "src/ct_reconstruct"),
                     ("ct_interpolate", "src/ct_interpolate"), ("ct_mesh", "src/ct_mesh"), ("ct_eval", "src/ct_eval"),
                     ("ct_robot", "src/ct_robot"), ("ct_dataset", "src/ct_dataset"),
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
    lib = colcon_install / "ct_interfaces" / "lib"
    site = lib / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    env = dict(os.environ, PYTHONPATH=str(site), LD_LIBRARY_PATH=f"{lib}:{os.environ.get('LD_LIBRARY_PATH', '')}")
    code = (f"import ct_interfaces, ct_interfaces.msg as m; assert ct_interfaces.__file__.startswith({str(site)!r}); "
            "f = m.ContactFrame(); f.patches = [m.ContactPatch(label='thumb')]; "
            "from rclpy.serialization import serialize_message, deserialize_message; "
            "b = serialize_message(f); assert deserialize_message(b, m.ContactFrame).patches[0].label == 'thumb'; "
            "print('ok')")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr
    for kind, names in {"msg": ["ContactPatch", "ContactFrame", "ContactTimeSeries"],
                        "srv": ["Interpolate", "GetContactFrame"],
                        "action": ["Rotate", "Scan", "Reconstruct"]}.items():
        for name in names:
            assert (colcon_install / "ct_interfaces" / "share" / "ct_interfaces" / kind / f"{name}.{kind}").exists()


# The launch tests that look up the installed config files (through the ament index, as with the
# install sourced): they must pass whether colcon copied the share files or symlinked them.
INSTALL_SENSITIVE_TESTS = [
    "launch/test/test_scan_launch.py::test_params_files_exist_with_a_section_per_node",
    "launch/test/test_reconstruct_launch.py::test_params_file_exists_with_the_node_section",
]


@pytest.mark.parametrize("kind", ["plain", "symlink"])
def test_the_launch_tests_pass_against_a_plain_and_a_symlink_install(kind, request) -> None:
    install = request.getfixturevalue({"plain": "colcon_install", "symlink": "symlink_install"}[kind])
    share = install / "ct" / "share" / "ct" / "config" / "scan.yaml"
    assert share.is_symlink() == (kind == "symlink"), share
    env = dict(os.environ, AMENT_PREFIX_PATH=f"{install / 'ct'}:{sys.prefix}")
    found = subprocess.run([sys.executable, "-c", "from ct.paths import config_file; print(config_file('scan.yaml'))"],
                           env=env, capture_output=True, text=True, timeout=60)
    assert found.stdout.strip() == str(share), found.stderr  # the tests below really read the install tree
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *INSTALL_SENSITIVE_TESTS],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
