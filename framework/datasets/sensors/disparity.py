"""Triangulating depth sensors: structured light (PrimeSense PS1080) and active stereo (RealSense D400)."""

from __future__ import annotations

import math
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from posekit.datasets.sensors.base import SensorModel
from posekit.datasets.sensors.images import occlusion_shadow
from posekit.datasets.sensors.sampling import fast_standard_normal


class _DisparitySensor(SensorModel):
    """Triangulating sensors: depth from the disparity ``d = f b / z`` between two views."""

    focal_px: float = Field(default=580.0, gt=0)
    baseline_m: float = Field(default=0.075, gt=0)
    disparity_step_px: float = Field(default=0.0, ge=0)
    shadow: bool = True
    second_view_side: Literal["right", "left"] = "right"

    def _focal_px(self) -> float:
        return self.focal_px

    def _shadow(self, z: np.ndarray, focal_px: float) -> np.ndarray | None:
        if not self.shadow:
            return None
        return occlusion_shadow(z, focal_px, self.baseline_m, self.second_view_side)

    def _sigma_disparity_px(self, z: np.ndarray) -> np.ndarray | float:
        """Random (pre-quantisation) disparity σ in px that gives the model's axial σ (a float
        when it does not depend on z)."""
        raise NotImplementedError

    def _sigma_axial(self, z: np.ndarray) -> np.ndarray:
        fb = self.focal_px * self.baseline_m
        sd = self._sigma_disparity_px(z)
        return np.sqrt(sd**2 + self.disparity_step_px**2 / 12.0) * z**2 / fb

    def _axial_noise(
        self, z: np.ndarray, rng: np.random.Generator, ir: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        fb = np.float32(self.focal_px * self.baseline_m)
        sd = self._sigma_disparity_px(z)
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            disp = fb / z
            noise = fast_standard_normal(rng, len(z))
            noise *= np.float32(sd) if isinstance(sd, float) else sd.astype(np.float32)
            disp += noise
            q = self.disparity_step_px
            if q > 0:
                disp *= np.float32(1.0 / q)
                np.rint(disp, out=disp)
                disp *= np.float32(q)
            ok = disp > np.float32(max(q, 1e-6))
            noisy = np.zeros(len(z), dtype=np.float32)
            np.divide(fb, disp, out=noisy, where=ok)
        return noisy, ok


class StructuredLight(_DisparitySensor):
    """Projected-pattern triangulation: PrimeSense PS1080 (Kinect v1, Carmine 1.08/1.09).

    Axial noise is added in disparity space, then the disparity is quantised, then converted to
    depth, so the output shows the characteristic depth steps ``Δz = z² q / (f b)``.

    Sources:
        * Khoshelham & Elberink (2012), "Accuracy and resolution of Kinect depth data for indoor
          mapping applications", Sensors 12(2): the random depth error grows with the square
          of the distance, σ_z ≈ 1.425e-3 · z² (z in m; ≈ 1.4 mm at 1 m, ≈ 3.6 cm at 5 m, "up to
          about 4 cm at the maximum range"); the depth resolution follows from the disparity
          quantisation of 1/8 px, with IR focal length ≈ 580 px and baseline ≈ 7.5 cm (the
          point spacing in depth reaches ≈ 7 cm at 5 m: 25 · 0.125 / (580 · 0.075) = 7.2 cm).
          ``axial_model="khoshelham"`` uses ``σ_z = axial_sigma_coeff · z²`` as the *total*
          axial σ (quantisation included): the random part of the disparity noise is
          ``sqrt((coeff · f b)² − q² / 12)`` px.
        * Nguyen, Izadi & Lovell (2012), "Modeling Kinect sensor noise for improved 3D
          reconstruction and tracking", 3DIMPVT: axial σ_z(z) = 0.0012 + 0.0019 (z − 0.4)² m for
          angles below ~60° (``axial_model="nguyen"``), and lateral noise σ_L ≈ 0.8 px, used for
          ``lateral_sigma_px``.
        * Holes: the projector sits on one side of the IR camera, so surfaces behind a
          foreground object's edge are in its shadow; :func:`occlusion_shadow` computes that band
          exactly (width ``f b (1/z_back − 1/z_front)`` px). The Kinect's emitter is at the
          camera's right (+x), putting the shadow to the left of objects. Losing part of the
          remaining edge pixels (``edge_dropout_prob``) is a heuristic for the correlation window
          straddling the edge.

    Attributes:
        axial_model: "khoshelham" (σ ∝ z²) or "nguyen" (offset + quadratic).
        axial_sigma_coeff: k in σ_z = k z² (Khoshelham & Elberink: 1.425e-3 m⁻¹).
        focal_px, baseline_m: the IR camera's focal length and the projector baseline.
        disparity_step_px: disparity quantisation q (1/8 px for the PS1080).
    """

    kind: ClassVar[str] = "structured_light"

    axial_model: Literal["khoshelham", "nguyen"] = "khoshelham"
    axial_sigma_coeff: float = Field(default=1.425e-3, gt=0)
    disparity_step_px: float = Field(default=0.125, ge=0)
    lateral_sigma_px: float = Field(default=0.8, ge=0)
    edge_dropout_prob: float = Field(default=0.3, ge=0, le=1)
    min_range_m: float = Field(default=0.5, gt=0)
    max_range_m: float = Field(default=5.0, gt=0)

    def _target_sigma(self, z: np.ndarray) -> np.ndarray:
        if self.axial_model == "nguyen":
            return 0.0012 + 0.0019 * (z - 0.4) ** 2
        return self.axial_sigma_coeff * z**2

    def _sigma_disparity_px(self, z: np.ndarray) -> np.ndarray | float:
        fb = self.focal_px * self.baseline_m
        if self.axial_model == "khoshelham":  # σ_z ∝ z² is a constant disparity σ
            total = self.axial_sigma_coeff * fb
            return math.sqrt(max(total**2 - self.disparity_step_px**2 / 12.0, 0.0))
        total = self._target_sigma(z) * fb / np.maximum(z, 1e-9) ** 2
        return np.sqrt(np.maximum(total**2 - self.disparity_step_px**2 / 12.0, 0.0))


class ActiveStereo(_DisparitySensor):
    """Active infrared stereo: Intel RealSense D400 (D435).

    Sources:
        * Intel's white papers on tuning the D400 series (Grunnet-Jepsen, Sweetser et al.) give
          the depth RMS error ``RMS = z² · subpixel / (f · b)`` with f in px at the operating
          resolution (``f = 0.5 · X_res / tan(HFOV / 2)``), b the baseline and the subpixel
          matching error ≈ 0.08 px for a well-textured target. The D435 baseline is 50 mm and
          its depth HFOV ≈ 90° (87° ± 3° in the datasheet), so f ≈ 640 px at 1280×720 and
          σ_z(1 m) ≈ 2.5 mm. The noise is added to the disparity (σ = ``subpixel_px``), which
          gives that RMS to first order.
        * Minimum range: the D4 ASIC searches 126 disparities, so ``min-Z ≈ f b / 126``; the
          datasheet lists ≈ 0.28 m at 1280×720 (presets use its values). Maximum range ≈ 10 m
          (datasheet; the useful range in paper 002 is 0.3–3 m).
        * Holes: the depth map is in the left imager's frame; surfaces the right imager (at +x,
          50 mm) cannot see form the "invalid depth band" left of foreground objects that
          Intel's documentation describes — computed by :func:`occlusion_shadow`.

    Attributes:
        subpixel_px: RMS subpixel disparity error (0.08 px typical, 0.05–0.1 by scene texture).
        focal_px: focal length of the depth stream at its resolution.
        baseline_m: 0.050 for the D435.
    """

    kind: ClassVar[str] = "active_stereo"

    subpixel_px: float = Field(default=0.08, gt=0)
    focal_px: float = Field(default=640.0, gt=0)
    baseline_m: float = Field(default=0.050, gt=0)
    min_range_m: float = Field(default=0.28, gt=0)
    max_range_m: float = Field(default=10.0, gt=0)

    def _sigma_disparity_px(self, z: np.ndarray) -> np.ndarray | float:
        return float(self.subpixel_px)
