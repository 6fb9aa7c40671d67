"""Paper 002's analytic pipeline: detectors.template_match and estimators.analytic_inclination.

Noise-free synthetic frames of the brake plate under a D435 (1280×720, f = 640 px) 0.75 m above
the line, the plate in Table 2's four poses and a few others (r_x, r_y, r_z as
``se3.from_euler_xyz_deg`` in the robot-base frame, the scenario's convention).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

import posekit
from posekit.datasets.objects import get_object
from posekit.datasets.synth import BRAKE_TABLE2
from posekit.errors import ConfigError
from posekit.geometry import se3
from posekit.geometry.keypoints import image_angle_of_axis
from posekit.geometry.planes import fit_height_plane
from posekit.geometry.render import render_depth
from posekit.plugins.detectors.template_match import TemplateMatchDetector, render_top_view
from posekit.plugins.estimators.analytic_inclination import (
    AnalyticInclinationEstimator,
    euler_from_slopes,
    rotation_xyz,
)
from posekit.testing import check_contract
from posekit.types import CameraIntrinsics, Detection, Frame, FrameId, GroundTruthInstance, ObjectModel

PIPELINES = Path(__file__).resolve().parents[2] / "pipelines"
INTR = CameraIntrinsics(fx=640.0, fy=640.0, cx=639.5, cy=359.5, width=1280, height=720)  # the d435 preset
TABLE2 = [BRAKE_TABLE2[name][1] for name in BRAKE_TABLE2]
XY = [(-0.12, 0.08), (0.15, -0.05), (0.0, 0.1), (0.1, 0.12)]
# Table 2, plus a level plate, a tilt about x, and large slopes in other yaws
POSES = [*zip(TABLE2, XY, strict=True), ((0.0, 0.0, 0.0), (0.05, 0.03)), ((20.0, 5.0, 60.0), (-0.05, -0.1)),
         ((-3.0, 25.0, 160.0), (0.2, 0.0)), ((8.0, -35.0, -120.0), (-0.2, -0.02))]  # fmt: skip
IDS = ["negative_slope", "positive_slope", "flat_horizontal", "yawed_horizontal", "level", "roll20", "yaw160",
       "yaw-120"]  # fmt: skip


def plate() -> ObjectModel:
    return get_object("brake_plate", 1)


def looking_down(tilt_deg: tuple[float, float] = (1.0, -0.5), height_m: float = 0.75) -> np.ndarray:
    """``base_from_cam`` of a camera ``height_m`` above the base origin looking down, slightly tilted."""
    base_from_cam = np.eye(4)
    base_from_cam[:3, :3] = se3.from_euler_xyz_deg([tilt_deg[0], tilt_deg[1], 0.0]) @ np.diag([1.0, -1.0, -1.0])
    base_from_cam[:3, 3] = [0.0, 0.0, height_m]
    return base_from_cam


def scene(
    euler_deg, xy, *, base_from_cam: np.ndarray | None = None, extrinsics: bool = True
) -> tuple[Frame, np.ndarray]:
    """A noise-free frame of the plate resting (lowest point down) on the line z = 0, and its ``cam_from_obj``."""
    model = plate()
    base_from_cam = looking_down() if base_from_cam is None else base_from_cam
    base_from_obj = np.eye(4)
    base_from_obj[:3, :3] = se3.from_euler_xyz_deg(euler_deg)
    lowest = float((model.vertices @ base_from_obj[:3, :3].T)[:, 2].min())
    base_from_obj[:3, 3] = [xy[0], xy[1], -lowest]
    cam_from_obj = se3.invert(base_from_cam) @ base_from_obj
    # the line's depth in closed form, the plate rendered over it
    u, v = np.meshgrid(np.arange(INTR.width), np.arange(INTR.height))
    rays = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones(u.shape)], axis=-1)
    line = (-base_from_cam[2, 3] / (rays @ base_from_cam[2, :3])).astype(np.float32)
    obj = render_depth(model, cam_from_obj, INTR)
    visible = (obj > 0) & (obj < line)
    depth = np.where(visible, obj, line)
    ys, xs = np.nonzero(visible)
    box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)
    gt = GroundTruthInstance(obj_id=1, cam_from_obj=cam_from_obj, bbox_visib_xyxy=box, mask_visib=visible,
                             visib_fract=1.0)  # fmt: skip
    frame = Frame(rgb=None, depth=depth, intrinsics=INTR, base_from_cam=base_from_cam if extrinsics else None,
                  frame_id=FrameId(0, 0), gt=(gt,))  # fmt: skip
    return frame, cam_from_obj


def oracle(frame: Frame, **extra) -> Detection:
    """What detectors.ground_truth outputs: box, visible mask and the projected x-axis angle."""
    (gt,) = frame.gt
    angle = image_angle_of_axis(gt.cam_from_obj, np.array([1.0, 0.0, 0.0]), plate().center, INTR)
    return Detection(obj_id=1, score=1.0, bbox_xyxy=gt.bbox_visib_xyxy, mask=gt.mask_visib, angle_rad=angle,
                     extra=extra)  # fmt: skip


def centre_px(cam_from_obj: np.ndarray) -> np.ndarray:
    c = cam_from_obj[:3, :3] @ plate().center + cam_from_obj[:3, 3]
    return np.array([INTR.fx * c[0] / c[2] + INTR.cx, INTR.fy * c[1] / c[2] + INTR.cy])


def errors(cam_from_obj: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """(position error mm, rotation error deg)."""
    return float(np.linalg.norm(cam_from_obj[:3, 3] - gt[:3, 3]) * 1e3), float(
        se3.rotation_angle_deg(cam_from_obj[:3, :3], gt[:3, :3])
    )


def angle_error_deg(a: float, b: float) -> float:
    return abs(math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi))


# --------------------------------------------------------------------------------------------
# The maths
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("euler", [(2.1, -46.5, 42.3), (20.0, 5.0, 60.0), (-8.0, 35.0, -150.0), (0.0, 0.0, 90.0)])
def test_euler_from_slopes_inverts_the_paper_composition(euler) -> None:
    R = se3.from_euler_xyz_deg(euler)
    n = R[:, 2]  # the plate normal
    gradient = -n[:2] / n[2]  # Z = a X + b Y
    yaw = math.atan2(R[1, 0], R[0, 0])
    slope_x = gradient @ [math.cos(yaw), math.sin(yaw)]
    slope_y = gradient @ [-math.sin(yaw), math.cos(yaw)]
    np.testing.assert_allclose(np.degrees(euler_from_slopes(slope_x, slope_y, yaw)), euler, atol=1e-9)
    np.testing.assert_allclose(rotation_xyz(np.radians(euler)), R, atol=1e-12)
    # the paper's uncorrected r_x = atan(ΔZ/ΔY) is off for sloped poses: the cos(r_y) matters
    if abs(euler[1]) > 30 and abs(euler[0]) > 1:
        assert abs(math.degrees(math.atan(slope_y)) - euler[0]) > 0.5


def test_inclination_fit_is_robust() -> None:
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.07, 0.07, (600, 2))
    z = 0.3 + 0.8 * xy[:, 0] - 0.1 * xy[:, 1] + rng.normal(0, 3e-4, 600)
    z[:60] -= rng.uniform(0.004, 0.05, 60)  # 10 % outliers: a wall and the support
    fit = fit_height_plane(np.column_stack([xy, z]), min_residual_m=5e-4)
    assert fit is not None
    np.testing.assert_allclose(fit.gradient, [0.8, -0.1], atol=5e-3)
    assert fit.inliers <= 545 and fit.rms_m < 5e-4


# --------------------------------------------------------------------------------------------
# The estimator
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("euler", "xy"), POSES, ids=IDS)
def test_estimator_recovers_slopes_and_yaw(euler, xy) -> None:
    frame, gt = scene(euler, xy)
    est = AnalyticInclinationEstimator()
    (hyp,) = est.estimate(frame=frame.without_gt(), detections=[oracle(frame)], models={1: plate()})
    dt, dr = errors(hyp.cam_from_obj, gt)
    assert dt < 0.5 and dr < 0.2, (dt, dr)
    # the paper's angles, in the robot-base frame, are the scenario's Euler angles
    np.testing.assert_allclose(hyp.diagnostics.extra["r_xyz_deg"], euler, atol=0.3)
    assert hyp.diagnostics.converged and hyp.diagnostics.extra["angle_source"].startswith("detection")


@pytest.mark.parametrize(("euler", "xy"), [POSES[0], POSES[2]], ids=["sloped", "flat"])
def test_paper_literal_centre_and_angle(euler, xy) -> None:
    """With the exact centre pixel and r_z and no refinement: only the inclination and p_z are estimated."""
    frame, gt = scene(euler, xy)
    det = oracle(frame, center_px=centre_px(gt).tolist())
    est = AnalyticInclinationEstimator({"refine_on_plane": False})
    (hyp,) = est.estimate(frame=frame.without_gt(), detections=[det], models={1: plate()})
    dt, dr = errors(hyp.cam_from_obj, gt)
    assert dt < 0.1 and dr < 0.05, (dt, dr)
    assert hyp.diagnostics.extra["center_source"] == "matcher"
    # p_z, the paper's median depth at the centre, is the top surface there
    assert (
        abs(hyp.diagnostics.extra["depth_center_m"] - frame.depth[round(centre_px(gt)[1]), round(centre_px(gt)[0])])
        < 1e-3
    )


def test_without_extrinsics_the_reference_is_the_camera_looking_down() -> None:
    euler, xy = POSES[1]
    frame, gt = scene(euler, xy, base_from_cam=looking_down((0.0, 0.0)), extrinsics=False)
    (hyp,) = AnalyticInclinationEstimator().estimate(frame=frame.without_gt(), detections=[oracle(frame)],
                                                     models={1: plate()})  # fmt: skip
    dt, dr = errors(hyp.cam_from_obj, gt)
    assert dt < 0.5 and dr < 0.2
    assert hyp.diagnostics.extra["reference"] == "camera looking down"
    # (a geodesic error below 0.2° may split into up to ~0.3° on single Euler angles at a 43° slope)
    np.testing.assert_allclose(hyp.diagnostics.extra["r_xyz_deg"], euler, atol=0.3)


def test_without_an_angle_the_principal_axis_is_used() -> None:
    euler, xy = POSES[3]
    frame, gt = scene(euler, xy)
    det = oracle(frame)
    det = Detection(obj_id=1, score=1.0, bbox_xyxy=det.bbox_xyxy, mask=det.mask)
    (hyp,) = AnalyticInclinationEstimator().estimate(frame=frame.without_gt(), detections=[det], models={1: plate()})
    assert "moments" in hyp.diagnostics.extra["angle_source"]
    # right up to the 180° turn about the plate normal that moments cannot tell
    flipped = hyp.cam_from_obj @ np.diag([-1.0, -1.0, 1.0, 1.0])
    dr = min(errors(hyp.cam_from_obj, gt)[1], errors(flipped, gt)[1])
    assert dr < 0.3


def test_too_small_a_mask_assumes_a_level_plate() -> None:
    frame, gt = scene(*POSES[4])  # level
    c = np.rint(centre_px(gt)).astype(int)
    mask = np.zeros(frame.shape, dtype=bool)
    mask[c[1] - 3 : c[1] + 4, c[0] - 3 : c[0] + 4] = True
    det = Detection(obj_id=1, score=1.0, bbox_xyxy=[c[0] - 3, c[1] - 3, c[0] + 4, c[1] + 4], mask=mask,
                    angle_rad=oracle(frame).angle_rad, extra={"center_px": centre_px(gt).tolist()})  # fmt: skip
    (hyp,) = AnalyticInclinationEstimator().estimate(frame=frame.without_gt(), detections=[det], models={1: plate()})
    assert hyp.diagnostics.converged is False and "flat assumed" in hyp.diagnostics.extra["plane_fit"]
    dt, dr = errors(hyp.cam_from_obj, gt)
    assert dt < 0.5 and dr < 0.2  # the plate is level: "flat" is right


def test_estimator_contract() -> None:
    check_contract(AnalyticInclinationEstimator)


# --------------------------------------------------------------------------------------------
# The template matcher
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def matcher() -> TemplateMatchDetector:
    return TemplateMatchDetector()  # shared: its template cache is filled once


MATCH_CASES = [POSES[0], POSES[2], POSES[3], POSES[6], ((0.9, 1.0, 121.1 - 180.0), XY[2])]


@pytest.mark.parametrize(("euler", "xy"), MATCH_CASES, ids=["sloped", "flat", "yawed", "yaw160", "flat_flipped"])
def test_matcher_finds_the_plate_and_its_rz(matcher, euler, xy) -> None:
    frame, gt = scene(euler, xy)
    (det,) = matcher.detect(frame=frame.without_gt(), models={1: plate()})
    truth = image_angle_of_axis(gt, np.array([1.0, 0.0, 0.0]), plate().center, INTR)
    centre_err = float(np.linalg.norm(np.asarray(det.extra["center_px"]) - centre_px(gt)))
    sloped = abs(euler[1]) > 10
    # a level plate: r_z within 0.5° and the centre within 1.5 px; a sloped one, seen in perspective
    # by a flat template, within 3° and 6 px (the estimator refines both on the plate's plane)
    assert angle_error_deg(det.angle_rad, truth) < (3.0 if sloped else 0.5)
    assert centre_err < (6.0 if sloped else 1.5)
    assert det.obj_id == 1 and det.score > 0.9
    (gt_inst,) = frame.gt
    iou = (det.mask & gt_inst.mask_visib).sum() / (det.mask | gt_inst.mask_visib).sum()
    assert iou > 0.97


def test_flipped_plate_is_told_from_the_unflipped(matcher) -> None:
    """The moments give the axis up to 180°; the notch, the arch and the holes decide."""
    a, _ = scene((0.9, 1.0, 30.0), (0.0, 0.05))
    b, _ = scene((0.9, 1.0, 210.0), (0.0, 0.05))
    (da,) = matcher.detect(frame=a.without_gt(), models={1: plate()})
    (db,) = matcher.detect(frame=b.without_gt(), models={1: plate()})
    assert 179.0 < angle_error_deg(da.angle_rad, db.angle_rad) <= 180.0


@pytest.mark.parametrize(("euler", "xy"), POSES, ids=IDS)
def test_matcher_then_estimator(matcher, euler, xy) -> None:
    frame, gt = scene(euler, xy)
    dets = matcher.detect(frame=frame.without_gt(), models={1: plate()})
    (hyp,) = AnalyticInclinationEstimator().estimate(frame=frame.without_gt(), detections=dets, models={1: plate()})
    dt, dr = errors(hyp.cam_from_obj, gt)
    assert dt < 0.5 and dr < 0.2, (dt, dr)


@pytest.mark.parametrize("reference_distance_m", [0.742, 0.9])
def test_reference_image_from_a_file(tmp_path, reference_distance_m: float) -> None:
    # a reference photographed at another distance than the render distance is rescaled to the plate's depth
    ref = render_top_view(plate(), INTR.fx, INTR.fy, reference_distance_m)
    path = tmp_path / "plate_top.png"
    cv2.imwrite(str(path), ref.image)
    frame, gt = scene(*POSES[3])
    det = TemplateMatchDetector({"references": {1: str(path)}, "reference_distance_m": reference_distance_m})
    (d,) = det.detect(frame=frame.without_gt(), models={1: plate()})
    assert d.score > 0.9
    truth = image_angle_of_axis(gt, np.array([1.0, 0.0, 0.0]), plate().center, INTR)
    assert angle_error_deg(d.angle_rad, truth) < 0.5
    assert np.linalg.norm(np.asarray(d.extra["center_px"]) - centre_px(gt)) < 1.5


def test_particle_filter_drops_what_is_not_a_plate(matcher) -> None:
    frame, _ = scene((0.0, 0.0, 0.0), (0.0, 0.0))
    depth = frame.depth.copy()
    (gt,) = frame.gt
    depth[gt.mask_visib] = depth[~gt.mask_visib].max()  # the empty line
    assert matcher.detect(frame=Frame(rgb=None, depth=depth, intrinsics=INTR, base_from_cam=frame.base_from_cam),
                          models={1: plate()}) == []  # fmt: skip
    depth[300:330, 600:625] -= 0.03  # a 25 × 30 mm block: too small
    depth[500:700, 100:600] -= 0.03  # a 200 × 400 mm board: too big
    assert matcher.detect(frame=Frame(rgb=None, depth=depth, intrinsics=INTR, base_from_cam=frame.base_from_cam),
                          models={1: plate()}) == []  # fmt: skip


def test_fixed_threshold_band_and_bad_params() -> None:
    frame, gt = scene((0.9, 1.0, 121.1), (0.0, 0.1))
    det = TemplateMatchDetector({"depth_band_mm": (600.0, 745.0)})  # the paper's fixed NI threshold
    (d,) = det.detect(frame=frame.without_gt(), models={1: plate()})
    assert np.linalg.norm(np.asarray(d.extra["center_px"]) - centre_px(gt)) < 1.5
    # the paper's fixed particle limits (px): the plate is about 130 × 50 px, 5,200 px² here
    found = TemplateMatchDetector({"width_px": (20, 200), "height_px": (20, 200), "area_px": (3000, 8000)})
    assert len(found.detect(frame=frame.without_gt(), models={1: plate()})) == 1
    too_big = TemplateMatchDetector({"area_px": (6000, 9000)})
    assert too_big.detect(frame=frame.without_gt(), models={1: plate()}) == []
    with pytest.raises(ConfigError, match="depth_band_mm"):
        TemplateMatchDetector({"depth_band_mm": (745.0, 600.0)})
    with pytest.raises(ConfigError, match=r"references\.1"):
        TemplateMatchDetector({"references": {1: "/no/such/plate.png"}})


def test_detector_contract() -> None:
    check_contract(TemplateMatchDetector)


# --------------------------------------------------------------------------------------------
# The pipelines
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper002_analytic", "paper002_analytic_gt"])
def test_pipeline_runs(name) -> None:
    frame, gt = scene(*POSES[0])
    result = posekit.load_pipeline(PIPELINES / f"{name}.yaml")(frame, {1: plate()})
    assert result.ok, result.errors
    (pose,) = result.poses
    dt, dr = errors(pose.cam_from_obj, gt)
    assert dt < 0.5 and dr < 0.2, (dt, dr)
    (grasp,) = result.grasps
    assert grasp.kind == "suction" and grasp.base_from_gripper is not None


def test_pipeline_on_noisy_scenario_frames() -> None:
    """The brake-plates scenario with the D435 sensor model (noise, specular dropouts, a support
    under the sloped plates), at 640×360: within the paper's own bounds (< 2 mm, < 1°, Table 4)."""
    from posekit.datasets.synth import Synthesizer

    synth = Synthesizer("brake-plates", noise=1.0, width=640, height=360, seed=3)
    pipe = posekit.load_pipeline(PIPELINES / "paper002_analytic.yaml")
    for im_id in (0, 2):  # negative slope, flat horizontal
        frame = synth.render(2, im_id).frame
        result = pipe(frame, synth.models)
        (pose,) = result.poses
        dt, dr = errors(pose.cam_from_obj, frame.gt[0].cam_from_obj)
        assert dt < 2.0 and dr < 1.0, (im_id, dt, dr)


