"""`ct-reconstruct BAG MESH [--labels FILE] [--out DIR]`: a scan bag to a coloured mesh and keyframe, offline."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from ct_mesh.commands import run_command

from .patches import PatchOptions
from .pipeline import STAGE_START, ReconstructOptions, reconstruct, write_outputs
from .rig import load_rig_prior


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog="ct-reconstruct",
        description="Reconstruct a vertex-coloured CAD mesh and its contact patches (an annotated keyframe) "
                    "from a turntable scan bag (paper IV.B-C).")
    p.add_argument("bag", help="scan bag folder (rosbag2, written by the scanner)")
    p.add_argument("mesh", help="the scanned object's CAD mesh (PLY/OBJ/STL, metres)")
    p.add_argument("--labels", help="labels file: YAML label -> [x, y, z] (object frame, m) or vertex index")
    p.add_argument("--override", help="per-vertex override: a keyframe file (.npz/.ply) whose labels win")
    p.add_argument("--rig", help="rig parameter file (camera pose, object placement, turntable height); "
                                 "default: none (azimuth searched, disk fitted)")
    p.add_argument("--out", help="output folder (default: beside the bag)")
    p.add_argument("--name", help="output file stem (default: <trial>_<keyframe name>)")
    p.add_argument("--views", type=int, default=12, help="views to use, equal turntable increments (0: all)")
    p.add_argument("--time", type=float, default=0.0, help="keyframe time, seconds")
    p.add_argument("--color-method", choices=("projection", "rigid", "non_rigid"), default="projection",
                   help="visibility-weighted projection average (default) or Open3D Color Map Optimization "
                        "(rigid / non_rigid; refines camera poses, slower)")
    p.add_argument("--min-patch-area", type=float, default=PatchOptions.min_patch_area,
                   help="activated islands smaller than this are removed, m^2")
    p.add_argument("--no-report", action="store_true", help="skip the report image")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the reconstruction; exit status 0 on success, 2 on bad input."""
    args = build_parser().parse_args(argv)
    opts = ReconstructOptions(view_count=args.views, keyframe_time=args.time, labels_file=args.labels,
                              override_file=args.override)
    opts.color.method = args.color_method
    opts.patches.min_patch_area = args.min_patch_area
    out_dir = Path(args.out) if args.out else Path(args.bag).resolve().parent
    bars: dict[str, tqdm] = {}
    stages = list(STAGE_START)

    def progress(stage: str, fraction: float, detail: str) -> None:
        if args.quiet or stage == "done":
            return
        bar = bars.get(stage)
        if bar is None:
            for b in bars.values():
                b.update(100 - b.n)
                b.close()
            bars.clear()
            bar = bars[stage] = tqdm(total=100, desc=f"{stage:<11}", bar_format="{desc} {bar} {n_fmt}% {postfix}",
                                     leave=True, file=sys.stderr)
        a = STAGE_START[stage]
        b = STAGE_START[stages[stages.index(stage) + 1]]
        bar.update(max(0, int(round(100 * (fraction - a) / max(b - a, 1e-9))) - bar.n))
        bar.set_postfix_str(detail, refresh=True)

    def work():
        try:
            if args.rig:
                opts.rig = load_rig_prior(args.rig)
            result = reconstruct(args.bag, args.mesh, options=opts, progress=progress)
            for b in bars.values():
                b.update(100 - b.n)
                b.close()
            return result, write_outputs(result, out_dir, stem=args.name, report=not args.no_report)
        finally:
            for b in bars.values():
                b.close()

    done: list = []
    code = run_command("ct-reconstruct", lambda: done.append(work()))
    if code:
        return code
    result, paths = done[0]
    q = result.quality()
    print(f"views {q['view_indices']}  ICP fitness {min(q['icp_fitness']):.2f}..{max(q['icp_fitness']):.2f}  "
          f"RMSE <= {max(q['icp_rmse']) * 1000:.1f} mm")
    print(f"coloured {q['colored_vertex_fraction']:.1%} of vertices ({q['color_method']}), "
          f"activated {q['activated_fraction']:.1%}, {q['patch_count']} patches: {', '.join(q['patch_names'])}")
    print("labels file template (object frame, metres; rename the keys to hand parts):")
    for name, point in zip(q["patch_names"], q["patch_points"]):
        print(f"  {name}: [{point[0]}, {point[1]}, {point[2]}]")
    for warning in result.warnings:
        print(f"WARNING: {warning}")
    for note in result.notes:
        print(f"note: {note}")
    for k, v in paths.as_dict().items():
        if k in ("report", "patches_image") and args.no_report:
            continue
        print(f"{k:>13}: {v}")
    print(f"total {result.timings['total']:.1f} s (" +
          ", ".join(f"{k} {v:.1f}" for k, v in result.timings.items() if k != "total") + ")")
    return 0


if __name__ == "__main__":
    sys.exit(main())
