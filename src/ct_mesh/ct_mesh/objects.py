"""Generated example objects like the paper's YCB-inspired ones (box, lemon, flashlight) plus test shapes.

Every mesh is closed, manifold, one component, oriented outward, in metres, centred on its
bounding box with the long axis along +z, and has near-uniform triangles whose mean edge
length is close to `edge_length`.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from .commands import run_command
from .mesh import ObjectMesh, save_mesh, validate_mesh

DEFAULT_EDGE_LENGTH = 0.0015  # metres
# Bump when any generator changes output, so cached example files are regenerated.
GENERATOR_VERSION = 2
EXAMPLE_NAMES = ("box", "lemon", "flashlight")
OBJECT_NAMES = EXAMPLE_NAMES + ("sphere", "ellipsoid", "cylinder")

Curve = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # t in [0,1] -> (r, z)


# ---------------------------------------------------------------- surfaces of revolution


def _line(p0: Sequence[float], p1: Sequence[float]) -> Curve:
    def f(t):
        return p0[0] + (p1[0] - p0[0]) * t, p0[1] + (p1[1] - p0[1]) * t
    return f


def _resample(curve: Curve, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points along a profile curve at (nearly) equal arc-length spacing, both end points included."""
    t = np.linspace(0.0, 1.0, 2001)
    r, z = curve(t)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(r), np.diff(z)))])
    n = max(1, int(round(cum[-1] / spacing)))
    tk = np.interp(np.linspace(0.0, cum[-1], n + 1), cum, t)
    tk[0], tk[-1] = 0.0, 1.0
    return curve(tk)


def _ring_strip(a_idx: np.ndarray, a_ang: np.ndarray, b_idx: np.ndarray,
                b_ang: np.ndarray) -> list[tuple[int, int, int]]:
    """Triangles joining ring A (earlier on the profile) to ring B, oriented outward."""
    n, m = len(a_idx), len(b_idx)
    if n == 1:
        return [(a_idx[0], b_idx[(j + 1) % m], b_idx[j]) for j in range(m)]
    if m == 1:
        return [(a_idx[i], a_idx[(i + 1) % n], b_idx[0]) for i in range(n)]
    two_pi = 2 * math.pi
    j0 = int(np.argmin(np.abs((b_ang - a_ang[0] + math.pi) % two_pi - math.pi)))
    b_idx = np.roll(b_idx, -j0)
    b_rot = np.roll(b_ang, -j0)
    b0 = a_ang[0] + ((b_rot[0] - a_ang[0] + math.pi) % two_pi - math.pi)
    b_ext = np.append(b0 + (b_rot - b_rot[0]) % two_pi, b0 + two_pi)
    a_ext = np.append(a_ang[0] + (a_ang - a_ang[0]) % two_pi, a_ang[0] + two_pi)
    tris = []
    i = j = 0
    while i < n or j < m:
        if j == m or (i < n and a_ext[i + 1] <= b_ext[j + 1]):
            tris.append((a_idx[i], a_idx[(i + 1) % n], b_idx[j % m]))
            i += 1
        else:
            tris.append((a_idx[i % n], b_idx[(j + 1) % m], b_idx[j]))
            j += 1
    return tris


def surface_of_revolution(pieces: Sequence[Curve], edge_length: float,
                          xy_scale: tuple[float, float] = (1.0, 1.0)) -> ObjectMesh:
    """Closed mesh revolving a profile (r, z) about z; the profile runs from a pole (r=0) to a pole.

    Pieces are joined end to start and their joints are kept as vertex rings (sharp edges stay
    sharp). Rings are spaced edge*sqrt(3)/2 apart and alternately staggered, giving near-
    equilateral triangles. `xy_scale` stretches x and y afterwards (for ellipsoids).
    """
    spacing = edge_length * math.sqrt(3.0) / 2.0
    rs, zs = [], []
    for k, piece in enumerate(pieces):
        r, z = _resample(piece, spacing)
        start = 0 if k == 0 else 1
        rs.append(r[start:])
        zs.append(z[start:])
    r = np.concatenate(rs)
    z = np.concatenate(zs)
    if abs(r[0]) > 1e-12 or abs(r[-1]) > 1e-12:
        raise ValueError("profile must start and end on the axis (r = 0)")
    r[0] = r[-1] = 0.0
    mean_scale = 0.5 * (xy_scale[0] + xy_scale[1])
    verts, rings = [], []
    count = 0
    for k, (rk, zk) in enumerate(zip(r, z)):
        if rk <= 1e-12:
            ang = np.zeros(1)
        else:
            mk = max(3, int(round(2 * math.pi * rk * mean_scale / edge_length)))
            ang = 2 * math.pi * (np.arange(mk) + 0.5 * (k % 2)) / mk
        rr = rk * np.ones_like(ang)
        verts.append(np.stack([rr * np.cos(ang) * xy_scale[0], rr * np.sin(ang) * xy_scale[1],
                               np.full_like(ang, zk)], axis=1))
        rings.append((np.arange(count, count + len(ang)), ang))
        count += len(ang)
    faces = []
    for (ia, aa), (ib, ab) in zip(rings[:-1], rings[1:]):
        faces += _ring_strip(ia, aa, ib, ab)
    v = np.concatenate(verts)
    v[:, 2] -= 0.5 * (v[:, 2].min() + v[:, 2].max())
    return ObjectMesh(v, np.asarray(faces, dtype=np.int64))


