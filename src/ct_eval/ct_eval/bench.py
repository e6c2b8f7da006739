"""`ct-bench`: every stage's benchmark, one after the other, each printing its own tables."""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

BENCHMARKS = ["ct-bench-mesh", "ct-bench-interpolate", "ct-bench-capture", "ct-bench-reconstruct"]


def _command(name: str) -> str:
    """The console script `name` beside this interpreter (a venv's bin/ need not be on PATH), else PATH's."""
    sibling = Path(sys.executable).parent / name
    return str(sibling) if sibling.exists() else (shutil.which(name) or name)


def main(argv: list[str] | None = None) -> int:
    """Run the stage benchmarks; `--quick` passes through to each."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="small inputs: seconds instead of minutes")
    parser.add_argument("--only", choices=[b.removeprefix("ct-bench-") for b in BENCHMARKS], action="append",
                        help="run only these stages")
    args = parser.parse_args(argv)
    failed = []
    for bench in BENCHMARKS:
        if args.only and bench.removeprefix("ct-bench-") not in args.only:
            continue
        exe = _command(bench)
        print(f"\n=== {bench} ===", flush=True)
        if subprocess.call([exe] + (["--quick"] if args.quick else [])) != 0:
            failed.append(bench)
    if failed:
        print(f"\nfailed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
