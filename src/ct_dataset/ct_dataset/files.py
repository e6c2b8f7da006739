"""Atomic writes and content hashes: the two things every build output's name and safety rest on.

An output is written to a temp name beside its final name and moved into place with os.replace, so
a reader (or a build killed half-way and restarted) sees either nothing or the whole file or folder.
Inputs are identified by the SHA-256 of their bytes; a stat cache (size, mtime, inode) keeps a
rerun from reading a big scan bag again when nothing about it changed.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

#: Hex digits of a hash used in output names (64 bits: no collision among a dataset's outputs).
NAME_DIGITS = 16


def read_format_json(path: Path, format_name: str, error: type[Exception], missing: str,
                     kind: str = "file") -> dict[str, Any]:
    """A JSON document whose "format" is `format_name`; `error` naming the file otherwise (`missing` if absent)."""
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise error(missing) from None
    except (OSError, ValueError) as exc:
        raise error(f"{path}: cannot read ({exc})") from None
    if doc.get("format") != format_name:
        raise error(f"{path}: not a {format_name} {kind} (format {doc.get('format')!r})")
    return doc


def _tmp_beside(path: Path) -> Path:
    """A unique temp name in the same folder (same file system, so os.replace is atomic)."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically (temp file, fsync, os.replace); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_beside(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def atomic_write_json(path: str | os.PathLike, doc: Any) -> Path:
    """Write a JSON document atomically, keys sorted so equal documents are equal bytes."""
    return atomic_write_bytes(path, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())


@contextmanager
def atomic_folder(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp folder; on success it is renamed to `path` (which must not exist), else removed."""
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_beside(final)
    tmp.mkdir()
    try:
        yield tmp
        os.replace(tmp, final)  # a folder: fails if `final` exists and is not empty, never merges
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def digest(doc: Any) -> str:
    """Hex SHA-256 of a JSON-able document (sorted keys): the hash of a set of inputs and options."""
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def short(hex_digest: str) -> str:
    """The part of a hash used in output names."""
    return hex_digest.removeprefix("sha256:")[:NAME_DIGITS]


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class HashCache:
    """Content hashes of files and folders, remembered by (size, mtime_ns, inode) in a JSON file."""

    def __init__(self, path: str | os.PathLike | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self._entries: dict[str, list] = {}
        self._dirty = False
        if self.path is not None and self.path.exists():
            try:
                self._entries = json.loads(self.path.read_text())
            except (OSError, ValueError):
                self._entries = {}  # a damaged cache only costs a re-read of the inputs

    def file(self, path: str | os.PathLike) -> str:
        """'sha256:<hex>' of a file's bytes (OSError naming the file if it cannot be read)."""
        p = Path(path).resolve()
        st = p.stat()
        key = str(p)
        stamp = [st.st_size, st.st_mtime_ns, st.st_ino]
        hit = self._entries.get(key)
        if hit is not None and hit[:3] == stamp:
            return str(hit[3])
        value = "sha256:" + _file_sha256(p)
        self._entries[key] = [*stamp, value]
        self._dirty = True
        return value

    def folder(self, path: str | os.PathLike) -> str:
        """'sha256:<hex>' over a folder's files (relative names and contents, in sorted order)."""
        root = Path(path)
        if not root.is_dir():
            raise FileNotFoundError(2, "no such folder", str(root))
        parts = [[f.relative_to(root).as_posix(), self.file(f)]
                 for f in sorted(root.rglob("*")) if f.is_file() and not f.name.startswith(".")]
        return "sha256:" + digest(parts)

    def save(self) -> None:
        """Write the cache back (atomically) if anything new was hashed."""
        if self.path is not None and self._dirty:
            atomic_write_json(self.path, self._entries)
            self._dirty = False
