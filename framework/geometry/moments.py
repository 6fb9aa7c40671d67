"""Image moments and the equivalent ellipse of a region (paper 004 §3.1, eq. 4–7).

Coordinates follow the image: ``x`` is the column and ``y`` the row of a pixel centre (x right,
y down), so an angle ``θ`` is measured from +x towards +y (clockwise on screen), as
``atan2(dv, du)`` elsewhere in posekit. An image ``I`` of shape (..., H, W) gives

- raw moments ``M_ij = Σ_x Σ_y x^i y^j I(x, y)`` (eq. 4), as ``cv2.moments``'s ``m_ij``;
- central moments ``μ_ij = Σ (x − x̄)^i (y − ȳ)^j I(x, y)`` with ``x̄ = M10/M00``, ``ȳ = M01/M00``
  (eq. 5), as ``cv2.moments``'s ``mu_ij``;
- the covariance ``[[μ'20, μ'11], [μ'11, μ'02]]`` with ``μ'_ij = μ_ij / μ00`` (eq. 6);
- the orientation of its major axis, ``θ = ½ atan2(2 μ'11, μ'20 − μ'02)`` (eq. 7 with atan2, so
  that ``μ'20 = μ'02`` is no special case), in (−π/2, π/2].

The equivalent ellipse has the region's second moments: semi-axes ``2 √λ`` for the covariance's
eigenvalues λ, so the major axis of a filled ellipse ends on its boundary, and that of a bar of
length ℓ ends ℓ/√3 from its centroid, just beyond its ends (paper 004 §3.2 then takes the edge
point nearest to an end, eq. 8: :func:`nearest_point_index`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from posekit.errors import InputError

__all__ = [
    "MomentEllipse",
    "central_moments",
    "covariance_from_moments",
    "moment_ellipse",
    "nearest_point_index",
    "orientation_from_moments",
    "raw_moments",
]

_MAX_ORDER = 8  # moments above this order overflow float64 sums on large images


def _image(image: Any, name: str = "image") -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim < 2 or arr.shape[-1] == 0 or arr.shape[-2] == 0:
        raise InputError(f"{name}: expected shape (..., H, W) with H, W ≥ 1, got {arr.shape}")
    if arr.dtype.kind not in "biuf":
        raise InputError(f"{name}: expected a numeric or boolean array, got dtype {arr.dtype}")
    out = arr.astype(np.float64)
    if not np.all(np.isfinite(out)):
        raise InputError(f"{name}: contains non-finite values")
    return out


def _order(order: int) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 0 <= order <= _MAX_ORDER:
        raise InputError(f"order: expected an integer in [0, {_MAX_ORDER}], got {order!r}")
    return int(order)


def _power_sums(img: np.ndarray, xs: np.ndarray, ys: np.ndarray, order: int) -> np.ndarray:
    """(..., order+1, order+1) sums ``Σ xs[..., x]^i ys[..., y]^j img[..., y, x]``."""
    powers = np.arange(order + 1)
    x_pow = xs[..., None, :] ** powers[:, None]  # (..., i, W)
    y_pow = ys[..., None, :] ** powers[:, None]  # (..., j, H)
    return np.einsum("...iw,...hw,...jh->...ij", x_pow, img, y_pow)


def raw_moments(image: Any, order: int = 3) -> np.ndarray:
    """Raw moments ``M_ij`` (eq. 4) for i, j ≤ ``order``.

    Args:
        image: (..., H, W) intensities or a boolean region.
        order: highest index i and j, 0..8.

    Returns:
        (..., order+1, order+1) float64, ``M[..., i, j] = Σ x^i y^j I``.
    """
    img = _image(image)
    h, w = img.shape[-2:]
    batch = img.shape[:-2]
    xs = np.broadcast_to(np.arange(w, dtype=np.float64), (*batch, w))
    ys = np.broadcast_to(np.arange(h, dtype=np.float64), (*batch, h))
    return _power_sums(img, xs, ys, _order(order))


def central_moments(image: Any, order: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Central moments ``μ_ij`` (eq. 5) for i, j ≤ ``order`` and the centroid.

    Args:
        image: (..., H, W) intensities or a boolean region, each with a positive total.
        order: highest index i and j, 0..8.

    Returns:
        mu: (..., order+1, order+1) float64, ``mu[..., i, j] = Σ (x − x̄)^i (y − ȳ)^j I``.
        centroid: (..., 2) ``(x̄, ȳ)`` px.

    Raises:
        InputError: an image whose total ``M00`` is not positive (an empty region).
    """
    img = _image(image)
    order = _order(order)
    h, w = img.shape[-2:]
    m = _power_sums(
        img,
        np.broadcast_to(np.arange(w, dtype=np.float64), (*img.shape[:-2], w)),
        np.broadcast_to(np.arange(h, dtype=np.float64), (*img.shape[:-2], h)),
        1,
    )
    if np.any(m[..., 0, 0] <= 0):
        raise InputError(f"image: the region is empty (M00 = {float(np.min(m[..., 0, 0])):g}); moments need M00 > 0")
    centroid = np.stack([m[..., 1, 0] / m[..., 0, 0], m[..., 0, 1] / m[..., 0, 0]], axis=-1)
    xs = np.arange(w, dtype=np.float64) - centroid[..., 0:1]
    ys = np.arange(h, dtype=np.float64) - centroid[..., 1:2]
    return _power_sums(img, xs, ys, order), centroid


