"""Shared fixtures: a fresh registry with toy stages, and small analytic frames."""

from __future__ import annotations

from pathlib import Path

import pytest
from packaging_helpers import install_fixture_packages
from toy import box_frame, make_registry

from posekit.registry import Registry
from posekit.types import Frame


@pytest.fixture
def registry() -> Registry:
    return make_registry()


@pytest.fixture
def frames() -> list[Frame]:
    return [box_frame(i) for i in range(4)]


@pytest.fixture(scope="session")
def plugin_site(tmp_path_factory) -> Path:
    return install_fixture_packages(tmp_path_factory.mktemp("plugin-site"), tmp_path_factory.mktemp("plugin-sources"))
