"""Moving-edge search: where the strongest intensity edge lies along given image normals.

For each sample point and unit normal the image is read (bicubic, ``cv2.remap``) on a 1-D profile
of ± ``radius_px`` in ``step_px`` steps; the edge is the largest derivative of the profile of one
polarity, located to a fraction of a step by a parabola through its neighbours. This is the
correspondence step of edge-based model tracking (Harris's RAPiD; Drummond and Cipolla 2002):
the model says where an edge should be and which way it faces, the image says where it is.
"""

from __future__ import annotations

import numpy as np

from posekit.lazy import lazy_module

cv2 = lazy_module("cv2")

__all__ = ["edge_offsets"]


def edge_offsets(
    image: np.ndarray,
    uv: np.ndarray,
    normals: np.ndarray,
    *,
    radius_px: float,
    step_px: float = 0.25,
    polarity: int = 0,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The strongest edge along each normal.

    Args:
        image: (H, W) float32 intensity (smoothed by the caller when it is noisy).
        uv: (N, 2) sample points, px (pixel centres at integers).
        normals: (N, 2) unit normals in the image, px.
        radius_px: half length of the searched profile, px.
        step_px: profile spacing, px.
        polarity: +1 the intensity rises along the normal, -1 it falls, 0 the polarity of the
            majority of the samples' strongest responses (an object brighter or darker than its
            background throughout).

    Returns:
        offsets: (N,) signed distance from ``uv`` to the edge along the normal, px, in
        [-radius_px, radius_px]; strength: (N,) the derivative there, intensity per px (≤ 0
        when no edge of that polarity is on the profile); the polarity used (+1 or -1).
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 2)
    half = max(1, round(0.5 / step_px))  # the derivative's baseline is one pixel: smooth across pixel centres
    pad = (half + 1) * step_px
    s = np.arange(-radius_px - pad, radius_px + pad + 1e-9, step_px)  # (S,)
    if len(uv) == 0:
        return np.zeros(0), np.zeros(0), polarity or 1
    pts = uv[:, None, :] + s[None, :, None] * normals[:, None, :]  # (N, S, 2)
    profile = cv2.remap(
        np.ascontiguousarray(image, dtype=np.float32),
        pts[..., 0].astype(np.float32),
        pts[..., 1].astype(np.float32),
        cv2.INTER_CUBIC,
        borderMode=cv2.BORDER_REPLICATE,
    )
    deriv = (profile[:, 2 * half :] - profile[:, : -2 * half]) / (2 * half * step_px)  # at s[half:-half]
    rows = np.arange(len(deriv))
    if polarity == 0:
        strongest = deriv[rows, np.abs(deriv).argmax(axis=1)]
        polarity = 1 if np.median(strongest) >= 0 else -1
    deriv = deriv * polarity
    j = np.clip(deriv.argmax(axis=1), 1, deriv.shape[1] - 2)
    y0, y1, y2 = deriv[rows, j - 1], deriv[rows, j], deriv[rows, j + 1]
    curvature = y0 - 2 * y1 + y2
    safe = np.where(curvature < -1e-12, curvature, -1.0)
    frac = np.where(curvature < -1e-12, np.clip(0.5 * (y0 - y2) / safe, -0.5, 0.5), 0.0)
    offsets = np.clip(s[half:-half][j] + frac * step_px, -radius_px, radius_px)
    return offsets, y1, int(polarity)
