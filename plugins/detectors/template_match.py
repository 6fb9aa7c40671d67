"""Threshold, particle filter, equalisation and pattern matching: paper 002 §4.1 (NI Vision rebuilt with OpenCV).

1. **16-bit threshold** (§4.1.1): the depth as Z16 (uint16 mm), kept from the sensor's range to
   the support (the line's plane fitted to the depth, else the extrinsics' base z = 0, else
   ``support_distance_m``) less ``min_height_mm``, or a fixed band.
2. **Particle filter** (§4.1.2): components kept by width, height and area limits (the model's top
   face at the particle's depth, or fixed) on a reduced image, then each re-thresholded at full
   resolution, split at steep depth edges, its dropouts filled, kept to its top plane's slab.
3. **Equalisation** (§4.1.3) of the 8-bit particle image.
4. **Pattern matching** (§4.1.4): rotated, foreshortened templates (a reference image or a top view
   rendered from the mesh) matched near the particle's moments angle and its flip, coarse to fine.

A Detection per matched particle carries ``angle_rad`` = r_z (see :mod:`posekit.geometry.keypoints`)
and ``extra["center_px"]``, the image of the object's centre. Rationale: docs/methods/002.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from posekit.errors import ConfigError, InputError
from posekit.features.z16 import (
    depth_to_u16_mm,
    fill_missing,
    plate_slab,
    steep_pixels,
    support_depth_mm,
    threshold_u16,
)
from posekit.geometry.keypoints import CAM_FROM_LOOKING_DOWN
from posekit.geometry.planes import fit_planes_ransac, planar_frame
from posekit.lazy import lazy_module
from posekit.modelcache import model_key
from posekit.stages import Detector, Models, StageParams
from posekit.types import CameraIntrinsics, Detection, Frame, ObjectModel

cv2 = lazy_module("cv2")

__all__ = ["Template", "TemplateMatchDetector", "filter_particles", "image_moments", "render_top_view", "warp_template"]


_KERNEL3 = np.ones((3, 3), np.uint8)
_MIN_WORK_PX = 4  # smallest side of the reduced working image
_SUPPORT_GRID_PX = 16  # spacing of the depth samples the line's plane is fitted to (3 600 at 1280×720)
_SUPPORT_ON_BASE = 0.1  # share of those samples on the base z = 0 that makes it the line (as a fitted plane)


def filter_particles(
    stats: np.ndarray,
    width_px: tuple[float, float] | None = None,
    height_px: tuple[float, float] | None = None,
    area_px: tuple[float, float] | None = None,
) -> np.ndarray:
    """(n,) bool: the components whose box width, height and area lie in the (min, max) limits (None: any).

    Args:
        stats: (n, 5) ``cv2.connectedComponentsWithStats`` stats; row 0, the background, is never kept.
    """
    ok = np.ones(len(stats), dtype=bool)
    for column, limits in ((cv2.CC_STAT_WIDTH, width_px), (cv2.CC_STAT_HEIGHT, height_px), (cv2.CC_STAT_AREA, area_px)):
        if limits is not None:
            ok &= (stats[:, column] >= limits[0]) & (stats[:, column] <= limits[1])
    ok[0] = False
    return ok


@dataclass(frozen=True)
class Template:
    """A grey template and where the object's centre falls in it.

    Attributes:
        image: (h, w) uint8.
        center: (2,) sub-pixel (u, v) of the object's centre in ``image``.
    """

    image: np.ndarray
    center: np.ndarray


def warp_template(
    base: Template, angle_rad: float, *, sx: float = 1.0, sy: float = 1.0, axis_rad: float = 0.0, sigma: float = 0.0
) -> Template:
    """``base`` squeezed by (``sx``, ``sy``) along its axes at ``axis_rad`` and at ``axis_rad + 90°`` (the
    foreshortening of a tilted plate), then rotated about its centre by ``angle_rad`` (``atan2(dv, du)``
    convention: a template whose +x axis points right then points at ``angle_rad``), then blurred (σ px).

    The canvas is cropped to the warped shape plus a border that holds the blur.
    """
    h, w = base.image.shape
    c, s = math.cos(axis_rad), math.sin(axis_rad)
    axes = np.array([[c, -s], [s, c]])
    ct, st = math.cos(angle_rad), math.sin(angle_rad)
    A = np.array([[ct, -st], [st, ct]]) @ axes @ np.diag([sx, sy]) @ axes.T
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]]) - base.center
    moved = corners @ A.T
    border = (math.ceil(3.0 * sigma) if sigma > 0 else 0) + 1
    lo = np.floor(moved.min(axis=0)) - border
    hi = np.ceil(moved.max(axis=0)) + border
    M = np.hstack([A, (-lo)[:, None] - A @ base.center[:, None]])  # x' = A (x - centre) - lo
    size = (int(hi[0] - lo[0]) + 1, int(hi[1] - lo[1]) + 1)
    image = cv2.warpAffine(base.image, M, size, flags=cv2.INTER_LINEAR, borderValue=0)
    center = -lo
    ys, xs = np.nonzero(image)
    if len(xs):
        x0, y0 = max(0, xs.min() - border), max(0, ys.min() - border)
        x1, y1 = min(image.shape[1], xs.max() + 1 + border), min(image.shape[0], ys.max() + 1 + border)
        image = np.ascontiguousarray(image[y0:y1, x0:x1])
        center = center - [x0, y0]
    if sigma > 0:
        image = cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
    return Template(image, np.asarray(center, dtype=np.float64))


def render_top_view(model: ObjectModel, fx: float, fy: float, distance_m: float, supersample: int = 4) -> Template:
    """Silhouette template of ``model`` seen from above: top face at ``distance_m``, in-plane X to the
    right, the model's centre at the template's principal point (anti-aliased by supersampling).

    Args:
        fx, fy: the frame's focal lengths, px.
        supersample: render at this many times the resolution, then area-average.
    """
    from posekit.geometry.render import render_depth

    geo = planar_frame(model)
    R = CAM_FROM_LOOKING_DOWN @ geo.canon_from_obj
    cam_from_obj = np.eye(4)
    cam_from_obj[:3, :3] = R
    cam_from_obj[:3, 3] = np.array([0.0, 0.0, distance_m + geo.half_thickness_m]) - R @ geo.center_obj
    s = int(supersample)
    radius = 0.5 * model.diameter * 1.05
    half_w = math.ceil(fx * radius / max(distance_m - radius, 1e-3)) + 2
    half_h = math.ceil(fy * radius / max(distance_m - radius, 1e-3)) + 2
    w, h = (2 * half_w + 1) * s, (2 * half_h + 1) * s
    intr = CameraIntrinsics(fx=fx * s, fy=fy * s, cx=(w - 1) / 2, cy=(h - 1) / 2, width=w, height=h)
    depth = render_depth(model, cam_from_obj, intr)
    sil = (depth > 0).astype(np.float32)
    small = cv2.resize(sil, (w // s, h // s), interpolation=cv2.INTER_AREA)
    return Template(np.clip(np.rint(small * 255.0), 0, 255).astype(np.uint8), np.array([half_w, half_h], float))


def _load_reference(path: str) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise InputError(f"references: cannot read the reference image {path!r}")
    _, binary = cv2.threshold(image, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return binary


def _scaled(base: Template, factor: float) -> Template:
    """``base`` resized by ``factor`` (area-averaged), with the centre mapped by the actual size ratio."""
    h, w = base.image.shape
    nw, nh = max(1, round(w * factor)), max(1, round(h * factor))
    image = cv2.resize(base.image, (nw, nh), interpolation=cv2.INTER_AREA if factor < 1 else cv2.INTER_LINEAR)
    ratio = np.array([nw / w, nh / h])
    return Template(image, (base.center + 0.5) * ratio - 0.5)


def image_moments(image: np.ndarray, *, binary: bool = True) -> tuple[np.ndarray, float, float, float]:
    """Centroid (2,), major-axis angle (rad, ``atan2(dv, du)``, in (−π/2, π/2]) and the second moments
    λ₁ ≥ λ₂ (px²) along and across it, of a mask or grey image."""
    m = cv2.moments(image, binaryImage=binary)
    if m["m00"] <= 0:
        return np.zeros(2), 0.0, 0.0, 0.0
    mu20, mu02, mu11 = m["mu20"] / m["m00"], m["mu02"] / m["m00"], m["mu11"] / m["m00"]
    angle = 0.5 * math.atan2(2.0 * mu11, mu20 - mu02)
    common = math.sqrt(max(0.0, 0.25 * (mu20 - mu02) ** 2 + mu11**2))
    l1, l2 = 0.5 * (mu20 + mu02) + common, 0.5 * (mu20 + mu02) - common
    return np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]]), angle, l1, max(l2, 0.0)


def _parabola_peak(left: float, mid: float, right: float) -> float:
    """Offset in (−0.5, 0.5) of the vertex of the parabola through (−1, left), (0, mid), (1, right)."""
    denom = left - 2.0 * mid + right
    if denom >= 0:
        return 0.0
    return min(0.5, max(-0.5, 0.5 * (left - right) / denom))


def _match(image: np.ndarray, tmpl: Template, guess: np.ndarray, radius: int) -> tuple[float, np.ndarray]:
    """Best ``TM_CCOEFF_NORMED`` score of ``tmpl`` with its centre within ``radius`` px of ``guess``
    in ``image`` (zero outside), and the sub-pixel centre there."""
    th, tw = tmpl.image.shape
    ox, oy = round(guess[0] - tmpl.center[0]), round(guess[1] - tmpl.center[1])
    x0, y0 = ox - radius, oy - radius
    x1, y1 = ox + radius + tw, oy + radius + th
    h, w = image.shape
    crop = image[max(0, y0) : min(h, y1), max(0, x0) : min(w, x1)]
    pad = (max(0, -y0), max(0, y1 - h), max(0, -x0), max(0, x1 - w))
    if any(pad):
        crop = cv2.copyMakeBorder(crop, *pad, cv2.BORDER_CONSTANT, value=0)
    result = cv2.matchTemplate(crop, tmpl.image, cv2.TM_CCOEFF_NORMED)
    cv2.patchNaNs(result, -1.0)  # a flat crop has no defined correlation
    _, best, _, (bx, by) = cv2.minMaxLoc(result)
    dx = _parabola_peak(result[by, bx - 1], best, result[by, bx + 1]) if 0 < bx < result.shape[1] - 1 else 0.0
    dy = _parabola_peak(result[by - 1, bx], best, result[by + 1, bx]) if 0 < by < result.shape[0] - 1 else 0.0
    center = np.array([x0 + bx + dx + tmpl.center[0], y0 + by + dy + tmpl.center[1]])
    return float(best), center


def _loose(limits: tuple[float, float] | None, scale: float) -> tuple[float, float] | None:
    """(min, max) limits scaled to a reduced image and widened by 2× each way (None stays None)."""
    return None if limits is None else (0.5 * limits[0] * scale, 2.0 * limits[1] * scale)


def _wrap(angle: float) -> float:
    return float((angle + math.pi) % (2.0 * math.pi) - math.pi)


class TemplateMatchDetector(Detector):
    """16-bit depth threshold → particle filter → equalisation → coarse-to-fine rotated template matching."""

    class Params(StageParams):
        depth_band_mm: tuple[float, float] | None = Field(
            None,
            description="fixed (low, high) Z16 depth threshold, mm (the NI threshold, §4.1.1); None: from the support",
        )
        min_depth_mm: float = Field(280.0, ge=0, description="lowest depth kept, mm: the D435's minimum range")
        min_height_mm: float = Field(
            4.0, ge=0, description="kept pixels are this much nearer than the support, mm: half the 8 mm plate (§6)"
        )
        support: Literal["auto", "depth", "extrinsics"] = Field(
            "auto",
            description="line plane: base z = 0 if 10 % of the depth is on it, else fitted (auto); fitted; base z = 0",
        )
        support_inlier_m: float = Field(0.005, gt=0, description="RANSAC inlier distance of the line's plane, m")
        support_distance_m: float = Field(
            0.75, gt=0, description="camera-to-line distance without a plane from depth or extrinsics, m (paper §3)"
        )
        work_downscale: int = Field(4, ge=1, le=16, description="reduction of the image for threshold and particles")
        area_range: tuple[float, float] = Field(
            (0.4, 1.8), description="particle area limits, × the model's top-face area seen at the particle's depth"
        )
        side_range: tuple[float, float] = Field(
            (0.4, 1.25),
            description="particle box limits: short side ≥ lo × top-face width, long side ≤ hi × its diagonal",
        )
        width_px: tuple[float, float] | None = Field(None, description="fixed particle width limits, px (§4.1.2)")
        height_px: tuple[float, float] | None = Field(None, description="fixed particle height limits, px (§4.1.2)")
        area_px: tuple[float, float] | None = Field(None, description="fixed particle area limits, px² (§4.1.2)")
        references: dict[int, str] = Field(
            default_factory=dict, description="obj_id → reference image path (overrides the model's reference_images)"
        )
        reference_distance_m: float = Field(
            0.742, gt=0, description="distance of a reference image's top face, m: the plate on the line 750 mm away"
        )
        render_distance_m: float = Field(
            0.742, gt=0, description="base distance of rendered references, m; scale levels are relative to it"
        )
        supersample: int = Field(4, ge=1, le=8, description="supersampling factor of rendered references")
        scale_step: float = Field(0.015, gt=0, le=0.2, description="relative step of the distance (scale) levels")
        coarse_downscale: int = Field(4, ge=1, le=16, description="image reduction of the coarse matching stage")
        coarse_step_deg: float = Field(3.0, gt=0, le=30, description="angle step of the coarse templates, degrees")
        coarse_window_deg: float = Field(
            0.0, ge=0, le=90, description="coarse search ± around the moments angle, degrees (0: it and its flip only)"
        )
        fine_downscale: int = Field(2, ge=1, le=8, description="image reduction of the fine stage (1: full resolution)")
        fine_step_deg: float = Field(1.0, gt=0, le=10, description="angle step of the fine templates, degrees")
        blur_sigma_px: float = Field(
            1.0,
            ge=0,
            description="Gaussian blur of image and templates at each level, px: a smooth peak to interpolate",
        )
        squeeze_step: float = Field(
            0.03, gt=0, le=0.5, description="step of the per-axis foreshortening of the templates (tilted plates)"
        )
        max_squeeze: float = Field(0.6, ge=0, lt=1, description="largest foreshortening tried (1 − cos 53°)")
        max_slope_deg: float = Field(
            65.0,
            gt=0,
            lt=90,
            description="depth slopes steeper than this split particles, degrees (plates stay below, §6.3)",
        )
        slab_filter: bool = Field(
            True, description="keep particle pixels in the slab of its fitted top plane (drops supports, neighbours)"
        )
        slab_min_tolerance_mm: float = Field(1.0, ge=0, description="smallest depth tolerance of the slab test, mm")
        min_elongation: float = Field(
            1.3, ge=1, description="particles less elongated than this get a full-circle coarse sweep"
        )
        min_score: float = Field(0.5, ge=-1, le=1, description="lowest match score kept (NI's minimum score, §4.1.4)")
        max_detections: int = Field(32, ge=1, le=10_000, description="at most this many particles are matched")

    requires = frozenset({"depth", "mesh"})

    def __init__(self, params: Any = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._bases: dict[tuple[Any, ...], Template] = {}
        self._rotated: dict[tuple[Any, ...], Template] = {}
        self._moments: dict[tuple[Any, ...], tuple[float, float, float]] = {}
        self._support_cache: dict[tuple[Any, ...], np.ndarray] = {}
        p = self.params
        node = type(self).__name__
        for name in ("area_range", "side_range", "depth_band_mm", "width_px", "height_px", "area_px"):
            value = getattr(p, name)
            if value is not None and not value[0] <= value[1]:
                raise ConfigError(f"expected (min, max) with min ≤ max, got {value}", node=node, field=f"params.{name}")
        for obj_id, path in p.references.items():
            if not Path(path).is_file():
                raise ConfigError(f"no such reference image: {path!r}", node=node, field=f"params.references.{obj_id}")

    @staticmethod
    def contract_scene() -> Any:
        """The brake plate sloped on a line 0.75 m under the camera, with extrinsics."""
        from posekit.testing.scenes import plate_contract_scene

        return plate_contract_scene()

    # -- templates ----------------------------------------------------------------------------

    def _full(self, model: ObjectModel, intr: CameraIntrinsics, scale_idx: int) -> Template:
        """The unrotated full-resolution template of ``model`` at distance level ``scale_idx``."""
        p = self.params
        ratio = (1.0 + p.scale_step) ** scale_idx  # apparent size relative to the base distance
        path = p.references.get(model.obj_id)
        refs = model.annotations.get("reference_images") or []
        if path is None and refs:
            path = refs[0]
        key = ("full", model_key(model), model.obj_id, intr.fx, intr.fy, scale_idx, path)
        cached = self._bases.get(key)
        if cached is not None:
            return cached
        if path is not None:
            ref_key = ("reference", path)
            ref = self._bases.get(ref_key)
            if ref is None:
                image = _load_reference(path)
                h, w = image.shape
                ref = Template(image, np.array([(w - 1) / 2, (h - 1) / 2]))
                self._bases[ref_key] = ref
            full = _scaled(ref, ratio * p.reference_distance_m / p.render_distance_m)
        else:
            full = render_top_view(model, intr.fx, intr.fy, p.render_distance_m / ratio, p.supersample)
        self._bases[key] = full
        centroid, axis, l1, l2 = image_moments(full.image, binary=False)
        self._moments[(model_key(model), model.obj_id, intr.fx, intr.fy, scale_idx)] = (
            centroid - full.center,
            axis,
            l1,
            l2,
        )
        return full

    def _full_moments(
        self, model: ObjectModel, intr: CameraIntrinsics, scale_idx: int
    ) -> tuple[np.ndarray, float, float, float]:
        """Centroid offset from the centre (2,), major-axis image angle, λ₁, λ₂ (px²) of the full template."""
        self._full(model, intr, scale_idx)
        return self._moments[(model_key(model), model.obj_id, intr.fx, intr.fy, scale_idx)]

    def _base(self, model: ObjectModel, intr: CameraIntrinsics, level: int, scale_idx: int) -> Template:
        """The unrotated template at resolution ``level`` (area-averaged from the full one)."""
        key = ("level", model_key(model), model.obj_id, intr.fx, intr.fy, level, scale_idx)
        cached = self._bases.get(key)
        if cached is None:
            full = self._full(model, intr, scale_idx)
            cached = full if level == 1 else _scaled(full, 1.0 / level)
            self._bases[key] = cached
        return cached

    def _template(
        self,
        model: ObjectModel,
        intr: CameraIntrinsics,
        level: int,
        scale_idx: int,
        squeeze: tuple[int, int],
        step_deg: float,
        k: int,
    ) -> Template:
        """The template at resolution ``level``, distance level ``scale_idx``, foreshortening level
        ``squeeze`` and angle ``k · step_deg`` (cached)."""
        p = self.params
        key = (model_key(model), model.obj_id, intr.fx, intr.fy, level, scale_idx, squeeze, step_deg, k)
        cached = self._rotated.get(key)
        if cached is None:
            if len(self._rotated) > 50_000:
                self._rotated.clear()
            base = self._base(model, intr, level, scale_idx)
            _, axis, _, _ = self._full_moments(model, intr, scale_idx)
            sx, sy = 1.0 - p.squeeze_step * squeeze[0], 1.0 - p.squeeze_step * squeeze[1]
            cached = warp_template(base, math.radians(k * step_deg), sx=sx, sy=sy, axis_rad=axis, sigma=p.blur_sigma_px)
            self._rotated[key] = cached
        return cached

    # -- thresholds ---------------------------------------------------------------------------

    def _support_plane(self, frame: Frame, small: np.ndarray, f: int) -> np.ndarray | None:
        """The line's plane (4,) ``n · x + d = 0`` in the camera frame, or None (``support_distance_m``).

        The extrinsics' base z = 0 with ``support: extrinsics``, or with ``auto`` when it holds
        ``_SUPPORT_ON_BASE`` of the depth samples (the line is the base plane: paper 002 §3); else,
        of the planes RANSAC finds holding ≥ 10 % of the samples (a grid of ``_SUPPORT_GRID_PX`` px),
        the nearest to the camera: the line, not the floor seen around it.
        """
        p = self.params
        base = None
        if frame.base_from_cam is not None:
            base = np.concatenate([frame.base_from_cam[2, :3], frame.base_from_cam[2, 3:]])  # base z, camera frame
            if p.support == "extrinsics":
                return base
        intr = frame.intrinsics
        step = max(1, round(_SUPPORT_GRID_PX / f))  # a plane needs a few thousand points, not all
        z = small[::step, ::step].astype(np.float64)
        rows = np.arange(0, small.shape[0], step) * f + f // 2
        cols = np.arange(0, small.shape[1], step) * f + f // 2
        rr, cc = np.nonzero(z > 0)
        if len(rr) < 50:
            return base
        zz = z[rr, cc]
        pts = np.stack([(cols[cc] - intr.cx) / intr.fx * zz, (rows[rr] - intr.cy) / intr.fy * zz, zz], axis=1)
        on_base = None if base is None else np.mean(np.abs(pts @ base[:3] + base[3]) < p.support_inlier_m)
        if p.support == "auto" and on_base is not None and on_base >= _SUPPORT_ON_BASE:
            return base
        planes = fit_planes_ransac(pts, self.rng(frame, 7), max_planes=3, distance_m=p.support_inlier_m,
                                   min_fraction=0.1, iterations=100, score_points=600)  # fmt: skip
        return min(planes, key=lambda plane: plane[3]) if planes else base

    def _support_mm(
        self, plane: np.ndarray | None, intr: CameraIntrinsics, rows: np.ndarray, cols: np.ndarray
    ) -> np.ndarray:
        """uint16 support depth (mm) along the rays of pixel centres ``rows`` × ``cols`` (full-res px)."""
        if plane is None:
            value = depth_to_u16_mm(np.array([self.params.support_distance_m]))[0]
            return np.full((len(rows), len(cols)), value, dtype=np.uint16)
        return support_depth_mm(plane, intr, rows, cols)

    def _work_support(
        self, plane: np.ndarray | None, intr: CameraIntrinsics, f: int, shape: tuple[int, int]
    ) -> np.ndarray:
        """:meth:`_support_mm` of the working image's pixels (cached: a fixed camera's plane repeats)."""
        key = (None if plane is None else plane.tobytes(), intr.fx, intr.fy, intr.cx, intr.cy, f, shape)
        cached = self._support_cache.get(key)
        if cached is None:
            if len(self._support_cache) > 16:
                self._support_cache.clear()
            rows, cols = np.arange(shape[0]) * f + f // 2.0, np.arange(shape[1]) * f + f // 2.0
            cached = self._support_cache[key] = self._support_mm(plane, intr, rows, cols)
        return cached

    def _threshold(self, plane: np.ndarray | None, intr: CameraIntrinsics, depth_m: np.ndarray, rows: np.ndarray,
                   cols: np.ndarray) -> np.ndarray:  # fmt: skip
        p = self.params
        d16 = depth_to_u16_mm(depth_m)
        if p.depth_band_mm is not None:
            return threshold_u16(d16, round(p.depth_band_mm[0]), round(p.depth_band_mm[1]))
        support = self._support_mm(plane, intr, rows, cols)
        return threshold_u16(d16, round(p.min_depth_mm), cv2.subtract(support, round(p.min_height_mm)))

    # -- detection ----------------------------------------------------------------------------

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        p = self.params
        depth = frame.depth
        assert depth is not None
        if not models:
            return []
        intr = frame.intrinsics
        f = p.work_downscale
        if min(depth.shape) < _MIN_WORK_PX * f:  # the working image would have no room for a particle
            raise InputError(
                f"TemplateMatchDetector: frame {frame.frame_id}: depth: image is {depth.shape[1]}×{depth.shape[0]} px; "
                f"needs at least {_MIN_WORK_PX * f} px a side (work_downscale {f})"
            )
        small = np.ascontiguousarray(depth[f // 2 :: f, f // 2 :: f]) if f > 1 else depth
        d16 = depth_to_u16_mm(small)
        plane = None if p.depth_band_mm is not None else self._support_plane(frame, small, f)
        if p.depth_band_mm is not None:
            mask = threshold_u16(d16, round(p.depth_band_mm[0]), round(p.depth_band_mm[1]))
        else:
            support = self._work_support(plane, intr, f, small.shape)
            mask = threshold_u16(d16, round(p.min_depth_mm), cv2.subtract(support, round(p.min_height_mm)))
        closed = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, _KERNEL3)  # dropouts
        mask |= closed & cv2.compare(d16, 0, cv2.CMP_EQ)
        mask &= ~steep_pixels(d16, f / intr.fx, p.max_slope_deg)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n <= 1:
            return []
        # a loose pre-filter at the support's depth, then the exact limits at each particle's depth
        if p.depth_band_mm is not None:
            z_support = np.full(n, p.depth_band_mm[1] * 1e-3)
        else:
            cx = np.clip(stats[:, cv2.CC_STAT_LEFT] + stats[:, cv2.CC_STAT_WIDTH] // 2, 0, small.shape[1] - 1)
            cy = np.clip(stats[:, cv2.CC_STAT_TOP] + stats[:, cv2.CC_STAT_HEIGHT] // 2, 0, small.shape[0] - 1)
            z_support = support[cy, cx].astype(np.float64) * 1e-3
        far, near = 1.05 * z_support, 0.5 * z_support
        lo_w, hi_w, lo_a, hi_a = self._limits(list(models.values()), intr)
        side = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]) * f
        short = np.minimum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]) * f
        area = stats[:, cv2.CC_STAT_AREA] * f**2
        ok = (short >= lo_w / far) & (side <= hi_w / near) & (area >= lo_a / far**2) & (area <= hi_a / near**2)
        # fixed pixel limits (the paper's NI particle filter): loosely here, exactly at full resolution
        ok &= filter_particles(
            stats, _loose(p.width_px, 1.0 / f), _loose(p.height_px, 1.0 / f), _loose(p.area_px, 1.0 / f**2)
        )
        keep = np.flatnonzero(ok)
        keep = keep[np.argsort(-stats[keep, cv2.CC_STAT_AREA], kind="stable")][: p.max_detections]
        out: list[Detection] = []
        for label in keep:
            det = self._detect_particle(frame, models, labels, stats[label], int(label), f, plane)
            if det is not None:
                out.append(det)
        return out

    def _limits(self, models: list[ObjectModel], intr: CameraIntrinsics) -> tuple[float, float, float, float]:
        """Particle limits over ``models`` at unit depth: (min short side, max long side) in px·m and
        (min area, max area) in px·m² (divide by the depth, resp. its square)."""
        p = self.params
        f2 = intr.fx * intr.fy
        lo_w, hi_w, lo_a, hi_a = math.inf, 0.0, math.inf, 0.0
        for model in models:
            geo = planar_frame(model)
            inplane = np.sort(np.abs(geo.canon_from_obj[:2] @ model.bbox_size))
            lo_w = min(lo_w, p.side_range[0] * inplane[0] * intr.fx)
            hi_w = max(hi_w, p.side_range[1] * float(np.hypot(*inplane)) * intr.fx)
            lo_a = min(lo_a, p.area_range[0] * geo.top_area_m2 * f2)
            hi_a = max(hi_a, p.area_range[1] * geo.top_area_m2 * f2)
        return lo_w, hi_w, lo_a, hi_a

    def _particle_ok(self, model: ObjectModel, intr: CameraIntrinsics, z: float, w: int, h: int, area: int) -> bool:
        """Whether a particle of box ``w`` × ``h`` and ``area`` px at depth ``z`` passes ``model``'s limits."""
        p = self.params
        lo_w, hi_w, lo_a, hi_a = (v / z**k for v, k in zip(self._limits([model], intr), (1, 1, 2, 2), strict=True))
        ok = min(w, h) >= lo_w and max(w, h) <= hi_w and lo_a <= area <= hi_a
        for value, fixed in ((w, p.width_px), (h, p.height_px), (area, p.area_px)):
            if fixed is not None:
                ok = ok and fixed[0] <= value <= fixed[1]
        return ok

    def _detect_particle(
        self,
        frame: Frame,
        models: Models,
        labels: np.ndarray,
        stat: np.ndarray,
        label: int,
        f: int,
        plane: np.ndarray | None,
    ) -> Detection | None:
        p = self.params
        depth = frame.depth
        assert depth is not None
        intr = frame.intrinsics
        height, width = frame.shape
        # the particle's box at full resolution, one work pixel wider on each side
        x, y, w, h = (int(v) for v in stat[:4])
        c0, r0 = max(0, x * f - f), max(0, y * f - f)
        c1, r1 = min(width, (x + w) * f + f), min(height, (y + h) * f + f)
        rows = np.arange(r0, r1, dtype=np.float64)
        cols = np.arange(c0, c1, dtype=np.float64)
        roi = self._threshold(plane, intr, depth[r0:r1, c0:c1], rows, cols)
        # the particle's own pixels (nearest work pixel), grown by one work pixel
        wr = np.clip(np.rint((rows - f // 2) / f).astype(np.int64), 0, labels.shape[0] - 1)
        wc = np.clip(np.rint((cols - f // 2) / f).astype(np.int64), 0, labels.shape[1] - 1)
        region = (labels[np.ix_(wr, wc)] == label).astype(np.uint8)
        if f > 1:
            region = cv2.dilate(region, np.ones((4 * f + 1, 4 * f + 1), np.uint8))
        roi_depth = depth[r0:r1, c0:c1]
        roi = fill_missing(roi & (region * 255), roi_depth)
        if p.slab_filter:
            thickness = max(2.0 * planar_frame(m).half_thickness_m for m in models.values())
            roi &= plate_slab(roi_depth, rows, cols, intr, roi, thickness, p.slab_min_tolerance_mm * 1e-3)
        n, lab, st, _ = cv2.connectedComponentsWithStats(roi, connectivity=8)
        if n <= 1:
            return None
        biggest = 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))
        particle = (lab == biggest).astype(np.uint8)
        px, py, pw, ph, area = (int(v) for v in st[biggest])
        seen = roi_depth[(particle > 0) & (roi_depth > 0)]
        if seen.size == 0:
            return None
        z = float(np.median(seen))
        candidates = [m for m in models.values() if self._particle_ok(m, intr, z, pw, ph, area)]
        if not candidates:
            return None
        # 3. equalisation of the 8-bit particle image (binary after the threshold)
        grey = cv2.equalizeHist(particle)
        moments = image_moments(particle)
        best: tuple[float, ObjectModel, float, np.ndarray] | None = None
        for model in candidates:
            found = self._match_model(model, intr, grey, moments, z)
            if found is not None and (best is None or found[0] > best[0]):
                best = (found[0], model, found[1], found[2])
        if best is None or best[0] < p.min_score:
            return None
        score, model, angle, center = best
        mask = np.zeros((height, width), dtype=bool)
        mask[r0:r1, c0:c1] = particle > 0
        box = np.array([c0 + px, r0 + py, c0 + px + pw, r0 + py + ph], dtype=np.float64)
        return Detection(
            obj_id=model.obj_id,
            score=float(np.clip(score, 0.0, 1.0)),
            bbox_xyxy=box,
            mask=mask,
            angle_rad=_wrap(angle),
            extra={
                "center_px": [float(center[0] + c0), float(center[1] + r0)],
                "match_score": float(score),
                "particle_area_px": area,
                "particle_depth_m": z,
                "moments_angle_rad": float(moments[1]),
                "elongation": float(math.sqrt(moments[2] / max(moments[3], 1e-12))),
            },
        )

    def _match_model(
        self,
        model: ObjectModel,
        intr: CameraIntrinsics,
        grey: np.ndarray,
        moments: tuple[np.ndarray, float, float, float],
        z: float,
    ) -> tuple[float, float, np.ndarray] | None:
        """(score, angle, centre in the ROI's full-res px) of the best match of ``model``."""
        p = self.params
        centroid, axis_angle, l1, l2 = moments
        scale_idx = round(math.log(p.render_distance_m / z) / math.log1p(p.scale_step))
        offset, t_axis, t1, t2 = self._full_moments(model, intr, scale_idx)
        elongated = not math.sqrt(l1 / max(l2, 1e-12)) < p.min_elongation
        squeeze = self._squeeze_levels(l1, l2, t1, t2, elongated)

        def template(level: int, step_deg: float, k: int) -> Template:
            return self._template(model, intr, level, scale_idx, squeeze, step_deg, k)

        # the object's +x axis: the particle's major axis turned back by the template's own
        k_best, center_full = self._coarse_search(template, grey, centroid, offset, axis_angle - t_axis, elongated)
        return self._fine_search(template, grey, k_best, center_full)

    def _squeeze_levels(self, l1: float, l2: float, t1: float, t2: float, elongated: bool) -> tuple[int, int]:
        """Foreshortening levels along the template's axes from the particle's (``l1``, ``l2``) and the
        template's (``t1``, ``t2``) second moments: a tilted plate is squeezed by cos(tilt) across its tilt axis."""
        p = self.params
        top = round(p.max_squeeze / p.squeeze_step)
        if not elongated:
            iso = (l1 * l2 / max(t1 * t2, 1e-12)) ** 0.25
            squeeze = (round((1 - min(iso, 1.0)) / p.squeeze_step),) * 2
        else:
            sx, sy = math.sqrt(l1 / max(t1, 1e-12)), math.sqrt(l2 / max(t2, 1e-12))
            squeeze = (round((1 - min(sx, 1.0)) / p.squeeze_step), round((1 - min(sy, 1.0)) / p.squeeze_step))
        return (min(squeeze[0], top), min(squeeze[1], top))

    def _coarse_search(
        self,
        template: Any,
        grey: np.ndarray,
        centroid: np.ndarray,
        offset: np.ndarray,
        base_angle: float,
        elongated: bool,
    ) -> tuple[int, np.ndarray]:
        """Coarse stage: the best angle index (of ``coarse_step_deg``) and its centre in full-res px.

        Only angles near ``base_angle`` and its flip are tried for an elongated particle, the full
        circle otherwise; each template's centre is guessed from the particle's ``centroid`` and
        the template's centroid ``offset`` rotated with it.
        """
        p = self.params
        lc = p.coarse_downscale
        coarse = _blur(_downscale(grey, lc), p.blur_sigma_px)
        step = p.coarse_step_deg
        n_steps = round(360.0 / step)
        if not elongated:
            ks = np.arange(n_steps)
        else:
            k0 = round(math.degrees(base_angle) / step)
            span = math.ceil(p.coarse_window_deg / step)
            around = np.arange(k0 - span, k0 + span + 1)
            ks = np.concatenate([around, around + round(180 / step)])
        radius_c = 2 + math.ceil(0.06 * max(grey.shape) / lc)
        best_c: tuple[float, int, np.ndarray] | None = None
        for k in ks:
            kk = int(k) % n_steps
            theta = math.radians(kk * step)
            c, s = math.cos(theta), math.sin(theta)
            guess_full = centroid - np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])
            guess = (guess_full - 0.5 * (lc - 1)) / lc
            score, center = _match(coarse, template(lc, step, kk), guess, radius_c)
            if best_c is None or score > best_c[0]:
                best_c = (score, kk, center * lc + 0.5 * (lc - 1))
        assert best_c is not None
        return best_c[1], best_c[2]

    def _fine_search(
        self, template: Any, grey: np.ndarray, k_coarse: int, center_full: np.ndarray
    ) -> tuple[float, float, np.ndarray]:
        """Fine stage around the coarse angle: (score, angle with the peak interpolated, centre in full-res px)."""
        p = self.params
        lc, lf = p.coarse_downscale, p.fine_downscale
        fine = _blur(_downscale(grey, lf), p.blur_sigma_px)
        fstep = p.fine_step_deg
        n_fine = 1
        kf0 = round(k_coarse * p.coarse_step_deg / fstep)
        scores: dict[int, tuple[float, np.ndarray]] = {}
        radius_f = math.ceil(lc / lf) + 1
        guess = (center_full - 0.5 * (lf - 1)) / lf
        for kf in range(kf0 - n_fine, kf0 + n_fine + 1):
            scores[kf] = _match(fine, template(lf, fstep, kf), guess, radius_f)
        # move on while the best is at the edge of the window (at most a few steps)
        for _ in range(4):
            kb = max(scores, key=lambda k: scores[k][0])
            nxt = kb - 1 if kb == min(scores) else kb + 1 if kb == max(scores) else None
            if nxt is None:
                break
            scores[nxt] = _match(fine, template(lf, fstep, nxt), scores[kb][1], 1)
        kb = max(scores, key=lambda k: scores[k][0])
        score, center = scores[kb]
        dk = 0.0
        if kb - 1 in scores and kb + 1 in scores:
            dk = _parabola_peak(scores[kb - 1][0], score, scores[kb + 1][0])
        angle = math.radians((kb + dk) * fstep)
        return score, angle, center * lf + 0.5 * (lf - 1)


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur (σ px), zero outside the image."""
    if sigma <= 0:
        return image
    return cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)


def _downscale(image: np.ndarray, factor: int) -> np.ndarray:
    """Area average by an integer factor (the edge rows/columns that do not fill a block are dropped)."""
    if factor == 1:
        return image
    h, w = image.shape[0] // factor, image.shape[1] // factor
    return cv2.resize(image[: h * factor, : w * factor], (w, h), interpolation=cv2.INTER_AREA)
