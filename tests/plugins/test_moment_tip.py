"""estimators.moment_tip (paper 004 §3): tips and angles of rasterised rods and ellipses, rendered
small-parts frames with oracle detections, the tip-side choice and bad input."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from posekit.datasets.objects import get_object
from posekit.errors import ConfigError, InputError
from posekit.geometry.tips import model_tip_axis, project_tip_axis
from posekit.metrics.tips import angle_difference_deg, tip_errors
from posekit.plugins.detectors.ground_truth import GroundTruthDetector
from posekit.plugins.estimators.moment_tip import MomentTipEstimator, MomentTipParams, find_tip
from posekit.types import CameraIntrinsics, Detection, Frame, FrameId

W, H = 160, 140
INTR = CameraIntrinsics(fx=384.0, fy=384.0, cx=(W - 1) / 2, cy=(H - 1) / 2, width=W, height=H)


def _inside_polygon(poly: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixel centres inside a convex polygon (N, 2) given counter-clockwise or clockwise."""
    ys, xs = np.mgrid[:H, :W].astype(float)
    p = np.stack([xs, ys], -1)
    edges = np.roll(poly, -1, axis=0) - poly
    cross = edges[:, 0] * (p[..., None, 1] - poly[:, 1]) - edges[:, 1] * (p[..., None, 0] - poly[:, 0])
    return np.all(cross >= 0, axis=-1) | np.all(cross <= 0, axis=-1)


def _rod(
    angle_deg: float, *, pointed: bool, length=70.0, width=9.0, centre=(80.0, 70.0)
) -> tuple[np.ndarray, np.ndarray]:
    """A rod (mask, its tip (2,)) whose tip points along ``angle_deg`` (atan2(dv, du)); pointed or flat ended.

    The tip is on a pixel centre, so that its pixel is the known answer.
    """
    d = np.array([math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))])
    n = np.array([-d[1], d[0]])
    t = np.rint(np.array(centre) + 0.5 * length * d)
    back = t - length * d
    if pointed:
        shoulder = t - 6.0 * d
        poly = [
            back + 0.5 * width * n,
            shoulder + 0.5 * width * n,
            t,
            shoulder - 0.5 * width * n,
            back - 0.5 * width * n,
        ]
    else:
        poly = [back + 0.5 * width * n, t + 0.5 * width * n, t - 0.5 * width * n, back - 0.5 * width * n]
    return _inside_polygon(np.array(poly)), t


def _image(mask: np.ndarray, part=45, background=150) -> np.ndarray:
    rng = np.random.default_rng(0)
    gray = np.where(mask, part, background).astype(np.float64) + rng.normal(0, 2.0, mask.shape)
    return np.clip(gray, 0, 255).astype(np.uint8)


def _box(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)


def _direction(angle_deg: float) -> np.ndarray:
    return np.array([math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))])


@pytest.mark.parametrize("angle_deg", [-120.0, -35.0, 10.0, 60.0, 90.0, 155.0])
@pytest.mark.parametrize("pointed", [True, False])
@pytest.mark.parametrize("with_mask", [True, False])
def test_rod_tip_and_angle(angle_deg: float, pointed: bool, with_mask: bool) -> None:
    mask, tip = _rod(angle_deg, pointed=pointed)
    gray = _image(mask)
    hint = _direction(angle_deg + 25.0)  # roughly towards the tip, as gravity would be
    # the paper's whole-region moments within 0.5°; a tip window of 0.6 the rod (fewer pixels) within 1°
    for window_px, tol_deg in ((0.0, 0.5), (42.0, 1.0)):
        found = find_tip(gray, _box(mask), mask=mask if with_mask else None, toward=hint, window_px=window_px)
        assert angle_difference_deg(found.direction_rad, math.radians(angle_deg)) < tol_deg
        assert angle_difference_deg(found.theta_rad, math.radians(angle_deg), period_deg=180) < tol_deg
        assert np.linalg.norm(found.tip_xy - tip) <= 1.0


