"""LINEMOD: the view sphere, template rolls, symmetry pruning, poses from matches, the detector and the estimator."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from posekit.errors import InputError
from posekit.features import linemod as lm
from posekit.geometry.camera import optical_axis_to_ray
from posekit.geometry.render import ModelRenderer
from posekit.geometry.se3 import axis_angle_to_matrix, rotation_angle_deg
from posekit.metrics.detection import box_iou
from posekit.plugins.detectors.linemod import LinemodDetector
from posekit.plugins.estimators.linemod import LinemodEstimator
from posekit.testing import default_scene
from posekit.types import CameraIntrinsics, Detection, Frame, ObjectModel

# The contract box at its distance, views every 20° over the whole sphere: about 2,000 templates.
PARAMS = {"distances_m": [0.5], "elevation_deg": [-90.0, 90.0], "view_step_deg": 20.0, "inplane_step_deg": 20.0}
STEP_DEG = 20.0
# The contract box (60 × 40 × 100 mm) looks the same turned 180° about any of its axes.
BOX_SYMMETRIES = [np.eye(3)] + [axis_angle_to_matrix(math.pi * np.eye(3)[i]) for i in range(3)]


def box_rotation_error_deg(R: np.ndarray, R_gt: np.ndarray) -> float:
    return min(float(rotation_angle_deg(R, R_gt @ s)) for s in BOX_SYMMETRIES)


@pytest.fixture(scope="module")
def scene():
    return default_scene()


def test_view_sphere_counts_and_rolls() -> None:
    rots = lm.view_rotations((0.0, 90.0), 30.0, 90.0)
    # rings at 0°, 30°, 60°, 90° with 12, 10, 6 and 1 azimuths; 4 in-plane angles each
    assert rots.shape == (29, 4, 3, 3)
    flat = rots.reshape(-1, 3, 3)
    assert np.allclose(flat @ flat.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(flat), 1.0)
    towards_cam = -rots[:, 0, 2, :]  # the camera's +z looks at the object
    assert np.allclose(np.degrees(np.arcsin(towards_cam[[0, 12, 22, 28], 2])), [0.0, 30.0, 60.0, 90.0])
    # the in-plane angle turns the camera about its optical axis only
    assert np.allclose(rots[:, 1, 2], rots[:, 0, 2])
    assert np.allclose(np.einsum("vi,vi->v", rots[:, 1, 0], rots[:, 0, 0]), 0.0, atol=1e-12)


def test_roll_image_is_the_rolled_camera(scene) -> None:
    model = scene.models[1]
    intr = lm._template_camera(model, 0.5, 300.0)
    rots = lm.view_rotations((0.0, 90.0), 45.0, 60.0)
    renderer = ModelRenderer()
    _, depth0 = lm._render_view(model, rots[3, 0], 0.5, intr, renderer)
    _, depth2 = lm._render_view(model, rots[3, 2], 0.5, intr, renderer)
    rolled = lm.roll_image(depth0, lm.inplane_angles_rad(60.0)[2], (intr.cx, intr.cy), nearest=True)
    both = (depth2 > 0) & (rolled > 0)
    assert np.count_nonzero((depth2 > 0) != (rolled > 0)) < 0.03 * np.count_nonzero(depth2 > 0)
    assert np.abs(depth2[both] - rolled[both]).max() < 0.002


def test_symmetric_views_are_pruned() -> None:
    rots = lm.view_rotations((0.0, 0.0), 30.0, 360.0).reshape(-1, 3, 3)  # 12 views round the equator
    half_turn = np.eye(4)
    half_turn[:3, :3] = axis_angle_to_matrix([0.0, 0.0, math.pi])  # about the up axis
    keep = lm.prune_symmetric(rots, [half_turn], tol_deg=5.0)
    assert keep.tolist() == list(range(6))  # the other six are the first six turned half round


def test_detector_finds_the_box_with_its_pose(scene) -> None:
    (gt,) = scene.frame.gt
    dets = LinemodDetector(PARAMS).detect(frame=scene.frame.without_gt(), models=scene.models)
    assert dets, "the box was not detected"
    best = dets[0]
    assert best.obj_id == 1 and 0.8 <= best.score <= 1.0
    assert box_iou(best.bbox_xyxy[None], gt.bbox_visib_xyxy[None])[0, 0] > 0.7
    pose = np.asarray(best.extra["cam_from_obj"])
    assert box_rotation_error_deg(pose[:3, :3], gt.cam_from_obj[:3, :3]) < STEP_DEG
    assert np.linalg.norm(pose[:3, 3] - gt.cam_from_obj[:3, 3]) < 0.02


def test_pose_of_an_exact_template_view_off_axis(scene) -> None:
    """A view rendered at a template's rotation, off the optical axis, gives that template back."""
    model = scene.models[1]
    intr = CameraIntrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5, width=320, height=240)
    bank = lm.trained_templates(model, LinemodDetector.Params(**PARAMS).linemod_settings(intr))
    k = len(bank) // 3
    ray = np.array([(230.0 - intr.cx) / intr.fx, (80.0 - intr.cy) / intr.fy, 1.0])
    ray /= np.linalg.norm(ray)
    cam_from_obj = np.eye(4)
    cam_from_obj[:3, :3] = optical_axis_to_ray(ray) @ bank.rotations[k]
    cam_from_obj[:3, 3] = ray * 0.52 - cam_from_obj[:3, :3] @ model.center
    out = ModelRenderer().render_scene(intr, [(model, cam_from_obj)])
    shade = np.clip(np.abs(out.normals[..., 2]), 0.2, 1.0)[..., None]
    rgb = np.where(out.depth[..., None] > 0, np.array([200.0, 80.0, 40.0]) * shade, 90.0).astype(np.uint8)
    depth = np.where(out.depth > 0, out.depth, 0.8).astype(np.float32)  # a flat background
    found = lm.posed_matches(bank, model, rgb, depth, intr, 80.0)
    assert found and found[0].match.similarity > 95.0
    pose = found[0].pose
    assert box_rotation_error_deg(pose.cam_from_obj[:3, :3], cam_from_obj[:3, :3]) < 2.0
    assert np.linalg.norm(pose.cam_from_obj[:3, 3] - cam_from_obj[:3, 3]) < 0.01
    assert abs(pose.centre_px[0] - 230.0) <= 3 and abs(pose.centre_px[1] - 80.0) <= 3
    assert pose.depth_inliers > 0.9


