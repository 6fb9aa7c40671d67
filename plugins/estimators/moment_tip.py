"""Tip and in-plane orientation of a screw or driver bit from image moments (paper 004 §3, eq. 4–8).

A small part held in a gripper 0.2–0.3 m from the camera gets little or no depth (reflective,
dark, too close), so the method works on the RGB image within each detection:

1. **Edge points** x_bb: Canny edges of the grey image inside the box (grown by
   ``box_margin_px``), and, when the detection has a mask, near the mask (§3.2).
2. **Region**: the paper fills the region enclosed by the edge points (gaps bridged by
   ``close_px``, holes filled, largest blob) and erodes it (``erode_px``) to drop stray background
   edges. When the detection carries a mask (``region: auto``) the mask is that region, and its
   outline joins the edge points.
3. **Moments** (:mod:`posekit.geometry.moments`, eq. 4–7): centroid, major axis, θ and the axis's
   end points ep1, ep2.
4. **Which end is the tip.** The paper knows the hand's pose and hence whether the tip faces up or
   down in the image. A posekit frame has at most the camera's ``base_from_cam``, not the gripper's
   pose, so what is known is *how the part is held*: ``tip_side: down`` (default) says the tip
   points along gravity (the part hangs from the gripper, as in the ``small-parts`` scenario: the
   tip is the end away from the palm), ``up`` against it. Gravity comes from ``base_from_cam``,
   else ``gravity_cam``; its image direction at the box centre picks the end. A detection may
   override this with a pixel on the tip's side in ``extra[hint_key]`` (a detector's tip keypoint,
   or paper 004's centre-point feature c_p moved along its in-plane angle); the end nearer to it wins.
5. **Tip** x_n: the edge point nearest to the chosen end point (eq. 8). The tip of a screw or bit
   lies on its axis, so x_n is moved onto the major axis (``tip_on_axis``): on a flat or wide end
   (a slotted blade) eq. 8 may pick a corner of the end face, half its width off the axis.
6. **Tip window** (the paper's c_p crop of the tip from the holder, §3.2): the gripper's fingers hide
   the part's back and often one side of it, which tilts the moments of the whole region. The
   moments are recomputed on the region within ``tip_window_fraction`` of the part's length (at most
   ``tip_window_max_m``) behind the tip and within the part's half-width of the axis, and the tip
   found again, ``refine_iterations`` times. ``tip_window_fraction: 0`` is the paper as written.

**Pose.** The model's ``tip`` annotation is put at the tip pixel and its ``axis`` (back end → tip)
along the tip direction in the image, parallel to the image plane (one image cannot tell the tilt),
the roll about the axis being the smallest rotation (:func:`posekit.geometry.tips.pose_from_tip`).
The tip's depth is the median valid depth of the region near the tip, else of the mask (or the
nearest quarter of the box's depths), else ``default_depth_m`` (the paper's grip distance,
0.2–0.3 m). ``diagnostics.extra`` records ``tip_uv``, ``theta_deg`` (eq. 7), ``tip_direction_deg``,
``end_points``, ``centroid``, ``depth_m`` and where each came from, for :mod:`posekit.metrics.tips`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from posekit.errors import InputError
from posekit.geometry.frames import gravity_in_camera
from posekit.geometry.moments import MomentEllipse, moment_ellipse, nearest_point_index
from posekit.geometry.tips import model_tip_axis, pixel_rays_at, pose_from_tip
from posekit.lazy import lazy_module
from posekit.stages import Estimator, Models, StageParams
from posekit.types import Detection, Frame, ObjectModel, PoseDiagnostics, PoseHypothesis

cv2 = lazy_module("cv2")

__all__ = ["MomentTipEstimator", "MomentTipParams", "TipFinding", "find_tip"]


class MomentTipParams(StageParams):
    """Settings of :func:`find_tip` and :class:`MomentTipEstimator`."""

    canny_low: float = Field(40.0, ge=0, le=1000, description="Canny lower hysteresis threshold on the grey image")
    canny_high: float = Field(120.0, ge=0, le=1000, description="Canny upper hysteresis threshold on the grey image")
    blur_sigma_px: float = Field(0.0, ge=0, le=10, description="Gaussian blur before Canny, px (0: none)")
    box_margin_px: int = Field(2, ge=0, le=32, description="edge points kept this far outside the box or mask, px")
    region: Literal["auto", "edges"] = Field(
        "auto", description="auto: the detection's mask when it has one, else the filled edges; edges: always §3.2"
    )
    close_px: int = Field(2, ge=0, le=16, description="edge gaps up to twice this are bridged before filling, px")
    erode_px: int = Field(1, ge=0, le=16, description="erosion radius of the filled edge region, px (§3.2)")
    min_edge_points: int = Field(5, ge=1, le=100000, description="fewest edge points in a box to look for a tip")
    tip_side: Literal["down", "up"] = Field(
        "down", description="the tip points along gravity (down: the part hangs from the gripper) or against it"
    )
    gravity_cam: tuple[float, float, float] = Field(
        (0.0, 1.0, 0.0), description="gravity in the camera frame when the frame has no base_from_cam"
    )
    hint_key: str = Field(
        "tip_xy", description="detection.extra key of a pixel [u, v] on the tip's side, which overrides tip_side"
    )
    tip_on_axis: bool = Field(
        True, description="move x_n onto the major axis (a flat or wide end's centre, not its corner)"
    )
    tip_window_fraction: float = Field(
        0.4, ge=0, le=1, description="tip window length as a fraction of the part's length (0: whole region)"
    )
    tip_window_max_m: float = Field(0.012, gt=0, le=1, description="longest tip window, m")
    refine_iterations: int = Field(3, ge=0, le=20, description="tip-window re-estimations of θ and the tip")
    default_depth_m: float = Field(
        0.25, gt=0, le=10, description="tip depth without valid depth, m (paper 004: parts held 0.2–0.3 m away)"
    )
    depth_window_px: int = Field(5, ge=0, le=64, description="radius around the tip for its depth, px")
    skip_failed: bool = Field(
        False, description="drop a detection without edges or region instead of raising InputError"
    )

    @model_validator(mode="after")
    def _thresholds(self) -> MomentTipParams:
        if self.canny_low > self.canny_high:
            raise ValueError(f"canny_low ({self.canny_low}) must not exceed canny_high ({self.canny_high})")
        return self


@dataclass(frozen=True)
class TipFinding:
    """What :func:`find_tip` found, in the coordinates of the image it was given.

    Attributes:
        tip_xy: (2,) the tip x_n, px (eq. 8; on the major axis with ``tip_on_axis``).
        direction_rad: image direction from the region's centroid towards the tip, atan2(dv, du).
        theta_rad: θ of the last region's major axis (eq. 7), in (−π/2, π/2].
        end_points: (2, 2) that region's major-axis ends ep1, ep2, px.
        chosen_end: index (0 or 1) of the end taken as the tip's.
        centroid: (2,) that region's centroid, px.
        edge_points: (N, 2) the edge points x_bb, px.
        region: (H, W) bool, the filled (or mask) region.
        window_px: length of the tip window used, px (0: the whole region).
        iterations: tip-window iterations run.
    """

    tip_xy: np.ndarray
    direction_rad: float
    theta_rad: float
    end_points: np.ndarray
    chosen_end: int
    centroid: np.ndarray
    edge_points: np.ndarray
    region: np.ndarray
    window_px: float
    iterations: int


def _disc(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _near_box(shape: tuple[int, int], box_xyxy: np.ndarray, margin: int) -> np.ndarray:
    """(H, W) bool: pixel centres inside the box (pixel-edge coordinates) grown by ``margin`` px."""
    rows, cols = np.arange(shape[0])[:, None], np.arange(shape[1])[None, :]
    x0, y0, x1, y1 = box_xyxy
    return (
        (cols + 0.5 >= x0 - margin)
        & (cols + 0.5 <= x1 + margin)
        & (rows + 0.5 >= y0 - margin)
        & (rows + 0.5 <= y1 + margin)
    )


def _filled_region(edges: np.ndarray, close_px: int, erode_px: int) -> np.ndarray:
    """(H, W) bool: the region enclosed by the edge points, largest blob.

    The edges are grown by ``close_px`` to bridge gaps of up to twice that, the enclosed holes
    filled, and the result eroded by ``close_px + erode_px`` (the paper's erosion, which drops
    stray edge curves of the background).
    """
    grown = cv2.dilate(edges.astype(np.uint8), _disc(close_px)) if close_px else edges.astype(np.uint8)
    padded = np.pad(grown, 1)
    cv2.floodFill(padded, None, (0, 0), 2)  # everything reachable from outside
    filled = (padded[1:-1, 1:-1] != 2).astype(np.uint8)
    if close_px + erode_px:
        eroded = cv2.erode(filled, _disc(close_px + erode_px))
        if eroded.any():
            filled = eroded
    count, labels, stats, _ = cv2.connectedComponentsWithStats(filled, connectivity=8)
    if count <= 1:
        return np.zeros(edges.shape, bool)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def _outline(region: np.ndarray) -> np.ndarray:
    """(H, W) bool: the region's own border pixels."""
    as_u8 = region.astype(np.uint8)
    return (as_u8 - cv2.erode(as_u8, _disc(1), borderType=cv2.BORDER_CONSTANT, borderValue=0)) > 0