@pytest.mark.parametrize("angle_deg", [-70.0, 0.0, 33.0])
def test_ellipse_tip_is_its_vertex(angle_deg: float) -> None:
    mask = np.zeros((H, W), np.uint8)
    cv2.ellipse(mask, (80, 70), (40, 11), angle_deg, 0, 360, 1, -1)
    mask = mask > 0
    found = find_tip(_image(mask), _box(mask), toward=_direction(angle_deg))
    ys, xs = np.nonzero(mask)
    pixels = np.stack([xs, ys], 1).astype(float)
    reach = (pixels - [80.0, 70.0]) @ _direction(angle_deg)
    vertex = pixels[reach >= reach.max() - 0.5].mean(axis=0)  # the rasterised vertex
    assert np.linalg.norm(found.tip_xy - vertex) <= 1.0
    assert angle_difference_deg(found.theta_rad, math.radians(angle_deg), period_deg=180) < 0.5


def test_hint_picks_the_end() -> None:
    mask, tip = _rod(30.0, pointed=True)
    back = tip - 70.0 * _direction(30.0)
    found = find_tip(_image(mask), _box(mask), toward=_direction(30.0), hint_xy=back + np.array([1.0, 2.0]))
    assert np.linalg.norm(found.tip_xy - back) < 5.0  # the hint beats the gravity cue
    assert angle_difference_deg(found.direction_rad, math.radians(210.0)) < 0.5


def _rod_frame(angle_deg: float, *, depth: bool) -> tuple[Frame, Detection, np.ndarray]:
    mask, tip = _rod(angle_deg, pointed=True)
    gray = _image(mask)
    rgb = np.repeat(gray[..., None], 3, axis=2)
    depth_m = np.where(mask, 0.24, 0.6).astype(np.float32) if depth else None
    frame = Frame(rgb=rgb, depth=depth_m, intrinsics=INTR, frame_id=FrameId(0, 1))
    return frame, Detection(obj_id=1, score=0.8, bbox_xyxy=_box(mask), mask=mask), tip


def test_estimator_puts_the_model_tip_at_the_tip_pixel() -> None:
    screw = get_object("screw_m4x20", 1)
    frame, det, tip = _rod_frame(80.0, depth=True)
    # the paper's whole-region moments: this rod is long and unoccluded (the tip window is for occluded parts)
    (hyp,) = MomentTipEstimator({"tip_window_fraction": 0.0}).estimate(frame=frame, detections=[det], models={1: screw})
    extra = hyp.diagnostics.extra
    assert np.linalg.norm(np.array(extra["tip_uv"]) - tip) <= 1.0
    assert angle_difference_deg(math.radians(extra["tip_direction_deg"]), math.radians(80.0)) < 0.5
    assert extra["depth_source"] == "tip" and extra["depth_m"] == pytest.approx(0.24)
    assert extra["tip_side_source"] == "gravity_down" and hyp.score == pytest.approx(0.8)
    tip_obj, axis_obj = model_tip_axis(screw)
    uv, direction, z = project_tip_axis(hyp.cam_from_obj, tip_obj, axis_obj, INTR)
    np.testing.assert_allclose(uv, extra["tip_uv"], atol=1e-6)
    assert math.degrees(direction) == pytest.approx(extra["tip_direction_deg"], abs=1e-6) and z == pytest.approx(0.24)
    assert len(extra["end_points"]) == 2 and -90.0 < extra["theta_deg"] <= 90.0


def test_tip_side_and_default_depth() -> None:
    screw = get_object("screw_m4x20", 1)
    frame, det, tip = _rod_frame(80.0, depth=False)  # the tip points down the image
    models = {1: screw}
    (down,) = MomentTipEstimator().estimate(frame=frame, detections=[det], models=models)
    (up,) = MomentTipEstimator({"tip_side": "up"}).estimate(frame=frame, detections=[det], models=models)
    assert np.linalg.norm(np.array(down.diagnostics.extra["tip_uv"]) - tip) <= 1.0
    assert np.linalg.norm(np.array(up.diagnostics.extra["tip_uv"]) - (tip - 70.0 * _direction(80.0))) <= 1.5
    assert down.diagnostics.extra["depth_source"] == "default"
    assert down.cam_from_obj[:3, :3] @ model_tip_axis(screw)[0] @ [0, 0, 1] + down.cam_from_obj[2, 3] == (
        pytest.approx(0.25)
    )
    # base_from_cam turned upside down: gravity points up the image, so "down" takes the other end
    upside_down = np.eye(4)
    upside_down[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]  # the base's -z is the camera's -y
    flipped = Frame(rgb=frame.rgb, depth=None, intrinsics=INTR, base_from_cam=upside_down)
    (other,) = MomentTipEstimator().estimate(frame=flipped, detections=[det], models=models)
    assert np.linalg.norm(np.array(other.diagnostics.extra["tip_uv"]) - up.diagnostics.extra["tip_uv"]) < 1e-9
    hinted = Detection(obj_id=1, score=0.8, bbox_xyxy=det.bbox_xyxy, mask=det.mask, extra={"tip_xy": [80.0, 20.0]})
    (hyp,) = MomentTipEstimator().estimate(frame=frame, detections=[hinted], models=models)
    assert hyp.diagnostics.extra["tip_side_source"] == "hint"
    assert hyp.diagnostics.extra["tip_uv"] == up.diagnostics.extra["tip_uv"]


