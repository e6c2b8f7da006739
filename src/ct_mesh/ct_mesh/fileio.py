"""Exact, dependency-free readers and writers for PLY, OBJ and STL triangle meshes.

Written here (not via Open3D) because Open3D's OBJ path reorders vertices and rounds
coordinates to 6 digits, which would change a mesh's content hash on a round trip, and
because keyframe PLY files carry a per-vertex ``label`` property Open3D does not read.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

_PLY_TYPES = {
    "char": "i1", "int8": "i1",
    "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4",
    "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}


class MeshFormatError(ValueError):
    """A mesh file that cannot be parsed (the message names the file and the problem)."""


@dataclass
class PlyData:
    """Parsed PLY content: per-vertex properties, faces, and header comments."""

    vertex: dict[str, np.ndarray]
    faces: np.ndarray  # (F,3) int64, polygons fan-triangulated
    comments: list[str] = field(default_factory=list)


def _fan_triangulate(polys: list[list[int]], path: Path) -> np.ndarray:
    tris: list[tuple[int, int, int]] = []
    for poly in polys:
        if len(poly) < 3:
            raise MeshFormatError(f"{path}: face with {len(poly)} vertices (need at least 3)")
        for k in range(1, len(poly) - 1):
            tris.append((poly[0], poly[k], poly[k + 1]))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def read_ply(path: str | Path) -> PlyData:
    """Read an ASCII or binary PLY file with a vertex element and an optional face element."""
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MeshFormatError(f"{path}: not a PLY file (no 'ply' magic or no end_header)")
    nl = data.find(b"\n", end)
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body_start = nl + 1 if nl >= 0 else len(data)
    fmt = None
    comments: list[str] = []
    elements: list[tuple[str, int, list[tuple]]] = []
    # Errors name the header line, never its text: the file may not be the caller's (see ct_ros.paths).
    for lineno, line in enumerate(header[1:], 2):
        words = line.strip().split()
        if not words:
            continue
        try:
            if words[0] == "format":
                fmt = words[1]
            elif words[0] in ("comment", "obj_info"):
                comments.append(line.strip()[len(words[0]) + 1:])
            elif words[0] == "element":
                count = int(words[2])
                if count < 0:
                    raise ValueError("negative count")
                elements.append((words[1], count, []))
            elif words[0] == "property":
                if not elements:
                    raise MeshFormatError(f"{path}:{lineno}: property before any element in the header")
                if words[1] == "list":
                    if words[2] not in _PLY_TYPES or words[3] not in _PLY_TYPES:
                        raise MeshFormatError(f"{path}:{lineno}: unknown PLY type in the header")
                    elements[-1][2].append(("list", words[4], _PLY_TYPES[words[2]], _PLY_TYPES[words[3]]))
                else:
                    if words[1] not in _PLY_TYPES:
                        raise MeshFormatError(f"{path}:{lineno}: unknown PLY type in the header")
                    elements[-1][2].append(("scalar", words[2], _PLY_TYPES[words[1]]))
        except MeshFormatError:
            raise
        except (IndexError, ValueError):
            raise MeshFormatError(f"{path}:{lineno}: malformed PLY header line") from None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise MeshFormatError(f"{path}: unsupported PLY format (ascii, binary_little_endian or binary_big_endian)")
    vertex: dict[str, np.ndarray] = {}
    faces = np.zeros((0, 3), dtype=np.int64)
    if fmt == "ascii":
        try:
            faces = _read_ascii_body(data[body_start:].split(), elements, vertex, path)
        except (ValueError, IndexError):  # their messages quote the data: say only where
            raise MeshFormatError(f"{path}: malformed ASCII PLY data (a non-number or a missing value)") from None
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        pos = body_start
        for name, count, props in elements:
            if all(p[0] == "scalar" for p in props):
                dt = np.dtype([(p[1], endian + p[2]) for p in props])
                nbytes = dt.itemsize * count
                if pos + nbytes > len(data):
                    raise MeshFormatError(f"{path}: truncated binary data in element {name!r}")
                arr = np.frombuffer(data, dtype=dt, count=count, offset=pos)
                pos += nbytes
                if name == "vertex":
                    for p in props:
                        vertex[p[1]] = arr[p[1]].astype(p[2])
                continue
            # Fast path: a face element whose only property is a list of 3 indices everywhere.
            if name == "face" and len(props) == 1 and count > 0:
                _, pname, ctype, itype = props[0]
                dt = np.dtype([("n", endian + ctype), ("i", endian + itype, (3,))])
                if pos + dt.itemsize * count <= len(data):
                    arr = np.frombuffer(data, dtype=dt, count=count, offset=pos)
                    if np.all(arr["n"] == 3):
                        faces = arr["i"].astype(np.int64)
                        pos += dt.itemsize * count
                        continue
            polys = []
            try:
                for _ in range(count):
                    for p in props:
                        if p[0] == "scalar":
                            pos += np.dtype(p[2]).itemsize
                        else:
                            csize = np.dtype(p[2]).itemsize
                            k = int(np.frombuffer(data, dtype=endian + p[2], count=1, offset=pos)[0])
                            pos += csize
                            vals = np.frombuffer(data, dtype=endian + p[3], count=k, offset=pos)
                            pos += k * np.dtype(p[3]).itemsize
                            if p[1] in ("vertex_indices", "vertex_index"):
                                polys.append([int(v) for v in vals])
            except ValueError:
                raise MeshFormatError(f"{path}: truncated binary data in element {name!r}") from None
            if name == "face":
                faces = _fan_triangulate(polys, path)
    for axis in ("x", "y", "z"):
        if axis not in vertex:
            raise MeshFormatError(f"{path}: PLY vertex element has no '{axis}' property")
    return PlyData(vertex=vertex, faces=faces, comments=comments)


def _read_ascii_body(tokens: list, elements: list, vertex: dict, path: Path) -> np.ndarray:
    """Parse ASCII PLY element data, filling `vertex` properties; returns the faces."""
    faces = np.zeros((0, 3), dtype=np.int64)
    pos = 0
    for name, count, props in elements:
        if all(p[0] == "scalar" for p in props):
            n = len(props)
            block = tokens[pos:pos + n * count]
            if len(block) < n * count:
                raise MeshFormatError(f"{path}: truncated ASCII data in element {name!r}")
            arr = np.array(block, dtype=np.float64).reshape(count, n) if count else np.zeros((0, n))
            pos += n * count
            if name == "vertex":
                for k, p in enumerate(props):
                    vertex[p[1]] = arr[:, k].astype(p[2])
            continue
        polys: list[list[int]] = []
        for _ in range(count):
            row_lists = []
            for p in props:
                if p[0] == "scalar":
                    pos += 1
                else:
                    k = int(tokens[pos])
                    row_lists.append((p[1], [int(float(t)) for t in tokens[pos + 1:pos + 1 + k]]))
                    pos += 1 + k
            for pname, vals in row_lists:
                if pname in ("vertex_indices", "vertex_index"):
                    polys.append(vals)
        if name == "face":
            faces = _fan_triangulate(polys, path)
    return faces


def write_ply(
    path: str | Path,
    vertices: np.ndarray,
    faces: np.ndarray,
    vertex_colors: np.ndarray | None = None,
    extra_int_properties: dict[str, np.ndarray] | None = None,
    comments: list[str] | None = None,
) -> None:
    """Write a binary little-endian PLY: double x/y/z, optional uchar red/green/blue, int extras."""
    path = Path(path)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if vertex_colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    for name in (extra_int_properties or {}):
        fields.append((name, "<i4"))
    rec = np.zeros(len(vertices), dtype=np.dtype(fields))
    rec["x"], rec["y"], rec["z"] = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    if vertex_colors is not None:
        c = _colors_to_uint8(vertex_colors, len(vertices))
        rec["red"], rec["green"], rec["blue"] = c[:, 0], c[:, 1], c[:, 2]
    for name, values in (extra_int_properties or {}).items():
        rec[name] = np.asarray(values, dtype=np.int32)
    lines = ["ply", "format binary_little_endian 1.0"]
    for comment in comments or []:
        if "\n" in comment or "\r" in comment:
            raise ValueError("PLY comments must be single lines")
        lines.append("comment " + comment)
    lines.append(f"element vertex {len(vertices)}")
    names = {"<f8": "double", "u1": "uchar", "<i4": "int"}
    for name, t in fields:
        lines.append(f"property {names[t]} {name}")
    lines.append(f"element face {len(faces)}")
    lines.append("property list uchar int vertex_indices")
    lines.append("end_header")
    frec = np.zeros(len(faces), dtype=np.dtype([("n", "u1"), ("i", "<i4", (3,))]))
    frec["n"] = 3
    frec["i"] = faces
    with open(path, "wb") as fh:
        fh.write(("\n".join(lines) + "\n").encode("ascii"))
        fh.write(rec.tobytes())
        fh.write(frec.tobytes())


def _colors_to_uint8(colors: np.ndarray, n: int) -> np.ndarray:
    c = np.asarray(colors)
    if c.shape != (n, 3):
        raise ValueError(f"vertex_colors must have shape ({n}, 3), got {c.shape}")
    if np.issubdtype(c.dtype, np.floating):
        c = np.clip(np.round(c * 255.0), 0, 255)
    return c.astype(np.uint8)


def _column(line: str, words: list[str]) -> int:
    """1-based column of the first word of an OBJ vertex line that is not a number."""
    for w in words[1:7]:
        try:
            float(w)
        except ValueError:
            return line.find(w) + 1
    return 1


def read_obj(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read vertices, faces (fan-triangulated) and optional per-vertex colours of an OBJ file."""
    path = Path(path)
    verts: list[list[float]] = []
    polys: list[list[int]] = []
    for lineno, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        words = line.split()
        if not words:
            continue
        if words[0] == "v":
            try:
                verts.append([float(w) for w in words[1:7]])
            except ValueError:  # line and column only: the file may not be the caller's
                raise MeshFormatError(f"{path}:{lineno}: bad vertex line (column {_column(line, words)})") from None
        elif words[0] == "f":
            idx = []
            for w in words[1:]:
                try:
                    i = int(w.split("/")[0])
                except ValueError:
                    raise MeshFormatError(f"{path}:{lineno}: bad face line (column {line.find(w) + 1})") from None
                if i == 0 or -i > len(verts):  # 0 is no index; negative ones count back from here
                    raise MeshFormatError(f"{path}:{lineno}: face refers to vertex {i}, the file has "
                                          f"{len(verts)} vertices so far")
                idx.append(i - 1 if i > 0 else len(verts) + i)
            polys.append(idx)
    if not verts:
        raise MeshFormatError(f"{path}: no vertices in OBJ file")
    top = max((max(poly) for poly in polys if poly), default=-1)
    if top >= len(verts):
        raise MeshFormatError(f"{path}: a face refers to vertex {top + 1}, the file has {len(verts)} vertices")
    widths = {len(v) for v in verts}
    if widths - {3, 6}:
        raise MeshFormatError(f"{path}: OBJ vertices need 3 (or 6 with colour) numbers")
    colors = None
    if widths == {6}:
        arr = np.asarray(verts, dtype=np.float64)
        colors = arr[:, 3:6]
        v = arr[:, :3]
    else:
        v = np.asarray([vv[:3] for vv in verts], dtype=np.float64)
    return v, _fan_triangulate(polys, path), colors


