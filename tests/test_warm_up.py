"""Warm-up before the first frame: Stage.warm_up, Pipeline.warm_up, and open3d without dash/plotly."""

from __future__ import annotations

import subprocess
import sys

from toy import make_registry

from posekit.runner import load_pipeline
from posekit.stages import Refiner
from posekit.testing.scenes import default_scene

BASE = {
    "name": "toy",
    "nodes": {
        "detect": {"uses": "detectors.blob"},
        "init": {"uses": "estimators.center", "inputs": ["detect"]},
    },
}


class _FailingWarmUp(Refiner):
    def warm_up(self, models):
        raise RuntimeError("no model file")

    def refine(self, *, frame, hypotheses, models):
        return hypotheses


def test_pipeline_warm_up_reports_a_failing_node_and_runs_the_others() -> None:
    registry = make_registry()
    registry.add(_FailingWarmUp, name="refiners.cold", summary="fails to warm up")
    config = {**BASE, "nodes": {**BASE["nodes"], "refine": {"uses": "refiners.cold", "inputs": ["init"]}}}
    pipe = load_pipeline(config, registry=registry)
    failed = pipe.warm_up({})
    assert list(failed) == ["refine"] and "RuntimeError: no model file" in failed["refine"]
    assert load_pipeline(BASE, registry=registry).warm_up({}) == {}


def test_projective_icp_warm_up_fills_the_per_model_caches() -> None:
    from posekit.registry import get_registry

    models = default_scene().models
    refiner = get_registry().build("refiners.projective_icp")
    (model,) = models.values()
    assert model not in refiner._samples._cache
    refiner.warm_up(models)
    assert model in refiner._samples._cache


def test_open3d_is_imported_without_dash_and_its_plotly_helpers_still_work() -> None:
    code = (
        "import sys\n"
        "from posekit.lazy import open3d\n"
        "o3d = open3d()\n"
        "assert 'dash' not in sys.modules and 'plotly' not in sys.modules, 'dash or plotly was imported'\n"
        "import numpy as np\n"
        "cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.zeros((3, 3))))\n"
        "fig = o3d.visualization.get_plotly_fig([cloud])\n"
        "assert type(fig).__name__ == 'Figure'\n"
        "print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "ok", out.stderr
