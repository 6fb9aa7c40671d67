"""Analytic 6-DoF pose of a planar part from depth: paper 002 §4.2–4.3 (angle-of-inclination method).

The six pose values one by one: p_x, p_y from the matched centre pixel (``extra["center_px"]``,
§4.1), p_z from depth at it (§4.2), r_z from the match (``angle_rad``), and r_y, r_x from the
inclination of the top face along the object's X and Y (§4.3), fitted as one robust plane
``Z = c + a·X + b·Y`` (:func:`posekit.geometry.planes.fit_height_plane`) in the reference frame
(the robot base, else the camera looking down). With the Rz·Ry·Rx order, ``r_y = −atan(s_X)`` and
``r_x = atan(s_Y · cos r_y)``. The centre and r_z are optionally refined by the top face's
perspective-free moments on the fitted plane. Derivations: docs/methods/002.md,
``estimators.analytic_inclination``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from pydantic import Field

from posekit.geometry.boxes import box_centre_px
from posekit.geometry.camera import pixel_rays
from posekit.geometry.keypoints import CAM_FROM_LOOKING_DOWN
from posekit.geometry.planes import HeightPlane, PlanarFrame, fit_height_plane, planar_frame
from posekit.lazy import lazy_module
from posekit.stages import Estimator, Models, StageParams
from posekit.types import CameraIntrinsics, Detection, Frame, ObjectModel, PoseDiagnostics, PoseHypothesis

cv2 = lazy_module("cv2")

__all__ = [
    "AnalyticInclinationEstimator",
    "euler_from_slopes",
    "pixel_ray",
    "ref_from_cam_rotation",
    "rotation_xyz",
    "surface_moments",
]


def ref_from_cam_rotation(base_from_cam: np.ndarray | None) -> np.ndarray:
    """(3, 3) rotation of the reference frame: the robot base when known, else the camera looking down."""
    if base_from_cam is None:
        return CAM_FROM_LOOKING_DOWN.copy()
    return np.asarray(base_from_cam, dtype=np.float64)[:3, :3].copy()


def pixel_ray(uv: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Viewing rays (z = 1) through sub-pixel points, with the distortion undone.

    Args:
        uv: (N, 2) pixel coordinates (u = column, v = row, integers at pixel centres).

    Returns:
        (N, 3) camera-frame rays.
    """
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if intrinsics.distortion is None:
        xy = (pts - [intrinsics.cx, intrinsics.cy]) / [intrinsics.fx, intrinsics.fy]
    else:
        xy = cv2.undistortPoints(pts.reshape(-1, 1, 2), intrinsics.K, np.asarray(intrinsics.distortion)).reshape(-1, 2)
    return np.concatenate([xy, np.ones((len(xy), 1))], axis=1)


def rotation_xyz(angles_rad: np.ndarray) -> np.ndarray:
    """(3, 3) ``Rz(γ) · Ry(β) · Rx(α)`` of (α, β, γ) = (r_x, r_y, r_z): the extrinsic x-y-z order of
    ``se3.from_euler_xyz`` (written out: it is called once per detection on the timed path)."""
    ca, cb, cg = (math.cos(a) for a in angles_rad)
    sa, sb, sg = (math.sin(a) for a in angles_rad)
    return np.array(
        [
            [cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa],
            [sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa],
            [-sb, cb * sa, cb * ca],
        ]
    )


@functools.lru_cache(maxsize=16)
def _square(radius: int) -> np.ndarray:
    return np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)


def euler_from_slopes(slope_x: float, slope_y: float, yaw_rad: float) -> np.ndarray:
    """(r_x, r_y, r_z) radians of a plate whose top plane rises ``slope_x`` along its X axis and
    ``slope_y`` along the horizontal perpendicular, for the Rz·Ry·Rx order (``se3.from_euler_xyz``).

    ``r_y = −atan(slope_x)`` and ``r_x = atan(slope_y · cos r_y)`` (see the module docstring).
    """
    r_y = -math.atan(slope_x)
    r_x = math.atan(slope_y * math.cos(r_y))
    return np.array([r_x, r_y, yaw_rad])


