"""Keypoint detectors of paper 002 (§ 5.1): detectors.contour_keypoints, detectors.onnx_keypoints, and the
oracle keypoints and in-plane angle of detectors.ground_truth."""

from __future__ import annotations

import pickle
from dataclasses import replace

import numpy as np
import pytest

from posekit.datasets.objects import _brake_outline, brake_plate
from posekit.datasets.synth import Synthesizer
from posekit.errors import ConfigError, InputError
from posekit.geometry.keypoints import image_angle_rad, project_model_keypoints
from posekit.geometry.plate import plate_template
from posekit.geometry.se3 import from_euler_xyz_deg, make_transform, rotation_angle_deg
from posekit.plugins.detectors.contour_keypoints import ContourKeypointDetector
from posekit.plugins.detectors.ground_truth import GroundTruthDetector
from posekit.plugins.detectors.onnx_keypoints import OnnxKeypointDetector, letterbox
from posekit.plugins.estimators.pnp import PnPEstimator
from posekit.testing import check_contract, default_scene
from posekit.testing.scenes import plate_scene
from posekit.testing.toy_models import write_toy_pose_model
from posekit.types import CameraIntrinsics, Frame, FrameId, ObjectModel

# --------------------------------------------------------------------------------------------
# detectors.contour_keypoints on the brake-plates scenario
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def brake_frames() -> list[tuple[str, Frame, ObjectModel]]:
    """Rendered brake-plates frames (seed 0): a ±45° sloped and a flat plate at 1280×720, a flat one at 640×480."""
    out = []
    for size, im_ids in (((None, None), (0, 2)), ((640, 480), (3,))):
        synth = Synthesizer("brake-plates", seed=0, width=size[0], height=size[1])
        for im_id in im_ids:
            out.append((f"{synth.intrinsics.width}x{im_id}", synth.render(0, im_id).frame, synth.models[1]))
    return out


def test_contour_keypoints_find_the_five_keypoints_and_pnp_the_pose(brake_frames) -> None:
    """Within 3.5 px of the truth (0.4 px typical, 3 px at the raised end of a ±45° plate), in the model's order;
    PnP from them within 5 mm at 1280×720 and 10 mm at 640×480 (where the plate is 60 px long)."""
    for name, frame, model in brake_frames:
        (gt,) = frame.gt
        dets = ContourKeypointDetector().detect(frame=frame.without_gt(), models={1: model})
        assert len(dets) == 1, name
        (det,) = dets
        assert det.obj_id == 1 and 0.5 < det.score <= 1.0
        truth = project_model_keypoints(model, gt.cam_from_obj, frame.intrinsics)
        err = np.linalg.norm(det.keypoints - truth, axis=1)
        assert err.max() < 3.5 and np.median(err) < 1.5, (name, err)
        # the box and mask cover the plate's top face
        assert (det.mask & gt.mask_visib).sum() > 0.9 * det.mask.sum()
        assert np.all(np.abs(det.bbox_xyxy - gt.bbox_visib_xyxy) < 6), (name, det.bbox_xyxy, gt.bbox_visib_xyxy)
        assert abs(np.rad2deg(det.angle_rad - image_angle_rad(gt.cam_from_obj, frame.intrinsics, model.center))) < 3
        (hyp,) = PnPEstimator({"solver": "iterative"}).estimate(frame=frame.without_gt(), detections=[det],
                                                                models={1: model})  # fmt: skip
        t_err = np.linalg.norm(hyp.cam_from_obj[:3, 3] - gt.cam_from_obj[:3, 3])
        assert t_err < (0.005 if frame.intrinsics.width == 1280 else 0.010), (name, t_err)
        if frame.intrinsics.width == 1280:
            assert rotation_angle_deg(hyp.cam_from_obj[:3, :3], gt.cam_from_obj[:3, :3]) < 4.0


