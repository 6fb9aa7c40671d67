"""An object's position from its detection box and the depth image (paper 000 §III-A.2, eq. 2; paper 001 §IV).

The box's centre pixel (u, v) at depth z lies at ``z · K⁻¹ (u, v, 1)``, with (u, v) in the
intrinsics' pixel-centre coordinates (pixel (col, row) is centred on (col, row)); a detection box
is in pixel-edge coordinates (:class:`posekit.types.Detection`), so its centre is half a pixel
further (:func:`box_centre_px`). The depth read there is
the object's near surface, so the centre is pushed back along the ray by half the object's
extent along the optical axis. Shared by ``estimators.bbox_center`` and ``estimators.rotation_cnn``.
"""

from __future__ import annotations

import numpy as np

from posekit.types import CameraIntrinsics

__all__ = ["box_centre_px", "box_centre_ray", "box_depth", "half_depth_extent"]


def box_centre_px(bbox_xyxy: np.ndarray) -> tuple[float, float]:
    """(u, v): the centre of a pixel-edge box (x0, y0, x1, y1) in pixel-centre coordinates.

    A box over columns xmin..xmax has x0 = xmin, x1 = xmax + 1, and its centre column is
    (xmin + xmax) / 2 = (x0 + x1) / 2 − ½.
    """
    x0, y0, x1, y1 = (float(c) for c in bbox_xyxy)
    return 0.5 * (x0 + x1) - 0.5, 0.5 * (y0 + y1) - 0.5


def box_depth(
    depth_m: np.ndarray, mask: np.ndarray | None, u: float, v: float, window_px: int
) -> tuple[float | None, str]:
    """Depth at pixel (u, v): the pixel itself, else the median of the window around it, else of the mask.

    Args:
        depth_m: (H, W) metres, 0 where unknown.
        mask: (H, W) bool or None; pixels outside it are not on the object and are not used.
        u, v: pixel-centre coordinates (the pixel is the nearest one, halves rounding up).
        window_px: half-size of the window, px.

    Returns:
        (depth in metres or None, where it came from: "center", "window", "mask" or "none").
    """
    height, width = depth_m.shape
    col, row = int(np.clip(np.floor(u + 0.5), 0, width - 1)), int(np.clip(np.floor(v + 0.5), 0, height - 1))
    if depth_m[row, col] > 0 and (mask is None or mask[row, col]):
        return float(depth_m[row, col]), "center"
    w = int(window_px)
    rows, cols = slice(max(0, row - w), row + w + 1), slice(max(0, col - w), col + w + 1)
    patch = depth_m[rows, cols]
    usable = patch > 0 if mask is None else (patch > 0) & mask[rows, cols]
    valid = patch[usable]
    if valid.size:
        return float(np.median(valid)), "window"
    if mask is not None:
        valid = depth_m[mask & (depth_m > 0)]
        if valid.size:
            return float(np.median(valid)), "mask"
    return None, "none"


def box_centre_ray(intrinsics: CameraIntrinsics, u: float, v: float) -> np.ndarray:
    """(3,) the ray ``K⁻¹ (u, v, 1)`` through pixel (u, v), scaled to unit depth (z = 1)."""
    return np.array([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, 1.0])


def half_depth_extent(cam_from_obj_rotation: np.ndarray, bbox_size_m: np.ndarray) -> float:
    """Half the extent, metres, along the camera's z axis of an object box ``bbox_size_m`` (3,) so rotated."""
    return 0.5 * float(np.abs(np.asarray(cam_from_obj_rotation)[2]) @ np.asarray(bbox_size_m))
