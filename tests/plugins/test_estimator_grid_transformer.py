"""estimators.grid_transformer: features → ONNX → poses, with the toy grid model; failures give reasons."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import pytest

from posekit.errors import ConfigError
from posekit.features.grid import masked_vertices
from posekit.plugins.estimators.grid_transformer import GridTransformerEstimator
from posekit.testing.scenes import default_scene
from posekit.testing.toy_models import write_grid_folder
from posekit.types import Detection


@pytest.fixture(scope="module")
def toy(tmp_path_factory) -> str:
    R = default_scene().poses[0].cam_from_obj[:3, :3]
    folder = tmp_path_factory.mktemp("grid") / "model"
    write_grid_folder(folder, rotations=np.stack([R, np.eye(3)]), classes=[("box", 1), ("other", 7)])
    return str(folder)


def test_pose_from_the_mask_needs_no_mesh(toy: str) -> None:
    scene = default_scene()
    det = scene.detections[0]
    class_free = Detection(obj_id=None, label="object", score=0.8, bbox_xyxy=det.bbox_xyxy, mask=det.mask)
    est = GridTransformerEstimator({"model_path": toy})
    (hyp,) = est.estimate(frame=scene.frame, detections=[class_free], models={})
    assert hyp.obj_id == 1 and hyp.detection is class_free  # the network's category: class 0 of the toy
    np.testing.assert_allclose(hyp.cam_from_obj[:3, :3], scene.poses[0].cam_from_obj[:3, :3], atol=1e-6)
    # the toy's translation: the occupancy-weighted mean of the cell centroids, near the visible surface's mean
    points, _ = masked_vertices(scene.frame.depth, det.mask, scene.frame.intrinsics)
    assert np.linalg.norm(hyp.cam_from_obj[:3, 3] - points.mean(axis=0)) < 0.01
    probs = np.exp([2.0, 0.0]) / np.exp([2.0, 0.0]).sum()
    assert hyp.score == pytest.approx(0.8 * probs[0], rel=1e-5)
    assert hyp.diagnostics.extra["category"] == "box" and hyp.diagnostics.extra["size_m"] == [0.1, 0.1, 0.1]


def test_the_detector_class_is_kept_when_asked(toy: str) -> None:
    scene = default_scene()
    det = replace(scene.detections[0], obj_id=7)
    (hyp,) = GridTransformerEstimator({"model_path": toy, "keep_detector_class": True}).estimate(
        frame=scene.frame, detections=[det], models={}
    )
    assert hyp.obj_id == 7
    low = GridTransformerEstimator({"model_path": toy, "min_probability": 0.95})
    assert low.estimate(frame=scene.frame, detections=[det], models={}) == []


def test_a_mask_with_too_little_depth_gives_no_pose_and_a_reason(toy: str, caplog) -> None:
    scene = default_scene()
    det = scene.detections[0]
    tiny = np.zeros_like(det.mask)
    ys, xs = np.nonzero(det.mask)
    tiny[ys[:10], xs[:10]] = True
    est = GridTransformerEstimator({"model_path": toy})
    dets = [Detection(obj_id=1, score=0.9, bbox_xyxy=det.bbox_xyxy, mask=tiny), det]
    with caplog.at_level(logging.INFO, logger="posekit.plugins.estimators.grid_transformer"):
        out = est.estimate(frame=scene.frame, detections=dets, models={})
    assert len(out) == 1 and out[0].detection is det  # the rest of the frame goes on
    assert "detection 0: no pose: 10 mask pixels with depth < min_pixels 60" in caplog.text


def test_bad_model_folders_are_clear_config_errors(tmp_path, toy: str) -> None:
    with pytest.raises(ConfigError, match=r"GridTransformerEstimator: params\.model_path: model file not found"):
        GridTransformerEstimator({"model_path": str(tmp_path / "missing")})
    rot = tmp_path / "rot"
    from posekit.testing.toy_models import write_rotation_folder

    write_rotation_folder(rot, rotations=np.eye(3)[None], classes=[("a", 1)])
    with pytest.raises(ConfigError, match="kind: expected 'grid-transformer', got 'rotation'"):
        GridTransformerEstimator({"model_path": str(rot)})
    with pytest.raises(ConfigError, match="rim_window_px"):
        GridTransformerEstimator({"model_path": toy, "rim_window_px": 6})
