"""Ready-made scenes for the contract test and the plugins' own tests: a frame, its models and upstream inputs.

- :func:`default_scene`: a box in front of a wall (any method that needs nothing special);
- :func:`plate_scene` / :func:`default_plate_scene`: paper 002's brake plate seen from above, with
  its keypoint annotations projected (keypoint detectors, PnP, the oracle);
- :func:`plate_contract_scene`: the plate sloped on the line with extrinsics and a matched centre
  and angle (the template matcher, the analytic estimator, the suction grasper);
- :func:`toy_pose_model_scene`: the plate scene and a toy ONNX model that finds it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posekit.types import (
    CameraIntrinsics,
    Detection,
    Frame,
    FrameId,
    GroundTruthInstance,
    ObjectModel,
    PoseHypothesis,
)

__all__ = [
    "ContractScene",
    "default_plate_scene",
    "default_scene",
    "perturb",
    "plate_contract_scene",
    "plate_scene",
    "toy_pose_model_scene",
]


@dataclass
class ContractScene:
    """A frame, its models and ready-made upstream inputs for each stage kind.

    Attributes:
        frame: the frame (with ground truth, which the check hides from non-oracle methods).
        models: obj_id -> model.
        detections: inputs for an estimator.
        hypotheses: inputs for a refiner or a selector.
        poses: inputs for a grasper.
    """

    frame: Frame
    models: dict[int, ObjectModel]
    detections: list[Detection] = field(default_factory=list)
    hypotheses: list[PoseHypothesis] = field(default_factory=list)
    poses: list[PoseHypothesis] = field(default_factory=list)


def perturb(cam_from_obj: np.ndarray, *, shift_m: float = 0.005, angle_deg: float = 3.0) -> np.ndarray:
    """A fixed small offset (about an oblique axis) of a pose, to feed refiners."""
    from posekit.geometry.se3 import axis_angle_to_matrix

    axis = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    out = np.array(cam_from_obj, dtype=float)
    out[:3, :3] = axis_angle_to_matrix(axis * np.deg2rad(angle_deg)) @ out[:3, :3]
    out[:3, 3] += shift_m * np.array([1.0, -1.0, 1.0]) / np.sqrt(3.0)
    return out


def _box_model(obj_id: int, extents_m: tuple[float, float, float]) -> ObjectModel:
    import trimesh

    mesh = trimesh.creation.box(extents=extents_m)
    return ObjectModel.from_arrays(
        obj_id, mesh.vertices, mesh.faces, name=f"contract_box_{obj_id}", vertex_normals=mesh.vertex_normals
    )


def default_scene(*, width: int = 320, height: int = 240, im_id: int = 0) -> ContractScene:
    """A 60×40×100 mm box 0.5 m from the camera, tilted, in front of a wall at 0.65 m."""
    from posekit.geometry.render import render_scene
    from posekit.geometry.se3 import from_euler_xyz_deg, make_transform

    intr = CameraIntrinsics(fx=300.0, fy=300.0, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height)
    model = _box_model(1, (0.06, 0.04, 0.10))
    cam_from_obj = make_transform(from_euler_xyz_deg([20.0, -30.0, 15.0]), [0.01, -0.005, 0.5])
    wall_v = np.array([[-1, -1, 0.65], [1, -1, 0.65], [1, 1, 0.65], [-1, 1, 0.65]], dtype=float)
    wall_f = np.array([[0, 1, 2], [0, 2, 3]])
    out = render_scene(intr, [(model, cam_from_obj)], background=[(wall_v, wall_f)], full_masks=True)
    shade = np.clip(np.abs(out.normals[..., 2]), 0.2, 1.0)
    color = np.where((out.instance == 0)[..., None], [200, 80, 40], [120, 120, 120])
    rgb = (color * shade[..., None]).astype(np.uint8)
    visible = out.instance == 0
    ys, xs = np.nonzero(visible)
    box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)
    assert out.full_masks is not None
    gt = GroundTruthInstance(
        obj_id=1,
        cam_from_obj=cam_from_obj,
        bbox_visib_xyxy=box,
        mask_visib=visible,
        visib_fract=float(visible.sum() / max(1, out.full_masks[0].sum())),
    )
    frame = Frame(rgb=rgb, depth=out.depth, intrinsics=intr, frame_id=FrameId(0, im_id), gt=(gt,))
    det = Detection(obj_id=1, score=0.9, bbox_xyxy=box, mask=visible)
    hyp = PoseHypothesis(obj_id=1, cam_from_obj=perturb(cam_from_obj), score=0.5, detection=det)
    exact = PoseHypothesis(obj_id=1, cam_from_obj=cam_from_obj, score=0.9, detection=det)
    return ContractScene(frame=frame, models={1: model}, detections=[det], hypotheses=[hyp], poses=[exact])


@functools.lru_cache(maxsize=1)
def default_plate_scene() -> ContractScene:
    """:func:`plate_scene` with its defaults, built once (the contract tests of the paper-002 plugins share it)."""
    return plate_scene()


def plate_scene(
    *, width: int = 640, height: int = 480, cam_from_obj: np.ndarray | None = None, im_id: int = 0
) -> ContractScene:
    """The brake plate on a table 0.75 m under a camera looking down (paper 002 § 3).

    The RGB is flat-shaded (plate light, table dark), the depth exact; the scene's detection has the
    exactly projected keypoints and ``angle_rad``, and its poses are the ground truth.
    """
    from posekit.datasets.objects import brake_plate
    from posekit.geometry.keypoints import image_angle_rad, project_model_keypoints
    from posekit.geometry.render import render_scene
    from posekit.geometry.se3 import from_euler_xyz_deg, make_transform

    f = 0.6 * width  # the D435's 640×480 focal length, scaled with the width
    intr = CameraIntrinsics(fx=f, fy=f, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height)
    model = brake_plate(1)
    if cam_from_obj is None:
        cam_from_obj = make_transform(from_euler_xyz_deg([172.0, 9.0, 25.0]), [0.02, -0.01, 0.742])
    table = float((model.vertices @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3])[:, 2].max()) + 1e-4  # resting on it
    quad_v = np.array([[-1, -1, table], [1, -1, table], [1, 1, table], [-1, 1, table]], dtype=float)
    out = render_scene(intr, [(model, cam_from_obj)], background=[(quad_v, np.array([[0, 1, 2], [0, 2, 3]]))])
    shade = np.clip(np.abs(out.normals[..., 2]), 0.2, 1.0)
    color = np.where((out.instance == 0)[..., None], [190, 190, 195], [50, 52, 55])
    rgb = (color * shade[..., None]).astype(np.uint8)
    visible = out.instance == 0
    ys, xs = np.nonzero(visible)
    box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)
    gt = GroundTruthInstance(
        obj_id=1, cam_from_obj=cam_from_obj, bbox_visib_xyxy=box, mask_visib=visible, visib_fract=1.0
    )
    frame = Frame(rgb=rgb, depth=out.depth, intrinsics=intr, frame_id=FrameId(0, im_id), gt=(gt,))
    keypoints = project_model_keypoints(model, cam_from_obj, intr)
    angle = image_angle_rad(cam_from_obj, intr, model.center)
    det = Detection(obj_id=1, score=0.9, bbox_xyxy=box, mask=visible, keypoints=keypoints, angle_rad=angle)
    exact = PoseHypothesis(obj_id=1, cam_from_obj=cam_from_obj, score=0.9, detection=det)
    return ContractScene(frame=frame, models={1: model}, detections=[det], hypotheses=[exact], poses=[exact])


def plate_contract_scene(*, width: int = 320, height: int = 240, im_id: int = 0) -> ContractScene:
    """The brake plate sloped on a line, camera 0.75 m above it with extrinsics (paper 002 § 3).

    The plate has Table 2's "positive slope" angles; the detection carries the exact centre and
    angle (as the template matcher outputs them), the pose is the ground truth.
    """
    from posekit.datasets.objects import get_object
    from posekit.geometry import se3
    from posekit.geometry.keypoints import CAM_FROM_LOOKING_DOWN, image_angle_of_axis
    from posekit.geometry.render import render_scene

    model = get_object("brake_plate", 1)
    intr = CameraIntrinsics(fx=300.0, fy=300.0, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height)
    base_from_cam = np.eye(4)
    base_from_cam[:3, :3] = CAM_FROM_LOOKING_DOWN
    base_from_cam[:3, 3] = [0.0, 0.0, 0.75]
    base_from_obj = np.eye(4)
    base_from_obj[:3, :3] = se3.from_euler_xyz_deg([2.0, 43.0, 12.0])
    lowest = float((model.vertices @ base_from_obj[:3, :3].T)[:, 2].min())
    base_from_obj[:3, 3] = [0.02, -0.01, -lowest]
    cam_from_obj = se3.invert(base_from_cam) @ base_from_obj
    table = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float)
    table_cam = se3.transform_points(se3.invert(base_from_cam), table)
    out = render_scene(intr, [(model, cam_from_obj)], background=[(table_cam, np.array([[0, 1, 2], [0, 2, 3]]))])
    visible = out.instance == 0
    ys, xs = np.nonzero(visible)
    box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)
    shade = np.clip(np.abs(out.normals[..., 2]), 0.2, 1.0)
    grey = (np.where(visible, 110.0, 170.0) * shade).astype(np.uint8)
    rgb = np.repeat(grey[..., None], 3, axis=2)
    gt = GroundTruthInstance(obj_id=1, cam_from_obj=cam_from_obj, bbox_visib_xyxy=box, mask_visib=visible,
                             visib_fract=1.0)  # fmt: skip
    frame = Frame(rgb=rgb, depth=out.depth, intrinsics=intr, base_from_cam=base_from_cam,
                  frame_id=FrameId(0, im_id), gt=(gt,))  # fmt: skip
    centre = cam_from_obj[:3, :3] @ model.center + cam_from_obj[:3, 3]
    center_px = [intr.fx * centre[0] / centre[2] + intr.cx, intr.fy * centre[1] / centre[2] + intr.cy]
    angle = image_angle_of_axis(cam_from_obj, np.array([1.0, 0.0, 0.0]), model.center, intr)
    det = Detection(obj_id=1, score=0.9, bbox_xyxy=box, mask=visible, angle_rad=angle,
                    extra={"center_px": center_px})  # fmt: skip
    pose = PoseHypothesis(obj_id=1, cam_from_obj=cam_from_obj, score=0.9, detection=det)
    return ContractScene(frame=frame, models={1: model}, detections=[det], hypotheses=[pose], poses=[pose])


_CONTRACT: dict[str, Any] = {}


def toy_pose_model_scene() -> tuple[ContractScene, Path]:
    """(scene, model path): :func:`default_plate_scene` and a toy YOLOv8-pose model finding the plate (built once)."""
    if "scene" not in _CONTRACT:
        from posekit.testing.toy_models import contract_dir, write_toy_pose_model

        scene = default_plate_scene()
        tmp = contract_dir("pose")
        size = 320
        h, w = scene.frame.shape
        r = min(size / h, size / w)
        offset = np.array([(size - round(w * r)) // 2, (size - round(h * r)) // 2], dtype=float)
        det = scene.detections[0]
        x0, y0, x1, y1 = det.bbox_xyxy
        box = np.array([(x0 + x1) / 2 * r + offset[0], (y0 + y1) / 2 * r + offset[1], (x1 - x0) * r, (y1 - y0) * r])
        kpts = np.concatenate([det.keypoints * r + offset, np.ones((len(det.keypoints), 1))], axis=1)
        path = write_toy_pose_model(
            tmp / "toy_pose.onnx",
            input_size=size,
            boxes_cxcywh=box[None],
            class_ids=np.array([0]),
            scores=np.array([0.9]),
            keypoints=kpts[None],
            num_classes=1,
        )
        _CONTRACT.update(scene=scene, path=path)
    return _CONTRACT["scene"], _CONTRACT["path"]
