"""Pose initialisation from a detection box (paper 000, §III-A.2, eq. 2).

Position: the box's centre pixel (u, v) at its depth z, ``x = (u − c_x)·z / f_x``,
``y = (v − c_y)·z / f_y`` (eq. 2), with z from the centre pixel, else a window, else the mask
(only depths inside the mask), pushed back by half the object's extent along the ray. Orientation:
standing or fallen by the box's height/width ratio, against gravity (``base_from_cam``, else
``gravity_cam``). Rationale: docs/methods/000.md, ``estimators.bbox_center``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from posekit.geometry.boxes import box_centre_px, box_centre_ray, box_depth, half_depth_extent
from posekit.geometry.frames import gravity_in_camera
from posekit.stages import Estimator, Models, StageParams
from posekit.types import Detection, Frame, PoseDiagnostics, PoseHypothesis

__all__ = ["BBoxCenterEstimator", "rotation_aligning"]

_AXES = {"x": 0, "y": 1, "z": 2}


def rotation_aligning(
    axis_obj: np.ndarray, target_cam: np.ndarray, second_obj: np.ndarray, hint_cam: np.ndarray
) -> np.ndarray:
    """(3, 3) rotation with R @ axis_obj = target_cam and R @ second_obj as close to hint_cam as possible.

    Args:
        axis_obj, second_obj: orthonormal object-frame axes.
        target_cam: (3,) unit target for ``axis_obj``.
        hint_cam: (3,) preferred direction for ``second_obj`` (made orthogonal to ``target_cam``).
    """
    a = target_cam / np.linalg.norm(target_cam)
    b = hint_cam - a * (hint_cam @ a)
    if np.linalg.norm(b) < 1e-9:  # hint parallel to target: any perpendicular will do
        b = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    b /= np.linalg.norm(b)
    cam_basis = np.stack([a, b, np.cross(a, b)], axis=1)
    obj_basis = np.stack([axis_obj, second_obj, np.cross(axis_obj, second_obj)], axis=1)
    return cam_basis @ obj_basis.T


class BBoxCenterEstimator(Estimator):
    """Box centre + depth (eq. 2) for position, box aspect ratio for a standing/fallen orientation."""

    class Params(StageParams):
        window_px: int = Field(
            3, ge=0, le=256, description="half-size of the window used when the centre pixel has no depth, px"
        )
        up_axis: Literal["x", "y", "z"] = Field("z", description="the model axis that points up when standing")
        standing_ratio: float = Field(
            1.0, gt=0, description="box height/width at or above which the object stands (paper 000 §III-A.2: 1)"
        )
        centroid_shift: bool = Field(True, description="push the depth by half the object's extent along the ray")
        gravity_cam: tuple[float, float, float] = Field(
            (0.0, 1.0, 0.0), description="gravity in the camera frame when the frame has no base_from_cam"
        )

    requires = frozenset({"depth", "mesh"})

    def estimate(self, *, frame: Frame, detections: list[Detection], models: Models) -> list[PoseHypothesis]:
        p = self.params
        intr = frame.intrinsics
        depth = frame.depth
        assert depth is not None
        gravity = gravity_in_camera(frame, p.gravity_cam)
        up = np.eye(3)[_AXES[p.up_axis]]
        side = np.eye(3)[(_AXES[p.up_axis] + 1) % 3]
        out = []
        for det in detections:
            model = models[det.obj_id] if det.obj_id is not None else None
            if model is None:
                continue
            x0, y0, x1, y1 = det.bbox_xyxy
            u, v = box_centre_px(det.bbox_xyxy)
            z, source = box_depth(depth, det.mask, u, v, p.window_px)
            if z is None:
                continue
            ray = box_centre_ray(intr, u, v)
            aspect = (y1 - y0) / max(x1 - x0, 1e-9)
            standing = aspect >= p.standing_ratio
            toward_camera = -ray / np.linalg.norm(ray)
            if standing:  # up axis against gravity, the side axis facing the camera
                R = rotation_aligning(up, -gravity, side, toward_camera)
            else:  # up axis horizontal across the image (perpendicular to gravity and the view ray)
                across = np.cross(gravity, toward_camera)
                if np.linalg.norm(across) < 1e-9:
                    across = np.array([1.0, 0.0, 0.0])
                R = rotation_aligning(up, across / np.linalg.norm(across), side, toward_camera)
            half_extent = half_depth_extent(R, model.bbox_size) if p.centroid_shift else 0.0
            center_cam = ray * (z + half_extent)
            cam_from_obj = np.eye(4)
            cam_from_obj[:3, :3] = R
            cam_from_obj[:3, 3] = center_cam - R @ model.center
            out.append(
                PoseHypothesis(
                    obj_id=model.obj_id,
                    cam_from_obj=cam_from_obj,
                    score=det.score,
                    detection=det,
                    diagnostics=PoseDiagnostics(
                        extra={"standing": bool(standing), "aspect": float(aspect), "depth_source": source}
                    ),
                )
            )
        return out