def test_contour_keypoints_on_exact_depth_are_subpixel() -> None:
    scene = plate_scene(width=640, height=480)
    (det,) = ContourKeypointDetector().detect(frame=scene.frame.without_gt(), models=scene.models)
    err = np.linalg.norm(det.keypoints - scene.detections[0].keypoints, axis=1)
    assert err.max() < 1.2 and err.mean() < 0.8, err


def test_contour_keypoints_find_nothing_without_a_part() -> None:
    scene = plate_scene()
    depth = np.where(scene.frame.gt[0].mask_visib, 0.0, scene.frame.depth).astype(np.float32)
    depth[depth == 0] = float(scene.frame.depth.max())  # the table only
    empty = replace(scene.frame, depth=depth, gt=None)
    assert ContourKeypointDetector().detect(frame=empty, models=scene.models) == []


def test_contour_keypoints_corner_order_is_not_fooled_by_yaw() -> None:
    """The plate turned by 0, 90, 180 and 270° about the view axis: the corners keep their names."""
    for yaw in (0.0, 90.0, 180.0, 270.0):
        cam_from_obj = make_transform(from_euler_xyz_deg([178.0, 4.0, yaw]), [0.0, 0.01, 0.742])
        scene = plate_scene(cam_from_obj=cam_from_obj)
        (det,) = ContourKeypointDetector().detect(frame=scene.frame.without_gt(), models=scene.models)
        assert np.linalg.norm(det.keypoints - scene.detections[0].keypoints, axis=1).max() < 1.5, yaw


def test_plate_template_of_the_brake_plate() -> None:
    template = plate_template(brake_plate(1))
    np.testing.assert_array_equal(template.corner_index, [0, 1, 2, 3])  # BL, BR, TR, TL counter-clockwise
    outline = _brake_outline()
    area = 0.5 * abs(np.sum(outline[:, 0] * np.roll(outline[:, 1], -1) - np.roll(outline[:, 0], -1) * outline[:, 1]))
    assert template.area_m2 == pytest.approx(area, rel=0.01)
    np.testing.assert_allclose(template.normal, [0.0, 0.0, 1.0], atol=1e-9)


def test_plate_template_rejects_unusable_keypoints() -> None:
    plate = brake_plate(1)
    kps = np.array(plate.annotations["keypoints"])
    kps[4, 2] += 0.01
    with pytest.raises(InputError, match="not coplanar"):
        plate_template(replace(plate, annotations={**plate.annotations, "keypoints": kps}))
    kps = np.array(plate.annotations["keypoints"])[[0, 1, 4]]
    with pytest.raises(InputError, match="at least 4"):
        plate_template(replace(plate, annotations={**plate.annotations, "keypoints": kps}))
    kps = np.array(plate.annotations["keypoints"])
    kps[3, :2] *= 0.5  # a corner moved inside the outline
    with pytest.raises(InputError, match="exactly 4 keypoints on the outline"):
        plate_template(replace(plate, annotations={**plate.annotations, "keypoints": kps}))


# --------------------------------------------------------------------------------------------
# detectors.ground_truth: oracle keypoints and angle_rad
# --------------------------------------------------------------------------------------------


def test_ground_truth_projects_the_model_keypoints() -> None:
    scene = plate_scene()
    (det,) = GroundTruthDetector().detect(frame=scene.frame, models=scene.models)
    np.testing.assert_allclose(det.keypoints, scene.detections[0].keypoints, atol=1e-9)
    (none,) = GroundTruthDetector({"with_keypoints": False}).detect(frame=scene.frame, models=scene.models)
    assert none.keypoints is None and none.angle_rad == pytest.approx(det.angle_rad)