def test_estimator_searches_a_gt_box(scene) -> None:
    (gt,) = scene.frame.gt
    hyps = LinemodEstimator(PARAMS).estimate(
        frame=scene.frame.without_gt(), detections=scene.detections, models=scene.models
    )
    assert len(hyps) == 1
    (hyp,) = hyps
    assert hyp.diagnostics.extra["source"] == "box search" and hyp.score > 0.6
    assert box_rotation_error_deg(hyp.cam_from_obj[:3, :3], gt.cam_from_obj[:3, :3]) < STEP_DEG
    assert np.linalg.norm(hyp.cam_from_obj[:3, 3] - gt.cam_from_obj[:3, 3]) < 0.02


def test_estimator_passes_on_the_detection_pose(scene) -> None:
    pose = np.eye(4)
    pose[:3, 3] = [0.05, -0.02, 0.6]
    det = Detection(
        obj_id=1, score=0.83, bbox_xyxy=np.array([10.0, 10.0, 50.0, 60.0]), extra={"cam_from_obj": pose.tolist()}
    )
    (hyp,) = LinemodEstimator(PARAMS).estimate(frame=scene.frame.without_gt(), detections=[det], models=scene.models)
    assert np.allclose(hyp.cam_from_obj, pose) and hyp.score == pytest.approx(0.83)
    bad = replace(det, extra={"cam_from_obj": (2.0 * pose).tolist()})
    with pytest.raises(InputError, match="cam_from_obj"):
        LinemodEstimator(PARAMS).estimate(frame=scene.frame.without_gt(), detections=[bad], models=scene.models)


def test_a_mesh_without_faces_is_an_input_error(scene) -> None:
    model = scene.models[1]
    flat = ObjectModel.from_arrays(1, model.vertices, np.zeros((0, 3), dtype=np.int64), name="points_only")
    with pytest.raises(InputError, match="no faces"):
        LinemodDetector(PARAMS).detect(frame=scene.frame.without_gt(), models={1: flat})


def test_templates_are_cached_by_content_and_survive_a_disk_round_trip(scene, tmp_path) -> None:
    model = scene.models[1]
    settings = LinemodDetector.Params(**PARAMS).linemod_settings(scene.frame.intrinsics)
    first = lm.trained_templates(model, settings)
    twin = ObjectModel.from_arrays(
        1, np.array(model.vertices), np.array(model.faces), name="a new load", vertex_normals=model.vertex_normals
    )
    assert lm.trained_templates(twin, settings) is first  # a second load of the mesh reuses the entry
    coarse = replace(settings, view_step_deg=60.0, inplane_step_deg=90.0)
    stored = lm.trained_templates(model, coarse, tmp_path)
    assert len(list((tmp_path / "linemod").glob("*.npz"))) == 1
    loaded = lm.templates_from_arrays(lm.templates_to_arrays(stored))
    assert len(loaded) == len(stored) and loaded.detector.numTemplates() == stored.detector.numTemplates()
    frame: Frame = scene.frame
    a = lm.match_templates(stored, frame.rgb, frame.depth, 70.0)
    b = lm.match_templates(loaded, frame.rgb, frame.depth, 70.0)
    assert a and a == b