def covariance_from_moments(mu: Any) -> np.ndarray:
    """The covariance ``[[μ'20, μ'11], [μ'11, μ'02]]`` (eq. 6), ``μ'_ij = μ_ij / μ00``.

    Args:
        mu: (..., n, n) central moments with n ≥ 3 (from :func:`central_moments`).

    Returns:
        (..., 2, 2) px².
    """
    m = np.asarray(mu, dtype=np.float64)
    if m.ndim < 2 or m.shape[-1] < 3 or m.shape[-2] < 3:
        raise InputError(f"mu: expected central moments of order ≥ 2, shape (..., n, n) with n ≥ 3, got {m.shape}")
    norm = m[..., 0, 0]
    cov = np.empty((*m.shape[:-2], 2, 2))
    cov[..., 0, 0] = m[..., 2, 0] / norm
    cov[..., 1, 1] = m[..., 0, 2] / norm
    cov[..., 0, 1] = cov[..., 1, 0] = m[..., 1, 1] / norm
    return cov


def orientation_from_moments(mu: Any) -> np.ndarray:
    """Major-axis angle ``θ = ½ atan2(2 μ'11, μ'20 − μ'02)`` (eq. 7), radians in (−π/2, π/2].

    Args:
        mu: (..., n, n) central moments with n ≥ 3.

    Returns:
        (...) radians; 0 for a region without a major axis (a disc).
    """
    cov = covariance_from_moments(mu)
    theta = 0.5 * np.arctan2(2.0 * cov[..., 0, 1], cov[..., 0, 0] - cov[..., 1, 1])
    return np.where(theta <= -0.5 * np.pi, theta + np.pi, theta)


@dataclass(frozen=True)
class MomentEllipse:
    """The ellipse with a region's first and second moments.

    Attributes:
        centroid: (2,) ``(x̄, ȳ)`` px.
        theta_rad: major-axis angle (eq. 7), radians in (−π/2, π/2].
        semi_axes: (2,) major and minor semi-axes ``2 √λ``, px.
        end_points: (2, 2) ends of the major axis ``centroid ± a (cos θ, sin θ)``: row 0 along
            +(cos θ, sin θ), row 1 opposite (the paper's ep1, ep2).
        area: ``M00``, the region's area in px for a binary region.
    """

    centroid: np.ndarray
    theta_rad: float
    semi_axes: np.ndarray
    end_points: np.ndarray
    area: float

    @property
    def elongation(self) -> float:
        """Major over minor semi-axis (∞ for a line)."""
        return float(self.semi_axes[0] / self.semi_axes[1]) if self.semi_axes[1] > 0 else float("inf")


def moment_ellipse(region: Any) -> MomentEllipse:
    """The equivalent ellipse of one region (paper 004 §3.1–3.2: centroid, major axis, θ, its ends).

    Args:
        region: (H, W) boolean region or non-negative intensities.

    Raises:
        InputError: an empty region, or not a 2-D image.
    """
    img = _image(region, "region")
    if img.ndim != 2:
        raise InputError(f"region: expected shape (H, W), got {img.shape}")
    if np.any(img < 0):
        raise InputError(f"region: expected non-negative weights, got a minimum of {float(img.min()):g}")
    mu, centroid = central_moments(img, order=2)
    cov = covariance_from_moments(mu)
    half_trace = 0.5 * (cov[0, 0] + cov[1, 1])
    spread = np.sqrt(0.25 * (cov[0, 0] - cov[1, 1]) ** 2 + cov[0, 1] ** 2)
    lambdas = np.maximum([half_trace + spread, half_trace - spread], 0.0)
    semi = 2.0 * np.sqrt(lambdas)
    theta = float(orientation_from_moments(mu))
    direction = np.array([np.cos(theta), np.sin(theta)])
    ends = np.stack([centroid + semi[0] * direction, centroid - semi[0] * direction])
    return MomentEllipse(centroid=centroid, theta_rad=theta, semi_axes=semi, end_points=ends, area=float(mu[0, 0]))


def nearest_point_index(points: Any, target: Any) -> np.ndarray | int:
    """Index of the point nearest to each target: ``argmin_i ‖x_i − ep‖²`` (paper 004 eq. 8).

    Args:
        points: (N, 2) candidate points (the edge points x_bb), N ≥ 1.
        target: (2,) one target (the chosen end point ep), or (K, 2) several.

    Returns:
        an int for one target, else (K,) int64.
    """
    pts = np.asarray(points, dtype=np.float64)
    tgt = np.asarray(target, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise InputError(f"points: expected shape (N, 2) with N ≥ 1, got {pts.shape}")
    if tgt.shape[-1:] != (2,) or tgt.ndim > 2:
        raise InputError(f"target: expected shape (2,) or (K, 2), got {tgt.shape}")
    d2 = ((pts[None, :, :] - np.atleast_2d(tgt)[:, None, :]) ** 2).sum(-1)
    idx = np.argmin(d2, axis=1)
    return int(idx[0]) if tgt.ndim == 1 else idx