def test_ground_truth_keypoint_noise_has_the_given_sigma_and_its_own_stream() -> None:
    scene = plate_scene()
    exact = scene.detections[0].keypoints
    noisy = GroundTruthDetector({"keypoint_noise_px": 0.8, "box_noise_px": 1.0})
    plain = GroundTruthDetector({"box_noise_px": 1.0})
    diffs = []
    for im_id in range(200):
        frame = replace(scene.frame, frame_id=FrameId(0, im_id))
        (a,) = noisy.detect(frame=frame, models=scene.models)
        (b,) = plain.detect(frame=frame, models=scene.models)
        np.testing.assert_array_equal(a.bbox_xyxy, b.bbox_xyxy)  # the box noise is unchanged
        diffs.append(a.keypoints - exact)
    assert np.std(diffs) == pytest.approx(0.8, rel=0.1)
    assert abs(np.mean(diffs)) < 0.1


def test_ground_truth_keypoint_outliers_move_one_keypoint_at_the_given_rate_and_range() -> None:
    scene = plate_scene()
    noisy = GroundTruthDetector({"keypoint_noise_px": 0.5, "box_noise_px": 1.0})
    outliers = GroundTruthDetector(
        {"keypoint_noise_px": 0.5, "box_noise_px": 1.0, "keypoint_outlier_rate": 0.2, "keypoint_outlier_px": [10, 60]}
    )
    moved = []
    for im_id in range(300):
        frame = replace(scene.frame, frame_id=FrameId(0, im_id))
        (a,) = outliers.detect(frame=frame, models=scene.models)
        (b,) = noisy.detect(frame=frame, models=scene.models)
        np.testing.assert_array_equal(a.bbox_xyxy, b.bbox_xyxy)  # boxes and keypoint noise are unchanged
        far = np.linalg.norm(a.keypoints - b.keypoints, axis=1)
        assert np.count_nonzero(far) <= 1
        moved += [float(d) for d in far if d > 0]
    assert len(moved) / 300 == pytest.approx(0.2, abs=0.06)
    assert 10.0 <= min(moved) and max(moved) <= 60.0


def test_ground_truth_angle_convention() -> None:
    """angle_rad = atan2(dv, du) of the projected object x axis: 0 = right, +90° = down in the image."""
    intr = CameraIntrinsics(fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=640, height=480)
    for yaw_deg in (0.0, 30.0, 90.0, -120.0):
        yaw = np.deg2rad(yaw_deg)
        Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        cam_from_obj = make_transform(Rz @ np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.7])  # top up, camera above
        assert image_angle_rad(cam_from_obj, intr, np.zeros(3)) == pytest.approx(yaw, abs=1e-9)
    looking_along_x = make_transform(from_euler_xyz_deg([0.0, 90.0, 0.0]), [0.0, 0.0, 0.7])
    assert image_angle_rad(looking_along_x, intr, np.zeros(3)) is None


def test_ground_truth_without_keypoint_annotations_keeps_its_old_output() -> None:
    scene = default_scene()
    (det,) = GroundTruthDetector().detect(frame=scene.frame, models=scene.models)
    assert det.keypoints is None and det.angle_rad is not None
    np.testing.assert_array_equal(det.bbox_xyxy, scene.frame.gt[0].bbox_visib_xyxy)
    np.testing.assert_array_equal(det.mask, scene.frame.gt[0].mask_visib)
    (no_model,) = GroundTruthDetector().detect(frame=scene.frame, models={})
    assert no_model.keypoints is None and no_model.angle_rad is None


# --------------------------------------------------------------------------------------------
# detectors.onnx_keypoints with a tiny model in the YOLOv8-pose layout
# --------------------------------------------------------------------------------------------

K_PTS = 5


def _lb(points: np.ndarray, r: float, offset: np.ndarray) -> np.ndarray:
    """Pixel-edge coordinates (boxes) into the letterboxed image."""
    return points * r + offset


def _lb_centres(points: np.ndarray, r: float, offset: np.ndarray) -> np.ndarray:
    """Pixel-centre coordinates (keypoints; centres at integers) into the letterboxed image."""
    return (points + 0.5) * r - 0.5 + offset