def test_the_line_plane_comes_from_the_depth_not_the_extrinsics_z0() -> None:
    """A calibrated cell whose base z = 0 is 30 cm above the line (the robot's table, say): the depth
    does not lie on it, so the detector fits the line's plane to the depth and finds the plate as
    with z = 0 on the line; taking the base z = 0 as the line, the threshold sits above the plate
    and nothing is found."""
    import dataclasses

    from posekit.datasets.synth import Synthesizer

    synth = Synthesizer("brake-plates", noise=1.0, width=640, height=360, seed=3)
    frame = synth.render(2, 0).frame
    lowered = np.eye(4)
    lowered[2, 3] = -0.30  # base z = 0 now lies 0.3 m nearer the camera than the line
    moved = dataclasses.replace(frame, base_from_cam=lowered @ frame.base_from_cam)
    reference = TemplateMatchDetector().detect(frame=frame, models=synth.models)
    found = TemplateMatchDetector().detect(frame=moved, models=synth.models)
    assert len(reference) == len(found) == 1
    np.testing.assert_allclose(found[0].bbox_xyxy, reference[0].bbox_xyxy, atol=1.0)
    assert abs(found[0].angle_rad - reference[0].angle_rad) < 1e-3
    assert TemplateMatchDetector({"support": "extrinsics"}).detect(frame=moved, models=synth.models) == []
    (fitted,) = TemplateMatchDetector({"support": "depth"}).detect(frame=frame, models=synth.models)
    np.testing.assert_allclose(fitted.bbox_xyxy, reference[0].bbox_xyxy, atol=1.0)
