"""The example trial the README and the demo use: the paper's Fig. 5 case on the example box.

Precision grasp -> parallel extension over an edge: keyframes at 0, 1.5 and 3.0 s, thumb on the -y
face, index, middle and ring fingers on the +y face (middle and ring slide over the top edge), the
palm created at 2.0 s. The patches are geodesic finger pads (ct_mesh.pads); the labels at every
10 fps frame are written too (`truth.npz`), so a run can be scored against them. Deterministic.

    python -m ct_mesh.example_trial OUT_DIR [--format ply|npz] [--edge-length M] [--overwrite]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .keyframe import PatchEvent, save_keyframe
from .mesh import ObjectMesh, save_mesh
from .objects import DEFAULT_EDGE_LENGTH, make_object
from .pads import PadMotion, PadTrajectory, surface_fields, waypoint

#: Object, duration (s) and keyframe times (s) of the example trial.
OBJECT = "box"
DURATION = 3.0
KEYFRAME_TIMES = [0.0, 1.5, 3.0]


def precision_to_extension_pads(mesh: ObjectMesh) -> list[PadTrajectory]:
    """Box pads of the paper's Fig. 5: precision grasp -> parallel extension, palm created at 2.0 s.

    The thumb is on the -y face opposite the index, middle and ring fingers on the +y face. The
    index finger is the pivot (it barely moves but flattens into an ellipse), middle and ring slide
    up and over the top edge onto the top face, the thumb slides down, and the palm is created on
    the +y face at 2.0 s, growing to full size by the last keyframe (3.0 s).
    """
    f = surface_fields(mesh)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    c, h = (lo + hi) / 2, (hi - lo) / 2

    def on_face_y(sign: float, sx: float, z: float) -> int:
        """Vertex on the +-y face at x = c + sx * half-width, z metres below the top."""
        return f.nearest_vertex((c[0] + sx * h[0], c[1] + sign * h[1], hi[2] - z))

    def on_top(sx: float, y_in: float) -> int:
        """Vertex on the top face at x = c + sx * half-width, y_in metres in from the +y edge."""
        return f.nearest_vertex((c[0] + sx * h[0], hi[1] - y_in, hi[2]))

    up = (0.0, 0.0, 1.0)
    toward_y = (0.0, 1.0, 0.0)
    wp = waypoint
    return [
        PadTrajectory("thumb", [
            wp(0.0, on_face_y(-1, 0.0, 0.030), 0.010),
            wp(1.5, on_face_y(-1, 0.05, 0.042), 0.011, 0.009, up),
            wp(3.0, on_face_y(-1, 0.1, 0.055), 0.013, 0.009, up),
        ]),
        PadTrajectory("index", [
            wp(0.0, on_face_y(+1, -0.6, 0.020), 0.008),
            wp(1.5, on_face_y(+1, -0.6, 0.016), 0.010, 0.007, up),
            wp(3.0, on_face_y(+1, -0.6, 0.014), 0.013, 0.007, up),
        ]),
        PadTrajectory("middle", [
            wp(0.0, on_face_y(+1, 0.0, 0.018), 0.008),
            wp(1.5, on_face_y(+1, 0.0, 0.004), 0.009),
            wp(3.0, on_top(0.0, 0.012), 0.012, 0.008, toward_y),
        ]),
        PadTrajectory("ring", [
            wp(0.0, on_face_y(+1, 0.6, 0.020), 0.007),
            wp(1.5, on_face_y(+1, 0.6, 0.006), 0.008),
            wp(3.0, on_top(0.6, 0.011), 0.011, 0.007, toward_y),
        ]),
        PadTrajectory("palm", [
            wp(3.0, on_face_y(+1, 0.0, 0.070), 0.022, 0.016, (1.0, 0.0, 0.0)),
        ], create_time=2.0),
    ]


def example_motion(edge_length: float = DEFAULT_EDGE_LENGTH, mesh: ObjectMesh | None = None) -> PadMotion:
    """The example trial's pads on the example box (make_object(OBJECT, edge_length) unless `mesh`)."""
    mesh = make_object(OBJECT, edge_length=edge_length) if mesh is None else mesh
    return PadMotion(mesh, precision_to_extension_pads(mesh), DURATION, list(KEYFRAME_TIMES))


def write_example_trial(
    out_dir: str | Path, edge_length: float = DEFAULT_EDGE_LENGTH, keyframe_format: str = "ply",
    overwrite: bool = False,
) -> tuple[Path, list[Path], list[PatchEvent]]:
    """Write the example trial's mesh PLY, keyframes and labels at every frame into out_dir.

    Returns (mesh_path, keyframe_paths, events). Also writes `events.json` (the events as plain
    data) and `truth.npz` (frame times, labels (N, V) int8 indexing `names`, at every 10 fps
    frame). Deterministic. Existing files of those names raise FileExistsError (a user's edited
    keyframes are never replaced) unless overwrite=True.
    """
    if keyframe_format not in ("ply", "npz"):
        raise ValueError(f"keyframe_format must be 'ply' or 'npz', not {keyframe_format!r}")
    trial = example_motion(edge_length)  # first: a bad edge length must not leave a folder
    keyframes = trial.keyframes()
    out = Path(out_dir)
    mesh_path = out / f"{OBJECT}.ply"
    paths = [out / f"keyframe_{i}_t{kf.time:.1f}s.{keyframe_format}" for i, kf in enumerate(keyframes)]
    targets = [mesh_path, *paths, out / "events.json", out / "truth.npz"]
    existing = [str(p) for p in targets if p.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"example trial: would overwrite {', '.join(existing)} "
                              "(choose an empty folder or pass overwrite=True)")
    out.mkdir(parents=True, exist_ok=True)
    save_mesh(trial.mesh, mesh_path)
    for kf, path in zip(keyframes, paths):
        save_keyframe(kf, path, mesh=trial.mesh)
    events = trial.events()
    (out / "events.json").write_text(
        json.dumps([{"label": label, "kind": kind, "time": t} for label, kind, t in events], indent=2) + "\n"
    )
    times = trial.frame_times()
    np.savez_compressed(
        out / "truth.npz",
        times=times,
        names=np.array(trial.names),
        labels=np.stack([trial.truth_labels(t) for t in times]).astype(np.int8),
        mesh_hash=np.array(trial.mesh.content_hash),
    )
    return mesh_path, paths, trial.patch_events()


def main(argv: list[str] | None = None) -> int:
    """`python -m ct_mesh.example_trial OUT_DIR`: write the example trial and print its files."""
    parser = argparse.ArgumentParser(
        prog="python -m ct_mesh.example_trial",
        description="Write the example trial (box, 3 keyframes, palm created at 2.0 s) with its labels at every frame.")
    parser.add_argument("out_dir", type=Path, help="folder to write into (created if missing)")
    parser.add_argument("--format", choices=("ply", "npz"), default="ply", help="keyframe file format")
    parser.add_argument("--edge-length", type=float, default=DEFAULT_EDGE_LENGTH,
                        help="mesh edge length in metres (default: %(default)s)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing trial files")
    args = parser.parse_args(argv)
    try:
        mesh_path, keyframe_paths, events = write_example_trial(args.out_dir, args.edge_length,
                                                                args.format, args.overwrite)
    except (ValueError, FileExistsError) as e:  # a refused edge length, files already there
        parser.error(str(e))
    print(f"mesh:      {mesh_path}")
    for p in keyframe_paths:
        print(f"keyframe:  {p}")
    for event in events:
        print(f"event:     {event.kind} {event.label} at {event.time:g} s")
    print(f"truth:     {Path(args.out_dir) / 'truth.npz'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
