"""Image operations of the sensor models: ramps, depth edges, lateral jitter, viewing rays, occlusion shadows."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from posekit.datasets.sensors.sampling import fast_rounded_normal
from posekit.lazy import lazy_module
from posekit.types import CameraIntrinsics

cv2 = lazy_module("cv2")


def _ramp(x: np.ndarray, start: float, full: float) -> np.ndarray:
    """0 below ``start``, 1 beyond ``full``, linear in between (``full < start`` ramps down)."""
    if full == start:
        return (x >= start).astype(x.dtype) if full >= start else (x <= start).astype(x.dtype)
    return np.clip((x - start) / (full - start), 0.0, 1.0)


def _ramp_support(x: np.ndarray, start: float, full: float) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices where :func:`_ramp` of the flat array ``x`` is above 0, and its values there."""
    if full > start:
        sel = x > start
    elif full == start:
        sel = x >= start
    else:
        sel = x < start
    idx = np.flatnonzero(sel)
    return idx, _ramp(x[idx], start, full)


_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=np.uint8)  # cv2.MORPH_CROSS, 3 × 3
_SQUARE = np.ones((3, 3), dtype=np.uint8)


def _neighbour_edges(z: np.ndarray, jump_ratio: float) -> np.ndarray:
    """Valid pixels (z > 0) with a 4-neighbour that is missing or differs by more than ``jump_ratio × z``.

    ``|z_p − z_q| > r · min(z_p, z_q)`` for some neighbour q is ``min_q z_q · (1 + r) < z_p`` or
    ``max_q z_q > (1 + r) · z_p`` (a missing neighbour has z = 0, below any valid one), so the test
    is one erosion and one dilation with the 4-neighbour cross. The image border is not an edge
    (replicated border: the pixel itself, which never counts).

    Args:
        z: (H, W) float32 depth, 0 = missing.
        jump_ratio: relative depth jump that makes an edge.

    Returns:
        (H, W) bool.
    """
    r = np.float32(1.0 + jump_ratio)
    lo = cv2.erode(z, _CROSS, borderType=cv2.BORDER_REPLICATE)
    hi = cv2.dilate(z, _CROSS, borderType=cv2.BORDER_REPLICATE)
    lo *= r
    edges = lo < z
    edges |= hi > z * r
    edges &= z > 0
    return edges


_GRIDS: dict[tuple[int, int], np.ndarray] = {}


def _pixel_grid_xy(h: int, w: int) -> np.ndarray:
    """(H, W, 2) int16 ``(column, row)`` of each pixel (cached; the layout of a CV_16SC2 remap map)."""
    key = (h, w)
    grid = _GRIDS.get(key)
    if grid is None:
        if len(_GRIDS) > 8:
            _GRIDS.clear()
        grid = np.empty((h, w, 2), dtype=np.int16)
        grid[..., 0] = np.arange(w, dtype=np.int16)[None, :]
        grid[..., 1] = np.arange(h, dtype=np.int16)[:, None]
        grid.flags.writeable = False
        _GRIDS[key] = grid
    return grid


def _jitter(rng: np.random.Generator, sigma_px: float, images: list[np.ndarray | None]) -> list[np.ndarray | None]:
    """Every image takes its value at ``(row + δr, col + δc)`` (clamped to the image), with the same
    rounded-Gaussian offsets δ for all of them.

    Args:
        rng: generator (draws one (H, W, 2) offset field).
        sigma_px: σ of the offsets before rounding, px.
        images: (H, W) float32 images (None entries pass through); the first one sets the shape.

    Returns:
        The gathered images (new arrays), in order.
    """
    first = images[0]
    assert first is not None
    h, w = first.shape
    off = fast_rounded_normal(rng, sigma_px, (h, w, 2))  # (δcol, δrow) per pixel
    if max(h, w) < 16384:  # int16 maps: absolute coordinates of the source pixel, clamped by remap
        off += _pixel_grid_xy(h, w)
        return [
            None
            if img is None
            else cv2.remap(img, off, None, interpolation=cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
            for img in images
        ]
    rows = np.clip(np.arange(h)[:, None] + off[..., 1], 0, h - 1)
    cols = np.clip(np.arange(w)[None, :] + off[..., 0], 0, w - 1)
    flat = (rows * w + cols).reshape(-1)
    return [None if img is None else img.reshape(-1).take(flat).reshape(h, w) for img in images]


_UNIT_RAYS: dict[tuple[Any, ...], np.ndarray] = {}


def _unit_rays(intrinsics: CameraIntrinsics) -> np.ndarray:
    """(3, H, W) float32 unit viewing rays of every pixel (cached per intrinsics)."""
    from posekit.geometry.camera import _intrinsics_key, pixel_rays

    key = _intrinsics_key(intrinsics)
    rays = _UNIT_RAYS.get(key)
    if rays is None:
        if len(_UNIT_RAYS) > 8:
            _UNIT_RAYS.clear()
        d = pixel_rays(intrinsics)
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        rays = np.ascontiguousarray(np.moveaxis(d, -1, 0), dtype=np.float32)
        rays.flags.writeable = False
        _UNIT_RAYS[key] = rays
    return rays


def occlusion_shadow(
    depth: np.ndarray, focal_px: float, baseline_m: float, side: Literal["right", "left"] = "right"
) -> np.ndarray:
    """Pixels a second viewpoint displaced along +x (``"right"``) or -x cannot see.

    A point at column u and depth z appears in the second view at ``u_p = u ∓ f b / z``. Along a
    row (an epipolar line for a horizontal baseline), a surface visible from both views has
    ``u_p`` increasing with u; a pixel is hidden from the second view when some pixel on the far
    side of it (towards the second viewpoint) maps to a smaller (``"right"``) ``u_p``. That is a
    suffix minimum per row, so the test is exact and vectorised.

    Args:
        depth: (H, W) metres, 0 = missing (missing pixels occlude nothing). float32 input is
            processed in float32, anything else in float64.
        focal_px: focal length in px of the image.
        baseline_m: distance between the views, metres.
        side: where the second view (projector or second imager) is, seen from the camera.

    Returns:
        (H, W) bool, True = in the shadow.
    """
    z = np.asarray(depth)
    if z.dtype != np.float32:
        z = z.astype(np.float64)
    if side == "left":
        return occlusion_shadow(z[:, ::-1], focal_px, baseline_m, "right")[:, ::-1]
    h, w = z.shape
    valid = z > 0
    up = np.full(z.shape, np.inf, dtype=z.dtype)
    with np.errstate(over="ignore"):  # a depth near 0 has an unbounded disparity: -inf occludes all
        np.divide(-focal_px * baseline_m, z, out=up, where=valid)
    up += np.arange(w, dtype=z.dtype)[None, :]  # u - f b / z; inf stays inf on missing pixels
    # min over columns strictly to the right of each pixel
    suffix = np.minimum.accumulate(up[:, ::-1], axis=1)[:, ::-1]
    shadow = np.zeros((h, w), dtype=bool)
    if w > 1:
        up[:, :-1] -= 1e-3
        np.less(suffix[:, 1:], up[:, :-1], out=shadow[:, :-1])
        shadow &= valid
    return shadow


def _weighted_channels(image: np.ndarray, weights: tuple[float, float, float]) -> np.ndarray:
    """(H, W) float32 ``Σ_c w_c image[..., c]``."""
    out = image[..., 0] * np.float32(weights[0])
    out += image[..., 1] * np.float32(weights[1])
    out += image[..., 2] * np.float32(weights[2])
    return out