@pytest.fixture()
def toy(tmp_path):
    """A 1280×720 image and a toy model at S = 320 with three detections (one a near-duplicate) and
    a low-score one; the expected results in original pixels."""
    width, height, size = 1280, 720, 320
    r = min(size / height, size / width)  # 0.25
    offset = np.array([0.0, (size - round(height * r)) // 2])  # (0, 70)
    boxes_px = np.array([[100.0, 200.0, 400.0, 320.0], [700.0, 100.0, 1000.0, 500.0], [705.0, 104.0, 1002.0, 498.0],
                         [50.0, 600.0, 150.0, 700.0]])  # fmt: skip
    rng = np.random.default_rng(5)
    kps_px = np.stack([rng.uniform(b[:2], b[2:], (K_PTS, 2)) for b in boxes_px])
    vis = np.array([[1.0, 0.9, 0.2, 1.0, 1.0]] * 4)
    scores = np.array([0.9, 0.8, 0.6, 0.1])
    classes = np.array([0, 1, 1, 0])
    lb_boxes = _lb(boxes_px.reshape(-1, 2, 2), r, offset).reshape(-1, 4)
    cxcywh = np.concatenate([(lb_boxes[:, :2] + lb_boxes[:, 2:]) / 2, lb_boxes[:, 2:] - lb_boxes[:, :2]], axis=1)
    kps_lb = np.concatenate([_lb_centres(kps_px, r, offset), vis[..., None]], axis=2)
    path = write_toy_pose_model(tmp_path / "toy.onnx", input_size=size, boxes_cxcywh=cxcywh, class_ids=classes,
                                scores=scores, keypoints=kps_lb, num_classes=2)  # fmt: skip
    intr = CameraIntrinsics(fx=640.0, fy=640.0, cx=639.5, cy=359.5, width=width, height=height)
    frame = Frame(rgb=np.zeros((height, width, 3), np.uint8), depth=None, intrinsics=intr)
    return {"path": path, "frame": frame, "boxes": boxes_px, "kps": kps_px, "vis": vis, "size": size}


def test_letterbox_geometry() -> None:
    img = np.zeros((480, 640, 3), np.uint8)
    out, r, (left, top) = letterbox(img, 320)
    assert out.shape == (320, 320, 3) and r == 0.5 and (left, top) == (0, 40)
    assert np.all(out[:40] == 114) and np.all(out[40:280] == 0) and np.all(out[280:] == 114)


def test_onnx_decodes_boxes_and_keypoints_in_original_pixels(toy) -> None:
    det = OnnxKeypointDetector({"model_path": str(toy["path"]), "input_size": toy["size"],
                                "class_to_obj_id": {0: 7, 1: 3}})  # fmt: skip
    dets = det.detect(frame=toy["frame"], models={})
    # the 0.1 score is below conf_threshold; the near-duplicate of class 1 is suppressed by NMS
    assert [d.obj_id for d in dets] == [7, 3]
    assert [d.score for d in dets] == pytest.approx([0.9, 0.8])
    for d, i in zip(dets, (0, 1), strict=True):
        np.testing.assert_allclose(d.bbox_xyxy, toy["boxes"][i], atol=1e-3)
        np.testing.assert_allclose(d.keypoints, toy["kps"][i], atol=1e-3)
        assert d.extra["keypoint_visibility"] == pytest.approx(toy["vis"][i].tolist(), abs=1e-4)
    # visibility threshold: the third keypoint (0.2) becomes NaN
    strict = OnnxKeypointDetector({"model_path": str(toy["path"]), "input_size": toy["size"],
                                   "min_keypoint_visibility": 0.5})  # fmt: skip
    (first, _) = strict.detect(frame=toy["frame"], models={})
    assert np.isnan(first.keypoints[2]).all() and np.isfinite(np.delete(first.keypoints, 2, axis=0)).all()
    assert first.obj_id == 1  # default mapping: class index + 1
    # a lower threshold lets the weak one through; the session is created once and reused
    low = OnnxKeypointDetector({"model_path": str(toy["path"]), "input_size": toy["size"], "conf_threshold": 0.05})
    assert len(low.detect(frame=toy["frame"], models={})) == 4  # and the brightness anchor (padding mean 0.2)
    session = low._session
    low.detect(frame=toy["frame"], models={})
    assert low._session is session
    clone = pickle.loads(pickle.dumps(low))  # picklable: the session is re-created on use
    assert clone._session is None and len(clone.detect(frame=toy["frame"], models={})) == 4


def test_onnx_output_depends_on_the_input_image(toy) -> None:
    det = OnnxKeypointDetector({"model_path": str(toy["path"]), "input_size": toy["size"]})
    white = replace(toy["frame"], rgb=np.full_like(toy["frame"].rgb, 255))
    dark, bright = det.detect(frame=toy["frame"], models={}), det.detect(frame=white, models={})
    assert len(bright) == len(dark) + 1  # the toy's brightness anchor scores the image mean


def test_onnx_bad_model_files_raise_config_error_naming_the_path(tmp_path, toy) -> None:
    frame = toy["frame"]
    with pytest.raises(ConfigError, match=r"params.model_path: a YOLOv8-pose model is required"):
        OnnxKeypointDetector().detect(frame=frame, models={})
    missing = tmp_path / "nope.onnx"
    with pytest.raises(ConfigError, match=rf"model file not found: {missing}"):
        OnnxKeypointDetector({"model_path": str(missing)}).detect(frame=frame, models={})
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a protobuf")
    with pytest.raises(ConfigError, match=rf"cannot load ONNX model {junk}"):
        OnnxKeypointDetector({"model_path": str(junk)}).detect(frame=frame, models={})
    with pytest.raises(ConfigError, match=r"takes 320×320 images but input_size is 640"):
        OnnxKeypointDetector({"model_path": str(toy["path"]), "input_size": 640}).detect(frame=frame, models={})
    assert len(OnnxKeypointDetector({"model_path": str(toy["path"])}).detect(frame=frame, models={})) == 2
    odd = write_toy_pose_model(tmp_path / "odd.onnx", input_size=64, boxes_cxcywh=np.zeros((1, 4)),
                               class_ids=np.array([0]), scores=np.array([0.9]), keypoints=np.zeros((1, 2, 3)),
                               num_classes=1)  # fmt: skip
    with pytest.raises(ConfigError, match=r"not the YOLOv8-pose layout"):  # 4 + 3 classes + 3K does not fit
        OnnxKeypointDetector({"model_path": str(odd), "input_size": 64, "num_classes": 3}).detect(
            frame=frame, models={}
        )
    with pytest.raises(InputError):  # the stage's requires check: RGB
        OnnxKeypointDetector({"model_path": str(toy["path"])}).detect(
            frame=replace(frame, rgb=None, depth=np.ones(frame.shape, np.float32)), models={}
        )


# --------------------------------------------------------------------------------------------
# the shared contract, with each plugin's own scene
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [ContourKeypointDetector, OnnxKeypointDetector, GroundTruthDetector])
def test_contract(cls) -> None:
    report = check_contract(cls)
    assert report.outputs == 1 and report.checks[-1] == "determinism"
    assert report.checks[2] != "bad input (1 cases)"  # more than "not a frame" ran


def test_a_missing_onnx_model_fails_at_validate_time(tmp_path, capsys) -> None:
    from posekit.cli import main

    pipe = tmp_path / "onnx_pnp.yaml"
    body = "nodes:\n  detect: {uses: detectors.onnx_keypoints%s}\n  pose: {uses: estimators.pnp, inputs: [detect]}\n"
    pipe.write_text("name: onnx_pnp\ndescription: x\n" + body % "")
    assert main(["validate", str(pipe)]) == 2
    assert "detect: OnnxKeypointDetector: params.model_path: a YOLOv8-pose model is required" in capsys.readouterr().err
    pipe.write_text("name: onnx_pnp\ndescription: x\n" + body % ", params: {model_path: /no/such.onnx}")
    assert main(["validate", str(pipe)]) == 2
    assert "model file not found: /no/such.onnx" in capsys.readouterr().err


def _toy_on_plate(tmp_path, frame: Frame, keypoints_px: np.ndarray) -> str:
    """A toy YOLOv8-pose model (S = 640) that 'finds' ``keypoints_px`` in ``frame``, with their bounding box."""
    height, width = frame.shape
    size = 640
    r = min(size / height, size / width)
    offset = np.array([(size - round(width * r)) // 2, (size - round(height * r)) // 2], dtype=float)
    lo, hi = keypoints_px.min(axis=0) - 10, keypoints_px.max(axis=0) + 10
    box = np.concatenate([((lo + hi) / 2) * r + offset, (hi - lo) * r])
    kps = np.concatenate([_lb_centres(keypoints_px, r, offset), np.ones((len(keypoints_px), 1))], axis=1)
    path = write_toy_pose_model(tmp_path / "plate.onnx", input_size=size, boxes_cxcywh=box[None],
                                class_ids=np.array([0]), scores=np.array([0.9]), keypoints=kps[None],
                                num_classes=1, brightness_anchor=False)  # fmt: skip
    return str(path)


def test_onnx_edge_refine_puts_a_few_pixel_error_on_the_plate_outline(tmp_path, brake_frames) -> None:
    """A model 2-3 px off on a rendered flat plate (1280×720): the outline-to-edges fit ends within 0.5 px."""
    _, frame, model = next(b for b in brake_frames if b[0] == "1280x2")
    (gt,) = frame.gt
    truth = project_model_keypoints(model, gt.cam_from_obj, frame.intrinsics)
    off = truth + np.array([[2.0, -1.5], [-2.5, 1.0], [1.5, 2.0], [-2.0, -2.0], [2.5, 0.5]])
    params = {"model_path": _toy_on_plate(tmp_path, frame, off)}
    plain = OnnxKeypointDetector(params).detect(frame=frame.without_gt(), models={1: model})
    (det,) = OnnxKeypointDetector({**params, "edge_refine": True}).detect(frame=frame.without_gt(), models={1: model})
    assert np.linalg.norm(plain[0].keypoints - truth, axis=1).min() > 1.5 and "edge_refined" not in plain[0].extra
    err = np.linalg.norm(det.keypoints - truth, axis=1)
    assert det.extra["edge_refined"] and det.extra["edge_inlier_fraction"] > 0.8, det.extra
    assert err.max() < 0.5, err
    # a shift limit below the correction rejects the fit: the model's keypoints stay
    (kept,) = OnnxKeypointDetector({**params, "edge_refine": True, "edge_max_shift_px": 1.0}).detect(
        frame=frame.without_gt(), models={1: model}
    )
    assert not kept.extra["edge_refined"]
    np.testing.assert_allclose(kept.keypoints, plain[0].keypoints)
    # keypoints off their face: a clear error naming the parameter and the model
    bent = np.asarray(model.annotations["keypoints"], dtype=float).reshape(-1, 3).copy()
    bent[0, 2] += 0.02
    odd = replace(model, annotations={**model.annotations, "keypoints": bent.tolist()})
    with pytest.raises(InputError, match=r"params.edge_refine needs a flat face: model 1: .*not coplanar"):
        OnnxKeypointDetector({**params, "edge_refine": True}).detect(frame=frame.without_gt(), models={1: odd})
    with pytest.raises(ConfigError, match=r"params.edge_radii_px: .*expected positive radii"):
        OnnxKeypointDetector({**params, "edge_radii_px": [2.0, 0.0]})


def test_ground_truth_rejects_a_reversed_outlier_range() -> None:
    with pytest.raises(ConfigError, match="keypoint_outlier_px"):
        GroundTruthDetector({"keypoint_outlier_px": [60, 10]})
