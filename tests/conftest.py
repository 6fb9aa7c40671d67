"""Shared fixtures: a fresh registry with toy stages, and small analytic frames."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from toy import box_frame, make_registry

from posekit.registry import Registry
from posekit.types import Frame


@pytest.fixture
def registry() -> Registry:
    return make_registry()


@pytest.fixture
def frames() -> list[Frame]:
    return [box_frame(i) for i in range(4)]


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


@pytest.fixture(scope="session")
def plugin_site(tmp_path_factory) -> Path:
    return install_fixture_packages(tmp_path_factory.mktemp("plugin-site"), tmp_path_factory.mktemp("plugin-sources"))
