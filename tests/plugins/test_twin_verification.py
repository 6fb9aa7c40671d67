"""refiners.twin_verification: a pose's geometric twin turned back by the print, or flagged."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from posekit.datasets.synth import Synthesizer
from posekit.geometry.se3 import axis_angle_to_matrix, rotation_angle_deg
from posekit.plugins.refiners.twin_verification import TwinVerification
from posekit.registration.twins import shape_twins
from posekit.types import Detection, PoseHypothesis


@functools.cache
def _frame():
    """A retail-boxes frame (320 × 240): cartons and cans standing and lying, touching."""
    synth = Synthesizer("retail-boxes", seed=1, width=320)
    return synth.render(0, 1).frame, synth.models


def _hypothesis(inst, pose: np.ndarray) -> PoseHypothesis:
    det = Detection(
        obj_id=inst.obj_id, score=1.0, bbox_xyxy=np.asarray(inst.bbox_visib_xyxy, float), mask=inst.mask_visib
    )
    return PoseHypothesis(inst.obj_id, pose, detection=det)


def _errors(pose: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    return float(rotation_angle_deg(pose[:3, :3], gt[:3, :3])), 1e3 * float(np.linalg.norm(pose[:3, 3] - gt[:3, 3]))


@pytest.mark.parametrize("name", ["cereal_box", "sugar_box", "gelatin_box"])
def test_a_carton_given_as_any_of_its_twins_comes_back_the_right_way_round(name: str) -> None:
    frame, models = _frame()
    inst = next(g for g in frame.gt if models[g.obj_id].name == name)
    assert inst.visib_fract > 0.5
    twins = shape_twins(models[inst.obj_id])
    stage = TwinVerification()
    hyps = [_hypothesis(inst, inst.cam_from_obj @ t) for t in twins.transforms]  # each one 180° off
    for out in stage.refine(frame=frame, hypotheses=hyps, models=models):
        re_deg, te_mm = _errors(out.cam_from_obj, inst.cam_from_obj)
        assert re_deg < 3.0 and te_mm < 3.0, (name, re_deg, te_mm, out.diagnostics.extra)
        check = out.diagnostics.extra["twin_check"]
        assert check["switched"] and not out.diagnostics.extra["ambiguous"]
        assert check["margin"] >= stage.params.appearance_margin


def test_a_can_turned_about_its_axis_and_slid_along_it_is_put_back() -> None:
    frame, models = _frame()
    inst = next(g for g in frame.gt if models[g.obj_id].name == "soup_can")
    twins = shape_twins(models[inst.obj_id], roll_steps=12)
    turn = np.eye(4)
    turn[:3, :3] = axis_angle_to_matrix(twins.axis * np.radians(100.0))
    turn[:3, 3] = twins.centre - turn[:3, :3] @ twins.centre + 0.006 * twins.axis  # and 6 mm along the axis
    (out,) = TwinVerification().refine(
        frame=frame, hypotheses=[_hypothesis(inst, inst.cam_from_obj @ turn)], models=models
    )
    re_deg, te_mm = _errors(out.cam_from_obj, inst.cam_from_obj)
    assert re_deg < 6.0 and te_mm < 3.0, (re_deg, te_mm, out.diagnostics.extra)


def test_without_colours_the_twin_is_reported_not_guessed() -> None:
    frame, models = _frame()
    plain = {k: dataclasses.replace(m, vertex_colors=None) for k, m in models.items()}
    inst = next(g for g in frame.gt if models[g.obj_id].name == "cereal_box")
    flip = shape_twins(plain[inst.obj_id]).transforms[0]
    stage = TwinVerification()
    start = inst.cam_from_obj @ flip
    (out,) = stage.refine(frame=frame, hypotheses=[_hypothesis(inst, start)], models=plain)
    np.testing.assert_allclose(out.cam_from_obj, start)  # kept: nothing tells the two apart
    extra = out.diagnostics.extra
    assert extra["ambiguous"] and extra["twin_check"]["why"] == "no colours"
    twin = np.asarray(extra["twin"]["cam_from_obj"])  # one of the carton's other half turns
    assert extra["twin"]["angle_deg"] == pytest.approx(180.0, abs=1.0)
    assert min(_errors(twin @ t, start)[0] for t in shape_twins(plain[inst.obj_id]).transforms) < 1.0
    assert [d["reason"] for d in stage.last_diagnostics] == ["ambiguous twin"]


def test_a_model_without_twins_passes_through() -> None:
    frame, _ = _frame()
    inst = frame.gt[0]
    from posekit.datasets.objects.grocery import GROCERY

    pitcher = GROCERY["pitcher"](inst.obj_id)
    (out,) = TwinVerification().refine(
        frame=frame, hypotheses=[_hypothesis(inst, inst.cam_from_obj)], models={inst.obj_id: pitcher}
    )
    np.testing.assert_allclose(out.cam_from_obj, inst.cam_from_obj)
    assert out.diagnostics.extra["twin_check"] == {"twins": 0} and not out.diagnostics.extra["ambiguous"]


def test_twins_a_declared_symmetry_makes_equivalent_are_not_verified() -> None:
    frame, models = _frame()
    inst = next(g for g in frame.gt if models[g.obj_id].name == "soup_can")
    can = models[inst.obj_id]
    axis = shape_twins(can, roll_steps=12).axis
    declared = dataclasses.replace(can, symmetries_continuous=({"axis": axis, "offset": np.zeros(3)},))
    stage = TwinVerification()
    twins = stage._twins(declared)
    assert len(twins) == 12 and twins.axis is None  # only the end-for-end flips are left to check
    box = models[next(g.obj_id for g in frame.gt if models[g.obj_id].name == "cereal_box")]
    flips = tuple(shape_twins(box).transforms)
    assert len(stage._twins(dataclasses.replace(box, symmetries_discrete=flips))) == 0
