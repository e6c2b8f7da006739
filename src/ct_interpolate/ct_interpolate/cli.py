"""ct-interpolate: interpolate annotated keyframes on an object mesh and write the contact series.

    ct-interpolate MESH KEYFRAME KEYFRAME... --fps 10 --out DIR
        [--boundary-points N | --boundary-spacing M] [--create LABEL@T] [--delete LABEL@T]
        [--events FILE] [--path-method flip|dijkstra|euclidean] [--times T0,T1,...] [--no-frame-ply]
        [--overwrite]

Writes DIR/series.npz, DIR/series.json, DIR/frames/frame_NNNNN.ply, DIR/contact_sheet.png and
DIR/areas.png (formats: docs/interpolation.md). Bad input prints one line and exits with code 2.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
import time
from pathlib import Path

from ct_mesh.commands import run_command
from ct_mesh.keyframe import load_keyframe
from ct_mesh.mesh import load_mesh

from . import interpolation_boundary as ib
from .core import BOUNDARY_MOTIONS, InterpolationError, InterpolationOptions, PatchEvent, interpolate
from .export import JSON_NAME, export_series, plot_areas, render_contact_sheet
from .geodesics import PATH_METHODS
from .limits import Limits, check_budget, check_fields, check_times


class UsageError(ValueError):
    """A command-line value that cannot be used."""


def _event(kind: str):
    def parse(text: str) -> PatchEvent:
        label, sep, t = text.rpartition("@")
        try:
            if not sep or not label:
                raise ValueError
            return PatchEvent(label, kind, float(t))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected LABEL@SECONDS (e.g. palm@1.5), got {text!r}") from None
    return parse


def read_events(path: str | Path) -> list[PatchEvent]:
    """Events from a JSON list of {"label", "kind", "time"} objects (UsageError naming the file)."""
    try:
        data = json.loads(Path(path).read_text())
        return [PatchEvent(str(e["label"]), str(e["kind"]), float(e["time"])) for e in data]
    except OSError as e:
        raise UsageError(f"--events {path}: cannot read ({e.strerror})") from None
    except (ValueError, TypeError, KeyError) as e:
        raise UsageError(f"--events {path}: expected a JSON list of {{label, kind, time}} objects ({e})") from None


def build_parser() -> argparse.ArgumentParser:
    """The ct-interpolate argument parser."""
    p = argparse.ArgumentParser(
        prog="ct-interpolate",
        description="Interpolate contact patches between annotated keyframes along surface geodesics "
                    "and write the time series (NPZ + JSON + one PLY per frame), a contact sheet and an area plot.")
    p.add_argument("mesh", help="object mesh (PLY/OBJ/STL, metres)")
    p.add_argument("keyframes", nargs="+", metavar="KEYFRAME",
                   help="annotated keyframes (.npz or labelled .ply), in time order")
    p.add_argument("--out", required=True, help="output directory (created; an existing series is not overwritten)")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--boundary-points", type=int, metavar="N", help="interpolation boundary points per patch")
    g.add_argument("--boundary-spacing", type=float, metavar="M",
                   help="metres between interpolation boundary points (default: one point per "
                        f"{ib.DEFAULT_SPACING_EDGES:g} mean edge length(s), {ib.MIN_POINTS}..{ib.MAX_POINTS} points)")
    p.add_argument("--create", type=_event("create"), action="append", default=[], metavar="LABEL@T",
                   help="time (s) a patch absent from the earlier keyframe appears (default: interval midpoint)")
    p.add_argument("--delete", type=_event("delete"), action="append", default=[], metavar="LABEL@T",
                   help="time (s) a patch absent from the later keyframe vanishes (default: interval midpoint)")
    p.add_argument("--events", metavar="FILE",
                   help='JSON list of {"label", "kind": "create"|"delete", "time": seconds} (as written by the '
                        'synthetic example trial), added to --create/--delete')
    p.add_argument("--path-method", choices=PATH_METHODS, default="flip",
                   help="flip = edge-flip geodesics (default); dijkstra / euclidean are baselines")
    p.add_argument("--boundary-motion", choices=BOUNDARY_MOTIONS, default=InterpolationOptions().boundary_motion,
                   help="carried = the boundary rides on the patch centre's geodesic (default); paper = each "
                        "boundary point on its own geodesic (the paper's method)")
    p.add_argument("--times", metavar="T0,T1,...", help="override the keyframe times (seconds), one per keyframe")
    p.add_argument("--no-frame-ply", action="store_true", help="skip the per-frame PLY files")
    p.add_argument("--overwrite", action="store_true", help="replace an existing series in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--max-frames", type=int, default=Limits.max_frames, metavar="N",
                   help=f"refuse series of more frames (default {Limits.max_frames})")
    p.add_argument("--memory-budget-mb", type=int, default=Limits.memory_budget_bytes // 2**20, metavar="MB",
                   help="refuse series estimated to need more memory (default %(default)s MiB)")
    return p


def run(args: argparse.Namespace) -> dict[str, Path]:
    """Load, interpolate, export; returns what was written (raises on bad input)."""
    from tqdm import tqdm

    out = Path(args.out)
    if (out / JSON_NAME).exists() and not args.overwrite:
        raise UsageError(f"--out {out}: already holds a series ({JSON_NAME}); "
                         "choose another directory or pass --overwrite")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    limits = Limits(max_frames=args.max_frames, memory_budget_bytes=args.memory_budget_mb * 2**20)
    events = list(args.create) + list(args.delete)
    if args.events:
        events += read_events(args.events)
    # The same limits as the node's, checked before any work (ct_interpolate.limits).
    check_fields(args.fps, args.boundary_points or 0, args.boundary_spacing or 0.0, len(args.keyframes),
                 len(events), limits)
    times = None
    if args.times:
        try:
            times = [float(x) for x in args.times.split(",")]
        except ValueError:
            raise UsageError(f"--times {args.times!r}: expected comma-separated seconds") from None
        if len(times) != len(args.keyframes):
            raise UsageError(f"--times gives {len(times)} times for {len(args.keyframes)} keyframes")
        check_times(times, args.fps, limits, "--times")
    keyframes = [load_keyframe(k) for k in args.keyframes]
    if times is not None:
        keyframes = [dataclasses.replace(k, time=t) for k, t in zip(keyframes, times)]
    else:
        check_times([k.time for k in keyframes], args.fps, limits, "keyframe times (from the files)",
                    lambda i: f"keyframe {args.keyframes[i]}")
    mesh = load_mesh(args.mesh)
    frames = int(round((keyframes[-1].time - keyframes[0].time) * args.fps)) + 1
    check_budget(mesh.vertices, [k.labels for k in keyframes], [k.names for k in keyframes], frames,
                 args.boundary_points or 0, args.boundary_spacing or 0.0, limits)
    options = InterpolationOptions(frame_rate=args.fps, boundary_point_count=args.boundary_points,
                                   boundary_point_spacing=args.boundary_spacing, path_method=args.path_method,
                                   boundary_motion=args.boundary_motion,
                                   events=events)
    bar = tqdm(total=0, desc="geodesic paths", unit="patch", disable=args.quiet, file=sys.stderr)

    def step(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    t0 = time.perf_counter()
    try:
        interp = interpolate(mesh, keyframes, options, progress=step)
    except InterpolationError as e:
        # Name the keyframe file, not only its position on the command line.
        msg = re.sub(r"^keyframe (\d+) ", lambda m: f"keyframe {args.keyframes[int(m.group(1))]} ", str(e))
        raise InterpolationError(msg) from e
    finally:
        bar.close()
    precompute = time.perf_counter() - t0
    fbar = tqdm(total=interp.frame_count, desc="frames", unit="frame", disable=args.quiet, file=sys.stderr)

    def fstep(done: int, total: int) -> None:
        fbar.n = done
        fbar.refresh()

    written = export_series(interp, out, frame_ply=not args.no_frame_ply, progress=fstep)
    fbar.close()
    from ct_mesh.render import save_png

    sheet = out / "contact_sheet.png"
    save_png(render_contact_sheet(interp), sheet)
    written["contact_sheet"] = sheet
    written["areas"] = plot_areas(interp, out / "areas.png")
    print(f"interpolated {len(keyframes)} keyframes, {len(interp.labels)} patches "
          f"({', '.join(interp.labels)}), {interp.frame_count} frames at {interp.frame_rate:g} fps; "
          f"precompute {precompute:.2f} s")
    for e in interp.events:
        print(f"  {e.kind} {e.label} at t={e.time:g} s")
    for key, name in (("json", "metadata"), ("npz", "membership"), ("frames", "frame PLYs"),
                      ("contact_sheet", "contact sheet"), ("areas", "area plot")):
        if key in written:
            print(f"  {name:13s} {Path(written[key]).resolve()}")
    return written


def main(argv: list[str] | None = None) -> int:
    """Console entry point; returns the exit code (2 for bad input, with a one-line message)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_command("ct-interpolate", lambda: (run(args), 0)[1])


if __name__ == "__main__":
    sys.exit(main())
