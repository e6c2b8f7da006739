"""`ct-bench-reconstruct`: reconstruction accuracy and speed against the simulated rig's truth.

For each case (clean; depth/colour noise; colour fade; both) it renders a 12-view scan bag of the
box with an initial-grasp set of contact patches, reconstructs it, and prints:
per-view pose error (mm, degrees) against SimRig.object_pose, per-vertex activated accuracy,
per-patch area-weighted IoU against the rig's true labels, and the time from the bag to the
annotated keyframe. Targets: patch IoU >= 0.9; 12 views at 720p in <= 60 s (this 2-core machine).
"""
from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from ct_capture.sim_rig import SimRig, default_rig_file, synthetic_keyframe
from ct_capture.sim_scan import write_sim_scan
from ct_mesh.keyframe import Keyframe, load_keyframe
from ct_mesh.mesh import ObjectMesh, load_mesh
from ct_mesh.objects import make_object
from ct_reconstruct.pipeline import ReconstructOptions, reconstruct, write_outputs
from ct_reconstruct.register import invert, pose_error
from ct_reconstruct.rig import load_rig_prior

IOU_TARGET = 0.9
TIME_TARGET_S = 60.0


def initial_grasp_keyframe(mesh: ObjectMesh) -> Keyframe:
    """Finger pads of a precision grasp on the box (like the paper's Fig. 5 initial keyframe).

    Thumb on the -y face, index/middle/ring on the +y face near the top, as Euclidean discs.
    """
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    c, h = (lo + hi) / 2, (hi - lo) / 2
    pads = [("thumb", (c[0], lo[1], hi[2] - 0.030), 0.010),
            ("index", (c[0] - 0.6 * h[0], hi[1], hi[2] - 0.020), 0.008),
            ("middle", (c[0], hi[1], hi[2] - 0.018), 0.008),
            ("ring", (c[0] + 0.6 * h[0], hi[1], hi[2] - 0.020), 0.007)]
    labels = np.full(len(mesh.vertices), -1, np.int32)
    for i, (_, centre, r) in enumerate(pads):
        near = np.linalg.norm(mesh.vertices - np.asarray(centre), axis=1) <= r
        labels[near & (labels < 0)] = i
    return Keyframe(labels, [p[0] for p in pads], 0.0, mesh.content_hash)


def case_config(base: dict, noise: bool, fade: float) -> dict:
    """The rig config of a case: noise on/off (depth, colour, lighting), colour fade rate (1/s)."""
    cfg = copy.deepcopy(base)
    cfg["object"]["color_fade"] = float(fade)
    if not noise:
        for k in ("color_sigma", "depth_sigma_ref", "edge_dropout", "grazing_dropout", "random_dropout"):
            cfg["noise"][k] = 0.0
        cfg["light"]["variation"] = 0.0
        cfg["light"]["flicker"] = 0.0
    return cfg


def patch_ious(mesh: ObjectMesh, true_labels: np.ndarray, found_labels: np.ndarray) -> list[float]:
    """Per true patch: area-weighted IoU with the found patch that overlaps it most."""
    w = mesh.vertex_areas
    out = []
    for i in range(int(true_labels.max()) + 1):
        t = true_labels == i
        if not t.any():
            continue
        cand = found_labels[t]
        cand = cand[cand >= 0]
        if len(cand) == 0:
            out.append(0.0)
            continue
        f = found_labels == np.bincount(cand).argmax()
        out.append(float(w[t & f].sum() / w[t | f].sum()))
    return out


def run_case(name: str, cfg: dict, mesh: ObjectMesh, keyframe: Keyframe, width: int, height: int, views: int,
             workdir: Path, color_method: str, angle_noise: float = 0.0) -> dict:
    """Scan, reconstruct and score one case; returns the figures."""
    rig = SimRig(cfg, mesh, keyframe, width=width, height=height, source=f"bench:{name}")
    t0 = time.perf_counter()
    bag = write_sim_scan(rig, workdir / f"bag_{name}", views, 1, angle_noise=angle_noise)
    t_scan = time.perf_counter() - t0
    rig_file = workdir / f"rig_{name}.yaml"
    rig_file.write_text(yaml.safe_dump(cfg))
    opts = ReconstructOptions(rig=load_rig_prior(rig_file), view_count=views)
    opts.color.method = color_method
    t0 = time.perf_counter()
    res = reconstruct(bag, mesh, options=opts)
    write_outputs(res, workdir / f"out_{name}", report=False)
    t_total = time.perf_counter() - t0
    w2c = invert(np.asarray(rig.world_from_camera))
    errs = [pose_error(v.registration.camera_from_object, w2c @ rig.object_pose(v.frame.record.angle), mesh.vertices)
            for v in res.views]
    truth = rig.true_labels >= 0
    act = res.patches.activated
    ious = patch_ious(mesh, rig.true_labels, res.patches.labels)
    w = mesh.vertex_areas
    return {
        "name": name, "views": len(res.views), "scan_s": t_scan, "total_s": t_total, "timings": res.timings,
        "t_mm": [e[0] * 1000 for e in errs], "r_deg": [np.degrees(e[1]) for e in errs],
        "fitness": [v.registration.fitness for v in res.views], "view_indices": [v.index for v in res.views],
        "accuracy": float((act == truth).mean()),
        "accuracy_seen": float((act == truth)[res.colored.colored].mean()),
        "activated_iou": float(w[act & truth].sum() / w[act | truth].sum()),
        "patch_ious": ious, "patches_found": len(res.patches.names), "patches_true": len(rig.patch_names),
        "colored": res.colored.colored_fraction, "method": res.colored.method,
    }


