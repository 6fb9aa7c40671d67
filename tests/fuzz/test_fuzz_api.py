"""Fuzz the Python API: the core types take any value and either accept it or raise an InputError
naming the field, never another exception; a stage that raises (SystemExit included) fails only
its node of its frame, and the good frames give the same poses as in a clean run.

Seeded hypothesis draws (derandomized) plus a fixed corpus; each test has a 10 s hang guard.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from toy import box_frame, make_registry

from posekit.errors import InputError
from posekit.runner import load_pipeline
from posekit.types import CameraIntrinsics, Frame, GroundTruthInstance

SETTINGS = settings(
    max_examples=80, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None
)
INTR = CameraIntrinsics(fx=500.0, fy=500.0, cx=31.5, cy=23.5, width=64, height=48)
DEPTH = np.full((48, 64), 0.5, np.float32)

ODD = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.binary(max_size=8),
    st.lists(st.integers(-3, 3), max_size=4),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.sampled_from([np.bool_(True), np.int64(7), np.float32("nan"), np.zeros(3), np.eye(4), object()]),
)


def _accepts_or_input_error(build) -> None:
    try:
        build()
    except InputError:
        pass


@pytest.mark.timeout(10)
@SETTINGS
@given(field=st.sampled_from(["fx", "fy", "cx", "cy", "width", "height"]), value=ODD)
def test_intrinsics_fields(field, value) -> None:
    values = {"fx": 500.0, "fy": 500.0, "cx": 31.5, "cy": 23.5, "width": 64, "height": 48, field: value}
    try:
        intr = CameraIntrinsics(**values)
    except InputError as err:
        assert f"intrinsics.{field}" in str(err)
        return
    assert not isinstance(value, (bool, np.bool_)) and intr.fx > 0 and intr.width > 0


@pytest.mark.timeout(10)
@SETTINGS
@given(value=ODD)
def test_frame_gt_values(value) -> None:
    try:
        frame = Frame(rgb=None, depth=DEPTH, intrinsics=INTR, gt=value)
    except InputError as err:
        assert "frame.gt" in str(err)
        return
    assert frame.gt is None or all(isinstance(g, GroundTruthInstance) for g in frame.gt)


@pytest.mark.timeout(10)
@SETTINGS
@given(field=st.sampled_from(["obj_id", "cam_from_obj", "bbox_visib_xyxy", "mask_visib", "visib_fract"]), value=ODD)
def test_gt_instance_fields(field, value) -> None:
    values = {"obj_id": 1, "cam_from_obj": np.eye(4), field: value}
    try:
        GroundTruthInstance(**values)
    except InputError as err:
        assert f"gt.{field}" in str(err)


@pytest.mark.timeout(10)
@SETTINGS
@given(h=st.integers(1, 64), w=st.integers(1, 80))
def test_gt_mask_shape(h, w) -> None:
    gt = GroundTruthInstance(obj_id=1, cam_from_obj=np.eye(4), mask_visib=np.ones((h, w), bool))
    try:
        Frame(rgb=None, depth=DEPTH, intrinsics=INTR, gt=[gt])
    except InputError as err:
        assert (h, w) != (48, 64) and "frame.gt[0].mask_visib" in str(err)
        return
    assert (h, w) == (48, 64)


def _raising_registry():
    from pydantic import Field

    from posekit import Refiner, StageParams

    registry = make_registry()

    class Raising(Refiner):
        class Params(StageParams):
            on: dict[int, str] = Field(default_factory=dict)

        def refine(self, *, frame, hypotheses, models):
            kind = self.params.on.get(frame.frame_id.im_id)
            errors = {"exit": SystemExit(1), "value": ValueError("bad"), "input": InputError("bad frame")}
            if kind is not None:
                raise errors[kind]
            return list(hypotheses)

    registry.add(Raising, name="refiners.raising")
    return registry


@pytest.mark.timeout(10)
def test_raising_stages_leave_good_frames_unchanged() -> None:
    def config(on: dict[int, str]) -> dict:
        return {
            "name": "fuzz_api",
            "nodes": {
                "detect": {"uses": "detectors.blob"},
                "init": {"uses": "estimators.center", "inputs": ["detect"]},
                "raise": {"uses": "refiners.raising", "inputs": ["init"], "params": {"on": on}},
                "refine": {"uses": "refiners.shift", "inputs": ["raise"], "params": {"dz": 0.01}},
            },
        }

    frames = [box_frame(i) for i in range(6)]
    registry = _raising_registry()
    clean = list(load_pipeline(config({}), registry=registry).run(frames, {}))
    bad = {1: "exit", 3: "value", 4: "input"}
    mixed = list(load_pipeline(config(bad), registry=registry).run(frames, {}))
    for im_id, (a, b) in enumerate(zip(clean, mixed, strict=True)):
        if im_id in bad:
            assert b.poses == [] and "raise" in b.errors and b.errors["refine"].startswith("skipped")
        else:
            assert b.ok and [p.cam_from_obj.tolist() for p in a.poses] == [p.cam_from_obj.tolist() for p in b.poses]
