#!/usr/bin/env python3
"""Copy the suite's one version (the VERSION file) into every package.xml, which ROS requires to hold it.

    scripts/set_version.py          # after editing VERSION (and adding its CHANGELOG.md section)
    scripts/set_version.py --check  # exit 1 naming every package.xml that differs (test/test_version.py)

setup.py files read the version from their package.xml, so VERSION is the only place it is written by hand.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_TAG = re.compile(r"<version>[^<]*</version>")


def package_files() -> list[Path]:
    """Every package.xml of the workspace."""
    return sorted([*ROOT.glob("src/*/package.xml"), ROOT / "launch" / "package.xml"])


def main(argv: list[str]) -> int:
    """Write (or with --check, compare) the version of every package.xml."""
    version = (ROOT / "VERSION").read_text().strip()
    if not re.fullmatch(r"\d+\.\d+\.\d+", version):
        print(f"error: VERSION {version!r} is not MAJOR.MINOR.PATCH", file=sys.stderr)
        return 2
    wrong = []
    for path in package_files():
        text = path.read_text()
        fixed = _TAG.sub(f"<version>{version}</version>", text, count=1)
        if fixed != text:
            wrong.append(path.relative_to(ROOT))
            if "--check" not in argv:
                path.write_text(fixed)
    if wrong and "--check" in argv:
        print(f"error: not at VERSION {version}: " + ", ".join(map(str, wrong)), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