def write_obj(path: str | Path, vertices: np.ndarray, faces: np.ndarray,
              vertex_colors: np.ndarray | None = None) -> None:
    """Write an OBJ file with full float64 precision (repr round-trips exactly)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    out = ["# contact-tracing ct_mesh"]
    if vertex_colors is not None:
        c = _colors_to_uint8(vertex_colors, len(vertices)) / 255.0
        out += [f"v {x!r} {y!r} {z!r} {r:.6f} {g:.6f} {b:.6f}"
                for (x, y, z), (r, g, b) in zip(vertices.tolist(), c.tolist())]
    else:
        out += [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    out += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces, dtype=np.int64).tolist()]
    Path(path).write_text("\n".join(out) + "\n")


def read_stl(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a binary or ASCII STL; identical corner positions become one shared vertex."""
    path = Path(path)
    data = path.read_bytes()
    tris = None
    if len(data) >= 84:
        n = struct.unpack("<I", data[80:84])[0]
        if 84 + 50 * n == len(data):
            dt = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
            tris = np.frombuffer(data, dtype=dt, count=n, offset=84)["v"].astype(np.float64)
    if tris is None:
        text = data.decode("ascii", errors="replace")
        if not text.lstrip().startswith("solid"):
            raise MeshFormatError(f"{path}: neither binary STL (size mismatch) nor ASCII STL")
        nums = re.findall(r"vertex\s+(\S+)\s+(\S+)\s+(\S+)", text)
        if len(nums) % 3:
            raise MeshFormatError(f"{path}: ASCII STL vertex count is not a multiple of 3")
        try:
            tris = np.asarray(nums, dtype=np.float64).reshape(-1, 3, 3)
        except ValueError:  # its message quotes the text
            raise MeshFormatError(f"{path}: ASCII STL vertex with a non-number coordinate") from None
    corners = tris.reshape(-1, 3)
    # STL stores a triangle soup by design; sharing equal corners is parsing, not repair.
    uniq, inverse = np.unique(corners, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1, 3).astype(np.int64)


def write_stl(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a binary STL (float32 coordinates, as the format allows)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)
    rec = np.zeros(len(f), dtype=np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    rec["n"] = n
    rec["v"] = tri
    with open(path, "wb") as fh:
        fh.write(b"contact-tracing ct_mesh binary STL".ljust(80, b" "))
        fh.write(struct.pack("<I", len(f)))
        fh.write(rec.tobytes())