def _met(ok: bool) -> str:
    return "MET" if ok else "NOT MET"


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark cases and print the tables."""
    p = argparse.ArgumentParser(prog="ct-bench-reconstruct", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="320x180 and a 2.5 mm mesh (a smoke run; the targets are for 720p)")
    p.add_argument("--views", type=int, default=12)
    p.add_argument("--object", default="box", help="ct_mesh object name (box, lemon, flashlight, ...) at 1.5 mm edges")
    p.add_argument("--mesh", help="object mesh file instead of --object")
    p.add_argument("--keyframe", help="true patches (.npz/.ply keyframe on the mesh); default: an initial grasp "
                                      "on the box, the rig's synthetic patches on other objects")
    p.add_argument("--angle-noise-deg", type=float, default=0.0,
                   help="std dev of the recorded turntable angle around the true one, degrees")
    p.add_argument("--cases", default="clean,noise,fade,noise+fade", help="comma-separated subset")
    p.add_argument("--fade", type=float, default=0.03, help="colour fade rate of the fade cases, 1/s")
    p.add_argument("--color-method", default="projection", choices=("projection", "rigid", "non_rigid"))
    p.add_argument("--keep", help="keep bags and outputs in this folder")
    p.add_argument("--per-view", action="store_true", help="also print the pose error of every view")
    args = p.parse_args(argv)
    width, height = (320, 180) if args.quick else (1280, 720)
    mesh = load_mesh(args.mesh) if args.mesh else make_object(args.object, 0.0025 if args.quick else 0.0015)
    if args.keyframe:
        keyframe = load_keyframe(args.keyframe)
    elif args.object == "box" and not args.mesh:
        keyframe = initial_grasp_keyframe(mesh)
    else:
        sp = yaml.safe_load(default_rig_file().read_text())["object"]["synthetic_patches"]
        keyframe = synthetic_keyframe(mesh, int(sp["count"]), float(sp["radius"]), int(sp["seed"]))
    base = yaml.safe_load(default_rig_file().read_text())
    specs = {"clean": (False, 0.0), "noise": (True, 0.0), "fade": (False, args.fade), "noise+fade": (True, args.fade)}
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in specs]
    if unknown:
        p.error(f"unknown cases {unknown}; known: {', '.join(specs)}")
    print(f"ct-bench-reconstruct: {args.mesh or args.object}, {len(mesh.vertices)} vertices, {len(keyframe.names)} "
          f"true patches ({', '.join(keyframe.names)}), {args.views} views at {width}x{height}, colour: "
          f"{args.color_method}, recorded-angle noise {args.angle_noise_deg} deg")
    results = []
    with tempfile.TemporaryDirectory(prefix="ct-bench-reconstruct-") as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for c in cases:
            noise, fade = specs[c]
            print(f"  case {c}: rendering the scan and reconstructing ...", flush=True)
            results.append(run_case(c.replace("+", "_"), case_config(base, noise, fade), mesh, keyframe, width,
                                    height, args.views, work, args.color_method,
                                    np.radians(args.angle_noise_deg)))
    print("\nPose error per view vs SimRig.object_pose (ICP camera extrinsic)")
    print(f"{'case':<12}{'mean mm':>9}{'max mm':>9}{'mean deg':>10}{'max deg':>9}{'min fitness':>13}")
    for r in results:
        print(f"{r['name']:<12}{np.mean(r['t_mm']):9.2f}{np.max(r['t_mm']):9.2f}{np.mean(r['r_deg']):10.2f}"
              f"{np.max(r['r_deg']):9.2f}{np.min(r['fitness']):13.2f}")
    if args.per_view:
        for r in results:
            print(f"\n{r['name']}: view, pose error mm, deg, ICP fitness")
            for k, (t, a, f) in enumerate(zip(r["t_mm"], r["r_deg"], r["fitness"])):
                print(f"  {r['view_indices'][k]:>4}{t:8.2f}{a:8.2f}{f:8.2f}")
    print("\nActivated vertices and patches vs the rig's true labels")
    print(f"{'case':<12}{'vertex acc':>11}{'acc (seen)':>11}{'act IoU':>9}{'patches':>9}"
          f"{'patch IoU mean':>16}{'min':>7}  target IoU >= {IOU_TARGET}")
    ok_all = True
    for r in results:
        m = float(np.mean(r["patch_ious"])) if r["patch_ious"] else 0.0
        ok = m >= IOU_TARGET
        ok_all &= ok
        print(f"{r['name']:<12}{r['accuracy']:11.4f}{r['accuracy_seen']:11.4f}{r['activated_iou']:9.3f}"
              f"{r['patches_found']:>5}/{r['patches_true']:<3}{m:16.3f}{min(r['patch_ious'] or [0]):7.3f}  {_met(ok)}")
    print(f"\nTime from the bag ({width}x{height}, {args.views} views) to the annotated keyframe, seconds")
    print(f"{'case':<12}{'reading':>9}{'segment':>9}{'register':>10}{'colour':>8}{'labels':>8}{'total':>8}"
          f"  target <= {TIME_TARGET_S:.0f} s   (scan rendering, not counted)")
    for r in results:
        t = r["timings"]
        ok = r["total_s"] <= TIME_TARGET_S
        ok_all &= ok or args.quick
        print(f"{r['name']:<12}{t['reading']:9.1f}{t['segmenting']:9.1f}{t['registering']:10.1f}{t['coloring']:8.1f}"
              f"{t['labelling']:8.1f}{r['total_s']:8.1f}  {_met(ok)}{' (quick run)' if args.quick else ''}"
              f"   ({r['scan_s']:.0f} s, colour {r['method']})")
    print("\nTimings are provisional: measured on a shared 2-core machine.")
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
