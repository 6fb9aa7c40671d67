"""The depth-sensor model base class and its noise pipeline (:meth:`SensorModel.apply`).

Steps, in order: 1 lateral jitter, 2 depth-edge dropout (or flying pixels), 3 occlusion shadow of
the projector or second imager, 4 axial noise, 5 dropout (grazing angle, specular, dark albedo),
6 range cut-off and output quantisation. Each sensor class's docstring gives the sources of its
parameters; ``docs/methods/synthetic-data.md`` the rationale and the speed notes.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from posekit.datasets.sensors.images import (
    _jitter,
    _neighbour_edges,
    _ramp,
    _ramp_support,
    _unit_rays,
    _weighted_channels,
)
from posekit.errors import InputError
from posekit.types import CameraIntrinsics


def _as_generator(rng: int | np.random.Generator) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise InputError(f"rng: expected an int seed or a numpy.random.Generator, got {rng!r}")


def _check_depth(depth_m: Any) -> np.ndarray:
    """(H, W) float32 copy of a depth image in metres (NaN/inf → 0); negative depths raise."""
    d = np.asarray(depth_m)
    if d.ndim != 2 or d.dtype.kind not in "fiu":
        raise InputError(f"depth_m: expected an (H, W) float array, got shape {d.shape} dtype {d.dtype}")
    if d.dtype.kind == "f" and not np.isfinite(d).all():
        d = np.where(np.isfinite(d), d, 0.0)
    if d.size and d.min() < 0:
        raise InputError(f"depth_m: negative depth {float(d.min())} m; use 0 for missing")
    return np.array(d, dtype=np.float32)  # our own copy: the pipeline writes into it


def _check_intrinsics(intrinsics: CameraIntrinsics | None, shape: tuple[int, ...]) -> None:
    if intrinsics is not None:
        if not isinstance(intrinsics, CameraIntrinsics):
            raise InputError(f"intrinsics: expected CameraIntrinsics, got {intrinsics!r}")
        if shape != (intrinsics.height, intrinsics.width):
            raise InputError(
                f"depth_m: image is {shape[1]}×{shape[0]} but intrinsics say {intrinsics.width}×{intrinsics.height}"
            )


def _check_normals(normals_cam: Any, shape: tuple[int, ...]) -> np.ndarray:
    """(H, W, 3) float32 normals (non-finite → 0), any memory layout."""
    normals = np.asarray(normals_cam)
    if normals.shape != (*shape, 3):
        raise InputError(f"normals_cam: expected shape {(*shape, 3)}, got {normals.shape}")
    if normals.dtype != np.float32:
        normals = normals.astype(np.float32)
    if not np.isfinite(normals).all():
        normals = np.where(np.isfinite(normals), normals, np.float32(0.0))
    return normals


def _check_albedo(albedo: Any, shape: tuple[int, ...]) -> np.ndarray:
    """(H, W, 3) float32 albedo in 0..1 (uint8 / 255; non-finite → 0)."""
    alb = np.asarray(albedo)
    if alb.shape != (*shape, 3):
        raise InputError(f"albedo: expected shape {(*shape, 3)}, got {alb.shape}")
    alb = alb.astype(np.float32) / np.float32(255.0) if alb.dtype == np.uint8 else alb.astype(np.float32)
    if not np.isfinite(alb).all():
        alb = np.where(np.isfinite(alb), alb, np.float32(0.0))
    return np.clip(alb, 0.0, 1.0, out=alb)


def _check_specular(specular: Any, shape: tuple[int, ...]) -> np.ndarray:
    """(H, W) float32 specularity clipped to 0..1 (NaN → 0)."""
    spec = np.asarray(specular)
    if spec.shape != shape:
        raise InputError(f"specular: expected shape {shape}, got {spec.shape}")
    spec = np.clip(spec.astype(np.float32), 0.0, 1.0)
    if np.isnan(spec).any():
        spec[np.isnan(spec)] = 0.0
    return spec


class SensorModel(BaseModel):
    """Base of the depth-sensor noise models (pydantic; immutable, unknown fields rejected).

    Subclasses implement :meth:`sigma_z` and the axial noise. The shared parameters:

    Attributes:
        min_range_m, max_range_m: depths outside are returned as 0 (after the noise).
        grazing_start_deg, grazing_full_deg: dropout probability rises linearly from 0 at
            ``grazing_start_deg`` to 1 at ``grazing_full_deg``, where the angle is between the
            surface normal and the viewing ray. Defaults 70°/85°: Nguyen, Izadi & Lovell (2012)
            show the Kinect's axial noise growing sharply beyond ~70° and few valid returns near
            90°; the same geometry limits stereo and time of flight (a heuristic for those).
        specular_start, specular_full: dropout ramp on the ``specular`` input (0..1); a
            heuristic for saturated or mirror-like pixels that return no usable signal.
        lateral_sigma_px: σ of the lateral jitter, px (0 = none).
        edge_dropout_prob: probability of losing a pixel at a depth edge.
        edge_jump_ratio: a neighbour differing by more than this × z is across an edge.
        depth_unit_m: quantise the output to this step (for example 0.001 for a 16-bit mm
            stream); None = continuous. It adds ``step²/12`` to the variance, which
            :meth:`sigma_z` includes.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: ClassVar[str] = "base"

    min_range_m: float = Field(default=0.1, gt=0)
    max_range_m: float = Field(default=10.0, gt=0)
    grazing_start_deg: float = Field(default=70.0, ge=0, le=90)
    grazing_full_deg: float = Field(default=85.0, ge=0, le=90)
    specular_start: float = Field(default=0.5, ge=0, le=1)
    specular_full: float = Field(default=0.95, ge=0, le=1)
    lateral_sigma_px: float = Field(default=0.0, ge=0)
    edge_dropout_prob: float = Field(default=0.0, ge=0, le=1)
    edge_jump_ratio: float = Field(default=0.05, gt=0)
    depth_unit_m: float | None = Field(default=None, gt=0)

    @model_validator(mode="after")
    def _check_ranges(self) -> SensorModel:
        if self.max_range_m <= self.min_range_m:
            raise ValueError(f"max_range_m ({self.max_range_m}) must exceed min_range_m ({self.min_range_m})")
        if self.grazing_full_deg < self.grazing_start_deg:
            raise ValueError("grazing_full_deg must be ≥ grazing_start_deg")
        if self.specular_full < self.specular_start:
            raise ValueError("specular_full must be ≥ specular_start")
        return self

    # -- to implement -----------------------------------------------------------------------

    def _sigma_axial(self, z: np.ndarray) -> np.ndarray:
        """σ of the sensor's own axial noise (without output quantisation), metres."""
        raise NotImplementedError

    def _axial_noise(
        self, z: np.ndarray, rng: np.random.Generator, ir: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Noisy depth of the valid pixels and which of them stay valid.

        Args:
            z: (k,) float32 clean depths (all > 0).
            rng: generator.
            ir: (k,) float32 IR-reflectance proxy of the same pixels, or None.

        Returns:
            noisy (k,) float32, ok (k,) bool.
        """
        raise NotImplementedError

    # -- hooks with defaults ----------------------------------------------------------------

    def _shadow(self, z: np.ndarray, focal_px: float) -> np.ndarray | None:
        return None

    def _edge_effects(self, z: np.ndarray, edges: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Drop each edge pixel with ``edge_dropout_prob``: (H, W) float32 depth (0 = dropped), in place."""
        p = self.edge_dropout_prob
        if p <= 0:
            return z
        flat = z.reshape(-1)
        idx = np.flatnonzero(edges)
        if p < 1:
            idx = idx[rng.random(len(idx), dtype=np.float32) < p]
        flat[idx] = 0.0
        return z

    def _extra_dropout(self, ir: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """Sensor-specific dropout from the (H·W,) IR proxy: flat indices and probabilities (> 0)."""
        return None

    def _focal_px(self) -> float:
        return 600.0

    # -- public -----------------------------------------------------------------------------

    def sigma_z(self, z_m: Any) -> np.ndarray | float:
        """Axial (along-z) standard deviation of the returned depth at distance ``z_m``.

        For a fronto-parallel surface, without albedo effects, this is the standard deviation the
        output of :meth:`apply` has around the true depth. With disparity quantisation (structured
        light) it is the value averaged over the sub-step position of the true disparity
        (Sheppard's ``q²/12``); at one fixed depth the realised σ varies by about ±7 % around it
        for the Kinect parameters (σ_d ≈ 0.4 q).

        Args:
            z_m: distance(s) in metres (scalar or array).

        Returns:
            σ in metres, same shape as ``z_m`` (a float for a scalar).
        """
        z = np.asarray(z_m, dtype=np.float64)
        sigma = self._sigma_axial(z)
        if self.depth_unit_m is not None:
            sigma = np.sqrt(sigma**2 + self.depth_unit_m**2 / 12.0)
        return float(sigma) if np.ndim(sigma) == 0 else sigma

    def apply(
        self,
        depth_m: Any,
        normals_cam: Any,
        rng: int | np.random.Generator,
        *,
        albedo: Any = None,
        specular: Any = None,
        intrinsics: CameraIntrinsics | None = None,
    ) -> np.ndarray:
        """Simulate this sensor on a noise-free depth image.

        Args:
            depth_m: (H, W) float metres, 0 = nothing (NaN/inf are treated as 0).
            normals_cam: (H, W, 3) camera-frame normals (unit, any sign), 0 = unknown; or None to
                skip the grazing-angle dropout. Any memory layout (a channels-first buffer seen
                through a transposed view is read without a copy).
            rng: seed or Generator.
            albedo: (H, W, 3) float reflectance 0..1 (uint8 is divided by 255), or None.
            specular: (H, W) float 0..1 specularity, or None.
            intrinsics: the image's camera; gives exact per-pixel viewing rays (else the optical
                axis is used for the incidence angle) and the focal length for the shadow width
                (else the sensor's own).

        Returns:
            (H, W) float32 noisy depth in metres, 0 = no measurement; never negative or NaN.
        """
        z, normals, ir, spec = self._check_inputs(depth_m, normals_cam, albedo, specular, intrinsics)
        gen = _as_generator(rng)
        h, w = z.shape
        if z.size == 0:
            return np.zeros((h, w), dtype=np.float32)
        # 5a. dropout probability of each surface point: a property of the point, evaluated where
        # it is seen in the clean image and carried along by the jitter
        keep = self._keep_probability(z, normals, spec, ir, intrinsics)
        # 1. lateral jitter
        if self.lateral_sigma_px > 0:
            z, keep, ir = _jitter(gen, self.lateral_sigma_px, [z, keep, ir])
        assert z is not None
        # 2. depth-edge effects (z = 0 marks a missing pixel from here on)
        edges = _neighbour_edges(z, self.edge_jump_ratio)
        z = self._edge_effects(z, edges, gen)
        # 3. occlusion shadow
        focal = intrinsics.fx if intrinsics is not None else self._focal_px()
        shadow = self._shadow(z, focal)
        if shadow is not None:
            z[shadow] = 0.0
        # 4. axial noise, on the valid pixels only
        idx = np.flatnonzero(z > 0)
        noisy, ok = self._axial_noise(z.reshape(-1)[idx], gen, None if ir is None else ir.reshape(-1)[idx])
        # 5b. dropout, drawn only where its probability is above 0
        if keep is not None:
            kv = keep.reshape(-1)[idx]
            cand = np.flatnonzero(kv < 1.0)
            if len(cand):
                ok[cand] &= gen.random(len(cand), dtype=np.float32) < kv[cand]
        # 6. range and output quantisation
        with np.errstate(invalid="ignore"):
            ok &= np.isfinite(noisy)
            ok &= noisy >= np.float64(self.min_range_m)
            ok &= noisy <= np.float64(self.max_range_m)
        idx, noisy = idx[ok], noisy[ok]
        if self.depth_unit_m is not None:
            unit = np.float64(self.depth_unit_m)
            noisy = (np.rint(noisy / unit) * unit).astype(np.float32)
        out = np.zeros(h * w, dtype=np.float32)
        out[idx] = noisy
        return out.reshape(h, w)

    def _keep_probability(
        self,
        z: np.ndarray,
        normals: np.ndarray | None,
        spec: np.ndarray | None,
        ir: np.ndarray | None,
        intrinsics: CameraIntrinsics | None,
    ) -> np.ndarray | None:
        """(H, W) float32 probability that each pixel's surface point returns a measurement
        (grazing incidence × specular × sensor-specific dropout); None when it is 1 everywhere."""
        h, w = z.shape
        keep: np.ndarray | None = None
        parts: list[tuple[np.ndarray, np.ndarray]] = []
        if normals is not None:
            n0, n1, n2 = normals[..., 0], normals[..., 1], normals[..., 2]
            nn = n0 * n0
            nn += n1 * n1
            nn += n2 * n2
            if intrinsics is not None:
                r = _unit_rays(intrinsics)
                dot = n0 * r[0]
                dot += n1 * r[1]
                dot += n2 * r[2]
            else:
                dot = np.array(n2, dtype=np.float32)
            # the angle can exceed grazing_start_deg only where cos² ≤ cos²(start) · |n|²
            c0 = math.cos(math.radians(self.grazing_start_deg))
            steep = nn > np.float32(1e-18)
            steep &= z > 0
            dot2 = dot * dot
            steep &= dot2 <= nn * np.float32(c0 * c0 + 1e-7)
            idx = np.flatnonzero(steep)
            if len(idx):
                cos = np.abs(dot.reshape(-1)[idx]) / np.sqrt(nn.reshape(-1)[idx])
                angle = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))
                ramp = _ramp(angle, self.grazing_start_deg, self.grazing_full_deg)
                parts.append((idx, ramp))
        if spec is not None:
            parts.append(_ramp_support(spec.reshape(-1), self.specular_start, self.specular_full))
        extra = self._extra_dropout(None if ir is None else ir.reshape(-1))
        if extra is not None:
            parts.append(extra)
        for idx, prob in parts:
            if len(idx):
                if keep is None:
                    keep = np.ones(h * w, dtype=np.float32)
                keep[idx] *= 1.0 - prob
        return None if keep is None else keep.reshape(h, w)

    def _check_inputs(
        self,
        depth_m: Any,
        normals_cam: Any,
        albedo: Any,
        specular: Any,
        intrinsics: CameraIntrinsics | None,
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """Checked float32 copies: depth (H, W), normals (H, W, 3), IR proxy (H, W), specular (H, W)."""
        z = _check_depth(depth_m)
        shape = z.shape
        _check_intrinsics(intrinsics, shape)
        normals = None if normals_cam is None else _check_normals(normals_cam, shape)
        ir = None if albedo is None else self._ir_reflectance(_check_albedo(albedo, shape))
        spec = None if specular is None else _check_specular(specular, shape)
        return z, normals, ir, spec

    def _ir_reflectance(self, albedo: np.ndarray) -> np.ndarray:
        """(H, W) float32 near-infrared reflectance proxy from the visible albedo: luminance by default."""
        return _weighted_channels(albedo, (0.2126, 0.7152, 0.0722))
