"""estimators.rotation_cnn: the model's rotation turned into the camera by the box ray, placed at the box depth."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from posekit.errors import ConfigError
from posekit.geometry.se3 import from_euler_xyz_deg
from posekit.learn.rotation import ray_rotation
from posekit.plugins.estimators.rotation_cnn import RotationCNNEstimator
from posekit.testing.scenes import default_scene
from posekit.testing.toy_models import write_rotation_folder

pytest.importorskip("onnx")


def _box_ray(scene) -> np.ndarray:
    x0, y0, x1, y1 = scene.detections[0].bbox_xyxy
    return ray_rotation(scene.frame.intrinsics.K, np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)]))


def test_rotation_is_the_crop_rotation_turned_by_the_box_ray(tmp_path) -> None:
    scene = default_scene()
    R_virtual = from_euler_xyz_deg([5.0, 80.0, -30.0])
    write_rotation_folder(tmp_path, rotations=np.stack([np.eye(3), R_virtual]), classes=[("other", 7), ("box", 1)])
    est = RotationCNNEstimator({"model_path": str(tmp_path), "threads": 1})
    (hyp,) = est.estimate(frame=scene.frame, detections=scene.detections, models=scene.models)
    np.testing.assert_allclose(hyp.cam_from_obj[:3, :3], _box_ray(scene) @ R_virtual, atol=1e-6)
    assert hyp.obj_id == 1 and hyp.score == pytest.approx(0.9)


def test_with_the_true_rotation_the_position_is_near_the_truth(tmp_path) -> None:
    scene = default_scene()
    gt = scene.poses[0].cam_from_obj
    write_rotation_folder(tmp_path, rotations=(_box_ray(scene).T @ gt[:3, :3])[None], classes=[("box", 1)])
    est = RotationCNNEstimator({"model_path": str(tmp_path)})
    (hyp,) = est.estimate(frame=scene.frame, detections=scene.detections, models=scene.models)
    np.testing.assert_allclose(hyp.cam_from_obj[:3, :3], gt[:3, :3], atol=1e-6)
    # the box centre's depth is the near surface, pushed back by half the box's depth extent: ≈ the centre
    assert np.linalg.norm(hyp.cam_from_obj[:3, 3] - gt[:3, 3]) < 0.02
    assert hyp.diagnostics.extra["depth_source"] in ("center", "window", "mask")
    no_shift = RotationCNNEstimator({"model_path": str(tmp_path), "centroid_shift": False})
    (near,) = no_shift.estimate(frame=scene.frame, detections=scene.detections, models=scene.models)
    assert near.cam_from_obj[2, 3] < hyp.cam_from_obj[2, 3]


def test_objects_the_model_does_not_know_and_boxes_without_depth_give_nothing(tmp_path) -> None:
    scene = default_scene()
    write_rotation_folder(tmp_path, rotations=np.eye(3)[None], classes=[("other", 7)])
    est = RotationCNNEstimator({"model_path": str(tmp_path)})
    assert est.estimate(frame=scene.frame, detections=scene.detections, models=scene.models) == []
    write_rotation_folder(tmp_path / "box", rotations=np.eye(3)[None], classes=[("box", 1)])
    depth = scene.frame.depth.copy()
    depth[scene.detections[0].mask] = 0.0  # the object has no depth (a dark or shiny part)
    frame = replace(scene.frame, depth=depth)
    est = RotationCNNEstimator({"model_path": str(tmp_path / "box")})
    assert est.estimate(frame=frame, detections=scene.detections, models=scene.models) == []


def test_a_missing_model_fails_when_the_node_is_built(tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"params\.model_path") as info:
        RotationCNNEstimator({"model_path": str(tmp_path / "nothing")})
    assert "nothing" in str(info.value)