def _rays_at(rows: np.ndarray, cols: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(N, 3) rays (z = 1) of the pixel centres ``rows``, ``cols`` (N,), with the distortion undone."""
    if intrinsics.distortion is not None:
        return pixel_rays(intrinsics)[rows, cols]
    out = np.ones((len(rows), 3))
    out[:, 0] = (cols - intrinsics.cx) / intrinsics.fx
    out[:, 1] = (rows - intrinsics.cy) / intrinsics.fy
    return out


def _intersect(ray: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray | None:
    """Point ``s·ray`` on the plane ``normal · x = offset`` (camera frame), None when parallel or behind."""
    denom = float(normal @ ray)
    if abs(denom) < 1e-9:
        return None
    s = offset / denom
    return ray * s if s > 0 else None


def surface_moments(
    points_cam: np.ndarray, normal_cam: np.ndarray, offset_m: float, axis_cam: np.ndarray
) -> tuple[np.ndarray, float]:
    """Area-weighted centroid and principal-axis angle of top-face points on the plane ``n · x = d``.

    A pixel's footprint on the plane grows as z² / |n · ray| = z³ / |d| (rays with z = 1), so the
    weights are z³: the moments are those of the surface, free of perspective.

    Args:
        points_cam: (N, 3) camera-frame points on the plane.
        normal_cam: (3,) unit normal.
        offset_m: d.
        axis_cam: (3,) in-plane reference direction; the angle is measured from it towards
            ``normal × axis`` (counter-clockwise seen from the normal's side).

    Returns:
        centroid (3,) on the plane, angle in (−π/2, π/2].
    """
    P = np.ascontiguousarray(points_cam.T)  # (3, N)
    w = P[2] ** 3
    total = float(w.sum())
    centroid = P @ w / total
    centroid = centroid - (normal_cam @ centroid - offset_m) * normal_cam
    e1 = axis_cam - (axis_cam @ normal_cam) * normal_cam
    e1 /= np.linalg.norm(e1)
    basis = np.stack([e1, np.cross(normal_cam, e1)])  # (2, 3)
    local = basis @ P - (basis @ centroid)[:, None]  # (2, N)
    cov = (local * w) @ local.T / total
    return centroid, 0.5 * math.atan2(2.0 * cov[0, 1], cov[0, 0] - cov[1, 1])


def _wrap_half(angle: float) -> float:
    """``angle`` modulo π, in (−π/2, π/2]."""
    return -((-angle + 0.5 * math.pi) % math.pi - 0.5 * math.pi)


class _Roi(NamedTuple):
    """The detection's box (one margin wider) in the frame and its mask there (uint8 0/1)."""

    r0: int
    r1: int
    c0: int
    c1: int
    mask: np.ndarray


class _TopPlane(NamedTuple):
    """The fitted top plane in the camera frame, ``n_cam · x = d_top``, n towards the camera."""

    n_cam: np.ndarray
    d_top: float
    d_mid: float  # the object's mid-plane, half the thickness below
    how: str  # diagnostics: how the plane was found


@dataclass
class _Placement:
    """Where the object is seen: the camera-frame point of the centre pixel, the object's X axis, and
    the model point (its in-plane offset from the centre) that the pixel sees."""

    center_cam: np.ndarray
    x_cam: np.ndarray
    offset_xy: np.ndarray


def _center_pixel(det: Detection, roi: _Roi) -> np.ndarray:
    """(2,) px: the matched centre, else the mask centroid, else the box centre."""
    if "center_px" in det.extra:
        return np.asarray(det.extra["center_px"], dtype=np.float64).reshape(2)
    mom = cv2.moments(roi.mask, binaryImage=True)
    if mom["m00"] > 0:
        return np.array([mom["m10"] / mom["m00"] + roi.c0, mom["m01"] / mom["m00"] + roi.r0])
    return np.array(box_centre_px(det.bbox_xyxy))


def _window_depth(depth: np.ndarray, shape: tuple[int, int], center: np.ndarray, w: int) -> float | None:
    """The paper's p_z: the median valid depth in the (2w + 1)² window at ``center`` (None without any)."""
    height, width = shape
    col, row = int(np.clip(round(center[0]), 0, width - 1)), int(np.clip(round(center[1]), 0, height - 1))
    patch = depth[max(0, row - w) : row + w + 1, max(0, col - w) : col + w + 1]
    valid = patch[patch > 0]
    return float(np.median(valid)) if valid.size else None


def _top_plane(
    fit: HeightPlane | None,
    z_med: float | None,
    center: np.ndarray,
    intr: CameraIntrinsics,
    ref_from_cam: np.ndarray,
    half_thickness_m: float,
) -> _TopPlane | None:
    """The fitted plane, else a level one through the depth at the centre; None when it faces away."""
    if fit is not None:
        n_ref = fit.normal()
        d_top = fit.offset_m * float(n_ref[2])
        how = "ok"
    else:
        if z_med is None:
            return None
        n_ref = np.array([0.0, 0.0, 1.0])
        d_top = float(n_ref @ (ref_from_cam @ (pixel_ray(center[None], intr)[0] * z_med)))
        how = "too few samples: flat assumed"
    n_cam = ref_from_cam.T @ n_ref
    if n_cam[2] >= 0:  # the top face must face the camera
        return None
    return _TopPlane(n_cam, d_top, d_top - half_thickness_m, how)


def _image_angle(det: Detection, mask: np.ndarray, geo: PlanarFrame) -> tuple[float, str]:
    """r_z in the image (``atan2(dv, du)``) and its source: the detection, else the mask's principal axis."""
    if det.angle_rad is not None:
        return float(det.angle_rad), "detection"
    mom = cv2.moments(mask, binaryImage=True)
    axis = 0.5 * math.atan2(2.0 * mom["mu11"], mom["mu20"] - mom["mu02"]) if mom["m00"] > 0 else 0.0
    return axis + geo.principal_angle_rad, "moments (no detection angle; 180° ambiguous)"


def _compose(
    fit: HeightPlane | None, place: _Placement, ref_from_cam: np.ndarray, geo: PlanarFrame
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Step 3: (cam_from_obj (4, 4), (r_x, r_y, r_z) rad, slope along X, slope along Y), Rz·Ry·Rx."""
    x_ref = ref_from_cam @ place.x_cam
    yaw = math.atan2(x_ref[1], x_ref[0])
    a, b = (fit.gradient if fit is not None else np.zeros(2)).tolist()
    slope_x = a * math.cos(yaw) + b * math.sin(yaw)
    slope_y = -a * math.sin(yaw) + b * math.cos(yaw)
    euler = euler_from_slopes(slope_x, slope_y, yaw)
    R = ref_from_cam.T @ rotation_xyz(euler) @ geo.canon_from_obj
    point_obj = geo.center_obj + geo.canon_from_obj.T @ np.array([*place.offset_xy, 0.0])
    cam_from_obj = np.eye(4)
    cam_from_obj[:3, :3] = R
    cam_from_obj[:3, 3] = place.center_cam - R @ point_obj
    return cam_from_obj, euler, slope_x, slope_y


class AnalyticInclinationEstimator(Estimator):
    """p_x, p_y from the matched centre, p_z from depth, r_x, r_y from the inclination lines, r_z from the match."""

    class Params(StageParams):
        center_window_px: int = Field(
            2,
            ge=0,
            le=256,
            description="half-size of the window whose median depth is the paper's p_z at the centre, px (§4.2)",
        )
        edge_margin_px: int = Field(
            3,
            ge=0,
            le=256,
            description="erosion of the particle before the inclination fit, px: samples away from edges (§4.3)",
        )
        sample_stride_px: int = Field(2, ge=1, le=256, description="take every n-th row and column of the particle")
        min_samples: int = Field(
            30, ge=3, le=1_000_000, description="fewer samples than this: no inclination fit (flat assumed)"
        )
        fit_iterations: int = Field(
            6, ge=1, le=1000, description="most robust refits of the inclination lines (stop when stable)"
        )
        k_sigma: float = Field(
            3.0, gt=0, description="samples beyond k·σ (MAD) from the plane are dropped (D435: σ ≈ 1.4 mm at 0.75 m)"
        )
        min_residual_m: float = Field(0.0002, ge=0, description="floor of that cut for clean depth, m")
        direction_step_px: float = Field(
            20.0, gt=0, description="length of the image step along r_z back-projected to find the X axis, px"
        )
        rim_px: int = Field(
            1, ge=0, le=256, description="growth of the mask that gives the top-face pixels of the refinement, px"
        )
        refine_on_plane: bool = Field(
            True, description="refine centre and r_z by the top face's moments on the fitted plane (False: as in §4.1)"
        )
        refine_stride_px: int = Field(1, ge=1, le=256, description="take every n-th row and column of the top face")
        max_yaw_refine_deg: float = Field(10.0, ge=0, description="largest yaw correction trusted, degrees")
        max_center_refine_m: float = Field(0.02, ge=0, description="largest centre correction trusted, m")
        min_elongation: float = Field(
            1.3, ge=1, description="top faces less elongated than this have no principal axis to refine r_z with"
        )

    requires = frozenset({"depth", "mesh"})

    @staticmethod
    def contract_scene() -> Any:
        """The brake plate sloped on a line 0.75 m under the camera, with extrinsics."""
        from posekit.testing.scenes import plate_contract_scene

        return plate_contract_scene()

    def estimate(self, *, frame: Frame, detections: list[Detection], models: Models) -> list[PoseHypothesis]:
        out = []
        for det in detections:
            if det.obj_id is None or det.obj_id not in models:
                continue
            hyp = self._estimate_one(frame, det, models[det.obj_id])
            if hyp is not None:
                out.append(hyp)
        return out

    # -- one detection ------------------------------------------------------------------------

    def _roi(self, frame: Frame, det: Detection) -> _Roi:
        """(r0, r1, c0, c1) of the detection's box (one margin wider) and its mask there (uint8 0/1)."""
        height, width = frame.shape
        m = self.params.edge_margin_px
        x0, y0, x1, y1 = det.bbox_xyxy
        c0, r0 = max(0, math.floor(x0) - m), max(0, math.floor(y0) - m)
        c1, r1 = min(width, math.ceil(x1) + m), min(height, math.ceil(y1) + m)
        if det.mask is not None:
            roi_mask = det.mask[r0:r1, c0:c1].astype(np.uint8)
        else:
            roi_mask = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
            roi_mask[
                max(0, math.floor(y0)) - r0 : math.ceil(y1) - r0, max(0, math.floor(x0)) - c0 : math.ceil(x1) - c0
            ] = 1
        return _Roi(r0, r1, c0, c1, roi_mask)

    def _estimate_one(self, frame: Frame, det: Detection, model: ObjectModel) -> PoseHypothesis | None:
        p = self.params
        intr = frame.intrinsics
        depth = frame.depth
        assert depth is not None
        geo = planar_frame(model)
        ref_from_cam = ref_from_cam_rotation(frame.base_from_cam)
        diag: dict[str, Any] = {"reference": "base" if frame.base_from_cam is not None else "camera looking down"}
        roi = self._roi(frame, det)
        fit = self._inclination_fit(frame, roi, ref_from_cam)  # 1.-2. the inclination lines as one plane
        matched = "center_px" in det.extra
        center = _center_pixel(det, roi)
        if not np.all(np.isfinite(center)):
            return None
        z_med = _window_depth(depth, frame.shape, center, p.center_window_px)
        diag["depth_center_m"] = z_med
        top = _top_plane(fit, z_med, center, intr, ref_from_cam, geo.half_thickness_m)  # 4. n · x = d
        if top is None:
            return None
        diag["plane_fit"] = top.how
        theta, diag["angle_source"] = _image_angle(det, roi.mask, geo)  # 5. r_z
        place = self._placement(center, theta, top, intr)
        if place is None:
            return None
        diag["center_source"] = "matcher" if matched else "mask centroid" if roi.mask.any() else "box centre"
        if diag["center_source"] == "mask centroid":  # the pixel sees the top-face centroid, not the centre
            place.offset_xy = geo.top_centroid_xy
        if fit is not None and (p.refine_on_plane or not matched):  # 7. refinement on the fitted plane
            self._refine_on_plane(frame, roi, det, geo, fit, top, place, diag)
        cam_from_obj, euler, slope_x, slope_y = _compose(fit, place, ref_from_cam, geo)  # 3. r_x, r_y
        diag.update(
            {
                "r_xyz_deg": np.degrees(euler).tolist(),
                "inclination_x_deg": math.degrees(math.atan(slope_x)),
                "inclination_y_deg": math.degrees(math.atan(slope_y)),
                "center_px": center.tolist(),
            }
        )
        return PoseHypothesis(
            obj_id=model.obj_id,
            cam_from_obj=cam_from_obj,
            score=det.score,
            detection=det,
            diagnostics=PoseDiagnostics(
                fit_error=None if fit is None else fit.rms_m,
                inlier_ratio=None if fit is None else fit.inliers / max(fit.samples, 1),
                iterations=None if fit is None else fit.iterations,
                converged=fit is not None,
                extra=diag,
            ),
        )

    def _inclination_fit(self, frame: Frame, roi: _Roi, ref_from_cam: np.ndarray) -> HeightPlane | None:
        """Steps 1–2: the eroded particle's depth samples, in the reference frame, fitted as one robust plane."""
        p = self.params
        depth = frame.depth
        assert depth is not None
        roi_depth = depth[roi.r0 : roi.r1, roi.c0 : roi.c1]
        m = p.edge_margin_px
        if m > 0:
            inner = cv2.erode(roi.mask, _square(m), borderType=cv2.BORDER_CONSTANT, borderValue=0)
        else:
            inner = roi.mask
        s = p.sample_stride_px
        rows, cols = np.nonzero((inner[::s, ::s] > 0) & (roi_depth[::s, ::s] > 0))
        rows, cols = rows * s + roi.r0, cols * s + roi.c0
        samples = _rays_at(rows, cols, frame.intrinsics) * depth[rows, cols, None].astype(np.float64)
        fit = fit_height_plane(
            samples @ ref_from_cam.T, iterations=p.fit_iterations, k_sigma=p.k_sigma, min_residual_m=p.min_residual_m
        )
        return None if fit is not None and fit.inliers < p.min_samples else fit

    def _placement(self, center: np.ndarray, theta: float, top: _TopPlane, intr: CameraIntrinsics) -> _Placement | None:
        """Step 5: the centre pixel and an image step along ``theta`` back-projected onto the mid-plane."""
        step = self.params.direction_step_px * np.array([math.cos(theta), math.sin(theta)])
        rays = pixel_ray(np.stack([center, center + step]), intr)
        p_center = _intersect(rays[0], top.n_cam, top.d_mid)
        p_ahead = _intersect(rays[1], top.n_cam, top.d_mid)
        if p_center is None or p_ahead is None:
            return None
        x_cam = p_ahead - p_center
        x_cam /= np.linalg.norm(x_cam)
        return _Placement(p_center, x_cam, np.zeros(2))

    def _top_face_points(self, frame: Frame, roi: _Roi, fit: HeightPlane, top: _TopPlane) -> np.ndarray:
        """(N, 3) camera-frame points of the top face: mask pixels (grown by ``rim_px``) on the plane and
        those without depth (dropouts), each placed where its ray meets the plane (depth noise does not move it)."""
        p = self.params
        intr = frame.intrinsics
        depth = frame.depth
        assert depth is not None
        r0, c0 = roi.r0, roi.c0
        around = cv2.dilate(roi.mask, _square(p.rim_px)) if p.rim_px > 0 else roi.mask
        tol = max(p.k_sigma * fit.rms_m, p.min_residual_m)
        t = p.refine_stride_px
        fr, fc = np.nonzero(around[::t, ::t])
        fr, fc = fr * t, fc * t
        z_obs = depth[r0 : roi.r1, c0 : roi.c1][fr, fc]
        if intr.distortion is None:
            x = (fc + (c0 - intr.cx)) / intr.fx
            y = (fr + (r0 - intr.cy)) / intr.fy
        else:
            x, y = _rays_at(fr + r0, fc + c0, intr)[:, :2].T
        n_cam, d_top = top.n_cam, top.d_top
        n_dot_ray = n_cam[0] * x + n_cam[1] * y + n_cam[2]
        on_plane = np.abs(n_dot_ray * z_obs - d_top) <= tol
        on_top = np.where(z_obs > 0, on_plane, roi.mask[fr, fc] > 0)
        scale = d_top / n_dot_ray[on_top]
        return np.stack([scale * x[on_top], scale * y[on_top], scale]).T  # (N, 3), a view of (3, N) rows

    def _refine_on_plane(
        self,
        frame: Frame,
        roi: _Roi,
        det: Detection,
        geo: PlanarFrame,
        fit: HeightPlane,
        top: _TopPlane,
        place: _Placement,
        diag: dict[str, Any],
    ) -> None:
        """Step 7: move ``place`` to the top face's perspective-free centroid and principal axis (in place).

        The matched values bound the corrections (``max_center_refine_m``, ``max_yaw_refine_deg``)
        and decide the 180° ambiguity; without a matched centre the centroid is the centre.
        """
        p = self.params
        matched = "center_px" in det.extra
        pts = self._top_face_points(frame, roi, fit, top)
        if len(pts) < p.min_samples:
            return
        centroid, psi = surface_moments(pts, top.n_cam, top.d_top, place.x_cam)
        turn = _wrap_half(psi - geo.principal_angle_rad)
        if geo.elongation >= p.min_elongation and (
            det.angle_rad is None or abs(turn) <= math.radians(p.max_yaw_refine_deg)
        ):
            e2 = np.cross(top.n_cam, place.x_cam)
            place.x_cam = math.cos(turn) * place.x_cam + math.sin(turn) * e2
            diag["angle_source"] += ", refined on the plane"
            diag["yaw_refinement_deg"] = math.degrees(turn)
        moved = centroid - geo.half_thickness_m * top.n_cam
        if not matched or np.linalg.norm(moved - place.center_cam) <= p.max_center_refine_m:
            diag["center_refinement_m"] = float(np.linalg.norm(moved - place.center_cam)) if matched else None
            place.center_cam = moved
            place.offset_xy = geo.top_centroid_xy
            diag["center_source"] = "top-face centroid on the plane"