# ---------------------------------------------------------------- shapes


def sphere(radius: float = 0.03, edge_length: float = DEFAULT_EDGE_LENGTH) -> ObjectMesh:
    """Sphere of `radius` metres centred at the origin."""
    def f(t):
        a = math.pi * t
        return radius * np.sin(a), -radius * np.cos(a)
    return surface_of_revolution([f], edge_length)


def ellipsoid(radii: tuple[float, float, float] = (0.03, 0.02, 0.04),
              edge_length: float = DEFAULT_EDGE_LENGTH) -> ObjectMesh:
    """Ellipsoid with semi-axes (a, b, c) metres along x, y, z, centred at the origin."""
    a, b, c = (float(x) for x in radii)
    base = max(a, b)

    def f(t):
        s = math.pi * t
        return base * np.sin(s), -c * np.cos(s)
    return surface_of_revolution([f], edge_length, (a / base, b / base))


def cylinder(radius: float = 0.02, height: float = 0.08,
             edge_length: float = DEFAULT_EDGE_LENGTH) -> ObjectMesh:
    """Closed cylinder (flat caps, sharp rims) along z, centred at the origin."""
    h = height / 2
    pts = [(0.0, -h), (radius, -h), (radius, h), (0.0, h)]
    return surface_of_revolution([_line(p, q) for p, q in zip(pts[:-1], pts[1:])], edge_length)


def lemon(edge_length: float = DEFAULT_EDGE_LENGTH, radius: float = 0.0275,
          half_length: float = 0.035, tip_length: float = 0.008) -> ObjectMesh:
    """Lemon: an ellipsoid of revolution (about 55 x 55 x 70 mm) with a pointed bump at each end."""
    c = half_length - tip_length

    def f(t):
        s = math.pi * t
        cs = np.cos(s)
        # |cos|^16 only matters near the poles: it pulls out a narrow nipple (about 7 mm wide
        # 4 mm below the tip, against 13 mm for a plain ellipsoid) without touching the body.
        return radius * np.sin(s), -(c * cs + tip_length * np.sign(cs) * np.abs(cs) ** 16)
    return surface_of_revolution([f], edge_length)


def flashlight(edge_length: float = DEFAULT_EDGE_LENGTH, body_radius: float = 0.015,
               head_radius: float = 0.02, length: float = 0.15, head_length: float = 0.032,
               flare_length: float = 0.008) -> ObjectMesh:
    """Flashlight: cylinder body (30 mm dia) with a conical flare to a wider head (40 mm), closed caps."""
    z1 = length - head_length - flare_length
    z2 = length - head_length
    pts = [(0.0, 0.0), (body_radius, 0.0), (body_radius, z1), (head_radius, z2),
           (head_radius, length), (0.0, length)]
    return surface_of_revolution([_line(p, q) for p, q in zip(pts[:-1], pts[1:])], edge_length)


def box(size: tuple[float, float, float] = (0.06, 0.04, 0.10),
        edge_length: float = DEFAULT_EDGE_LENGTH) -> ObjectMesh:
    """Box with sharp edges (x, y, z sizes in metres) gridded into right triangles sharing edge vertices."""
    extent = np.asarray(size, dtype=np.float64)
    # A grid of right triangles with legs s has mean edge s * (2 + sqrt 2) / 3.
    s = edge_length * 3.0 / (2.0 + math.sqrt(2.0))
    n = np.maximum(1, np.round(extent / s)).astype(np.int64)
    lattice: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    offset = 0
    for d in range(3):
        for side in (0, 1):
            u, w = [(1, 2), (2, 0), (0, 1)][d]
            if side == 0:
                u, w = w, u  # e_u x e_w must point outward
            iu, iw = np.meshgrid(np.arange(n[u] + 1), np.arange(n[w] + 1), indexing="ij")
            pts = np.zeros((iu.size, 3), dtype=np.int64)
            pts[:, u], pts[:, w] = iu.ravel(), iw.ravel()
            pts[:, d] = side * n[d]
            lattice.append(pts)

            def vid(a: np.ndarray, b: np.ndarray, nw: int = int(n[w]) + 1, base: int = offset) -> np.ndarray:
                return base + a * nw + b
            grid_a, grid_b = np.meshgrid(np.arange(n[u]), np.arange(n[w]), indexing="ij")
            a, b = grid_a.ravel(), grid_b.ravel()
            p00, p10, p11, p01 = vid(a, b), vid(a + 1, b), vid(a + 1, b + 1), vid(a, b + 1)
            alt = (a + b) % 2 == 1  # alternate diagonals so no direction is preferred
            t1 = np.where(alt[:, None], np.stack([p00, p10, p01], 1), np.stack([p00, p10, p11], 1))
            t2 = np.where(alt[:, None], np.stack([p10, p11, p01], 1), np.stack([p00, p11, p01], 1))
            faces += [t1, t2]
            offset += len(pts)
    uniq, inv = np.unique(np.concatenate(lattice), axis=0, return_inverse=True)  # share vertices along box edges
    verts = uniq / n * extent - extent / 2
    return ObjectMesh(verts, inv.reshape(-1)[np.concatenate(faces)])