def _pick_end(ellipse: MomentEllipse, toward: np.ndarray | None, hint_xy: np.ndarray | None) -> int:
    """The end point on the tip's side: nearer the hint, else farther along ``toward``."""
    if hint_xy is not None:
        return int(np.argmin(np.linalg.norm(ellipse.end_points - hint_xy, axis=1)))
    if toward is None:
        return 0
    return int(np.argmax((ellipse.end_points - ellipse.centroid) @ toward))


def _edges_and_region(
    gray: np.ndarray, box_xyxy: np.ndarray, mask: np.ndarray | None, p: MomentTipParams
) -> tuple[np.ndarray, np.ndarray]:
    """Edge points x_bb (N, 2) px and the region (H, W) bool of §3.2 steps 1–2."""
    img = cv2.GaussianBlur(gray, (0, 0), p.blur_sigma_px) if p.blur_sigma_px > 0 else gray
    edges = cv2.Canny(img, p.canny_low, p.canny_high, L2gradient=True) > 0
    near = _near_box(gray.shape, box_xyxy, p.box_margin_px)
    if mask is not None:
        near &= (cv2.dilate(mask.astype(np.uint8), _disc(p.box_margin_px)) > 0) if p.box_margin_px else mask
    kept = edges & near
    if mask is not None and p.region == "auto":
        region = mask & _near_box(gray.shape, box_xyxy, 0)
        kept |= _outline(region)
    else:
        region = _filled_region(kept, p.close_px, p.erode_px)
        if region.any():  # edge points of the part, not of the background around it
            grow = max(p.box_margin_px, p.close_px + p.erode_px) + 1
            kept &= cv2.dilate(region.astype(np.uint8), _disc(grow)) > 0
    rows, cols = np.nonzero(kept)
    return np.stack([cols, rows], axis=1).astype(np.float64), region


