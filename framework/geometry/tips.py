"""A small part's tip and long axis (paper 004): from the model, in the image, and back to a pose.

A screw or driver bit is a rod with a *tip* at one end. Its model says where:
``annotations["tip"]`` (3,) metres, object frame, the point on the axis at the tip end, and
``annotations["axis"]`` (3,) unit, object frame, along the rod from its back end (screw head,
bit's hex holder end) towards the tip. :func:`model_tip_axis` reads them, with a fallback for
models without them. In the image the tip is a pixel ``(u, v)`` and the axis an image direction
``φ = atan2(dv, du)`` pointing towards the tip (u right, v down), as ``Detection.angle_rad``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from posekit.errors import InputError
from posekit.geometry.camera import project
from posekit.geometry.sphere import rotations_from_directions
from posekit.types import CameraIntrinsics, ObjectModel

__all__ = ["model_tip_axis", "pixel_rays_at", "pose_from_tip", "project_tip_axis"]

_STEP_M = 1e-3  # half-length of the axis segment projected for the image direction


def _unit(name: str, value: Any) -> np.ndarray:
    vec = np.asarray(value, dtype=np.float64).reshape(-1)
    norm = float(np.linalg.norm(vec)) if vec.shape == (3,) else 0.0
    if vec.shape != (3,) or not np.isfinite(norm) or norm < 1e-12:
        raise InputError(f"{name}: expected a non-zero 3-vector, got {np.asarray(value).tolist()!r:.80}")
    return vec / norm


def model_tip_axis(model: ObjectModel) -> tuple[np.ndarray, np.ndarray]:
    """The part's tip point (3,) metres and axis (3,) unit (back end → tip), object frame.

    From ``annotations["tip"]`` and ``annotations["axis"]``. Without an axis it runs from the box
    centre to the tip; without a tip, the tip is where the axis leaves the box; without both, the
    axis is the longest box axis and the tip its + end.

    Raises:
        InputError: a malformed annotation (names the model and the key).
    """
    ann = model.annotations
    where = f"model {model.obj_id}.annotations"
    centre = model.center
    tip = None
    if ann.get("tip") is not None:
        tip = np.asarray(ann["tip"], dtype=np.float64).reshape(-1)
        if tip.shape != (3,) or not np.all(np.isfinite(tip)):
            raise InputError(f"{where}.tip: expected a point [x, y, z] in metres, got {ann['tip']!r:.80}")
    if ann.get("axis") is not None:
        axis = _unit(f"{where}.axis", ann["axis"])
    elif tip is not None and np.linalg.norm(tip - centre) > 1e-9:
        axis = (tip - centre) / np.linalg.norm(tip - centre)
    else:
        axis = np.eye(3)[int(np.argmax(model.bbox_size))]
    if tip is None:
        half = 0.5 * np.asarray(model.bbox_size, dtype=np.float64)
        reach = np.min(np.where(np.abs(axis) > 1e-12, half / np.maximum(np.abs(axis), 1e-12), np.inf))
        tip = centre + reach * axis
    return tip, axis


def project_tip_axis(
    cam_from_obj: np.ndarray, tip_obj: np.ndarray, axis_obj: np.ndarray, intrinsics: CameraIntrinsics
) -> tuple[np.ndarray, float | None, float]:
    """Where a pose puts the tip in the image, which way its axis points there, and the tip's depth.

    Args:
        cam_from_obj: (4, 4).
        tip_obj: (3,) tip, metres, object frame.
        axis_obj: (3,) unit axis (back end → tip), object frame.

    Returns:
        tip_uv: (2,) px (NaN behind the camera).
        direction_rad: ``atan2(dv, du)`` of the axis towards the tip at the tip (a central
            difference, so distortion is honoured), or None when the axis lies along the ray.
        tip_depth_m: the tip's camera z, metres.
    """
    R, t = cam_from_obj[:3, :3], cam_from_obj[:3, 3]
    tip_cam = R @ tip_obj + t
    ends = np.stack([tip_cam - _STEP_M * (R @ axis_obj), tip_cam, tip_cam + _STEP_M * (R @ axis_obj)])
    uv = project(ends, intrinsics)
    du, dv = uv[2] - uv[0]
    direction = None
    if np.isfinite(du) and np.isfinite(dv) and math.hypot(du, dv) > 1e-9 * intrinsics.fx:
        direction = float(math.atan2(dv, du))
    return uv[1], direction, float(tip_cam[2])


def pixel_rays_at(uv: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Viewing rays (N, 3) with z = 1 through the pixels ``uv`` (N, 2), undistorted when the camera has distortion."""
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if intrinsics.distortion is None:
        xy = (pts - [intrinsics.cx, intrinsics.cy]) / [intrinsics.fx, intrinsics.fy]
    else:
        import cv2

        xy = cv2.undistortPoints(pts.reshape(-1, 1, 2), intrinsics.K, intrinsics.distortion).reshape(-1, 2)
    return np.concatenate([xy, np.ones((len(xy), 1))], axis=1)


def pose_from_tip(
    tip_uv: np.ndarray,
    direction_rad: float,
    depth_m: float,
    tip_obj: np.ndarray,
    axis_obj: np.ndarray,
    intrinsics: CameraIntrinsics,
) -> np.ndarray:
    """(4, 4) ``cam_from_obj`` with the model's tip at pixel ``tip_uv`` and depth ``depth_m`` and its
    axis pointing along the image direction ``direction_rad``.

    From one image the axis's tilt out of the image plane is unknown: it is taken parallel to the
    image plane (the tip and a point behind it along the axis at one depth). The roll about the
    axis is the smallest rotation that takes the model axis there (deterministic).

    Args:
        tip_uv: (2,) px.
        direction_rad: image direction towards the tip, ``atan2(dv, du)``.
        depth_m: the tip's camera z, metres (> 0).
        tip_obj, axis_obj: (3,) from :func:`model_tip_axis`.
    """
    if not (np.isfinite(depth_m) and depth_m > 0):
        raise InputError(f"depth_m: expected a positive finite depth, got {depth_m!r}")
    tip_px = np.asarray(tip_uv, dtype=np.float64).reshape(2)
    back_px = tip_px - 2.0 * np.array([math.cos(direction_rad), math.sin(direction_rad)])
    rays = pixel_rays_at(np.stack([tip_px, back_px]), intrinsics)
    tip_cam, back_cam = depth_m * rays[0], depth_m * rays[1]
    axis_cam = (tip_cam - back_cam) / np.linalg.norm(tip_cam - back_cam)
    R = rotations_from_directions(axis_cam[None], axis=_unit("axis_obj", axis_obj))[0]
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = tip_cam - R @ np.asarray(tip_obj, dtype=np.float64)
    return out
