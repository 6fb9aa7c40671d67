"""A plain wheel maps framework/ to posekit, plugins/ to posekit.plugins and models/ to posekit.models, with
registry.yaml and the shipped models inside."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from packaging_helpers import FIXTURES, install_fixture_packages, source_copy

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_SOURCES = ("pyproject.toml", "setup.py", "README.md", "registry.yaml", "framework", "plugins", "pipelines",
                   "models")  # fmt: skip


def package_source_copy(dst: Path) -> Path:
    """The files a posekit build reads, copied so that setuptools' in-tree build/ lands outside the checkout."""
    dst.mkdir()
    for name in PACKAGE_SOURCES:
        if (ROOT / name).is_dir():
            source_copy(ROOT / name, dst / name)
        else:
            (dst / name).write_bytes((ROOT / name).read_bytes())
    return dst


def build_leftovers() -> set[Path]:
    """build/, dist/ and *.egg-info folders of the checkout and the fixture packages (the venv's are not ours)."""
    roots = [ROOT, *FIXTURES.iterdir()]
    return {p for r in roots for pat in ("build", "dist", "*.egg-info", "src/*.egg-info") for p in r.glob(pat)}


def build_wheel(tmp_path: Path) -> Path:
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
         "--disable-pip-version-check", "-w", str(tmp_path / "dist"), str(package_source_copy(tmp_path / "src"))],
        check=True, capture_output=True, cwd=tmp_path,
    )  # fmt: skip
    (wheel,) = (tmp_path / "dist").glob("posekit-*.whl")
    return wheel


@pytest.mark.slow
def test_builds_leave_the_source_tree_clean(tmp_path) -> None:
    before = build_leftovers()
    build_wheel(tmp_path)
    (tmp_path / "sources").mkdir()
    install_fixture_packages(tmp_path / "site", tmp_path / "sources")
    assert build_leftovers() <= before, f"builds wrote into the checkout: {sorted(build_leftovers() - before)}"


@pytest.mark.slow
def test_wheel_layout_and_import(tmp_path) -> None:
    wheel = build_wheel(tmp_path)
    names = zipfile.ZipFile(wheel).namelist()
    assert "posekit/registry.yaml" in names
    assert "posekit/plugins/detectors/ground_truth.py" in names
    assert "posekit/cli/__init__.py" in names and "posekit/cli/__main__.py" in names
    assert "posekit/pipelines/paper000_fibonacci_icp.yaml" in names
    shipped = sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "models").glob("*/*/model.*"))
    assert shipped and all(f"posekit/{p}" in names for p in shipped)  # the shipped models travel in the wheel
    assert not any(n.startswith(("framework/", "plugins/")) for n in names)
    assert zipfile.ZipFile(wheel).read("posekit/registry.yaml") == (ROOT / "registry.yaml").read_bytes()

    site = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--disable-pip-version-check",
         "--target", str(site), str(wheel)],
        check=True, capture_output=True,
    )  # fmt: skip
    code = (
        "import posekit, posekit.plugins.detectors.ground_truth as g; "
        "from posekit.registry import get_registry; "
        "print(posekit.__file__); print(g.__file__); print(len(get_registry().names()))"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path, check=True
    )
    init_file, plugin_file, count = out.stdout.split()
    assert init_file.startswith(str(site)) and plugin_file.startswith(str(site))
    assert int(count) >= 2
