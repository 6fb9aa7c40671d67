"""estimators.rotation_cnn: the model's rotation turned into the camera by the box ray, placed at the box depth."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from posekit.errors import ConfigError
from posekit.geometry.boxes import box_centre_px
from posekit.geometry.se3 import from_euler_xyz_deg
from posekit.learn.rotation import ray_rotation
from posekit.plugins.estimators.rotation_cnn import RotationCNNEstimator
from posekit.testing.scenes import default_scene
from posekit.testing.toy_models import write_rotation_folder

pytest.importorskip("onnx")


def _box_ray(scene) -> np.ndarray:
    return ray_rotation(scene.frame.intrinsics.K, np.array(box_centre_px(scene.detections[0].bbox_xyxy)))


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
    # the model's visible side on the mask's points
    assert np.linalg.norm(hyp.cam_from_obj[:3, 3] - gt[:3, 3]) < 0.005
    assert hyp.diagnostics.extra["depth_source"] == "mask centroid"
    # the box centre's depth is the near surface, pushed back by half the box's depth extent: ≈ the centre
    box = RotationCNNEstimator({"model_path": str(tmp_path), "position": "box_centre"})
    (centred,) = box.estimate(frame=scene.frame, detections=scene.detections, models=scene.models)
    assert np.linalg.norm(centred.cam_from_obj[:3, 3] - gt[:3, 3]) < 0.02
    assert centred.diagnostics.extra["depth_source"] in ("center", "window", "mask")
    no_shift = RotationCNNEstimator({"model_path": str(tmp_path), "position": "box_centre", "centroid_shift": False})
    (near,) = no_shift.estimate(frame=scene.frame, detections=scene.detections, models=scene.models)
    assert near.cam_from_obj[2, 3] < centred.cam_from_obj[2, 3]


def test_a_long_bar_in_a_bare_box_is_placed_on_its_visible_points(tmp_path) -> None:
    # a 20 cm bar lying on a table seen at 40° elevation, turned 30° in the table: the box centre
    # pushed back by half the bar's depth extent lands centimetres behind it; its visible side does not
    import trimesh

    from posekit.geometry.render import render_scene
    from posekit.geometry.se3 import make_transform
    from posekit.types import CameraIntrinsics, Detection, Frame, FrameId, ObjectModel

    intr = CameraIntrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5, width=320, height=240)
    cam_from_table = make_transform(from_euler_xyz_deg([130.0, 0.0, 0.0]), [0.0, 0.0, 0.6])
    table = (np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) @ cam_from_table[:3, :3].T
             + cam_from_table[:3, 3], np.array([[0, 1, 2], [0, 2, 3]]))  # fmt: skip
    mesh = trimesh.creation.box(extents=(0.2, 0.03, 0.02))
    bar = ObjectModel.from_arrays(1, mesh.vertices, mesh.faces, vertex_normals=mesh.vertex_normals)
    gt = cam_from_table @ make_transform(from_euler_xyz_deg([0.0, 0.0, 30.0]), [0.0, 0.0, 0.01])
    out = render_scene(intr, [(bar, gt)], background=[table])
    ys, xs = np.nonzero(out.instance == 0)
    det = Detection(1, 1.0, [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])  # no mask (an SSD's box)
    frame = Frame(rgb=np.zeros((240, 320, 3), np.uint8), depth=out.depth, intrinsics=intr, frame_id=FrameId(0, 0))
    ray = ray_rotation(intr.K, np.array([0.5 * (xs.min() + xs.max()), 0.5 * (ys.min() + ys.max())]))  # centre pixel
    write_rotation_folder(tmp_path, rotations=(ray.T @ gt[:3, :3])[None], classes=[("bar", 1)])
    errors = {}
    for position in ("visible_centroid", "box_centre"):
        est = RotationCNNEstimator({"model_path": str(tmp_path), "position": position})
        (hyp,) = est.estimate(frame=frame, detections=[det], models={1: bar})
        errors[position] = float(np.linalg.norm(hyp.cam_from_obj[:3, 3] - gt[:3, 3]))
    assert errors["visible_centroid"] < 0.006 and errors["box_centre"] > 0.02, errors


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
