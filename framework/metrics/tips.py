"""Tip and axis errors of a small part in the image (paper 004 §3–4): pixels, millimetres and degrees.

Paper 004 reports where the tip of a screw or driver bit is found in the image and the orientation θ
of its axis there. Against a ground-truth pose the model's ``tip`` annotation projects to a pixel and
its ``axis`` to an image direction (:func:`posekit.geometry.tips.project_tip_axis`):

- the **tip error** is the image distance between the estimated and the true tip, px, and that
  distance at the true tip's depth, ``px · z / f`` (mm): the size of the miss on the part itself;
- the **axis error** is the angle between the estimated and the true projected axis as lines, in
  [0°, 90°]: θ of eq. 7 is a line's angle, whichever end is the tip;
- the **direction error** is the angle between the directions towards the tip, in [0°, 180°]; more
  than 90° means the wrong end was taken for the tip (``flipped``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from posekit.errors import InputError
from posekit.geometry.tips import model_tip_axis, project_tip_axis
from posekit.types import CameraIntrinsics, ObjectModel

__all__ = ["angle_difference_deg", "tip_error_mm", "tip_error_px", "tip_errors", "tip_summary"]


def tip_error_px(est_uv: Any, gt_uv: Any) -> np.ndarray:
    """Euclidean image distance (...) px between estimated and true tips (..., 2)."""
    est, gt = np.asarray(est_uv, dtype=np.float64), np.asarray(gt_uv, dtype=np.float64)
    if est.shape[-1:] != (2,) or gt.shape[-1:] != (2,):
        raise InputError(f"tips: expected (..., 2) pixel coordinates, got {est.shape} and {gt.shape}")
    return np.linalg.norm(est - gt, axis=-1)


def tip_error_mm(error_px: Any, depth_m: Any, focal_px: float) -> np.ndarray:
    """An image distance (...) px as millimetres on a plane at depth ``depth_m`` (...): ``px · z / f · 1000``."""
    if not (np.isfinite(focal_px) and focal_px > 0):
        raise InputError(f"focal_px: expected a positive focal length, got {focal_px!r}")
    return np.asarray(error_px, dtype=np.float64) * np.asarray(depth_m, dtype=np.float64) / focal_px * 1000.0


def angle_difference_deg(a_rad: Any, b_rad: Any, *, period_deg: float = 360.0) -> np.ndarray:
    """Smallest angle (...) degrees between angles ``a`` and ``b`` (radians) modulo ``period_deg``.

    ``period_deg`` 360 compares directions (result in [0, 180]); 180 compares lines (in [0, 90]).
    """
    if period_deg <= 0:
        raise InputError(f"period_deg: expected a positive period, got {period_deg!r}")
    diff = np.mod(np.degrees(np.asarray(a_rad, dtype=np.float64) - np.asarray(b_rad, dtype=np.float64)), period_deg)
    return np.minimum(diff, period_deg - diff)


def tip_errors(
    tip_uv: Any,
    direction_rad: float | None,
    gt_cam_from_obj: np.ndarray,
    model: ObjectModel,
    intrinsics: CameraIntrinsics,
) -> dict[str, Any]:
    """Every tip and axis error of one estimate against one ground-truth pose.

    Args:
        tip_uv: (2,) the estimated tip, px.
        direction_rad: the estimated image direction towards the tip (atan2(dv, du)), or None.
        gt_cam_from_obj: (4, 4) the true pose.
        model: the part's model (its ``tip`` and ``axis`` annotations).

    Returns:
        ``tip_px``, ``tip_mm``, ``axis_deg`` and ``direction_deg`` (None without a direction or when
        the true axis lies along the viewing ray), ``flipped``, and the truth: ``gt_tip_uv``,
        ``gt_direction_deg``, ``gt_depth_m``.
    """
    tip_obj, axis_obj = model_tip_axis(model)
    gt_uv, gt_dir, gt_z = project_tip_axis(np.asarray(gt_cam_from_obj, dtype=np.float64), tip_obj, axis_obj, intrinsics)
    px = float(tip_error_px(tip_uv, gt_uv))
    out: dict[str, Any] = {
        "tip_px": px,
        "tip_mm": float(tip_error_mm(px, gt_z, math.sqrt(intrinsics.fx * intrinsics.fy))),
        "axis_deg": None,
        "direction_deg": None,
        "flipped": None,
        "gt_tip_uv": [float(v) for v in gt_uv],
        "gt_direction_deg": None if gt_dir is None else math.degrees(gt_dir),
        "gt_depth_m": gt_z,
    }
    if direction_rad is not None and gt_dir is not None:
        out["axis_deg"] = float(angle_difference_deg(direction_rad, gt_dir, period_deg=180.0))
        out["direction_deg"] = float(angle_difference_deg(direction_rad, gt_dir))
        out["flipped"] = bool(out["direction_deg"] > 90.0)
    return out


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    arr = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64)
    if not arr.size:
        return {"median": None, "p90": None, "mean": None}
    return {"median": float(np.median(arr)), "p90": float(np.percentile(arr, 90)), "mean": float(arr.mean())}


def tip_summary(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Median, 90th percentile and mean of each error over rows of :func:`tip_errors` (None entries skipped).

    Returns:
        ``n``, ``tip_px``, ``tip_mm``, ``axis_deg``, ``direction_deg`` (each a dict of stats) and
        ``flipped`` (the share of rows with a direction whose tip end was the wrong one).
    """
    out: dict[str, Any] = {"n": len(rows)}
    for key in ("tip_px", "tip_mm", "axis_deg", "direction_deg"):
        out[key] = _stats([r.get(key) for r in rows])
    flips = [bool(r["flipped"]) for r in rows if r.get("flipped") is not None]
    out["flipped"] = float(np.mean(flips)) if flips else None
    return out
