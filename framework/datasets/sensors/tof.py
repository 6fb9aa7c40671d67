"""Time-of-flight depth sensor (RealSense L515): near-constant noise, dark-surface dropout, flying pixels."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from posekit.datasets.sensors.base import SensorModel
from posekit.datasets.sensors.images import _SQUARE, _ramp_support, _weighted_channels
from posekit.datasets.sensors.sampling import fast_standard_normal
from posekit.lazy import lazy_module

cv2 = lazy_module("cv2")


class TimeOfFlight(SensorModel):
    """Time of flight / scanning lidar: Intel RealSense L515.

    Noise is Gaussian in depth and nearly constant over the working range:
    ``σ_z(z) = sigma_base_m + sigma_slope · z``. Dark surfaces return too little laser light and
    drop out; pixels straddling a depth edge mix the two returns ("flying pixels").

    Sources:
        * Intel RealSense L515 datasheet, as quoted in paper 003: range 0.25–9 m; average depth
          error < 5 mm at 1 m and < 14 mm at 9 m (VGA, 95 % reflectivity); depth 1024×768, FOV
          ≈ 70° × 55°. We take a precision (1σ) of 2.5 mm at 1 m, growing by 1.5 mm per metre
          (1.4 mm at 0.25 m, 14.5 mm at 9 m: the datasheet's growth of the error with range);
          over paper 003's working distances (0.3–1.2 m) σ stays within 1.5–2.8 mm.
        * Dark surfaces: paper 003 (§ limitations) reports the L515 giving inaccurate or missing
          depth on red or black tableware, "which absorb the infrared laser". Visible albedo does
          not determine near-IR reflectance, so the proxy ``ir = albedo · ir_weights`` (default
          weights 0.1 R + 0.45 G + 0.45 B) is a heuristic chosen to reproduce that observation:
          black and red score low, white, grey, green and blue do not. Dropout rises from 0 at
          ``dark_dropout_start`` to 1 at ``dark_dropout_full``; the noise grows as
          ``sqrt(reference_reflectance / ir)`` (shot-noise-limited ranging, capped at 4×).
        * Mixed pixels at depth edges are a well-known time-of-flight artefact (for example
          Hansard et al., "Time-of-Flight Cameras: Principles, Methods and Applications",
          Springer 2012); ``flying_pixel_prob`` is a heuristic rate.

    Attributes:
        sigma_base_m, sigma_slope: σ_z = base + slope · z.
        ir_weights: RGB weights of the IR-reflectance proxy.
        dark_dropout_start, dark_dropout_full: proxy values where dropout begins / is total.
        reference_reflectance: the datasheet condition (0.95) at which σ_z holds.
        flying_pixel_prob: probability that an edge pixel becomes a mixed return.
    """

    kind: ClassVar[str] = "time_of_flight"

    sigma_base_m: float = Field(default=1.0e-3, ge=0)
    sigma_slope: float = Field(default=1.5e-3, ge=0)
    ir_weights: tuple[float, float, float] = (0.1, 0.45, 0.45)
    dark_dropout_start: float = Field(default=0.25, ge=0, le=1)
    dark_dropout_full: float = Field(default=0.12, ge=0, le=1)
    reference_reflectance: float = Field(default=0.95, gt=0, le=1)
    flying_pixel_prob: float = Field(default=0.3, ge=0, le=1)
    min_range_m: float = Field(default=0.25, gt=0)
    max_range_m: float = Field(default=9.0, gt=0)

    def _sigma_axial(self, z: np.ndarray) -> np.ndarray:
        return self.sigma_base_m + self.sigma_slope * z

    def _ir_reflectance(self, albedo: np.ndarray) -> np.ndarray:
        return _weighted_channels(albedo, self.ir_weights)

    def _axial_noise(
        self, z: np.ndarray, rng: np.random.Generator, ir: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        sigma = np.float32(self.sigma_base_m) + np.float32(self.sigma_slope) * z
        if ir is not None:
            gain = np.float32(self.reference_reflectance) / np.maximum(ir, np.float32(1e-6))
            sigma *= np.minimum(np.sqrt(gain), np.float32(4.0))
        noisy = fast_standard_normal(rng, len(z))
        noisy *= sigma
        noisy += z
        ok = noisy > 0
        return noisy, ok

    def _extra_dropout(self, ir: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        if ir is None:
            return None
        return _ramp_support(ir, self.dark_dropout_start, self.dark_dropout_full)

    def _edge_effects(self, z: np.ndarray, edges: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        z = super()._edge_effects(z, edges, rng)
        if self.flying_pixel_prob <= 0:
            return z
        # mixed return between the nearest and farthest valid depth of the 3×3 neighbourhood
        # (missing pixels are 0: +inf for the minimum, and never above a valid pixel for the maximum)
        flat = z.reshape(-1)
        cand = np.flatnonzero(edges.reshape(-1) & (flat > 0))
        if self.flying_pixel_prob < 1:
            cand = cand[rng.random(len(cand), dtype=np.float32) < self.flying_pixel_prob]
        if not len(cand):
            return z
        lo = cv2.erode(np.where(z > 0, z, np.float32(np.inf)), _SQUARE, borderType=cv2.BORDER_REPLICATE)
        hi = cv2.dilate(z, _SQUARE, borderType=cv2.BORDER_REPLICATE)
        lo_c, hi_c = lo.reshape(-1)[cand], hi.reshape(-1)[cand]
        mix = np.isfinite(lo_c) & (hi_c > lo_c)
        alpha = rng.random(len(cand), dtype=np.float32)
        flat[cand[mix]] = lo_c[mix] + alpha[mix] * (hi_c[mix] - lo_c[mix])
        return z
