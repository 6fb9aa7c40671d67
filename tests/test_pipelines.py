"""Every shipped pipeline validates, is named like its file, and has its oracle-detector twin."""

from __future__ import annotations

from pathlib import Path

import pytest

from posekit.config import read_yaml, validate_pipeline
from posekit.registry import Registry

PIPELINES = sorted((Path(__file__).resolve().parents[1] / "pipelines").glob("*.yaml"))
BUILTINS = Registry()
BUILTINS.load_builtins()


def test_there_are_pipelines() -> None:
    assert len(PIPELINES) >= 10


@pytest.mark.parametrize("path", PIPELINES, ids=lambda p: p.stem)
def test_pipeline_validates_and_is_named_like_its_file(path: Path) -> None:
    spec = validate_pipeline(path, BUILTINS)
    assert spec.name == path.stem
    assert spec.config.description, "every shipped pipeline says what it is"


@pytest.mark.parametrize("path", [p for p in PIPELINES if not p.stem.endswith("_gt")], ids=lambda p: p.stem)
def test_gt_twin_differs_only_in_the_detector(path: Path) -> None:
    """A learned-detector pipeline (``paperNNN_yolo_X``) shares its classical sibling's twin, ``paperNNN_X_gt``."""
    own = path.with_name(f"{path.stem}_gt.yaml")
    twin = own if own.exists() else path.with_name(f"{path.stem.replace('_yolo_', '_', 1)}_gt.yaml")
    assert twin.exists(), f"{own.name} is missing"
    a, b = read_yaml(path), read_yaml(twin)
    assert b["nodes"]["detect"]["uses"] == "detectors.ground_truth"
    a_nodes = {k: v for k, v in a["nodes"].items() if k != "detect"}
    b_nodes = {k: v for k, v in b["nodes"].items() if k != "detect"}
    assert a_nodes == b_nodes
