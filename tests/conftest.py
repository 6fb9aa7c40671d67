"""Shared fixtures: a fresh registry with toy stages, and small analytic frames."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from packaging_helpers import install_fixture_packages
from toy import box_frame, make_registry

from posekit.registry import Registry
from posekit.types import Frame


@pytest.fixture(scope="session", autouse=True)
def _private_model_cache(tmp_path_factory) -> None:
    """Per-mesh trained models (PAPE views, ...) go to a session folder, never the user's cache."""
    os.environ["POSEKIT_CACHE"] = str(tmp_path_factory.mktemp("posekit-cache"))


@pytest.fixture
def registry() -> Registry:
    return make_registry()


@pytest.fixture
def frames() -> list[Frame]:
    return [box_frame(i) for i in range(4)]


@pytest.fixture(scope="session")
def plugin_site(tmp_path_factory) -> Path:
    return install_fixture_packages(tmp_path_factory.mktemp("plugin-site"), tmp_path_factory.mktemp("plugin-sources"))
