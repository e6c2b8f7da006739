"""`ct-bench-mesh`: generated-object statistics and timings of validation, graph queries and 1280x720 rendering."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from functools import partial

import numpy as np

from ct_mesh.graph import dijkstra_path, flood_fill, shortest_vertex_path, vertex_adjacency
from ct_mesh.mesh import ObjectMesh, validate_mesh
from ct_mesh.objects import DEFAULT_EDGE_LENGTH, OBJECT_NAMES, cylinder, make_object
from ct_mesh.render import PinholeCamera, RaycastResult, look_at, raycast, shade


def _timed(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """(min, median) wall time in ms of `repeat` calls."""
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
    return min(ts), float(np.median(ts))


def _pair_queries(query: Callable[[ObjectMesh, int, int], np.ndarray], mesh: ObjectMesh,
                  pairs: Sequence[Sequence[int]]) -> Callable[[], np.ndarray]:
    """A call that runs query on the next (a, b) pair each time (the pairs twice over, for the warm-up)."""
    it = iter(list(pairs) * 2)

    def call() -> np.ndarray:
        a, b = next(it)
        return query(mesh, a, b)

    return call


def _validate_copy(mesh: ObjectMesh) -> None:
    """Build an ObjectMesh from the arrays and validate it (what loading a mesh costs)."""
    validate_mesh(ObjectMesh(mesh.vertices, mesh.faces))


def _min_angles(mesh: ObjectMesh) -> np.ndarray:
    t = mesh.vertices[mesh.faces]
    out = []
    for i in range(3):
        a, b = t[:, (i + 1) % 3] - t[:, i], t[:, (i + 2) % 3] - t[:, i]
        c = np.sum(a * b, 1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        out.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    return np.min(out, axis=0)


def objects_table(edge: float, repeat: int) -> None:
    """Print per-object counts, edge statistics, triangle quality and generate/validate times."""
    print(f"\nGenerated objects at edge_length {edge * 1000:.2f} mm")
    print(f"{'object':<11}{'V':>7}{'F':>7}{'size mm':>18}{'edge mean':>10}{'p1-p99 mm':>12}"
          f"{'min angle':>10}{'gen ms':>8}{'valid ms':>9}")
    for name in OBJECT_NAMES:
        gen, _ = _timed(partial(make_object, name, edge), repeat)
        m = make_object(name, edge)
        val, _ = _timed(partial(_validate_copy, m), repeat)
        ext = (m.bounds[1] - m.bounds[0]) * 1000
        el = m.edge_lengths * 1000
        print(f"{name:<11}{m.vertex_count:>7}{m.face_count:>7}{'x'.join(f'{e:.0f}' for e in ext):>18}"
              f"{m.mean_edge_length * 1000:>10.2f}{np.percentile(el, 1):>6.2f}-{np.percentile(el, 99):<5.2f}"
              f"{_min_angles(m).min():>10.1f}{gen:>8.1f}{val:>9.1f}")


def graph_table(edge: float, repeat: int) -> None:
    """Print BFS / Dijkstra / flood fill timings on the box."""
    m = make_object("box", edge)
    vertex_adjacency(m)
    rng = np.random.default_rng(0)
    pairs = rng.integers(0, m.vertex_count, (repeat, 2))
    z = m.vertices[:, 2]
    # Partners about 4 mm away along the surface: step along a tangent, snap to the nearest vertex.
    n = m.vertex_normals[pairs[:, 0]]
    tangent = np.cross(n, [0.3, 0.5, 0.8])
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    ends = m.closest_vertices(m.vertices[pairs[:, 0]] + 0.004 * tangent)
    near = [(int(a), int(b)) for a, b in zip(pairs[:, 0], ends)]
    band = np.abs(z) < edge
    print(f"\nSurface graph on the box ({m.vertex_count} vertices), ms per query (min / median)")
    rows = [
        ("BFS path, random pairs", _pair_queries(shortest_vertex_path, m, pairs.tolist())),
        ("BFS path, ~4 mm apart", _pair_queries(shortest_vertex_path, m, near)),
        ("Dijkstra path, random pairs", _pair_queries(dijkstra_path, m, pairs.tolist())),
        ("flood fill half the box", lambda: flood_fill(m, int(np.argmin(z)), band)),
    ]
    for label, fn in rows:
        lo, med = _timed(fn, repeat)
        print(f"  {label:<30}{lo:>8.2f} / {med:<8.2f}")


def render_table(edge: float, repeat: int) -> None:
    """Print raycast / shade timings for 1280x720 D415-like frames of the box alone and on a table."""
    m = make_object("box", edge)
    table = cylinder(0.4, 0.02, 0.05)  # a big disk standing in for turntable + table top
    place = np.eye(4)
    place[2, 3] = -0.05 - 0.01
    cam = PinholeCamera(1280, 720, 915.0, 915.0, 640.0, 360.0,
                        look_at([0.35, 0.0, 0.25], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]))
    print("\nRendering 1280x720 (fx=fy=915), ms per frame (min / median)")
    for label, meshes, poses in [("box alone", [m], None), ("box + table disk", [m, table], [None, place])]:
        raycast(meshes, cam, poses)  # warm-up: Open3D import, BVH build
        angle = iter(np.linspace(0, 2 * np.pi, 4 * repeat))

        # This view's loop variables are bound as defaults (ruff B023), though the call runs in this iteration.
        def turning(angle: Iterator[float] = angle, meshes: list[ObjectMesh] = meshes) -> RaycastResult:
            a = next(angle)
            r = np.eye(4)
            r[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
            return raycast(meshes, cam, [r] + ([place] if len(meshes) > 1 else []))

        res = raycast(meshes, cam, poses)
        fixed = _timed(partial(raycast, meshes, cam, poses), repeat)
        moving = _timed(turning, repeat)
        sh = _timed(partial(shade, res, [None] * len(meshes)), repeat)
        print(f"  {label:<18} hit {res.hit.mean() * 100:5.1f}% | raycast same pose {fixed[0]:6.1f} / {fixed[1]:<6.1f}"
              f"| raycast new object pose {moving[0]:6.1f} / {moving[1]:<6.1f}| shade {sh[0]:6.1f} / {sh[1]:<6.1f}")


def main(argv: list[str] | None = None) -> int:
    """Print the ct_mesh benchmark tables."""
    ap = argparse.ArgumentParser(prog="ct-bench-mesh", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="coarse meshes and few repeats")
    ap.add_argument("--edge-length", type=float, default=None, help="metres (default 1.5 mm, quick 4 mm)")
    a = ap.parse_args(argv)
    edge = a.edge_length or (0.004 if a.quick else DEFAULT_EDGE_LENGTH)
    repeat = 3 if a.quick else 10
    objects_table(edge, repeat)
    graph_table(edge, repeat)
    render_table(edge, repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
