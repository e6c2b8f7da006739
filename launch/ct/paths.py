"""Where the bringup's launch and parameter files are, on every install route."""
from __future__ import annotations

import os
import sys
from pathlib import Path


def share_dir() -> Path:
    """The `ct` share directory: launch/ and config/ live under it.

    colcon installs and ROS 2 setups find it through the ament index; a pip wheel install puts it
    under sys.prefix/share/ct; an editable (development) install uses the source tree, which has
    the same layout.
    """
    if os.environ.get("AMENT_PREFIX_PATH"):
        try:
            from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

            return Path(get_package_share_directory("ct"))
        except (ImportError, PackageNotFoundError, OSError):
            pass
    installed = Path(sys.prefix) / "share" / "ct"
    if (installed / "package.xml").exists():
        return installed
    source = Path(__file__).resolve().parent.parent
    if (source / "package.xml").exists():
        return source
    raise FileNotFoundError("cannot find the ct share directory (launch/ and config/): is the ct package installed?")


def config_file(name: str) -> Path:
    """A parameter file of the bringup, by file name (e.g. 'scan.yaml')."""
    path = share_dir() / "config" / name
    if not path.exists():
        raise FileNotFoundError(f"no parameter file {name!r} in {path.parent}")
    return path