def _tip_point(edge_xy: np.ndarray, ellipse: MomentEllipse, end: int, on_axis: bool) -> np.ndarray:
    """The edge point x_n nearest to the chosen end point (eq. 8), optionally moved onto the major axis."""
    x_n = edge_xy[nearest_point_index(edge_xy, ellipse.end_points[end])]
    if not on_axis:
        return x_n
    d = np.array([math.cos(ellipse.theta_rad), math.sin(ellipse.theta_rad)])
    return ellipse.centroid + ((x_n - ellipse.centroid) @ d) * d


def _window_moments(
    region_xy: np.ndarray,
    shape: tuple[int, int],
    axis: MomentEllipse,
    tip: np.ndarray,
    direction: float,
    length: float,
    half_width: float,
) -> MomentEllipse | None:
    """Moments of the region's pixels (N, 2) in the tip window: up to ``length`` px behind the tip along
    ``direction`` and within ``half_width`` px of the axis through the last centroid (not through the
    tip, which may sit on a corner of a wide end)."""
    d = np.array([math.cos(direction), math.sin(direction)])
    rel = region_xy - axis.centroid
    along, across = rel @ d, rel @ np.array([-d[1], d[0]])
    tip_along = float((tip - axis.centroid) @ d)
    sel = (along <= tip_along + 1.0) & (along >= tip_along - length) & (np.abs(across) <= half_width)
    if sel.sum() < 5:
        return None
    sub = np.zeros(shape, bool)
    sub[region_xy[sel, 1].astype(int), region_xy[sel, 0].astype(int)] = True
    return moment_ellipse(sub)


