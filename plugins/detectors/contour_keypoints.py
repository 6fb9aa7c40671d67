"""Classical keypoints of a flat part from depth: support plane, top face, corners by shape (paper 002, § 5.1).

Paper 002 finds the brake plate's four outline corners and reference point with YOLO-v8-pose;
this detector finds them without training. A RANSAC support plane
(:func:`posekit.geometry.planes.fit_planes_ransac`), the parts standing above it, each part's
top face as its own plane, the face outline's hull vertices matched to the model's corners by a
batched 2-D rigid fit, then a plate-to-image homography refined onto the sub-pixel edge of the
face; the other keypoints are the homography's images. Rationale and accuracy:
docs/methods/002.md, ``detectors.contour_keypoints``.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
from pydantic import Field

from posekit.geometry.camera import pixel_rays
from posekit.geometry.planes import fit_planes_ransac
from posekit.geometry.plate import PlateTemplate, PlateTemplates, apply_homographies, homography_jacobian
from posekit.lazy import lazy_module
from posekit.stages import Detector, Models, StageParams
from posekit.types import Detection, Frame

cv2 = lazy_module("cv2")

__all__ = ["ContourKeypointDetector"]


def _sample(image: np.ndarray, uv: np.ndarray, cap: float) -> np.ndarray:
    """Nearest-pixel values of ``image`` at ``uv: (..., 2)``, ``cap`` outside the image or for NaN."""
    h, w = image.shape
    finite = np.isfinite(uv).all(axis=-1)
    col = np.where(finite, np.rint(np.nan_to_num(uv[..., 0])), -1).astype(np.int64)
    row = np.where(finite, np.rint(np.nan_to_num(uv[..., 1])), -1).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    vals = image[np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)]
    return np.where(inside, np.minimum(vals, cap), cap)


def _plane_basis(normal: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal in-plane axes b1, b2 with b1 × b2 = ``normal``."""
    b1 = np.cross(normal, [0.0, 1.0, 0.0] if abs(normal[1]) < 0.9 else [1.0, 0.0, 0.0])
    b1 /= np.linalg.norm(b1)
    return np.stack([b1, np.cross(normal, b1)])


def _on_plane(uv: np.ndarray, plane: np.ndarray, K_inv: np.ndarray) -> np.ndarray:
    """Camera-frame points (..., 3) where the rays of pixels ``uv: (..., 2)`` meet ``plane`` (n·x + d = 0)."""
    rays = np.concatenate([uv, np.ones((*uv.shape[:-1], 1))], axis=-1) @ K_inv.T
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = -plane[3] / (rays @ plane[:3])
    return rays * scale[..., None]


