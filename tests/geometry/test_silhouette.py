"""geometry.silhouette: an upright cup on a table from its mask alone, the depth of the cup removed."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from posekit.datasets.objects.library import get_object
from posekit.geometry.render import render_scene
from posekit.geometry.se3 import axis_angle_to_matrix, look_at, make_transform, rotation_angle_deg
from posekit.geometry.silhouette import base_circle, upright_from_silhouette
from posekit.registration import support_around_box
from posekit.types import CameraIntrinsics, Detection, Frame, FrameId

INTR = CameraIntrinsics(fx=600.0, fy=600.0, cx=319.5, cy=239.5, width=640, height=480)
TABLE_V = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float)
TABLE_F = np.array([[0, 1, 2], [0, 2, 3]])


def _cup_scene(name: str, yaw_deg: float, eye=(0.0, -0.45, 0.45)) -> tuple[Frame, np.ndarray, np.ndarray, object]:
    """The cup standing at the world origin on the table z = 0, seen from ``eye``; its depth removed."""
    model = get_object(name, 1)
    cam_from_world = look_at(np.array(eye), np.zeros(3))
    world_from_obj = make_transform(
        axis_angle_to_matrix([0.0, 0.0, np.radians(yaw_deg)]), [0.0, 0.0, -model.bbox_min[2]]
    )
    cam_from_obj = cam_from_world @ world_from_obj
    table = (TABLE_V @ cam_from_world[:3, :3].T + cam_from_world[:3, 3], TABLE_F)
    out = render_scene(INTR, [(model, cam_from_obj)], background=[table])
    mask = out.instance == 0
    depth = np.where(mask, 0.0, out.depth)  # black ware: the sensor returns nothing
    frame = Frame(rgb=np.zeros((*depth.shape, 3), np.uint8), depth=depth, intrinsics=INTR, frame_id=FrameId(0, 0))
    return frame, mask, cam_from_obj, model


def _box(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)


@pytest.mark.parametrize(("yaw", "seen"), [(0.0, True), (90.0, False)])
def test_an_upright_cup_is_found_from_its_silhouette_on_the_table(yaw: float, seen: bool) -> None:
    frame, mask, cam_from_obj, model = _cup_scene("cup_espresso", yaw)
    plane = support_around_box(frame, _box(mask), np.random.default_rng(0))
    assert plane is not None
    solid = upright_from_silhouette(mask, plane, INTR)
    assert solid is not None and solid.iou > 0.9
    up_true = cam_from_obj[:3, 2]
    assert np.degrees(np.arccos(solid.up @ up_true)) < 1.0
    rim = model.annotations["rim"]
    base_true = cam_from_obj[:3, :3] @ (np.array(rim["centre"]) - [0, 0, rim["height"]]) + cam_from_obj[:3, 3]
    assert np.linalg.norm(solid.base_centre - base_true) < 0.006
    assert solid.radius_bottom_m == pytest.approx(0.025, abs=0.004)  # the profile: 25 mm at the foot
    assert solid.radius_top_m == pytest.approx(0.031, abs=0.004)  # 31 mm at the rim
    assert solid.height_m == pytest.approx(0.055, abs=0.008)
    # yaw 0: the handle (+x) sideways in the image, seen beside the body; yaw 90: it points away, hidden
    assert solid.handle is seen
    if seen:
        assert solid.away @ cam_from_obj[:3, 0] > 0.9
    else:
        assert abs(solid.away @ cam_from_obj[:3, 0]) > 0.9  # on the handle's axis (front or back)


def test_no_circle_gives_none() -> None:
    rng = np.random.default_rng(0)
    assert base_circle(rng.uniform(size=(5, 2)), tolerance_m=1e-3, rng=rng) is None  # too few points
    line = np.column_stack([np.zeros(40), np.linspace(-0.05, 0.05, 40)])  # collinear: no circle behind
    found = base_circle(line, tolerance_m=1e-4, rng=rng)
    assert found is None or found[1] > 1.0


def test_the_estimator_poses_a_depthless_cup_and_says_why_when_it_cannot(tmp_path, caplog) -> None:
    from posekit.plugins.estimators.grid_transformer import GridTransformerEstimator
    from posekit.testing.toy_models import write_grid_folder

    folder = write_grid_folder(tmp_path / "m", rotations=np.stack([np.eye(3)] * 2), classes=[("plate", 1), ("cup", 9)])
    doc = json.loads((folder / "model.json").read_text())
    espresso = get_object("cup_espresso", 1).bbox_size.tolist()
    doc["classes"][0]["bbox_size"], doc["classes"][1]["bbox_size"] = [0.16, 0.16, 0.016], espresso
    (folder / "model.json").write_text(json.dumps(doc))
    frame, mask, cam_from_obj, _ = _cup_scene("cup_espresso", 0.0)
    det = Detection(obj_id=None, label="object", score=0.9, bbox_xyxy=_box(mask), mask=mask)
    (hyp,) = GridTransformerEstimator({"model_path": str(folder)}).estimate(frame=frame, detections=[det], models={})
    assert hyp.obj_id == 9 and hyp.diagnostics.extra["source"] == "silhouette"
    assert np.linalg.norm(hyp.cam_from_obj[:3, 3] - cam_from_obj[:3, 3]) < 0.01  # the box centre, handle offset in
    assert rotation_angle_deg(hyp.cam_from_obj[:3, :3], cam_from_obj[:3, :3]) < 10
    paper = GridTransformerEstimator({"model_path": str(folder), "depthless": "none"})
    with caplog.at_level(logging.INFO, logger="posekit.plugins.estimators.grid_transformer"):
        assert paper.estimate(frame=frame, detections=[det], models={}) == []
        strict = GridTransformerEstimator({"model_path": str(folder), "max_size_error": 0.01})
        assert strict.estimate(frame=frame, detections=[det], models={}) == []
        corner = np.zeros_like(frame.depth)
        corner[:10, :10] = frame.depth[:10, :10]  # depth only far from the cup: no support round its box
        blind = Frame(rgb=frame.rgb, depth=corner, intrinsics=INTR, frame_id=frame.frame_id)
        assert (
            GridTransformerEstimator({"model_path": str(folder)}).estimate(frame=blind, detections=[det], models={})
            == []
        )
    assert "mask pixels with depth < min_pixels" in caplog.text
    assert "silhouette fits no class's box" in caplog.text
    assert "no depth and no silhouette pose: no support plane round the box" in caplog.text
