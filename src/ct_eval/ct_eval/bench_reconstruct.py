"""`ct-bench-reconstruct`: reconstruction accuracy and speed against the simulated rig's truth.

For each case (clean; depth/colour noise; colour fade; both) it renders a 12-view scan bag of the
box with an initial-grasp set of contact patches, reconstructs it, and prints:
per-view pose error (mm, degrees) against SimRig.object_pose, per-vertex activated accuracy,
per-patch area-weighted IoU against the rig's true labels, and the time from the bag to the
annotated keyframe. Targets: patch IoU >= 0.9; 12 views at 720p in <= 60 s (this 2-core machine).

`--stress` instead sweeps each realism factor of the sim rig (ct_capture.sim_rig.REALISM_DEFAULTS)
and the `realistic` preset on three objects (the box, the curved lemon, the thin-handled
flashlight): patch IoU, area error, boundary error, pose error and the CAD-mismatch warning per
level (`warn`), how many other warnings the report gave (`other`: patches seen by one view, colour
disagreeing across views), and each factor's breaking point (the first level with mean patch IoU < 0.9).
"""
from __future__ import annotations

import argparse
import copy
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from ct_capture.sim_rig import SimRig, default_rig_file, synthetic_keyframe, with_realism
from ct_capture.sim_scan import write_sim_scan
from ct_eval.metrics import score_patch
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
             workdir: Path, color_method: str, angle_noise: float = 0.0, estimate_scale: str = "per_axis",
             report: bool = False) -> dict:
    """Scan, reconstruct and score one case (`report`: the report images timed too); returns the figures."""
    rig = SimRig(cfg, mesh, keyframe, width=width, height=height, source=f"bench:{name}")
    t0 = time.perf_counter()
    bag = write_sim_scan(rig, workdir / f"bag_{name}", views, 1, angle_noise=angle_noise)
    t_scan = time.perf_counter() - t0
    rig_file = workdir / f"rig_{name}.yaml"
    rig_file.write_text(yaml.safe_dump(cfg))
    opts = ReconstructOptions(rig=load_rig_prior(rig_file), view_count=views)
    opts.color.method = color_method
    opts.register.estimate_scale = estimate_scale
    t0, c0 = time.perf_counter(), time.process_time()
    res = reconstruct(bag, mesh, options=opts)
    write_outputs(res, workdir / f"out_{name}", report=report)
    t_total, cpu_total = time.perf_counter() - t0, time.process_time() - c0
    w2c = invert(np.asarray(rig.world_from_camera))
    errs = [pose_error(v.registration.camera_from_object, w2c @ rig.object_pose(v.frame.record.angle), mesh.vertices)
            for v in res.views]
    truth = rig.true_labels >= 0
    act = res.patches.activated
    ious = patch_ious(mesh, rig.true_labels, res.patches.labels)
    w = mesh.vertex_areas
    scores = []  # per true patch against the found patch overlapping it most (area, boundary)
    for i in range(len(rig.patch_names)):
        t = rig.true_labels == i
        cand = res.patches.labels[t]
        cand = cand[cand >= 0]
        found = res.patches.labels == np.bincount(cand).argmax() if len(cand) else None
        scores.append(score_patch(mesh, rig.patch_names[i], 0.0, found, t))
    return {
        "name": name, "views": len(res.views), "scan_s": t_scan, "total_s": t_total, "cpu_s": cpu_total,
        "timings": res.timings, "warnings": list(res.warnings), "cad_scale": res.quality()["cad_scale"],
        "area_err": [abs(sc.predicted_area_m2 / sc.true_area_m2 - 1) for sc in scores],
        "boundary_mm": [sc.boundary_mean_m * 1000 for sc in scores],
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


# Factor -> levels swept by --stress (realism overrides of the sim rig; None = the preset itself).
# "plausible" is the level docs/reconstruction.md calls plausible for a lab scan: no factor may
# break (IoU < 0.9) at or below it.
STRESS_FACTORS: dict[str, tuple[list[dict], int]] = {
    "cad_scale": ([{"cad_scale": [f] * 3} for f in (1.01, 1.03, 0.97)], 3),
    "cad_aniso_x": ([{"cad_scale": [f, 1.0, 1.0]} for f in (1.01, 1.03)], 2),
    "dent_depth": ([{"dent_depth": 0.0015}], 1),
    "grazing_noise": ([{"grazing_noise": k} for k in (0.05, 0.2)], 1),
    "flying_pixels": ([{"flying_pixels": 1.0}], 1),
    "depth_color_shift": ([{"depth_color_shift": [d, 0.0]} for d in (1.5, 4.0)], 1),
    "exposure_sigma": ([{"exposure_sigma": 0.3}], 1),
    "white_balance_sigma": ([{"white_balance_sigma": 0.12}], 1),
    "paint_variation": ([{"paint_variation": 0.6}], 1),
    "motion_blur": ([{"motion_blur": b} for b in (2, 6)], 1),
    "edge_radius": ([{"edge_radius": r} for r in (0.001, 0.003)], 1),
    # k1 = 0.002: the D415's unreported residual, about 1 px at the 720p image's corner (librealsense #1430);
    # then a D455's reported colour coefficients (librealsense #9551) ignored as the D415's are.
    "lens_distortion": ([{"lens_distortion": [0.002, 0.0, 0.0, 0.0, 0.0]},
                         {"lens_distortion": [-0.0565, 0.0682, 0.00037, 0.00069, -0.0218]}], 1),
    "specular": ([{"specular": a} for a in (0.2, 0.6)], 1),
    "shadow": ([{"shadow": 0.8}], 1),
    "ambient_sigma": ([{"ambient_sigma": a} for a in (0.1, 0.3)], 1),
    "clamp_height": ([{"clamp_height": h} for h in (0.02, 0.04)], 1),
    "clutter": ([{"clutter": n} for n in (4, 8)], 1),
    "realistic": ([{}], 1),
}
STRESS_OBJECTS = ("box", "lemon", "flashlight")


def _level(factor: str, level: dict) -> str:
    if factor == "realistic":
        return "preset"
    v = next(iter(level.values()))
    if factor == "lens_distortion":
        return f"k1 {v[0]:g}"  # the rest is in STRESS_FACTORS
    return "/".join(f"{x:g}" for x in v) if isinstance(v, list) else f"{v:g}"


def machine_line() -> str:
    """CPU model, cores and load: printed with every timing (the project's rule)."""
    model = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    t0, c0 = time.perf_counter(), time.process_time()
    x = np.random.default_rng(0).standard_normal((400, 400))
    for _ in range(20):
        x = np.tanh(x @ x.T / 400)
    yard = time.perf_counter() - t0
    return (f"CPU {model}, {os.cpu_count()} cores, 1-min load {os.getloadavg()[0]:.1f}; yardstick (20 400x400 "
            f"matmuls) {yard * 1000:.0f} ms wall / {(time.process_time() - c0) * 1000:.0f} ms CPU")


def stress(args: argparse.Namespace, width: int, height: int) -> int:
    """Sweep every realism factor and the preset on the stress objects; print the tables."""
    base = yaml.safe_load(default_rig_file().read_text())
    objects_ = [o.strip() for o in args.objects.split(",") if o.strip()]
    factors = [f.strip() for f in args.factors.split(",") if f.strip()] if args.factors else list(STRESS_FACTORS)
    unknown = [f for f in factors if f not in STRESS_FACTORS]
    if unknown:
        raise SystemExit(f"unknown factors {unknown}; known: {', '.join(STRESS_FACTORS)}")
    edge = 0.0025 if args.quick else 0.0015
    print(f"ct-bench-reconstruct --stress: {', '.join(objects_)}, {args.views} views at {width}x{height}, "
          f"scale estimate: {args.estimate_scale}")
    print(machine_line())
    rows = []
    with tempfile.TemporaryDirectory(prefix="ct-bench-reconstruct-") as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for obj in objects_:
            mesh = make_object(obj, edge)
            if obj == "box":
                keyframe = initial_grasp_keyframe(mesh)
            else:
                sp = base["object"]["synthetic_patches"]
                keyframe = synthetic_keyframe(mesh, int(sp["count"]), float(sp["radius"]), int(sp["seed"]))
            cases = [("matched", "-", {}, "none")] + [
                (f, _level(f, lv), lv, "realistic" if f == "realistic" else "none")
                for f in factors for lv in STRESS_FACTORS[f][0]]
            for factor, level, overrides, preset in cases:
                cfg = with_realism(base, preset, **overrides)
                name = f"{obj}_{factor}_{level}".replace("/", "-")
                try:
                    r = run_case(name, cfg, mesh, keyframe, width, height, args.views, work, args.color_method,
                                 estimate_scale=args.estimate_scale, report=args.report)
                except Exception as exc:  # a case that fails outright is a result too
                    r = {"name": name, "error": f"{type(exc).__name__}: {exc}"}
                r.update(object=obj, factor=factor, level=level)
                rows.append(r)
                _print_stress_row(r, header=len(rows) == 1)
    print("\nBreaking point per factor (first level with mean patch IoU < 0.9; plausible level in brackets)")
    ok_all = True
    for f in factors:
        levels, plausible = STRESS_FACTORS[f]
        parts = []
        for obj in objects_:
            mine = [r for r in rows if r["object"] == obj and r["factor"] == f]
            broke = next((k for k, r in enumerate(mine) if r.get("error") or np.mean(r["patch_ious"]) < IOU_TARGET),
                         None)
            ok = broke is None or broke >= plausible
            ok_all &= ok
            parts.append(f"{obj}: {'none' if broke is None else mine[broke]['level']} ({_met(ok)})")
        print(f"  {f:<20} [{_level(f, levels[plausible - 1])}]  " + ", ".join(parts))
    warn_ok = sum(1 for r in rows if not r.get("error") and _warned(r) == _mismatched(r))
    n = sum(1 for r in rows if not r.get("error"))
    print(f"CAD-mismatch warning right (warned exactly when the object is >= 1 % off its CAD): {warn_ok}/{n}")
    print(machine_line())
    return 0 if ok_all and warn_ok == n else 1


def _mismatched(r: dict) -> bool:
    if r["factor"] == "realistic":
        return True
    return r["factor"].startswith("cad") and abs(float(r["level"].split("/")[0]) - 1) >= 0.01 - 1e-9


def _warned(r: dict) -> bool:
    return any("CAD" in w for w in r.get("warnings", []))


def _print_stress_row(r: dict, header: bool) -> None:
    if header:
        print(f"{'object':<11}{'factor':<20}{'level':>14}{'IoU mean':>9}{'min':>6}{'area err':>9}{'bnd mm':>7}"
              f"{'pose mm':>8}{'deg':>6}{'fitted scale':>20}{'warn':>5}{'other':>6}{'wall s':>7}{'cpu s':>6}")
    if r.get("error"):
        print(f"{r['object']:<11}{r['factor']:<20}{r['level']:>14}  FAILED: {r['error'][:150]}", flush=True)
        return
    sc = r["cad_scale"]
    print(f"{r['object']:<11}{r['factor']:<20}{r['level']:>14}{np.mean(r['patch_ious']):9.3f}"
          f"{min(r['patch_ious']):6.3f}{np.mean(r['area_err']):9.1%}{np.nanmean(r['boundary_mm']):7.2f}"
          f"{np.mean(r['t_mm']):8.2f}{np.mean(r['r_deg']):6.2f}"
          f"{'/'.join(f'{x:.3f}' for x in sc) if sc else '-':>20}{'yes' if _warned(r) else 'no':>5}"
          f"{len(r['warnings']) - sum('CAD' in w for w in r['warnings']):6d}"
          f"{r['total_s']:7.1f}{r['cpu_s']:6.1f}", flush=True)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark cases and print the tables."""
    p = argparse.ArgumentParser(prog="ct-bench-reconstruct", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true",
                   help="320x180 and a 2.5 mm mesh (a smoke run; the targets are for 720p)")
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
    p.add_argument("--stress", action="store_true", help="sweep the sim rig's realism factors (module docstring)")
    p.add_argument("--objects", default=",".join(STRESS_OBJECTS), help="--stress: comma-separated ct_mesh objects")
    p.add_argument("--factors", default="", help="--stress: comma-separated subset of " + ", ".join(STRESS_FACTORS))
    p.add_argument("--size", default="", help="WIDTHxHEIGHT of the rendered scan (default 1280x720, --quick 320x180)")
    p.add_argument("--report", action="store_true",
                   help="--stress: time the report images too (the Reconstruct action's whole work)")
    p.add_argument("--estimate-scale", default="per_axis", choices=("per_axis", "uniform", "none"),
                   help="the reconstruction's CAD-object scale fit (none: the CAD as it is)")
    args = p.parse_args(argv)
    width, height = (320, 180) if args.quick else (1280, 720)
    if args.size:
        try:
            width, height = (int(x) for x in args.size.lower().split("x"))
        except ValueError:
            p.error(f"--size must be WIDTHxHEIGHT, got {args.size!r}")
    if args.stress:
        return stress(args, width, height)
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
                                    np.radians(args.angle_noise_deg), args.estimate_scale))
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