_MAKERS: dict[str, Callable[[float], ObjectMesh]] = {
    "box": lambda e: box(edge_length=e),
    "lemon": lambda e: lemon(edge_length=e),
    "flashlight": lambda e: flashlight(edge_length=e),
    "sphere": lambda e: sphere(edge_length=e),
    "ellipsoid": lambda e: ellipsoid(edge_length=e),
    "cylinder": lambda e: cylinder(edge_length=e),
}


def make_object(name: str, edge_length: float = DEFAULT_EDGE_LENGTH) -> ObjectMesh:
    """Generate a named object (see OBJECT_NAMES) with mean edge length about `edge_length` metres."""
    if name not in _MAKERS:
        raise ValueError(f"unknown object {name!r}; choose one of {', '.join(OBJECT_NAMES)}")
    if not (0.0002 <= edge_length <= 0.02):
        raise ValueError(f"edge_length must be metres in [0.0002, 0.02], got {edge_length}")
    return _MAKERS[name](float(edge_length))


def cache_dir() -> Path:
    """$CT_CACHE_DIR, else ~/.cache/contact-tracing (created if missing)."""
    d = Path(os.environ.get("CT_CACHE_DIR") or Path.home() / ".cache" / "contact-tracing")
    d.mkdir(parents=True, exist_ok=True)
    return d


def example_mesh_path(name: str, edge_length: float = DEFAULT_EDGE_LENGTH) -> Path:
    """Path of the cached PLY of make_object(name, edge_length), generating it on first use."""
    um = int(round(edge_length * 1e6))
    path = cache_dir() / f"{name}_e{um}um_g{GENERATOR_VERSION}.ply"
    if not path.exists():
        mesh = make_object(name, edge_length)
        # Write to a temporary name then rename, so concurrent processes never see half a file.
        fd, tmp = tempfile.mkstemp(suffix=".ply", dir=path.parent)
        os.close(fd)
        try:
            save_mesh(mesh, tmp)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return path


def main(argv: list[str] | None = None) -> int:
    """ct-make-objects OUTDIR: write every generated object as OUTDIR/<name>.ply."""
    ap = argparse.ArgumentParser(prog="ct-make-objects", description=main.__doc__)
    ap.add_argument("outdir", type=Path)
    ap.add_argument("--edge-length", type=float, default=DEFAULT_EDGE_LENGTH,
                    help=f"target mean edge length in metres (default {DEFAULT_EDGE_LENGTH})")
    ap.add_argument("--names", nargs="+", default=list(OBJECT_NAMES), choices=OBJECT_NAMES)
    ap.add_argument("--overwrite", action="store_true", help="replace existing files")
    a = ap.parse_args(argv)
    return run_command("ct-make-objects", lambda: _make_objects(a))


def _make_objects(a: argparse.Namespace) -> int:
    a.outdir.mkdir(parents=True, exist_ok=True)
    status = 0
    for name in a.names:
        out = a.outdir / f"{name}.ply"
        if out.exists() and not a.overwrite:
            print(f"{out}: exists, skipped (pass --overwrite to replace)")
            continue
        mesh = make_object(name, a.edge_length)
        problems = validate_mesh(mesh)
        save_mesh(mesh, out)
        ext = (mesh.bounds[1] - mesh.bounds[0]) * 1000
        print(f"{out}: {mesh.vertex_count} vertices, {mesh.face_count} faces, "
              f"{ext[0]:.1f} x {ext[1]:.1f} x {ext[2]:.1f} mm, mean edge {mesh.mean_edge_length * 1000:.2f} mm"
              + ("" if not problems else " PROBLEMS: " + "; ".join(problems)))
        status |= bool(problems)
    return status


if __name__ == "__main__":
    sys.exit(main())
