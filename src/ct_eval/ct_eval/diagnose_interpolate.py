"""Why interpolation loses accuracy on curved surfaces: per patch-frame diagnostics against truth.

`python -m ct_eval.diagnose_interpolate CACHE [--meshes a,b] [--scenarios sliding_disks,...]` runs
the real-mesh scenarios (ct_eval.real_meshes; `--primitives` for the bundled objects instead) with
the paper's motion and the carried one and, for every in-between (frame, patch), compares the
interpolated patch with the true one:
- area ratio (predicted / true area): collapse (< 0.5) or swelling (> 1.5);
- IB spread ratio: mean distance of IB(t) points from their mean, over the same figure for the
  true patch's boundary vertices: below 1 the IB points bunch together;
- centroid error (mm) and root error (PR(t) to the true centre, mm): is the patch in the right
  place but the wrong shape?
- centre path error: the track's centre PR(t) against the truth pad's centre point (mm);
- walk loss: IoU of the flood fill from IB(t) against IoU of the true boundary vertices nearest the
  IB(t) points filled the same way (what the boundary walk + flood fill lose on their own).
Prints one table per motion: medians, and how many patch-frames fall in each failure class.
`--render DIR` also writes, per motion, a close-up PNG of the worst patch-frames (`render_case`):
truth green, interpolated red, both yellow, the truth's centre path blue, the carried centre's
path magenta.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ct_interpolate.core import InterpolationOptions, interpolate, reconstruct_patch
from ct_mesh.mesh import ObjectMesh
from ct_mesh.pads import _pad_state, _point_along

from . import bench_interpolate as bench
from . import metrics, synthetic


def _spread(points: np.ndarray) -> float:
    return float(np.linalg.norm(points - points.mean(axis=0), axis=1).mean()) if len(points) else 0.0


def diagnose(scenario: synthetic.Scenario, motion: str) -> list[dict]:
    """One record per in-between (frame, patch) of `scenario` interpolated with `motion`."""
    mesh = scenario.mesh
    x = mesh.vertices
    result = interpolate(mesh, scenario.keyframes(), InterpolationOptions(
        frame_rate=scenario.frame_rate, boundary_motion=motion, events=scenario.patch_events()))
    out = []
    for tr in result.tracks:
        for c in range(1, tr.ib.shape[1] - 1):
            i = tr.first_frame + c
            t = float(result.times[i])
            if any(abs(t - k) < 1e-9 for k in scenario.keyframe_times):
                continue
            truth = scenario.truth_membership(t).get(tr.label)
            patch = result.frame(i).patch(tr.label)
            if truth is None or patch is None or patch.root_only:
                continue
            pred = np.zeros(len(x), dtype=bool)
            pred[patch.vertices] = True
            edge = metrics.boundary_mask(mesh, truth)
            true_pb = np.flatnonzero(edge)
            ib = tr.ib[:, c]
            centre = metrics.area_centroid(mesh, truth)
            # The same walk + fill from IB points placed on the true boundary (nearest true PB vertex
            # of each IB(t) point, in IB order): what reconstruction alone loses.
            if len(true_pb):
                nearest = true_pb[np.argmin(np.linalg.norm(x[true_pb][None] - x[ib][:, None], axis=2), axis=1)]
                ideal, _ = reconstruct_patch(mesh, nearest, int(mesh.kdtree.query(centre)[1]),
                                             float(mesh.vertex_areas[truth].sum()))
                ideal_mask = np.zeros(len(x), dtype=bool)
                ideal_mask[ideal] = True
                walk_iou = metrics.area_iou(mesh, ideal_mask, truth)
            else:
                walk_iou = float("nan")
            true_area = float(mesh.vertex_areas[truth].sum())
            pad = next(p for p in scenario.pads if p.label == tr.label)
            state = _pad_state(scenario.fields, pad, t)
            # The truth's pad centre (on its geodesic between waypoints) against the track's centre.
            path_mm = (float(np.linalg.norm(x[tr.root[c]] - scenario.fields.surface_point(state.point)[2]) * 1e3)
                       if state is not None else float("nan"))
            out.append({
                "scenario": scenario.name, "label": tr.label, "kind": tr.kind, "frame": i,
                "iou": metrics.area_iou(mesh, pred, truth),
                "area_ratio": patch.area / true_area if true_area > 0 else float("nan"),
                "spread_ratio": _spread(x[ib]) / max(_spread(x[true_pb]), 1e-12),
                "centroid_mm": float(np.linalg.norm(patch.centroid - centre) * 1e3),
                "root_mm": float(np.linalg.norm(x[patch.root_vertex] - centre) * 1e3),
                "walk_iou": walk_iou,
                "centre_path_mm": path_mm,
                "twist_deg": tr.twist_deg,
            })
    return out


def _near_polyline(mesh: ObjectMesh, line: np.ndarray, tol: float) -> np.ndarray:
    """(V,) bool: vertices within `tol` metres of a polyline (sampled at a fifth of `tol`)."""
    n = max(2, int(np.ceil(float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum()) / (0.2 * tol))))
    pts = np.array([_point_along(line, f) for f in np.linspace(0.0, 1.0, n)])
    out = np.zeros(len(mesh.vertices), dtype=bool)
    for hit in mesh.kdtree.query_ball_point(pts, tol):
        out[hit] = True
    return out


def render_case(scenario: synthetic.Scenario, motion: str, label: str, frame: int, size: int = 260) -> np.ndarray:
    """(H, W, 3) uint8 close-up of one interpolated patch-frame against its truth, two views.

    Colours: truth only green, interpolated only red, both yellow; the truth's centre path (the
    pad's geodesic between its waypoints) blue; the interpolation's centre path magenta.
    """
    from ct_mesh.render import PinholeCamera, contact_sheet, look_at, render

    mesh = scenario.mesh
    x = mesh.vertices
    result = interpolate(mesh, scenario.keyframes(), InterpolationOptions(
        frame_rate=scenario.frame_rate, boundary_motion=motion, events=scenario.patch_events()))
    t = float(result.times[frame])
    truth = scenario.truth_membership(t).get(label, np.zeros(len(x), dtype=bool))
    pred = np.zeros(len(x), dtype=bool)
    patch = result.frame(frame).patch(label)
    if patch is not None:
        pred[patch.vertices] = True
    colours = np.full((len(x), 3), 0.75)
    colours[truth & ~pred] = (0.2, 0.7, 0.2)
    colours[pred & ~truth] = (0.85, 0.2, 0.2)
    colours[pred & truth] = (0.95, 0.85, 0.2)
    pad = next(p for p in scenario.pads if p.label == label)
    tol = 0.45 * float(mesh.mean_edge_length)
    for a, b in zip(pad.waypoints, pad.waypoints[1:]):
        colours[_near_polyline(mesh, scenario.fields.geodesic_path(a.vertex, b.vertex), tol)] = (0.15, 0.3, 0.9)
    track = next(tr for tr in result.tracks
                 if tr.label == label and tr.first_frame <= frame <= tr.first_frame + tr.ib.shape[1] - 1)
    colours[_near_polyline(mesh, x[track.root], tol)] = (0.8, 0.2, 0.8)
    focus = truth | pred
    centre = x[focus].mean(axis=0) if focus.any() else x.mean(axis=0)
    normal = (mesh.vertex_normals[focus] * mesh.vertex_areas[focus, None]).sum(axis=0)
    normal = normal / max(float(np.linalg.norm(normal)), 1e-12)
    reach = max(float(np.linalg.norm(x[focus] - centre, axis=1).max(initial=0.01)), 0.01)
    # Two views: along the patch's mean normal and 50 deg off it, far enough to frame 2.2x its reach.
    up = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    up /= np.linalg.norm(up)
    images, captions = [], []
    for tilt in (0.0, 0.9):
        d = np.cos(tilt) * normal + np.sin(tilt) * np.cross(up, normal)
        f = 0.5 * size / np.tan(0.35)
        cam = PinholeCamera(size, size, f, f, (size - 1) / 2, (size - 1) / 2,
                            look_at(centre + d * 1.4 * reach / np.tan(0.35), centre, up.tolist()))
        images.append(render(mesh, cam, [colours], smooth=True))
        captions.append(f"{scenario.name} {label} #{frame} {motion}" if tilt == 0 else "tilted 50 deg")
    return contact_sheet(images, cols=2, labels=captions)


def summary(records: list[dict]) -> list[str]:
    """Median figures and failure-class counts of a list of records."""
    if not records:
        return ["-"] * 10
    a = {k: np.array([r[k] for r in records], dtype=float) for k in
         ("iou", "area_ratio", "spread_ratio", "centroid_mm", "root_mm", "walk_iou", "centre_path_mm")}
    bad = a["iou"] < 0.6
    return [str(len(records)), f"{np.nanmedian(a['iou']):.3f}", f"{np.nanmedian(a['walk_iou']):.3f}",
            f"{np.nanmedian(a['area_ratio']):.2f}", f"{int((a['area_ratio'] < 0.5).sum())}",
            f"{int((a['area_ratio'] > 1.5).sum())}", f"{np.nanmedian(a['spread_ratio']):.2f}",
            f"{np.nanmedian(a['centroid_mm']):.2f}/{np.nanmedian(a['root_mm']):.2f}",
            f"{np.nanmedian(a['centre_path_mm']):.2f}/{np.nanmax(a['centre_path_mm']):.1f}",
            f"{int(bad.sum())} (ctr {np.nanmedian(a['centroid_mm'][bad]) if bad.any() else float('nan'):.1f} mm)"]


HEADER = ["scenario kind", "patch-frames", "IoU med", "walk+fill IoU med", "area ratio med", "< 0.5x",
          "> 1.5x", "IB spread ratio med", "centroid/root mm med",
          "centre path mm med/max", "IoU < 0.6 (their ctr err)"]


def _worst_per_patch(records: list[dict], n: int) -> list[dict]:
    """The `n` lowest-IoU records, at most one per (scenario, patch)."""
    out: list[dict] = []
    seen: set[tuple[str, str]] = set()
    for r in sorted(records, key=lambda r: r["iou"]):
        if (r["scenario"], r["label"]) not in seen and len(out) < n:
            seen.add((r["scenario"], r["label"]))
            out.append(r)
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the diagnostic tables (paper and carried motion) for the chosen scenarios."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("cache", type=Path, nargs="?", help="real-mesh cache (ct_eval.real_meshes)")
    parser.add_argument("--meshes", help="comma-separated real mesh names (default: all in the cache)")
    parser.add_argument("--scenarios", default="sliding_disks,ellipses,multi_keyframe,fast_slide",
                        help="comma-separated scenario builders (default: %(default)s)")
    parser.add_argument("--primitives", action="store_true", help="the bundled scenarios instead")
    parser.add_argument("--render", type=Path, help="write close-ups of each motion's worst patch-frames here")
    parser.add_argument("--worst", type=int, default=3, help="how many worst patch-frames to render (default 3)")
    parser.add_argument("--case", action="append", default=[], metavar="SCENARIO:LABEL:FRAME",
                        help="with --render: render only this patch-frame (carried motion), e.g. "
                             "sliding_disks/armadillo:thumb:14; repeatable; no tables")
    args = parser.parse_args(argv)
    kinds = [k.strip() for k in args.scenarios.split(",") if k.strip()]
    scenarios: list[synthetic.Scenario] = []
    if args.primitives:
        scenarios = [synthetic.make_scenario(n) for n in synthetic.scenario_names() if n.split("/")[0] in kinds]
    else:
        if args.cache is None:
            parser.error("give the real-mesh CACHE folder, or --primitives")
        from . import real_meshes

        only = {m.strip() for m in (args.meshes or "").split(",") if m.strip()}
        builders = {b.__name__: b for b in bench.REAL_SCENARIOS}
        unknown = [k for k in kinds if k not in builders]
        if unknown:
            parser.error(f"unknown scenario builder(s) {unknown}; known: {', '.join(builders)}")
        for m in real_meshes.load_real_meshes(args.cache):
            if only and m.name not in only:
                continue
            mesh = m.load()
            for k in kinds:
                try:
                    scenarios.append(builders[k](mesh, f"{k}/{m.name}"))
                except Exception as exc:  # noqa: BLE001  (a truth the mesh cannot pose)
                    print(f"skipped {k}/{m.name}: {exc}", file=sys.stderr)
    if args.case:
        if args.render is None:
            parser.error("--case needs --render DIR")
        args.render.mkdir(parents=True, exist_ok=True)
        by_name = {sc.name: sc for sc in scenarios}
        for case in args.case:
            try:
                name, label, frame = case.rsplit(":", 2)
                scenario = by_name[name]
                index = int(frame)
            except (ValueError, KeyError):
                parser.error(f"--case {case!r}: expected SCENARIO:LABEL:FRAME with a scenario of "
                             f"{', '.join(by_name) or '(none chosen)'}")
            path = args.render / f"carried_{name.replace('/', '_')}_{label}_{index}.png"
            from ct_mesh.render import save_png

            save_png(render_case(scenario, "carried", label, index, size=200), path)
            print(path)
        return 0
    for motion in ("paper", "carried"):
        records: list[dict] = []
        for sc in scenarios:
            print(f"[diagnose] {motion} {sc.name} ...", file=sys.stderr, flush=True)
            try:
                records += diagnose(sc, motion)
            except Exception as exc:  # noqa: BLE001  (truth sampling may fail on a mesh: say so)
                print(f"failed {motion} {sc.name}: {type(exc).__name__}: {exc}", file=sys.stderr)
        body = [[k] + summary([r for r in records if r["scenario"].split("/")[0] == k]) for k in kinds]
        body.append(["all"] + summary(records))
        print(f"\nmotion = {motion}")
        print(bench._table(HEADER, body))
        if args.render is not None:
            args.render.mkdir(parents=True, exist_ok=True)
            by_name = {sc.name: sc for sc in scenarios}
            for r in _worst_per_patch(records, args.worst):
                path = args.render / f"{motion}_{r['scenario'].replace('/', '_')}_{r['label']}_{r['frame']}.png"
                from ct_mesh.render import save_png

                save_png(render_case(by_name[r["scenario"]], motion, r["label"], r["frame"]), path)
                print(f"{path}: IoU {r['iou']:.3f}, centroid {r['centroid_mm']:.1f} mm, root {r['root_mm']:.1f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
