"""Where the bringup's launch and parameter files are, on every install route (ct_ros.resources)."""
from __future__ import annotations

from pathlib import Path

from ct_ros.resources import ResourceError, share_file
from ct_ros.resources import share_dir as _share_dir


def share_dir() -> Path:
    """The `ct` share directory: launch/ and config/ live under it."""
    return _share_dir("ct")


def config_file(name: str) -> Path:
    """A parameter file of the bringup, by file name (e.g. 'scan.yaml')."""
    try:
        return share_file("ct", Path("config") / name)
    except ResourceError as exc:
        raise FileNotFoundError(f"no parameter file {name!r} of the ct package: {exc}") from None