def match_corners(
    template: PlateTemplate,
    contour: np.ndarray,
    plane: np.ndarray,
    K: np.ndarray,
    *,
    epsilon_px: float,
    cap_px: float,
    max_residual_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """Which hull vertices of ``contour: (N, 2)`` px are the template's corners, in its corner order.

    Every ordered choice of four candidate vertices (both directions along the hull) is placed on the
    face ``plane`` (camera frame, n towards the camera) by back-projection, and the template's corners
    are fitted to them by a 2-D rigid motion in that plane (batched Kabsch: a proper rotation, so a
    mirrored assignment cannot fit, and the true size, so a wrong one leaves a residual). The model
    outline, moved by each fit and projected with ``K``, is scored by the mean distance to the
    contour (a distance transform of the contour, capped at ``cap_px``).

    Returns:
        (corners (4, 2) px, candidate polygon (n, 2) px, indices (4,) of the corners in it, mean
        outline distance px), or None when there is no acceptable assignment.
    """
    hull = cv2.convexHull(contour.reshape(-1, 1, 2).astype(np.int32)).reshape(-1, 2)
    cand = cv2.approxPolyDP(hull.reshape(-1, 1, 2), epsilon_px, True).reshape(-1, 2).astype(np.float64)
    n = len(cand)
    if n < 4:
        return None
    combos = np.array(list(itertools.combinations(range(n), 4)))  # cyclic order kept
    shifts = np.array([np.roll(np.arange(4), -s) for s in range(4)])
    order = combos[:, shifts].reshape(-1, 4)  # (C*4, 4): which candidate plays corner 0..3
    order = np.concatenate([order, order[:, ::-1]])  # both directions along the hull
    K_inv = np.linalg.inv(K)
    normal = plane[:3] / np.linalg.norm(plane[:3])
    basis = _plane_basis(normal)
    points = _on_plane(cand, plane, K_inv)  # (n, 3)
    origin = points.mean(axis=0)
    q = (points - origin) @ basis.T  # (n, 2) plane coordinates
    Q = q[order]  # (M, 4, 2)
    C = template.corners_2d
    c_mean, q_mean = C.mean(axis=0), Q.mean(axis=1)
    S = np.einsum("ia,mib->mab", C - c_mean, Q - q_mean[:, None, :])  # (M, 2, 2)
    theta = np.arctan2(S[:, 0, 1] - S[:, 1, 0], S[:, 0, 0] + S[:, 1, 1])
    cos, sin = np.cos(theta), np.sin(theta)
    R = np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], -2)  # (M, 2, 2)
    t = q_mean - np.einsum("mab,b->ma", R, c_mean)
    fitted = np.einsum("mab,ib->mia", R, C) + t[:, None, :]
    residual = np.sqrt(((fitted - Q) ** 2).sum(-1).mean(-1))
    ok = residual < max_residual_m
    if not ok.any():
        return None
    R, t, order, residual = R[ok], t[ok], order[ok], residual[ok]
    outline_plane = np.einsum("mab,pb->mpa", R, template.outline) + t[:, None, :]  # (M, P, 2)
    outline_cam = origin + outline_plane @ basis  # (M, P, 3)
    z = outline_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (outline_cam[..., :2] / z[..., None]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    uv[z <= 0] = np.nan
    lo = np.floor(contour.min(axis=0)).astype(int) - int(cap_px) - 1
    size = np.ceil(contour.max(axis=0)).astype(int) + int(cap_px) + 2 - lo
    edge = np.full((size[1], size[0]), 255, np.uint8)
    cv2.polylines(edge, [(contour - lo).reshape(-1, 1, 2).astype(np.int32)], True, 0, 1)
    dist = cv2.distanceTransform(edge, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    cost = _sample(dist, uv - lo, cap_px).mean(axis=1)
    best = int(np.argmin(cost))
    return cand[order[best]], cand, order[best], float(cost[best])


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32 signed distance to the edge of ``mask``: < 0 inside, > 0 outside, 0 half-way between
    the last pixel centre inside and the first outside (where a mask sampled at pixel centres puts the edge)."""
    m = mask.astype(np.uint8)
    d_in = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d_out = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.where(m > 0, 0.5 - d_in, d_out - 0.5).astype(np.float32)


def _bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``image`` sampled bilinearly at ``uv: (N, 2)`` (clamped at the border)."""
    h, w = image.shape
    u = np.clip(uv[:, 0], 0.0, w - 1.001)
    v = np.clip(uv[:, 1], 0.0, h - 1.001)
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    top = image[v0, u0] * (1 - fu) + image[v0, u0 + 1] * fu
    bottom = image[v0 + 1, u0] * (1 - fu) + image[v0 + 1, u0 + 1] * fu
    return top * (1 - fv) + bottom * fv


def fit_outline(outline: np.ndarray, sdf: np.ndarray, H0: np.ndarray, *, max_residual_px: float) -> np.ndarray:
    """The homography (3, 3) that puts ``outline: (P, 2)`` (plane coordinates) on the zero level of ``sdf``.

    Least squares (scipy, soft-L1 beyond ``max_residual_px``, analytic Jacobian from the gradient of
    ``sdf``) on the 8 entries of H (h33 = 1), from ``H0``; the sub-pixel edge of the signed distance
    makes the fit unbiased by the pixel grid.
    """
    from scipy.optimize import least_squares

    H0 = H0 / H0[2, 2]
    scale = np.abs(outline).max()
    T = np.diag([1.0 / scale, 1.0 / scale, 1.0])  # outline to unit size: well-scaled parameters
    Hn0 = H0 @ np.linalg.inv(T)
    x, y = outline[:, 0] / scale, outline[:, 1] / scale
    pts = np.stack([x, y, np.ones_like(x)], axis=1)
    grad_v, grad_u = np.gradient(sdf)

    def project(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hom = pts @ np.append(h, 1.0).reshape(3, 3).T
        return hom[:, :2] / hom[:, 2:3], hom[:, 2]

    def residuals(h: np.ndarray) -> np.ndarray:
        return _bilinear(sdf, project(h)[0])

    def jacobian(h: np.ndarray) -> np.ndarray:
        uv = project(h)[0]
        return homography_jacobian(h, pts[:, :2], np.stack([_bilinear(grad_u, uv), _bilinear(grad_v, uv)], axis=1))

    fit = least_squares(
        residuals, Hn0.ravel()[:8], jac=jacobian, loss="soft_l1", f_scale=max_residual_px, x_scale="jac"
    )
    return np.append(fit.x, 1.0).reshape(3, 3) @ T


class ContourKeypointDetector(Detector):
    """Flat parts above the support: top face by depth → corners ordered by a rigid outline fit → sub-pixel refit."""

    class Params(StageParams):
        camera_height_m: float | None = Field(
            0.75, gt=0, description="camera height above the support, m (paper 002 § 3: 750 mm); None: any depth"
        )
        support_window: float = Field(
            0.3, gt=0, lt=1, description="support plane sought at depths within ± this fraction of camera_height_m"
        )
        plane_distance_m: float = Field(
            0.003,
            gt=0,
            description="RANSAC inlier distance of the support and face planes, m (D435: σ ≈ 1.2 mm at 0.75 m)",
        )
        min_height_m: float = Field(
            0.004, gt=0, description="least height of a part above the support, m: half the 8 mm plate (paper 002 § 6)"
        )
        plane_sample_stride: int = Field(
            4, ge=1, le=64, description="pixel stride of the points used for the support RANSAC"
        )
        ransac_iterations: int = Field(200, ge=10, le=100_000, description="plane hypotheses scored per RANSAC")
        area_ratio: tuple[float, float] = Field(
            (0.5, 1.6), description="(min, max) face area in px over the model's projected face area (dropout, tilt)"
        )
        approx_epsilon_px: float = Field(
            1.5, gt=0, description="cv2.approxPolyDP tolerance on the hull that gives the candidate corners, px"
        )
        max_corner_residual_m: float = Field(
            0.006, gt=0, description="largest RMS misfit of the model's corners to the candidates on the face plane, m"
        )
        max_outline_error_px: float = Field(
            3.0,
            gt=0,
            description="largest mean distance of the fitted model outline to the contour, px (also the score scale)",
        )
        subpix_window_px: int = Field(
            0, ge=0, le=64, description="cv2.cornerSubPix half window on the grey image, px (0: off)"
        )
        max_subpix_shift_px: float = Field(
            1.0, ge=0, description="corners moved farther than this by cornerSubPix are restored, px"
        )

    requires = frozenset({"depth", "mesh", "keypoints"})

    def __init__(self, params: Any = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._template = PlateTemplates()

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        p = self.params
        templates = {obj_id: self._template(m) for obj_id, m in models.items()}
        if not templates:
            return []
        intr = frame.intrinsics
        depth = np.asarray(frame.depth, dtype=np.float64)
        rays = pixel_rays(intr)
        rng = self.rng(frame)
        s = p.plane_sample_stride
        z_s, rays_s = depth[::s, ::s], rays[::s, ::s]
        support = self._support_plane(z_s, rays_s, rng)
        if support is None:
            return []
        max_height = 1.2 * max(m.diameter for m in models.values())
        # coarse parts on the strided grid, then each one at full resolution in its box
        height_s = (rays_s @ support[:3]) * z_s + support[3]  # n·x + d, > 0 towards the camera
        fg_s = ((z_s > 0) & (height_s > p.min_height_m) & (height_s < max_height)).astype(np.uint8)
        count, labels_s, stats_s, _ = cv2.connectedComponentsWithStats(fg_s, connectivity=8)
        grey = None if frame.rgb is None else cv2.cvtColor(np.ascontiguousarray(frame.rgb), cv2.COLOR_RGB2GRAY)
        focal2 = intr.fx * intr.fy
        areas = [t.area_m2 for t in templates.values()]
        out: list[Detection] = []
        H, W = frame.shape
        for label in range(1, count):
            area_px = stats_s[label, cv2.CC_STAT_AREA] * s * s
            z_med = float(np.median(z_s[labels_s == label]))
            # loose pre-filter: the face is tilted by an unknown angle and may have dropout holes
            lo, hi = 0.2 * min(areas) * focal2 / z_med**2, 2.0 * p.area_ratio[1] * max(areas) * focal2 / z_med**2
            if not lo <= area_px <= hi:
                continue
            x, y, w, h = stats_s[label, :4]
            pad = 2 + max(w, h) // 2  # the coarse grid may miss a dropped-out end of the part
            x0, y0 = max(0, (x - pad) * s), max(0, (y - pad) * s)
            x1, y1 = min(W, (x + w + pad) * s), min(H, (y + h + pad) * s)
            roi = (slice(y0, y1), slice(x0, x1))
            seed_rows, seed_cols = np.nonzero(labels_s == label)
            seeds = (seed_rows * s - y0, seed_cols * s - x0)  # the coarse part's pixels, in the box
            found = self._face(depth[roi], rays[roi], support, max_height, seeds, rng)
            if found is None:
                continue
            face, face_plane = found
            det = self._detect_part(frame, face, face_plane, (x0, y0), templates, models, grey, focal2)
            if det is not None and not any(_overlap(det.mask, o.mask) > 0.5 for o in out):  # one part, two boxes
                out.append(det)
        return sorted(out, key=lambda d: -d.score)

    def _support_plane(self, z: np.ndarray, rays: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
        p = self.params
        valid = z > 0
        if p.camera_height_m is not None:
            valid &= np.abs(z - p.camera_height_m) < p.support_window * p.camera_height_m
        pts = rays[valid] * z[valid][:, None]
        if len(pts) < 50:
            return None
        planes = fit_planes_ransac(
            pts, rng, max_planes=1, distance_m=p.plane_distance_m, min_fraction=0.05, iterations=p.ransac_iterations
        )
        return planes[0] if planes else None

    def _face(
        self,
        depth: np.ndarray,
        rays: np.ndarray,
        support: np.ndarray,
        max_height: float,
        seeds: tuple[np.ndarray, np.ndarray],
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The part in a box that holds most ``seeds`` (rows, cols) and its dominant plane.

        Returns (face mask (h, w) bool with its holes closed, plane (4,)), or None.

        Pixels without depth (a specular plate drops out in patches) count as foreground when the
        closing of the foreground covers them, never otherwise.
        """
        p = self.params
        valid = depth > 0
        kernel = np.ones((5, 5), np.uint8)
        height = (rays @ support[:3]) * depth + support[3]
        fg = valid & (height > p.min_height_m) & (height < max_height)
        fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool) & (fg | ~valid)
        fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        count, labels, _, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
        votes = np.bincount(labels[seeds], minlength=count)[1:]
        if count < 2 or votes.max() == 0:
            return None
        comp = labels == 1 + int(np.argmax(votes))  # not the largest: a rail may share the box
        pts = rays[comp & valid] * depth[comp & valid][:, None]
        if len(pts) < 10:
            return None
        planes = fit_planes_ransac(
            pts, rng, max_planes=1, distance_m=p.plane_distance_m, min_fraction=0.2, iterations=p.ransac_iterations
        )
        if not planes:
            return None
        plane = planes[0]
        on = comp & valid & (np.abs((rays @ plane[:3]) * depth + plane[3]) < p.plane_distance_m)
        on = cv2.morphologyEx(on.astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool) & (on | (comp & ~valid))
        contours, _ = cv2.findContours(on.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not contours:
            return None
        filled = np.zeros(on.shape, np.uint8)
        cv2.drawContours(filled, [max(contours, key=cv2.contourArea)], -1, 1, thickness=cv2.FILLED)
        return filled.astype(bool), plane

    def _detect_part(
        self,
        frame: Frame,
        face: np.ndarray,
        plane: np.ndarray,
        offset: tuple[int, int],
        templates: dict[int, PlateTemplate],
        models: Models,
        grey: np.ndarray | None,
        focal2: float,
    ) -> Detection | None:
        p = self.params
        intr = frame.intrinsics
        ys, xs = np.nonzero(face)
        area_px = float(len(xs))
        centre_uv = np.array([xs.mean() + offset[0], ys.mean() + offset[1]])
        ray = np.array([(centre_uv[0] - intr.cx) / intr.fx, (centre_uv[1] - intr.cy) / intr.fy, 1.0])
        z_centre = -plane[3] / float(plane[:3] @ ray)  # where the centre ray meets the face plane
        cos_tilt = abs(float(plane[:3] @ ray)) / np.linalg.norm(ray)
        contours, _ = cv2.findContours(face.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        contour = max(contours, key=cv2.contourArea).reshape(-1, 2) + np.array(offset)
        best: tuple[float, int, Any] | None = None
        for obj_id, template in templates.items():
            expected = template.area_m2 * focal2 / z_centre**2 * cos_tilt
            if not p.area_ratio[0] <= area_px / expected <= p.area_ratio[1]:
                continue
            match = match_corners(
                template,
                contour,
                plane,
                intr.K,
                epsilon_px=p.approx_epsilon_px,
                cap_px=4 * p.max_outline_error_px,
                max_residual_m=p.max_corner_residual_m,
            )
            if match is None or match[3] > p.max_outline_error_px:
                continue
            if best is None or match[3] < best[0]:
                best = (match[3], obj_id, match)
        if best is None:
            return None
        cost, obj_id, (corners, _, _, _) = best
        template = templates[obj_id]
        H0, _ = cv2.findHomography(template.corners_2d, corners.astype(np.float64), 0)
        sdf = signed_distance(face)
        H_roi = fit_outline(template.outline, sdf, _shift(-np.asarray(offset)) @ H0, max_residual_px=1.0)
        fit_rms = float(np.sqrt(np.mean(_bilinear(sdf, apply_homographies(H_roi[None], template.outline)[0]) ** 2)))
        H = _shift(offset) @ H_roi
        corners = apply_homographies(H[None], template.corners_2d)[0]
        if grey is not None and p.subpix_window_px > 0:
            corners = self._subpix(grey, corners)
            H, _ = cv2.findHomography(template.corners_2d, corners, 0)
        keypoints = apply_homographies(H[None], template.keypoints_2d)[0]
        keypoints[template.corner_index] = corners
        mask = np.zeros(frame.shape, bool)
        mask[offset[1] : offset[1] + face.shape[0], offset[0] : offset[0] + face.shape[1]] = face
        box = np.array([xs.min() + offset[0], ys.min() + offset[1], xs.max() + offset[0] + 1, ys.max() + offset[1] + 1])
        centre_2d = (models[obj_id].center - template.origin) @ template.basis.T
        axis_2d = template.basis @ np.array([1.0, 0.0, 0.0])
        ends = apply_homographies(H[None], centre_2d + np.outer([-1e-3, 1e-3], axis_2d))[0]
        du, dv = ends[1] - ends[0]
        angle = float(np.arctan2(dv, du))
        return Detection(
            obj_id=obj_id,
            score=float(np.clip(1.0 - cost / p.max_outline_error_px, 0.0, 1.0)),
            bbox_xyxy=box.astype(float),
            mask=mask,
            keypoints=keypoints,
            angle_rad=angle,
            extra={"outline_error_px": cost, "outline_fit_rms_px": fit_rms, "face_area_px": int(area_px)},
        )

    def _subpix(self, grey: np.ndarray, corners: np.ndarray) -> np.ndarray:
        p = self.params
        pts = corners.astype(np.float32).reshape(-1, 1, 2).copy()
        win = (p.subpix_window_px, p.subpix_window_px)
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
        refined = cv2.cornerSubPix(grey, pts, win, (-1, -1), criteria).reshape(-1, 2).astype(np.float64)
        moved = np.linalg.norm(refined - corners, axis=1) > p.max_subpix_shift_px
        refined[moved] = corners[moved]
        return refined

    @staticmethod
    def contract_scene() -> Any:
        """The brake plate lying on a table 0.75 m under the camera (the default box scene has no keypoints)."""
        from posekit.testing.scenes import default_plate_scene

        return default_plate_scene()


def _overlap(a: np.ndarray | None, b: np.ndarray | None) -> float:
    """Intersection over the smaller of two masks."""
    if a is None or b is None:
        return 0.0
    return float((a & b).sum() / max(1, min(a.sum(), b.sum())))


def _shift(offset: Any) -> np.ndarray:
    """(3, 3) translation of image coordinates by ``offset`` (2,) px."""
    out = np.eye(3)
    out[:2, 2] = offset
    return out
