"""Data roots: every path a request or a parameter names must lie under the node's configured roots.

A peer on the ROS domain can put any string in a request. Each such path is expanded (`~`),
made absolute and resolved (symlinks too) and refused unless it lies under one of the node's
`data_roots` (one read-only parameter per node that takes paths). The refusal names the field and
the roots; it is decided before the file is touched, so it never tells whether a file outside the
roots exists, and nothing of a file's content is ever quoted. ROS-free (the `Param` row is built on
demand) so that cores and tests can use the check without rclpy.
"""
from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

DATA_ROOTS = "data_roots"
MAX_PATH_CHARS = 4096  # PATH_MAX on Linux: a longer string is not a path the node could open
DATA_ROOTS_DESCRIPTION = (
    "folders every path in a request or parameter must lie under (resolved, symlinks too); default: the "
    "user's home, the system temp folder and the ct package's share folder (config files)")


class PathRefused(ValueError):
    """A path outside the data roots, or not a path at all; the message names the field."""


def default_data_roots() -> list[str]:
    """Home (where demo and scans write), the temp folder (tests, CI) and the ct share folder (rig files)."""
    roots = [str(Path("~").expanduser()), tempfile.gettempdir()]
    try:
        from ct_ros.resources import ResourceError, share_dir

        roots.append(str(share_dir("ct")))
    except (ImportError, ResourceError):  # bringup package not installed: its config files are not needed
        pass
    return list(dict.fromkeys(roots))


def check_roots(value: Any) -> str | None:
    """A parameter check: a non-empty list of absolute folders (after `~` expansion)."""
    if not isinstance(value, (list, tuple)) or not value:
        return "expected one or more absolute folders"
    for root in value:
        if not isinstance(root, str) or not os.path.isabs(os.path.expanduser(root)):
            return f"{root!r} is not an absolute folder"
    return None


def data_roots_param() -> Any:
    """The `data_roots` row of a node's parameter table (read-only: a peer must not widen it)."""
    from ct_ros.params import Param

    return Param(DATA_ROOTS, default_data_roots(), DATA_ROOTS_DESCRIPTION, check_roots, read_only=True)


def _real(path: str) -> str:
    return os.path.realpath(os.path.abspath(os.path.expanduser(path)))


def resolve_under(path: str | os.PathLike, roots: Sequence[str] | Iterable[str], what: str) -> Path:
    """`path` resolved (symlinks too) if it lies under one of `roots`, else PathRefused naming `what`."""
    text = os.fspath(path)
    if not isinstance(text, str) or not text.strip():
        raise PathRefused(f"{what} is empty")
    if len(text) > MAX_PATH_CHARS or "\x00" in text:
        raise PathRefused(f"{what}: not a usable path (NUL byte or longer than {MAX_PATH_CHARS} characters)")
    real = _real(text)
    real_roots = [_real(r) for r in roots if r]
    for root in real_roots:
        if real == root or real.startswith(root.rstrip(os.sep) + os.sep):
            return Path(real)
    raise PathRefused(f"{what} {text!r}: outside the node's data roots ({DATA_ROOTS}: {', '.join(real_roots)}); "
                      "refused without looking at it")