def find_tip(
    gray: np.ndarray,
    box_xyxy: Any,
    *,
    params: MomentTipParams | None = None,
    mask: np.ndarray | None = None,
    toward: Any = None,
    hint_xy: Any = None,
    window_px: float = 0.0,
    half_width_px: float = np.inf,
) -> TipFinding:
    """Paper 004 §3.2 on one grey image: edge points, region, moments, end point, tip (eq. 8), tip window.

    Args:
        gray: (H, W) uint8 grey image (a crop around the detection).
        box_xyxy: (4,) the detection box in ``gray``'s pixel-edge coordinates.
        params: thresholds and options (defaults: :class:`MomentTipParams`).
        mask: (H, W) bool detection mask in the same coordinates, or None.
        toward: (2,) image direction on the tip's side (gravity's for a hanging part), or None.
        hint_xy: (2,) a pixel on the tip's side, which overrides ``toward``.
        window_px: tip-window length, px (0: moments of the whole region only).
        half_width_px: the window's half-width about the axis, px.

    Raises:
        InputError: an empty box, fewer than ``min_edge_points`` edge points, or an empty region.
    """
    p = params or MomentTipParams()
    box = np.asarray(box_xyxy, dtype=np.float64)
    if gray.ndim != 2 or gray.size == 0 or box[2] - box[0] < 1 or box[3] - box[1] < 1:
        raise InputError(f"box {box.tolist()}: empty (needs at least 1 px each way in a {gray.shape} image)")
    edge_xy, region = _edges_and_region(gray, box, mask, p)
    if len(edge_xy) < p.min_edge_points:
        raise InputError(
            f"box {box.tolist()}: {len(edge_xy)} edge points (Canny {p.canny_low:g}/{p.canny_high:g}), "
            f"needs at least {p.min_edge_points}"
        )
    if not region.any():
        raise InputError(f"box {box.tolist()}: the edge points enclose no region (erode_px {p.erode_px})")
    ellipse = moment_ellipse(region)
    toward_v = None if toward is None else np.asarray(toward, dtype=np.float64)
    hint = None if hint_xy is None else np.asarray(hint_xy, dtype=np.float64)
    end = _pick_end(ellipse, toward_v, hint)
    tip = _tip_point(edge_xy, ellipse, end, p.tip_on_axis)
    direction = _angle(ellipse.end_points[end] - ellipse.centroid)
    rows, cols = np.nonzero(region)
    region_xy = np.stack([cols, rows], axis=1).astype(np.float64)
    done = 0
    for _ in range(p.refine_iterations if window_px > 0 else 0):
        sub = _window_moments(region_xy, region.shape, ellipse, tip, direction, window_px, half_width_px)
        if sub is None:
            break
        ellipse, done = sub, done + 1
        end = _pick_end(ellipse, np.array([math.cos(direction), math.sin(direction)]), None)
        new_tip = _tip_point(edge_xy, ellipse, end, p.tip_on_axis)
        new_direction = _angle(ellipse.end_points[end] - ellipse.centroid)
        converged = np.array_equal(new_tip, tip) and abs(new_direction - direction) < 1e-6
        tip, direction = new_tip, new_direction
        if converged:
            break
    return TipFinding(
        tip_xy=tip,
        direction_rad=direction,
        theta_rad=ellipse.theta_rad,
        end_points=ellipse.end_points,
        chosen_end=end,
        centroid=ellipse.centroid,
        edge_points=edge_xy,
        region=region,
        window_px=float(window_px) if done else 0.0,
        iterations=done,
    )


