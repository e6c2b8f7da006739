"""Package files on every install route, and the one rosbags typestore every bag reader and writer uses.

ROS-free (no rclpy import): the stage cores use it too. A package's share directory is found, in
this order, through the ament index (colcon installs, sourced ROS 2 setups), under the Python
prefix (`pip install`/bootstrap venv: `<prefix>/share/<package>`), or in this source tree (editable
installs: the folder holding the package's package.xml).
"""
from __future__ import annotations

import functools
import importlib.util
import os
import sys
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

INTERFACE_PACKAGE = "ct_interfaces"
_SOURCE_ROOTS = (Path(__file__).resolve().parents[2], Path(__file__).resolve().parents[3])  # src/, repo root


class ResourceError(FileNotFoundError):
    """A package file is not installed on any route; the message lists where it was looked for."""


def _candidates(package: str) -> list[Path]:
    found: list[Path] = []
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            found.append(Path(get_package_share_directory(package)))
        except (PackageNotFoundError, ValueError, OSError):
            pass
    except ImportError:  # no ament_index_python: plain venv without ROS
        pass
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        found.append(Path(prefix) / "share" / package)
    found.append(Path(sys.prefix) / "share" / package)
    # Editable install: the Python package's folder sits beside its package.xml.
    spec = importlib.util.find_spec(package) if package.isidentifier() else None
    if spec is not None and spec.origin:
        found.append(Path(spec.origin).resolve().parents[1])
    for root in _SOURCE_ROOTS:  # source tree: src/<package>, or launch/ for the bringup package `ct`
        found.append(root / package)
        if package == "ct":
            found.append(root / "launch")
    return found


def share_dir(package: str) -> Path:
    """The share directory of a package of this suite (the folder with its package.xml)."""
    candidates = _candidates(package)
    for path in candidates:
        if (path / "package.xml").is_file():
            return path
    raise ResourceError(f"cannot find package {package!r} (its package.xml): looked in "
                        + ", ".join(str(p) for p in candidates))


def share_file(package: str, relative: str | Path) -> Path:
    """A file installed with a package, e.g. share_file('ct', 'config/scan.yaml')."""
    candidates = [p / relative for p in _candidates(package)]
    for path in candidates:
        if path.is_file():
            return path
    raise ResourceError(f"cannot find {relative} of package {package!r}: looked in "
                        + ", ".join(str(p) for p in candidates))


def interface_file(kind: str, name: str, package: str = INTERFACE_PACKAGE) -> Path:
    """The .msg/.srv/.action definition of an interface, e.g. interface_file('msg', 'ScanView')."""
    return share_file(package, Path(kind) / f"{name}.{kind}")


def interface_files(kind: str = "msg", package: str = INTERFACE_PACKAGE) -> list[Path]:
    """Every definition of one kind ('msg', 'srv', 'action') of a package, sorted by name."""
    return sorted((share_dir(package) / kind).glob(f"*.{kind}"))


@functools.lru_cache(maxsize=1)
def typestore() -> Typestore:
    """A rosbags typestore of the project's distribution with every ct_interfaces message registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in interface_files("msg"):
        types.update(get_types_from_msg(path.read_text(), f"{INTERFACE_PACKAGE}/msg/{path.stem}"))
    store.register(types)
    return store
