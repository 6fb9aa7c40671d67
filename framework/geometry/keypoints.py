"""Model keypoints and object axes in the image: projection and in-plane angles.

``Detection.angle_rad`` (paper 002's r_z, §4.1.4) is the image angle ``atan2(dv, du)`` (u right,
v down, radians in (−π, π]) of the object's projected +x axis: 0 when it points right, +π/2 when
it points down. :func:`image_angle_rad` measures it at a model point with the camera's distortion;
:func:`image_angle_of_axis` is the pinhole form for any axis. Keypoints are
``model.annotations["keypoints"]`` ((K, 3) metres, object frame), projected in their order.
"""

from __future__ import annotations

import math

import numpy as np

from posekit.geometry.camera import project
from posekit.types import CameraIntrinsics, ObjectModel

__all__ = ["CAM_FROM_LOOKING_DOWN", "image_angle_of_axis", "image_angle_rad", "project_model_keypoints"]

#: ``cam_from_ref`` rotation of a camera looking straight down: ref X = image right, ref Y = image
#: up, ref Z = towards the camera (its own inverse).
CAM_FROM_LOOKING_DOWN = np.diag([1.0, -1.0, -1.0])

_ANGLE_STEP_M = 1e-3  # half-length of the x-axis segment projected for image_angle_rad


def project_model_keypoints(
    model: ObjectModel, cam_from_obj: np.ndarray, intrinsics: CameraIntrinsics
) -> np.ndarray | None:
    """Image positions (K, 2) px of ``model.annotations["keypoints"]`` at ``cam_from_obj``, or None without keypoints.

    Keypoints behind the camera come out NaN (see :func:`posekit.geometry.camera.project`).
    """
    kps = model.annotations.get("keypoints")
    if kps is None:
        return None
    pts = np.asarray(kps, dtype=np.float64).reshape(-1, 3)
    return project(pts @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3], intrinsics)


def image_angle_rad(cam_from_obj: np.ndarray, intrinsics: CameraIntrinsics, centre_obj: np.ndarray) -> float | None:
    """In-plane angle atan2(dv, du) of the object's x axis projected at ``centre_obj`` (3,), or None if degenerate.

    The axis is projected as a 2 mm segment centred on the point (a central difference, so the
    distortion model is honoured); u right, v down, radians in (−π, π]. None when the x axis
    points along the viewing ray.
    """
    R, t = cam_from_obj[:3, :3], cam_from_obj[:3, 3]
    ends = (centre_obj[None, :] + np.outer([-_ANGLE_STEP_M, _ANGLE_STEP_M], [1.0, 0.0, 0.0])) @ R.T + t
    uv = project(ends, intrinsics)
    du, dv = uv[1] - uv[0]
    if not (np.isfinite(du) and np.isfinite(dv)) or np.hypot(du, dv) < 1e-9 * intrinsics.fx:
        return None
    return float(np.arctan2(dv, du))


def image_angle_of_axis(
    cam_from_obj: np.ndarray, axis_obj: np.ndarray, point_obj: np.ndarray, intrinsics: CameraIntrinsics
) -> float:
    """``atan2(dv, du)`` of the projected 3-D line through ``point_obj`` along ``axis_obj`` (radians, pinhole).

    A line projects to an image line, so the direction does not depend on the point on it; this
    is the convention of ``Detection.angle_rad`` for the object's +x axis.
    """
    a = cam_from_obj[:3, :3] @ point_obj + cam_from_obj[:3, 3]
    b = a + 1e-3 * (cam_from_obj[:3, :3] @ axis_obj)
    uv = np.array([[a[0] / a[2], a[1] / a[2]], [b[0] / b[2], b[1] / b[2]]]) * [intrinsics.fx, intrinsics.fy]
    d = uv[1] - uv[0]
    return float(math.atan2(d[1], d[0]))