def _angle(vec: np.ndarray) -> float:
    return float(math.atan2(vec[1], vec[0]))


@dataclass(frozen=True)
class _Crop:
    """A detection's crop: its offset in the image (col, row) and the box and mask in crop coordinates."""

    offset: np.ndarray
    gray: np.ndarray
    box: np.ndarray
    mask: np.ndarray | None


def _crop(frame: Frame, det: Detection, index: int, pad: int) -> _Crop:
    height, width = frame.shape
    x0, y0, x1, y1 = np.clip(det.bbox_xyxy, 0, [width, height, width, height])
    if x1 - x0 < 1 or y1 - y0 < 1:
        raise InputError(
            f"MomentTipEstimator: detection {index}: bbox_xyxy {det.bbox_xyxy.tolist()} is empty inside the "
            f"{width}×{height} image (needs at least 1 px each way)"
        )
    c0, r0 = max(math.floor(x0) - pad, 0), max(math.floor(y0) - pad, 0)
    c1, r1 = min(math.ceil(x1) + pad, width), min(math.ceil(y1) + pad, height)
    assert frame.rgb is not None
    gray = cv2.cvtColor(np.ascontiguousarray(frame.rgb[r0:r1, c0:c1]), cv2.COLOR_RGB2GRAY)
    mask = None if det.mask is None else np.ascontiguousarray(det.mask[r0:r1, c0:c1])
    return _Crop(np.array([c0, r0], dtype=np.float64), gray, np.array([x0 - c0, y0 - r0, x1 - c0, y1 - r0]), mask)


def _part_depth(frame: Frame, crop: _Crop) -> tuple[float | None, str]:
    """The part's depth before the tip is known: the mask's median, else the box's nearest quarter."""
    if frame.depth is None:
        return None, "none"
    c0, r0 = crop.offset.astype(int)
    patch = frame.depth[r0 : r0 + crop.gray.shape[0], c0 : c0 + crop.gray.shape[1]]
    inside = _near_box(crop.gray.shape, crop.box, 0) if crop.mask is None else crop.mask
    valid = patch[inside & (patch > 0)]
    if not valid.size:
        return None, "none"
    if crop.mask is not None:
        return float(np.median(valid)), "mask"
    return float(np.percentile(valid, 25)), "box"


def _tip_depth(frame: Frame, crop: _Crop, found: TipFinding, radius: int) -> float | None:
    """Median valid depth of the region's pixels within ``radius`` px of the tip."""
    if frame.depth is None:
        return None
    c0, r0 = crop.offset.astype(int)
    patch = frame.depth[r0 : r0 + crop.gray.shape[0], c0 : c0 + crop.gray.shape[1]]
    rows, cols = np.nonzero(found.region & (patch > 0))
    near = (cols - found.tip_xy[0]) ** 2 + (rows - found.tip_xy[1]) ** 2 <= radius**2
    return float(np.median(patch[rows[near], cols[near]])) if near.any() else None


def _part_extent(
    model: ObjectModel, tip_obj: np.ndarray, axis_obj: np.ndarray, window_frac: float, window_max: float
) -> tuple[float, float]:
    """(tip-window length, the part's largest radius within it), metres, from the model's vertices."""
    rel = model.vertices - tip_obj
    behind = -(rel @ axis_obj)  # distance behind the tip along the axis
    window = min(window_frac * float(behind.max() - behind.min()), window_max)
    radial = np.linalg.norm(rel + np.outer(behind, axis_obj), axis=1)
    inside = (behind >= -1e-6) & (behind <= window + 1e-6)
    return window, float(radial[inside].max() if inside.any() else radial.max())