@pytest.fixture(scope="module")
def small_parts_results() -> list[dict]:
    from posekit.datasets.synth.synthesizer import Synthesizer

    synth = Synthesizer("small-parts", seed=0)
    oracle, estimator = GroundTruthDetector(), MomentTipEstimator()
    rows = []
    for scene_id in range(8):
        frame = synth.render(scene_id, 0).frame
        dets = oracle.detect(frame=frame, models=synth.models)
        (hyp,) = estimator.estimate(frame=frame.without_gt(), detections=dets, models=synth.models)
        gt = frame.gt[0]
        extra = hyp.diagnostics.extra
        err = tip_errors(extra["tip_uv"], math.radians(extra["tip_direction_deg"]), gt.cam_from_obj,
                         synth.models[gt.obj_id], frame.intrinsics)  # fmt: skip
        err["pose_depth_error_m"] = abs(extra["depth_m"] - err["gt_depth_m"])
        rows.append(err)
    return rows


def test_small_parts_frames_with_oracle_detections(small_parts_results: list[dict]) -> None:
    """Eight rendered frames (screws and bits held 0.2–0.3 m away): the issue's targets on their medians."""
    tip_mm = np.array([r["tip_mm"] for r in small_parts_results])
    axis_deg = np.array([r["axis_deg"] for r in small_parts_results])
    assert np.median(tip_mm) <= 1.0 and tip_mm.max() < 2.0
    assert np.median(axis_deg) <= 3.0
    assert not any(r["flipped"] for r in small_parts_results)
    assert max(r["pose_depth_error_m"] for r in small_parts_results) < 0.01  # depth read near the tip


def test_bad_input_is_a_clear_error() -> None:
    screw = get_object("screw_m4x20", 1)
    frame, det, _ = _rod_frame(80.0, depth=False)
    est = MomentTipEstimator()
    empty = Detection(obj_id=1, score=0.5, bbox_xyxy=[40.0, 40.0, 40.0, 70.0])
    with pytest.raises(InputError, match=r"detection 0: bbox_xyxy \[40.0, 40.0, 40.0, 70.0\] is empty"):
        est.estimate(frame=frame, detections=[empty], models={1: screw})
    outside = Detection(obj_id=1, score=0.5, bbox_xyxy=[W + 5.0, 10.0, W + 20.0, 30.0])
    with pytest.raises(InputError, match="is empty inside the 160×140 image"):
        est.estimate(frame=frame, detections=[outside], models={1: screw})
    blank = Detection(obj_id=1, score=0.5, bbox_xyxy=[2.0, 2.0, 30.0, 30.0])  # uniform background: no edges
    with pytest.raises(InputError, match=r"detection 0 \(obj 1\): box .*: 0 edge points \(Canny 40/120\)"):
        est.estimate(frame=frame, detections=[blank], models={1: screw})
    assert MomentTipEstimator({"skip_failed": True}).estimate(frame=frame, detections=[blank, det], models={1: screw})
    hinted = Detection(obj_id=1, score=0.5, bbox_xyxy=det.bbox_xyxy, extra={"tip_xy": "left"})
    with pytest.raises(InputError, match=r"extra\['tip_xy'\]: expected a pixel \[u, v\]"):
        est.estimate(frame=frame, detections=[hinted], models={1: screw})
    with pytest.raises(ConfigError, match="canny_low"):
        MomentTipEstimator({"canny_low": 200.0, "canny_high": 100.0})
    with pytest.raises(InputError, match="empty"):
        find_tip(np.zeros((0, 0), np.uint8), [0, 0, 0, 0], params=MomentTipParams())
