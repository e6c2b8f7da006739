"""Every `ct-*` console script with bad input: exit code 2, an `error:` line last, never a traceback."""
from __future__ import annotations

import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pytest

from ct_mesh.keyframe import Keyframe, save_keyframe
from ct_mesh.mesh import save_mesh
from ct_mesh.objects import make_object

pytestmark = pytest.mark.slow

SCRIPTS = sorted(ep.name for ep in entry_points(group="console_scripts") if ep.name.startswith("ct-"))


def bad_inputs(tmp: Path) -> dict[str, list[list[str]]]:
    """Per script, argument lists that must fail cleanly (every script also gets an unknown option)."""
    garbage = tmp / "garbage.ply"
    garbage.write_bytes(b"ply\nformat ascii 1.0\nelement vertex SECRET\nend_header\n")
    (tmp / "a_file").write_text("not a folder")
    (tmp / "full").mkdir()
    (tmp / "full" / "x").write_text("x")
    missing = str(tmp / "no_such")
    mesh = make_object("sphere", edge_length=0.006)
    save_mesh(mesh, tmp / "sphere.ply")
    for i, (t, x) in enumerate(((0.0, 1.0), (1.0, -1.0))):
        near = mesh.vertices[:, 0] * x > 0.02
        save_keyframe(Keyframe.from_masks({"thumb": near}, t, mesh_hash=mesh.content_hash), tmp / f"k{i}.npz")
    good = [str(tmp / "sphere.ply"), str(tmp / "k0.npz"), str(tmp / "k1.npz")]
    return {
        # Valid files: the limit is the error (it was a MemoryError traceback, exit 1).
        "ct-interpolate": [[*good, "--out", str(tmp / "o"), "--boundary-points", "1000000"]],
        "ct-repair-mesh": [[str(garbage), str(tmp / "out.ply")]],
        "ct-reconstruct": [[missing, str(garbage)]],
        "ct-bag-recover": [[str(tmp / "a_file")]],
        "ct-replay": [[missing]],
        "ct-make-objects": [[str(tmp / "a_file" / "objects")], [str(tmp / "objs"), "--edge-length", "-1"]],
        "ct-demo": [["--out", str(tmp / "full"), "--quick"]],
        "ct-scan-rig": [["--params-file", missing]],
        "ct-dataset": [["build", missing], ["init", str(tmp / "full")]],
    }
# Benchmarks (being moved to ct_eval) are only checked for argparse's own error line; their prog
# names are theirs: ct-bench-interpolation-node calls itself "python -m ct_interpolate.bench_node".
BENCHMARKS = ("ct-bench",)


def test_every_console_script_fails_bad_input_with_one_error_line(tmp_path):
    assert {"ct-interpolate", "ct-repair-mesh", "ct-reconstruct", "ct-bag-recover"} <= set(SCRIPTS), SCRIPTS
    bin_dir = Path(sys.executable).parent
    cases = bad_inputs(tmp_path)
    runs = []
    for name in SCRIPTS:
        for args in cases.get(name, [["--no-such-option"]]):
            proc = subprocess.Popen([str(bin_dir / name), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True, cwd=tmp_path)
            runs.append((name, args, proc))
    failures = []
    for name, args, proc in runs:  # all started at once: the imports overlap
        try:
            out, err = proc.communicate(timeout=180)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            failures.append(f"{name} {args}: no answer within 180 s")
            continue
        lines = [line for line in err.splitlines() if line.strip()]
        prog = ": error: " if name.startswith(BENCHMARKS) else f"{name}: error: "
        ok = proc.returncode == 2 and "Traceback" not in err and bool(lines) and prog in lines[-1] \
            and (name.startswith(BENCHMARKS) or lines[-1].startswith(prog)) and "SECRET" not in err
        if not ok:
            failures.append(f"{name} {args}: exit {proc.returncode}, stderr tail {lines[-3:]!r}")
    assert not failures, "\n".join(failures)