class MomentTipEstimator(Estimator):
    """Paper 004 §3: a small part's tip and orientation by image moments, as a pose at the tip."""

    Params = MomentTipParams
    requires = frozenset({"rgb", "mesh"})

    def estimate(self, *, frame: Frame, detections: list[Detection], models: Models) -> list[PoseHypothesis]:
        out = []
        for index, det in enumerate(detections):
            model = models.get(det.obj_id) if det.obj_id is not None else None
            if model is None:
                continue
            try:
                out.append(self._estimate_one(frame, det, index, model))
            except InputError:
                if not self.params.skip_failed:
                    raise
        return out

    def _toward(self, frame: Frame, crop: _Crop, depth_m: float) -> np.ndarray | None:
        """Image direction (2,) on the tip's side at the box centre: gravity's, or its opposite."""
        centre = crop.offset + 0.5 * (crop.box[:2] + crop.box[2:]) - 0.5
        ray = pixel_rays_at(centre[None], frame.intrinsics)[0]
        g = gravity_in_camera(frame, self.params.gravity_cam) * (1.0 if self.params.tip_side == "down" else -1.0)
        a, b = depth_m * ray, depth_m * ray + 0.01 * g
        if b[2] <= 1e-6:
            return None
        intr = frame.intrinsics
        du = intr.fx * (b[0] / b[2] - a[0] / a[2])
        dv = intr.fy * (b[1] / b[2] - a[1] / a[2])
        norm = math.hypot(du, dv)
        return None if norm < 1e-6 else np.array([du, dv]) / norm

    def _hint(self, det: Detection, crop: _Crop, index: int) -> np.ndarray | None:
        raw = det.extra.get(self.params.hint_key) if det.extra else None
        if raw is None:
            return None
        try:
            hint = np.asarray(raw, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            hint = np.zeros(0)
        if hint.shape != (2,) or not np.all(np.isfinite(hint)):
            raise InputError(
                f"MomentTipEstimator: detection {index}: extra[{self.params.hint_key!r}]: expected a pixel [u, v], "
                f"got {raw!r:.60}"
            )
        return hint - crop.offset

    def _estimate_one(self, frame: Frame, det: Detection, index: int, model: ObjectModel) -> PoseHypothesis:
        p = self.params
        tip_obj, axis_obj = model_tip_axis(model)
        window_m, half_width_m = _part_extent(model, tip_obj, axis_obj, p.tip_window_fraction, p.tip_window_max_m)
        crop = _crop(frame, det, index, p.box_margin_px + p.close_px + p.erode_px + 2)
        part_z, part_source = _part_depth(frame, crop)
        z = part_z if part_z is not None else p.default_depth_m
        px_per_m = frame.intrinsics.fx / z
        toward, hint = self._toward(frame, crop, z), self._hint(det, crop, index)
        side = "hint" if hint is not None else (f"gravity_{p.tip_side}" if toward is not None else "ambiguous")
        try:
            found = find_tip(
                crop.gray,
                crop.box,
                params=p,
                mask=crop.mask,
                toward=toward,
                hint_xy=hint,
                window_px=window_m * px_per_m,
                half_width_px=half_width_m * px_per_m + p.box_margin_px,
            )
        except InputError as err:
            raise InputError(f"MomentTipEstimator: detection {index} (obj {det.obj_id}): {err}") from err
        tip_z = _tip_depth(frame, crop, found, p.depth_window_px)
        depth_m, depth_source = (tip_z, "tip") if tip_z is not None else (z, part_source)
        if part_z is None and tip_z is None:
            depth_source = "default"
        tip_uv = found.tip_xy + crop.offset
        pose = pose_from_tip(tip_uv, found.direction_rad, depth_m, tip_obj, axis_obj, frame.intrinsics)
        extra = {
            "tip_uv": [float(v) for v in tip_uv],
            "theta_deg": math.degrees(found.theta_rad),
            "tip_direction_deg": math.degrees(found.direction_rad),
            "end_points": (found.end_points + crop.offset).tolist(),
            "chosen_end": found.chosen_end,
            "centroid": (found.centroid + crop.offset).tolist(),
            "depth_m": float(depth_m),
            "depth_source": depth_source,
            "tip_side_source": side,
            "edge_points": len(found.edge_points),
            "region_px": int(found.region.sum()),
            "window_px": found.window_px,
        }
        diag = PoseDiagnostics(iterations=found.iterations, extra=extra)
        return PoseHypothesis(obj_id=model.obj_id, cam_from_obj=pose, score=det.score, detection=det, diagnostics=diag)
