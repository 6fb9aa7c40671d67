"""The shared contract test on every registry entry (and on a deliberately broken method)."""

from __future__ import annotations

import importlib.util
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel, Field

from posekit import Detector, Estimator, PoseHypothesis, Refiner, StageParams
from posekit.registry import Registry
from posekit.testing import check_contract, default_scene

BUILTINS = Registry()
BUILTINS.load_builtins()


@pytest.mark.parametrize("name", BUILTINS.names())
def test_builtin_contract(name: str) -> None:
    report = check_contract(name, registry=BUILTINS)
    assert report.checks[:2] == ["params", "types"] and report.checks[-1] == "determinism"
    assert report.checks[3].startswith("undeclared inputs absent")


def test_default_scene_is_consistent() -> None:
    scene = default_scene()
    (gt,) = scene.frame.gt
    assert 0.9 < gt.visib_fract <= 1.0
    depth_on_object = scene.frame.depth[gt.mask_visib]
    assert depth_on_object.min() > 0.42 and depth_on_object.max() < 0.58
    assert np.all(scene.frame.depth[~gt.mask_visib] == pytest.approx(0.65, abs=1e-5))


class NonDeterministic(Refiner):
    requires = frozenset({"depth", "mesh"})

    def refine(self, *, frame, hypotheses, models):
        rng = np.random.default_rng()  # ignores the seed: a bug the contract must catch
        out = []
        for hyp in hypotheses:
            pose = hyp.cam_from_obj.copy()
            pose[0, 3] += rng.normal(0, 1e-3)
            out.append(PoseHypothesis(obj_id=hyp.obj_id, cam_from_obj=pose))
        return out


class Deterministic(NonDeterministic):
    def refine(self, *, frame, hypotheses, models):
        rng = self.rng(frame)
        out = []
        for hyp in hypotheses:
            pose = hyp.cam_from_obj.copy()
            pose[0, 3] += rng.normal(0, 1e-3)
            out.append(PoseHypothesis(obj_id=hyp.obj_id, cam_from_obj=pose))
        return out


def test_contract_catches_nondeterminism() -> None:
    with pytest.raises(AssertionError, match="different outputs"):
        check_contract(NonDeterministic)
    report = check_contract(Deterministic)
    assert report.checks[2] == "bad input (4 cases)"  # not a frame, zero depth, no depth, unknown obj
    assert report.checks[3] == "undeclared inputs absent (2 cases)"  # no rgb, no detection masks


def test_contract_catches_wrong_output_type() -> None:
    from posekit import PluginError

    class Liar(Refiner):
        def refine(self, *, frame, hypotheses, models):
            return [h.cam_from_obj for h in hypotheses]

    with pytest.raises(PluginError, match=r"Liar\.refine returned ndarray at index 0, expected PoseHypothesis"):
        check_contract(Liar)


class PassThrough(Refiner):
    requires = frozenset({"depth", "mesh"})

    def refine(self, *, frame, hypotheses, models):
        return list(hypotheses)


class Inner(BaseModel):
    gain: float = 1.0  # undocumented, one level down


def test_contract_catches_undocumented_params() -> None:
    class Undocumented(PassThrough):
        class Params(StageParams):
            iterations: int = Field(10, ge=1, description="ICP iterations per call")
            step_m: float = 0.01
            blank: float = Field(0.5, description="   ")
            inner: Inner = Field(default_factory=Inner, description="nested settings")

    with pytest.raises(
        AssertionError, match=r"Undocumented: Params field\(s\) without a description: step_m, blank, inner\.gain"
    ):
        check_contract(Undocumented)

    class Documented(PassThrough):
        class Params(StageParams):
            iterations: int = Field(10, ge=1, description="ICP iterations per call")

    check_contract(Documented)


class ReadsRgb(Refiner):
    requires = frozenset({"depth", "mesh"})  # but it reads frame.rgb too

    def refine(self, *, frame, hypotheses, models):
        brightness = float(frame.rgb.mean()) / 255.0
        return [h.with_pose(h.cam_from_obj, score=brightness) for h in hypotheses]


class DeclaresRgb(ReadsRgb):
    requires = frozenset({"depth", "mesh", "rgb"})


class UsesRgbIfPresent(Refiner):
    requires = frozenset({"depth", "mesh"})  # RGB is optional: declaring it would refuse depth-only frames

    def refine(self, *, frame, hypotheses, models):
        bonus = 0.0 if frame.rgb is None else float(frame.rgb.mean()) / 2550.0
        return [h.with_pose(h.cam_from_obj, score=h.score + bonus) for h in hypotheses]


class ReadsDepth(Detector):
    requires = frozenset({"rgb"})

    def detect(self, *, frame, models):
        assert float(frame.depth.max()) > 0
        return []


class ReadsMesh(Estimator):
    requires = frozenset({"depth"})

    def estimate(self, *, frame, detections, models):
        out = []
        for det in detections:
            try:
                centre = np.asarray(models[det.obj_id].vertices).mean(axis=0)
            except Exception:  # swallowing the error does not hide the read
                continue
            out.append(PoseHypothesis(obj_id=det.obj_id, cam_from_obj=np.eye(4), score=float(centre[0] + 1)))
        return out


class ReadsMask(Refiner):
    requires = frozenset({"depth", "mesh"})

    def refine(self, *, frame, hypotheses, models):
        return [h.with_pose(h.cam_from_obj, score=float(h.detection.mask.mean())) for h in hypotheses]


class ReadsExtrinsics(Refiner):
    requires = frozenset({"depth", "mesh"})

    def refine(self, *, frame, hypotheses, models):
        height = float(frame.base_from_cam[2, 3])
        return [h.with_pose(h.cam_from_obj, score=height) for h in hypotheses]


def _scene_with_extrinsics():
    scene = default_scene()
    base_from_cam = np.eye(4)
    base_from_cam[2, 3] = 0.8
    return replace(scene, frame=replace(scene.frame, base_from_cam=base_from_cam))


@pytest.mark.parametrize(
    ("cls", "message"),
    [
        (ReadsRgb, r"ReadsRgb: reads frame\.rgb without declaring 'rgb' in requires: with frame\.rgb = None"),
        (ReadsDepth, r"ReadsDepth: reads frame\.depth without declaring 'depth' in requires"),
        (ReadsMesh, r"ReadsMesh: reads models\[1\]\.vertices without declaring 'mesh' in requires"),
        (ReadsMask, r"ReadsMask: reads detection masks without declaring 'mask' in requires"),
        (ReadsExtrinsics, r"ReadsExtrinsics: reads frame\.base_from_cam without declaring 'extrinsics' in requires"),
    ],
)
def test_contract_catches_undeclared_reads(cls, message) -> None:
    scene = _scene_with_extrinsics() if cls is ReadsExtrinsics else None
    with pytest.raises(AssertionError, match=message):
        check_contract(cls, scene=scene)


def test_contract_accepts_declared_and_optional_reads() -> None:
    check_contract(DeclaresRgb)
    check_contract(UsesRgbIfPresent)


def test_example_plugin_package_passes_the_contract() -> None:
    # The third-party example of tests/fixtures, loaded from its source under a private name.
    path = Path(__file__).parent / "fixtures/posekit-example-plugin/src/posekit_example_plugin/plugin.py"
    spec = importlib.util.spec_from_file_location("_posekit_example_plugin_under_contract", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        for cls in (module.BoxCenterEstimator, module.FlakyRefiner, module.SleepyRefiner):
            assert check_contract(cls).checks[-1] == "determinism"
    finally:
        del sys.modules[spec.name]
