"""PAPE's features and kernels (paper 004, PAPE §II-A, II-D and §III), vectorised over points.

A feature is an image position with an appearance attribute:

- **edge orientation** (§II-D a): Canny edge points with the local edge tangent angle on the half
  circle ``S₁⁺ = [0, π)``, compared by a von Mises kernel on the half circle;
- **depth** (§II-D b): the depth at the edge point, metres, by a Gaussian kernel; a constant
  ``C₃`` where the sensor gave none;
- **hue** (§II-D c): the HSV hue in ``[0, 1)``, by a von Mises kernel on the hue circle; a
  constant ``C₅`` where the colour is too grey to have a hue.

The kernels are normalised to 1 for equal attributes (the paper's ``C₁``, ``C₂``, ``C₄``), so
the missing-value constants read as "how much an unknown attribute counts against a perfect
match". The paper writes the orientation kernel as ``e^{κ cos(a₁ − a₂)}`` on ``[0, π]``; on the
half circle the angle difference is doubled, so that 0 and π are the same orientation. Its depth
kernel ``e^{(a₁ − a₂)²}`` lacks a sign and a bandwidth: it is ``e^{−(a₁ − a₂)² / 2σ²}`` here.

:func:`confidence_rate` is eq. 7: a product of logistic functions of the cue distances.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from posekit.errors import InputError
from posekit.lazy import lazy_module

cv2 = lazy_module("cv2")

__all__ = [
    "EdgeFeatures",
    "confidence_rate",
    "depth_kernel",
    "edge_features",
    "feature_weight",
    "hue_codes",
    "hue_kernel",
    "hue_kernel_table",
    "hue_map",
    "near_depth",
    "orientation_kernel",
]


@dataclass(frozen=True)
class EdgeFeatures:
    """Edge-point features of an image.

    Attributes:
        points: (N, 2) float32 pixel centres ``(x, y)``.
        orientation: (N,) float32 edge tangent angle in ``[0, π)``, ``atan2`` convention in
            image axes (x right, y down).
        depth_m: (N,) float32 depth of the nearer side of the edge, NaN where there is none.
        hue: (N,) float32 hue in ``[0, 1)``, NaN where the saturation is too low.
    """

    points: np.ndarray
    orientation: np.ndarray
    depth_m: np.ndarray
    hue: np.ndarray

    def __len__(self) -> int:
        return len(self.points)

    def take(self, index: np.ndarray) -> EdgeFeatures:
        """The features at ``index`` (an integer or boolean array)."""
        return EdgeFeatures(self.points[index], self.orientation[index], self.depth_m[index], self.hue[index])


def _grey(rgb: np.ndarray) -> np.ndarray:
    image = np.asarray(rgb)
    if image.ndim == 2:
        return image.astype(np.uint8, copy=False)
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"rgb: expected (H, W, 3) or (H, W) uint8, got shape {image.shape}")
    return cv2.cvtColor(image.astype(np.uint8, copy=False), cv2.COLOR_RGB2GRAY)


def near_depth(depth_m: np.ndarray, window: int) -> np.ndarray:
    """(H, W) float32: the nearest valid depth in a ``window`` × ``window`` neighbourhood, 0 where none.

    At an occluding contour the edge pixel may see the background; the nearer side is the
    occluding object's.
    """
    d = np.asarray(depth_m, dtype=np.float32)
    far = np.where(d > 0, d, np.float32(np.inf))
    near = cv2.erode(far, np.ones((window, window), np.uint8), borderType=cv2.BORDER_REPLICATE)
    return np.where(np.isfinite(near), near, 0.0).astype(np.float32)


def edge_features(
    rgb: np.ndarray,
    depth_m: np.ndarray | None = None,
    *,
    canny: tuple[float, float] = (50.0, 100.0),
    blur_sigma_px: float = 1.0,
    depth_window: int = 5,
    min_saturation: float = 0.15,
    region: tuple[int, int, int, int] | None = None,
    mask: np.ndarray | None = None,
    depth_near: np.ndarray | None = None,
    hue: np.ndarray | None = None,
) -> EdgeFeatures:
    """Canny edge points with their tangent orientation, depth and hue (§II-D).

    Args:
        rgb: (H, W, 3) uint8 RGB (or (H, W) grey: no hue).
        depth_m: (H, W) depth, metres, 0 = missing; None: every depth is missing.
        canny: Canny's low and high gradient thresholds (on the blurred grey image).
        blur_sigma_px: Gaussian blur before Canny and the gradient, px (0: none).
        depth_window: side of the window the edge's nearer depth is taken from, px.
        min_saturation: HSV saturation in [0, 1] below which a pixel has no hue.
        region: (x0, y0, x1, y1) pixel box the points must lie in (None: the image).
        mask: (H, W) bool the points must lie on (None: anywhere).
        depth_near, hue: the frame's :func:`near_depth` and :func:`hue_map`, when the caller has
            them already (else computed here).
    """
    grey = _grey(rgb)
    if blur_sigma_px > 0:
        grey = cv2.GaussianBlur(grey, (0, 0), blur_sigma_px)
    edges = cv2.Canny(grey, float(canny[0]), float(canny[1]), L2gradient=True) > 0
    if region is not None:
        x0, y0, x1, y1 = (int(v) for v in region)
        keep = np.zeros_like(edges)
        keep[max(y0, 0) : max(y1, 0), max(x0, 0) : max(x1, 0)] = True
        edges &= keep
    if mask is not None:
        edges &= np.asarray(mask, dtype=bool)
    rows, cols = np.nonzero(edges)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)[rows, cols]
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)[rows, cols]
    orientation = np.mod(np.arctan2(gy, gx) + np.float32(np.pi / 2), np.float32(np.pi)).astype(np.float32)
    if depth_near is None and depth_m is not None:
        depth_near = near_depth(depth_m, depth_window)
    depth = np.full(len(rows), np.nan, np.float32)
    if depth_near is not None:
        near = depth_near[rows, cols]
        depth = np.where(near > 0, near, np.nan).astype(np.float32)
    if hue is None and np.asarray(rgb).ndim == 3:
        hue = hue_map(rgb, min_saturation)
    hue_at = np.full(len(rows), np.nan, np.float32) if hue is None else hue[rows, cols]
    points = np.stack([cols, rows], axis=1).astype(np.float32)
    return EdgeFeatures(points, orientation, depth, hue_at)


def hue_map(rgb: np.ndarray, min_saturation: float = 0.15) -> np.ndarray:
    """(H, W) float32 HSV hue in [0, 1) of the lightly blurred image; NaN below ``min_saturation``.

    ``rgb``: (H, W, 3) uint8.
    """
    hsv = cv2.cvtColor(cv2.GaussianBlur(np.asarray(rgb, np.uint8), (3, 3), 0), cv2.COLOR_RGB2HSV_FULL)
    keep = hsv[..., 1] >= min_saturation * 255.0
    return np.where(keep, hsv[..., 0].astype(np.float32) / 256.0, np.nan).astype(np.float32)


def orientation_kernel(a1: np.ndarray, a2: np.ndarray, kappa: float) -> np.ndarray:
    """von Mises kernel on the half circle: ``exp(κ (cos 2(a₁ − a₂) − 1))``, 1 for equal angles (rad)."""
    return np.exp(kappa * (np.cos(2.0 * (np.asarray(a1) - np.asarray(a2))) - 1.0))


def depth_kernel(d1: np.ndarray, d2: np.ndarray, sigma_m: float, missing: float) -> np.ndarray:
    """Gaussian depth kernel ``exp(−(d₁ − d₂)² / 2σ²)`` (metres); ``missing`` (C₃) where either is NaN."""
    diff = np.asarray(d1) - np.asarray(d2)
    out = np.exp(-0.5 * np.square(diff / sigma_m))
    return np.where(np.isnan(diff), missing, out)


def hue_kernel(h1: np.ndarray, h2: np.ndarray, kappa: float, missing: float) -> np.ndarray:
    """von Mises kernel on the hue circle: ``exp(κ (cos 2π(h₁ − h₂) − 1))``; ``missing`` (C₅) where NaN."""
    diff = np.asarray(h1) - np.asarray(h2)
    out = np.exp(kappa * (np.cos(2.0 * np.pi * diff) - 1.0))
    return np.where(np.isnan(diff), missing, out)


#: :func:`hue_map`'s hues are multiples of ``1 / HUE_LEVELS``; :func:`hue_codes` numbers them, ``HUE_LEVELS``: none.
HUE_LEVELS = 256


def hue_codes(hue: np.ndarray) -> np.ndarray:
    """int16 code ``k`` of each hue ``k / 256`` (:func:`hue_map`'s levels), ``HUE_LEVELS`` where it is NaN."""
    h = np.asarray(hue, np.float32)
    k = np.rint(np.nan_to_num(h) * np.float32(HUE_LEVELS)).astype(np.int16) % HUE_LEVELS
    return np.where(np.isnan(h), HUE_LEVELS, k).astype(np.int16)


@functools.lru_cache(maxsize=16)
def hue_kernel_table(kappa: float, missing: float, dtype: str = "float32") -> np.ndarray:
    """:func:`hue_kernel` of every pair of :func:`hue_codes`, flat at ``code₁ · (HUE_LEVELS + 1) + code₂``.

    A lookup gives the same values as evaluating the kernel on hues in ``dtype`` (read-only array).
    """
    n = HUE_LEVELS + 1
    levels = np.where(np.arange(n) < HUE_LEVELS, np.arange(n, dtype=np.float32) / np.float32(HUE_LEVELS), np.nan)
    levels = levels.astype(np.float32).astype(dtype)
    table = hue_kernel(levels[:, None], levels[None, :], kappa, missing).astype(dtype).reshape(-1)
    table.flags.writeable = False
    return table


def feature_weight(n_features: int, c: float) -> float:
    """The weight ``w = 1 / n^c`` of each of an image's ``n`` features (§II-A); 0 for none."""
    return 0.0 if n_features <= 0 else float(n_features) ** -float(c)


def confidence_rate(distances: np.ndarray, c: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Eq. 7: ``Π_i 1 / (1 + exp(γ_i (c_i − y_i)))`` over the cues (last axis).

    ``y_i`` are the cue distances of a hypothesis; with ``γ_i < 0`` a larger distance lowers the
    confidence, and ``c_i`` is the distance at which cue ``i`` alone gives 0.5. A NaN distance (a
    cue that could not be measured, such as depth where the sensor saw nothing) is left out.

    Args:
        distances: (..., C) cue distances.
        c, gamma: (C,) the cues' offsets and slopes.
    """
    y = np.asarray(distances, dtype=np.float64)
    z = np.clip(np.asarray(gamma, dtype=np.float64) * (np.asarray(c, dtype=np.float64) - y), -60.0, 60.0)
    factor = np.where(np.isnan(y), 1.0, 1.0 / (1.0 + np.exp(z)))
    return np.prod(factor, axis=-1)
