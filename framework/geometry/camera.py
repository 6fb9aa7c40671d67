"""Pinhole projection, depth back-projection and depth pyramids.

Pixel convention: ``(u, v)`` = (column, row) in pixels, with integer values at pixel *centres*
(OpenCV's convention, and the one :meth:`CameraIntrinsics.scaled` assumes). Depth is z-depth in
metres (not the length of the ray), 0 = missing. Cameras follow OpenCV: +x right, +y down, +z
forward.

When the intrinsics carry distortion coefficients, :func:`project` applies OpenCV's distortion
model and :func:`pixel_rays` / :func:`backproject` undo it, so that ``project(backproject(d))``
returns the pixel it started from.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, Literal

import numpy as np

from posekit.errors import InputError
from posekit.types import CameraIntrinsics

__all__ = [
    "backproject",
    "check_depth",
    "depth_pyramid",
    "depth_to_point_map",
    "optical_axis_to_ray",
    "pixel_grid",
    "pixel_rays",
    "project",
]

PyramidMethod = Literal["median", "min", "mean"]


def check_depth(depth: Any, intrinsics: CameraIntrinsics | None = None, name: str = "depth") -> np.ndarray:
    """Validate a depth image and return it as float32 with non-finite values set to 0 (missing).

    Args:
        depth: (H, W) float metres, 0 = missing.
        intrinsics: when given, H and W must match its height and width.
        name: field name for error messages.

    Raises:
        InputError: not a 2-D float array, wrong size, or negative depth.
    """
    arr = np.asarray(depth)
    if arr.dtype.kind not in "fiu" or arr.ndim != 2:
        raise InputError(f"{name}: expected an (H, W) float array in metres, got shape {arr.shape} dtype {arr.dtype}")
    if arr.dtype.kind in "iu":
        raise InputError(f"{name}: expected float metres, got {arr.dtype} (convert with depth_scale first)")
    if intrinsics is not None and arr.shape != (intrinsics.height, intrinsics.width):
        raise InputError(
            f"{name}: image is {arr.shape[1]}×{arr.shape[0]} but intrinsics say {intrinsics.width}×{intrinsics.height}"
        )
    out = np.array(arr, dtype=np.float32)
    out[~np.isfinite(out)] = 0.0
    if np.any(out < 0):
        raise InputError(f"{name}: negative depth {float(out.min())} m; use 0 for missing")
    return out


def _intrinsics_key(intr: CameraIntrinsics) -> tuple[Any, ...]:
    dist = None if intr.distortion is None else tuple(float(x) for x in intr.distortion)
    return (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height, dist)


def pixel_grid(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates.

    Returns:
        u: (H, W) float64 column coordinates; v: (H, W) float64 row coordinates.
    """
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return u, v


@lru_cache(maxsize=8)
def _rays_cached(key: tuple[Any, ...]) -> np.ndarray:
    fx, fy, cx, cy, width, height, dist = key
    u, v = pixel_grid(width, height)
    if dist is None:
        rays = np.empty((height, width, 3))
        rays[..., 0] = (u - cx) / fx
        rays[..., 1] = (v - cy) / fy
        rays[..., 2] = 1.0
    else:
        import cv2

        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        pix = np.stack([u.ravel(), v.ravel()], axis=-1).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        dist_arr = np.asarray(dist)
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4
            norm = cv2.undistortPointsIter(pix, K, dist_arr, None, None, criteria)
        else:  # OpenCV 5 takes the criteria directly
            norm = cv2.undistortPoints(pix, K, dist_arr, R=None, P=None, criteria=criteria)
        norm = norm.reshape(height, width, 2)
        rays = np.concatenate([norm, np.ones((height, width, 1))], axis=-1)
    rays.setflags(write=False)
    return rays


def pixel_rays(intrinsics: CameraIntrinsics) -> np.ndarray:
    """Viewing rays through every pixel centre, scaled so that z = 1.

    A point at depth ``z`` seen at pixel ``(u, v)`` is ``z * rays[v, u]``. Results are cached per
    intrinsics (read-only array).

    Returns:
        rays: (H, W, 3) float64, camera frame.
    """
    if not isinstance(intrinsics, CameraIntrinsics):
        raise InputError(f"intrinsics: expected CameraIntrinsics, got {intrinsics!r}")
    return _rays_cached(_intrinsics_key(intrinsics))


