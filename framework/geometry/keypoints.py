"""Model keypoints and object axes in the image: projection and in-plane angles.

``Detection.angle_rad`` (paper 002's r_z, §4.1.4) is the image angle ``atan2(dv, du)`` (u right,
v down, radians in (−π, π]) of the object's projected +x axis: 0 when it points right, +π/2 when
it points down. :func:`image_angle_rad` measures it at a model point with the camera's distortion;
:func:`image_angle_of_axis` is the pinhole form for any axis. Keypoints are
``model.annotations["keypoints"]`` ((K, 3) metres, object frame), projected in their order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from posekit.geometry.camera import project
from posekit.types import CameraIntrinsics, ObjectModel

__all__ = [
    "CAM_FROM_LOOKING_DOWN", "KeypointMirror", "image_angle_of_axis", "image_angle_rad", "keypoint_mirror",
    "project_model_keypoints", "relabel_by_winding", "signed_area",
]  # fmt: skip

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


@dataclass(frozen=True)
class KeypointMirror:
    """A keypoint layout that a mirror maps onto itself (a plate's outline seen from either end).

    Attributes:
        permutation: (K,) index of each keypoint's mirror partner.
        polygon: indices of the keypoints that wind around the face (at least 3, not all fixed).
        image_sign: sign (±1) of the polygon's signed area in the image when the face looks at the camera.
    """

    permutation: tuple[int, ...]
    polygon: tuple[int, ...]
    image_sign: int

    def to_json(self) -> dict[str, Any]:
        return {"permutation": list(self.permutation), "polygon": list(self.polygon), "image_sign": self.image_sign}


def signed_area(points_xy: np.ndarray) -> np.ndarray:
    """Shoelace signed area of polygons ``(..., n, 2)`` (positive: counter-clockwise in x-right, y-up axes)."""
    p = np.asarray(points_xy, dtype=np.float64)
    q = np.roll(p, -1, axis=-2)
    return 0.5 * (p[..., 0] * q[..., 1] - q[..., 0] * p[..., 1]).sum(-1)


def keypoint_mirror(
    keypoints_obj: np.ndarray, up_axis: np.ndarray | None = None, tol: float = 0.01
) -> KeypointMirror | None:
    """The mirror symmetry of a keypoint layout ``(K, 3)`` (object frame, m), if it has one.

    Reflections through the keypoints' centroid across the planes normal to the object's x and y
    axes are tried; one that maps every keypoint within ``tol`` × the layout's extent onto another
    is the symmetry. The polygon is the keypoints the reflection moves, in their order; its image
    sign is that of the face whose normal is ``up_axis`` (default +z) looking at a camera whose
    image y runs down (posekit's): minus the sign of its area seen from above.
    """
    pts = np.asarray(keypoints_obj, dtype=np.float64).reshape(-1, 3)
    up = np.asarray(up_axis if up_axis is not None else (0.0, 0.0, 1.0), dtype=np.float64)
    up = up / max(float(np.linalg.norm(up)), 1e-12)
    centre = pts.mean(axis=0)
    extent = max(float(np.ptp(pts, axis=0).max()), 1e-9)
    for axis in (0, 1):
        reflected = pts.copy()
        reflected[:, axis] = 2.0 * centre[axis] - reflected[:, axis]
        d = np.linalg.norm(reflected[:, None] - pts[None], axis=-1)  # (K, K)
        perm = d.argmin(axis=1)
        if d[np.arange(len(pts)), perm].max() > tol * extent or len(set(perm.tolist())) != len(pts):
            continue
        moved = [i for i in range(len(pts)) if perm[i] != i]
        if len(moved) < 3:
            continue
        ring = pts[moved] - centre
        area_up = 0.5 * float(np.dot(np.cross(ring, np.roll(ring, -1, axis=0)).sum(axis=0), up))
        if abs(area_up) < 1e-12:
            continue
        return KeypointMirror(tuple(int(i) for i in perm), tuple(moved), -1 if area_up > 0 else 1)
    return None


def relabel_by_winding(keypoints_xy: np.ndarray, mirror: KeypointMirror) -> np.ndarray:
    """Keypoints ``(..., K, 2+)`` with each set whose polygon winds against ``mirror.image_sign``
    relabelled by the mirror permutation (a front-facing face has one winding)."""
    kp = np.asarray(keypoints_xy)
    area = signed_area(kp[..., list(mirror.polygon), :2])
    flip = np.sign(area) == -mirror.image_sign
    return np.where(flip[..., None, None], kp[..., list(mirror.permutation), :], kp)
