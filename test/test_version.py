"""The suite's version is written once (VERSION); every package.xml carries it and CHANGELOG.md has its section."""
from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_xml_carries_the_one_version() -> None:
    version = (ROOT / "VERSION").read_text().strip()
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "set_version.py"), "--check"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    for path in [*ROOT.glob("src/*/package.xml"), ROOT / "launch" / "package.xml"]:
        assert ET.parse(path).findtext("version") == version, path


def test_setup_files_write_no_version_of_their_own() -> None:
    for path in [*ROOT.glob("src/*/setup.py"), ROOT / "launch" / "setup.py"]:
        assert 'version="' not in path.read_text(), path


def test_the_changelog_has_a_section_for_the_version() -> None:
    version = (ROOT / "VERSION").read_text().strip()
    text = (ROOT / "CHANGELOG.md").read_text()
    assert f"## {version}" in text and "## Unreleased" in text