def project(points_cam: Any, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Project camera-frame points to pixel coordinates.

    Points with z ≤ 0 (behind or on the camera plane) get NaN coordinates.

    Args:
        points_cam: (N, 3) or (B, N, 3) metres, camera frame.
        intrinsics: pinhole intrinsics (distortion applied when present).

    Returns:
        uv: (N, 2) or (B, N, 2) float64 pixel coordinates (u = column, v = row).
    """
    pts = np.asarray(points_cam, dtype=np.float64)
    if pts.ndim not in (2, 3) or pts.shape[-1] != 3:
        raise InputError(f"points_cam: expected shape (N, 3) or (B, N, 3), got {pts.shape}")
    z = pts[..., 2]
    front = z > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        if intrinsics.distortion is None:
            uv = np.empty((*pts.shape[:-1], 2))
            uv[..., 0] = intrinsics.fx * pts[..., 0] / z + intrinsics.cx
            uv[..., 1] = intrinsics.fy * pts[..., 1] / z + intrinsics.cy
        else:
            import cv2

            flat = np.where(front[..., None], pts, 1.0).reshape(-1, 1, 3)
            uv, _ = cv2.projectPoints(flat, np.zeros(3), np.zeros(3), intrinsics.K, intrinsics.distortion)
            uv = uv.reshape(*pts.shape[:-1], 2)
    uv[~front] = np.nan
    return uv


def backproject(depth: Any, intrinsics: CameraIntrinsics, mask: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame 3-D points of the valid depth pixels.

    Args:
        depth: (H, W) float metres, 0 / NaN = missing.
        intrinsics: must match the image size.
        mask: optional (H, W) bool; only pixels where it is True are returned.

    Returns:
        points: (N, 3) float64 metres, camera frame, in row-major pixel order.
        pixels: (N, 2) int64 ``(u, v)`` = (column, row), so ``depth[pixels[:, 1], pixels[:, 0]]``
            are the depths.
    """
    d = check_depth(depth, intrinsics)
    valid = d > 0
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != d.shape:
            raise InputError(f"mask: expected shape {d.shape}, got {m.shape}")
        valid &= m.astype(bool)
    rows, cols = np.nonzero(valid)
    rays = pixel_rays(intrinsics)
    points = rays[rows, cols] * d[rows, cols, None].astype(np.float64)
    pixels = np.stack([cols, rows], axis=-1).astype(np.int64)
    return points, pixels


def depth_to_point_map(depth: Any, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Organised point map: the camera-frame point of every pixel, zeros where depth is missing.

    Args:
        depth: (H, W) float metres.
        intrinsics: must match the image size.

    Returns:
        points: (H, W, 3) float64 metres.
    """
    d = check_depth(depth, intrinsics).astype(np.float64)
    return pixel_rays(intrinsics) * d[..., None]


def _downsample2(depth: np.ndarray, out_h: int, out_w: int, method: PyramidMethod) -> np.ndarray:
    """2×2 block reduction of valid (> 0) depths; blocks without a valid pixel give 0."""
    h2, w2 = 2 * out_h, 2 * out_w
    src = np.zeros((h2, w2), dtype=np.float32)
    h, w = min(h2, depth.shape[0]), min(w2, depth.shape[1])
    src[:h, :w] = depth[:h, :w]  # odd sizes: the extra row/column is padded as missing
    blocks = src.reshape(out_h, 2, out_w, 2).transpose(0, 2, 1, 3).reshape(out_h, out_w, 4)
    valid = blocks > 0
    count = valid.sum(axis=-1)
    if method == "mean":
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(count > 0, blocks.sum(axis=-1) / np.maximum(count, 1), 0.0)
        return out.astype(np.float32)
    ordered = np.sort(np.where(valid, blocks, np.inf), axis=-1)
    if method == "min":
        out = ordered[..., 0]
    elif method == "median":
        # lower median of the valid samples: always one of the measured depths, so a block
        # straddling a depth edge never produces a "flying" value between the two surfaces
        idx = np.maximum(count - 1, 0) // 2
        out = np.take_along_axis(ordered, idx[..., None], axis=-1)[..., 0]
    else:
        raise InputError(f"method: expected 'median', 'min' or 'mean', got {method!r}")
    return np.where(count > 0, out, 0.0).astype(np.float32)


def depth_pyramid(
    depth: Any,
    intrinsics: CameraIntrinsics,
    levels: int,
    *,
    method: PyramidMethod = "median",
) -> list[tuple[np.ndarray, CameraIntrinsics]]:
    """Coarse-to-fine depth pyramid for projective ICP.

    Level 0 is the input; each next level halves the resolution by reducing 2×2 blocks of
    *valid* pixels (zeros ignored). The block centre is the new pixel centre, which is exactly
    what ``CameraIntrinsics.scaled(0.5)`` describes, so each level's intrinsics come from it.

    Args:
        depth: (H, W) float metres, 0 = missing.
        intrinsics: of the full-resolution image.
        levels: number of levels including the full resolution (paper 000 uses 3), ≥ 1.
        method: ``"median"`` (lower median of the valid pixels: robust and never invents a depth
            between two surfaces; the default), ``"min"`` (nearest surface wins) or ``"mean"``
            (average of the valid pixels; smooths noise but blends across depth edges).

    Returns:
        ``[(depth_0, intrinsics_0), ..., (depth_{levels-1}, intrinsics_{levels-1})]``, finest first;
        depth_l is (H_l, W_l) float32.
    """
    if not isinstance(levels, (int, np.integer)) or levels < 1:
        raise InputError(f"levels: expected an integer ≥ 1, got {levels!r}")
    if method not in ("median", "min", "mean"):
        raise InputError(f"method: expected 'median', 'min' or 'mean', got {method!r}")
    d = check_depth(depth, intrinsics)
    out = [(d, intrinsics)]
    for _ in range(1, int(levels)):
        prev_d, prev_k = out[-1]
        if prev_k.width < 2 or prev_k.height < 2:
            raise InputError(f"levels: {levels} levels are too many for a {intrinsics.width}×{intrinsics.height} image")
        k = prev_k.scaled(0.5)
        out.append((_downsample2(prev_d, k.height, k.width, method), k))
    return out


def optical_axis_to_ray(ray: Any) -> np.ndarray:
    """(3, 3) the smallest rotation taking the optical axis (0, 0, 1) onto the direction of ``ray`` (3,).

    A view rendered with the object on the optical axis, turned by it, is the view along the ray
    (used to place a crop's, template's or training view's rotation at an off-centre pixel).
    """
    r = np.asarray(ray, dtype=np.float64) / np.linalg.norm(ray)
    axis = np.array([-r[1], r[0], 0.0])  # (0, 0, 1) × r
    s, c = float(np.linalg.norm(axis)), float(r[2])
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)
