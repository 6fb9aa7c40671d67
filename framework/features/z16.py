"""Paper 002's 16-bit depth image operations (§4.1, NI Vision rebuilt with OpenCV and numpy).

- :func:`depth_to_u16_mm` and :func:`threshold_u16`: the D435's Z16 format and the 16-bit threshold;
- :func:`steep_pixels`: the walls and far sides of steep depth steps, which split a plate from a
  support under it;
- :func:`fill_missing`: a particle's enclosed specular dropouts filled;
- :func:`plate_slab`: a particle kept to the slab of its fitted top plane;
- :func:`support_depth_mm`: the Z16 depth of a support plane along pixel rays.
"""

from __future__ import annotations

import math

import numpy as np

from posekit.geometry.planes import fit_inverse_depth_plane
from posekit.lazy import lazy_module
from posekit.types import CameraIntrinsics

cv2 = lazy_module("cv2")

__all__ = ["depth_to_u16_mm", "fill_missing", "plate_slab", "steep_pixels", "support_depth_mm", "threshold_u16"]

_KERNEL3 = np.ones((3, 3), np.uint8)


def depth_to_u16_mm(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) float metres → (H, W) uint16 millimetres (the D435's Z16 format), saturating at 65,535."""
    mm = np.asarray(depth_m, dtype=np.float32) * np.float32(1000.0) + np.float32(0.5)
    return np.minimum(np.maximum(mm, 0.0), 65535.0).astype(np.uint16)


def threshold_u16(depth_mm: np.ndarray, low_mm: int | np.ndarray, high_mm: int | np.ndarray) -> np.ndarray:
    """(H, W) uint8 255 where ``low ≤ depth ≤ high`` (scalars or per-pixel uint16 images), else 0.

    Missing depth (0) is never kept.
    """
    low = max(1, int(low_mm)) if np.isscalar(low_mm) else np.maximum(low_mm, 1).astype(np.uint16)
    high = int(high_mm) if np.isscalar(high_mm) else np.asarray(high_mm, dtype=np.uint16)
    if np.isscalar(low) and np.isscalar(high):
        return cv2.inRange(depth_mm, low, high)
    low_img = np.full_like(depth_mm, low) if np.isscalar(low) else low
    high_img = np.full_like(depth_mm, high) if np.isscalar(high) else high
    return cv2.inRange(depth_mm, low_img, high_img)


def steep_pixels(depth_mm: np.ndarray, px_per_m_depth: float, max_slope_deg: float) -> np.ndarray:
    """(H, W) uint8 255 where a pixel lies beyond a slope steeper than ``max_slope_deg`` from a neighbour.

    A pixel of depth z is steep when its nearest 8-neighbour is nearer than
    ``z · (1 − tan(max_slope) · √2 · px_per_m_depth)`` (the pixel footprint at unit depth is
    ``px_per_m_depth``, 1 / f at full resolution). The deeper side of a step and every pixel of a
    steep wall are steep, the near side of a step is not, so a plate keeps its outline while the
    walls of a support under it, or of a neighbour, split from it. Pixels without depth are not
    judged (and do not count as neighbours).

    Args:
        depth_mm: (H, W) uint16 depth (Z16, mm; 0 = missing).
    """
    d = np.asarray(depth_mm, dtype=np.uint16)
    missing = cv2.compare(d, 0, cv2.CMP_EQ)
    nearest = cv2.erode(
        cv2.max(d, missing.astype(np.uint16) * np.uint16(257)), _KERNEL3, borderType=cv2.BORDER_REPLICATE
    )
    factor = 1.0 - math.tan(math.radians(max_slope_deg)) * math.sqrt(2.0) * px_per_m_depth
    bound = cv2.multiply(d, np.full_like(d, 1), scale=max(factor, 0.0))
    return cv2.compare(nearest, bound, cv2.CMP_LT) & ~missing


def plate_slab(
    depth_m: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    intrinsics: CameraIntrinsics,
    mask: np.ndarray,
    thickness_m: float,
    min_tolerance_m: float = 1e-3,
    iterations: int = 2,
) -> np.ndarray:
    """(h, w) uint8 255 where a pixel of ``mask`` lies in the slab of the particle's top plane.

    The top plane is fitted robustly to every other pixel's depth
    (:func:`posekit.geometry.planes.fit_inverse_depth_plane`); the slab runs from the fit's
    tolerance above the plane to the plate's thickness below it. It keeps the top face and the
    plate's own walls and drops what the threshold joined to them: the walls of a support under a
    sloped plate, a neighbour. Pixels without depth are kept.

    Args:
        depth_m: (h, w) depth of the region, metres.
        rows, cols: (h,), (w,) full-resolution pixel coordinates of the region.
        mask: (h, w) uint8 candidate pixels.
    """
    x = ((cols - intrinsics.cx) / intrinsics.fx).astype(np.float32)
    y = ((rows - intrinsics.cy) / intrinsics.fy).astype(np.float32)
    sel = (mask[::2, ::2] > 0) & (depth_m[::2, ::2] > 0)  # every other row and column is plenty for 3 numbers
    rr, cc = np.nonzero(sel)
    if len(rr) < 3:
        return mask.copy()
    z = depth_m[::2, ::2][rr, cc].astype(np.float64)
    P = np.stack([x[::2][cc].astype(np.float64), y[::2][rr].astype(np.float64), np.ones(len(rr))])  # (3, N)
    fit = fit_inverse_depth_plane(P, z, iterations=iterations, min_tolerance_m=min_tolerance_m)
    if fit is None:
        return mask.copy()
    q, tol = fit
    scale = float(np.linalg.norm(q))
    qn = (q / scale).astype(np.float32)
    below_all = depth_m * (qn[0] * x[None, :] + (qn[1] * y + qn[2])[:, None]) - np.float32(1.0 / scale)
    inside = (below_all >= -tol) & (below_all <= thickness_m + tol)
    return np.where((mask > 0) & (inside | (depth_m <= 0)), np.uint8(255), np.uint8(0))


def fill_missing(mask: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """``mask`` (uint8 0/255) with its enclosed holes of missing depth filled.

    Specular dropouts leave a metal plate's particle full of pixels without depth. A hole of the
    mask (a 4-connected component of its complement that does not touch the image border) is
    filled when none of its pixels has depth: dropouts are filled, real holes (the support seen
    through them) and the missing band along a depth edge (open to the outside) are not.
    """
    n, labels = cv2.connectedComponents(np.where(mask > 0, 0, 1).astype(np.uint8), connectivity=4)
    if n <= 1:
        return mask.copy()
    seen = np.bincount(labels[depth_m > 0], minlength=n)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    fill = seen == 0
    fill[0] = False  # the mask itself
    fill[border] = False
    return np.where((mask > 0) | fill[labels], 255, 0).astype(np.uint8)


def support_depth_mm(
    plane_cam: np.ndarray, intrinsics: CameraIntrinsics, rows: np.ndarray, cols: np.ndarray
) -> np.ndarray:
    """(len(rows), len(cols)) uint16 z-depth (mm) of the plane ``n · x + d = 0`` (camera frame, (4,))
    along the rays of pixel centres ``rows`` × ``cols``; 65 535 where a ray never meets it in front."""
    n, d = plane_cam[:3], plane_cam[3]
    x = ((cols - intrinsics.cx) * (n[0] / intrinsics.fx)).astype(np.float32)
    y = ((rows - intrinsics.cy) * (n[1] / intrinsics.fy) + n[2]).astype(np.float32)
    along = x[None, :] + y[:, None]  # n · ray: of the sign opposite to d where the ray meets the plane
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.float32(-d) / along
    return depth_to_u16_mm(np.where(np.isfinite(z) & (z > 0), z, np.float32(65.535)))
