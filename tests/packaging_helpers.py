"""Builds and installs of posekit and the fixture plugin packages, run on copies outside the checkout."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

FIXTURES = Path(__file__).parent / "fixtures"
BUILD_LEFTOVERS = shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", "demo-out")


def source_copy(src: Path, dst: Path) -> Path:
    """A copy of a source tree without build leftovers: setuptools builds in-tree, so builds run on the copy."""
    shutil.copytree(src, dst, ignore=BUILD_LEFTOVERS, symlinks=True)
    return dst


def install_fixture_packages(target: Path, sources: Path) -> Path:
    """pip-installs the fixture plugin packages into ``target`` (built from copies under ``sources``)."""
    for pkg in ("posekit-example-plugin", "posekit-broken-plugin"):
        subprocess.run(
            [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
             "--disable-pip-version-check", "--target", str(target), str(source_copy(FIXTURES / pkg, sources / pkg))],
            check=True, capture_output=True, cwd=sources,
        )  # fmt: skip
    return target
