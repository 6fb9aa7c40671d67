"""A flat part's face as a 2-D template, and the homographies that put it in an image.

The template (:func:`plate_template`) is the face that holds a model's keypoints: its plane, its
outer outline (the mesh silhouette projected onto the plane) and the keypoints in plane
coordinates. A plane-to-image homography then places the whole outline from four or more
keypoints. :func:`fit_face_to_edges` refines such a homography until the outline lies on the
image's intensity edges (moving-edge search along the outline normals, :mod:`posekit.geometry.edges`,
then a robust point-to-line fit), which turns keypoints a few pixels off into sub-pixel ones.
Used by ``detectors.contour_keypoints`` and ``detectors.onnx_keypoints``; rationale and accuracy
in docs/methods/002.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from posekit.errors import InputError
from posekit.geometry.edges import edge_offsets
from posekit.geometry.keypoints import signed_area
from posekit.geometry.planes import principal_plane
from posekit.lazy import lazy_module
from posekit.types import ObjectModel

cv2 = lazy_module("cv2")

__all__ = [
    "EdgeFit",
    "PlateTemplate",
    "PlateTemplates",
    "PoseEdgeFit",
    "apply_homographies",
    "fit_face_to_edges",
    "fit_keypoints_to_edges",
    "fit_plate_pose_to_edges",
    "homography_jacobian",
    "plate_template",
]

_RASTER_M = 2.5e-4  # model outline raster, metres per pixel
_OUTLINE_STEP_M = 1e-3  # spacing of the outline samples


@dataclass(frozen=True)
class PlateTemplate:
    """A model's flat face in its own 2-D frame (metres).

    Attributes:
        origin: (3,) a point of the keypoints' plane, object frame.
        basis: (2, 3) in-plane unit axes e1, e2; e1 × e2 is the outward normal.
        normal: (3,) outward unit normal of the face.
        outline: (P, 2) outer outline samples, counter-clockwise seen from outside.
        area_m2: area enclosed by the outline.
        corner_index: (4,) indices of the corner keypoints, in counter-clockwise order.
        corners_2d: (4, 2) their plane coordinates.
        keypoints_2d: (K, 2) plane coordinates of all keypoints.
        thickness_m: depth of the body behind the face (a plate: the outline swept this far back).
    """

    origin: np.ndarray
    basis: np.ndarray
    normal: np.ndarray
    outline: np.ndarray
    area_m2: float
    corner_index: np.ndarray
    corners_2d: np.ndarray
    keypoints_2d: np.ndarray
    thickness_m: float

    @property
    def obj_from_plane(self) -> np.ndarray:
        """(4, 4) the plane frame (x = e1, y = e2, z = the outward normal, origin on the face) in the object frame."""
        out = np.eye(4)
        out[:3, :3] = np.stack([self.basis[0], self.basis[1], self.normal], axis=1)
        out[:3, 3] = self.origin
        return out


def plate_template(model: ObjectModel, *, planarity_tolerance_m: float = 1e-3) -> PlateTemplate:
    """The face template of ``model`` from its keypoints and mesh (see the module docstring).

    Raises:
        InputError: no keypoints, non-coplanar keypoints, or not exactly four on the outline.
    """
    where = f"model {model.obj_id}"
    if "keypoints" not in model.annotations:
        raise InputError(f"{where}: annotations.keypoints: missing")
    kps = np.asarray(model.annotations["keypoints"], dtype=np.float64).reshape(-1, 3)
    if len(kps) < 4:
        raise InputError(f"{where}: annotations.keypoints: need at least 4 (the face corners), got {len(kps)}")
    origin, vt, rms = principal_plane(kps)
    if rms > planarity_tolerance_m:
        raise InputError(f"{where}: annotations.keypoints: not coplanar ({rms * 1e3:.3g} mm RMS off their plane)")
    normal = vt[2]
    if (model.vertices.mean(axis=0) - origin) @ normal > 0:  # the body lies behind the face
        normal = -normal
    e1 = np.array([1.0, 0.0, 0.0]) - normal * normal[0]
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.array([0.0, 1.0, 0.0]) - normal * normal[1]
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    basis = np.stack([e1, e2])
    # silhouette of the mesh projected onto the plane, rasterised (y up -> row = -y)
    verts_2d = (model.vertices - origin) @ basis.T
    lo = verts_2d.min(axis=0) - 4 * _RASTER_M
    size = np.ceil((verts_2d.max(axis=0) + 4 * _RASTER_M - lo) / _RASTER_M).astype(int)
    raster = np.zeros((size[1], size[0]), np.uint8)
    px = np.round((verts_2d - lo) / _RASTER_M * 16).astype(np.int32)  # 4 fractional bits
    px[:, 1] = size[1] * 16 - 1 - px[:, 1]
    cv2.fillPoly(raster, list(px[model.faces]), 255, lineType=cv2.LINE_8, shift=4)
    contours, _ = cv2.findContours(raster, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    ring = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    ring = np.stack([ring[:, 0], size[1] - 1 - ring[:, 1]], axis=1) * _RASTER_M + lo
    if signed_area(ring) < 0:
        ring = ring[::-1]
    step = max(1, round(_OUTLINE_STEP_M / _RASTER_M))
    outline = ring[::step]
    kps_2d = (kps - origin) @ basis.T
    dist = np.linalg.norm(kps_2d[:, None, :] - ring[None, :, :], axis=2).min(axis=1)
    corner_index = np.flatnonzero(dist < max(1e-3, 3 * _RASTER_M))
    if len(corner_index) != 4:
        raise InputError(
            f"{where}: annotations.keypoints: contour_keypoints needs exactly 4 keypoints on the outline "
            f"(the face corners), found {len(corner_index)}"
        )
    centre = kps_2d[corner_index].mean(axis=0)
    polar = np.arctan2(*(kps_2d[corner_index] - centre).T[::-1])
    corner_index = corner_index[np.argsort(polar)]  # counter-clockwise
    return PlateTemplate(
        origin=origin,
        basis=basis,
        normal=normal,
        outline=outline,
        area_m2=float(abs(signed_area(ring))),
        corner_index=corner_index,
        corners_2d=kps_2d[corner_index],
        keypoints_2d=kps_2d,
        thickness_m=float(max(0.0, ((origin - model.vertices) @ normal).max())),
    )


class PlateTemplates:
    """:func:`plate_template` per model, computed once (a model replaced under the same obj_id is re-read)."""

    def __init__(self) -> None:
        self._cache: dict[int, tuple[ObjectModel, PlateTemplate]] = {}

    def __call__(self, model: ObjectModel) -> PlateTemplate:
        cached = self._cache.get(model.obj_id)
        if cached is None or cached[0] is not model:
            cached = (model, plate_template(model))
            self._cache[model.obj_id] = cached
        return cached[1]


def apply_homographies(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points: (P, 2)`` mapped by each of ``H: (M, 3, 3)`` → (M, P, 2) (NaN/inf where w ≤ 0)."""
    hom = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ np.transpose(H, (0, 2, 1))  # (M, P, 3)
    w = hom[..., 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = hom[..., :2] / w
    return np.where(w > 1e-12, out, np.nan)


def homography_jacobian(h: np.ndarray, xy: np.ndarray, weights_uv: np.ndarray) -> np.ndarray:
    """d(weights_uv · π(H xy)) / dh of residuals that weigh the projected points' u and v.

    Args:
        h: (8,) the entries of H row by row, h33 = 1.
        xy: (N, 2) plane points.
        weights_uv: (N, 2) per-point (∂r/∂u, ∂r/∂v): an image gradient, or a line normal.

    Returns:
        (N, 8) Jacobian.
    """
    H = np.append(h, 1.0).reshape(3, 3)
    x, y = xy[:, 0], xy[:, 1]
    hom = np.stack([x, y, np.ones_like(x)], axis=1) @ H.T
    w = hom[:, 2]
    u, v = hom[:, 0] / w, hom[:, 1] / w
    gu, gv = weights_uv[:, 0], weights_uv[:, 1]
    back = -(gu * u + gv * v)
    return np.stack([gu * x, gu * y, gu, gv * x, gv * y, gv, back * x, back * y], axis=1) / w[:, None]


@dataclass(frozen=True)
class EdgeFit:
    """What :func:`fit_face_to_edges` returns.

    Attributes:
        H: (3, 3) the refined plane-to-image homography.
        inlier_fraction: share of the outline samples whose edge was found and fits within
            ``2 × loss_scale_px`` at the end.
        rms_px: RMS point-to-edge distance of those samples, px.
        polarity: +1 the face is darker than its surround (intensity rises outwards), -1 brighter.
    """

    H: np.ndarray
    inlier_fraction: float
    rms_px: float
    polarity: int


def _outline_normals(H: np.ndarray, outline: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(image points (P, 2), their outward unit normals (P, 2)) of the closed ``outline`` (P, 2) mapped by ``H``."""
    tangent = np.roll(outline, -1, axis=0) - np.roll(outline, 1, axis=0)
    x, y = outline[:, 0], outline[:, 1]
    hom = np.stack([x, y, np.ones_like(x)], axis=1) @ H.T
    w = hom[:, 2:3]
    uv = hom[:, :2] / w
    # Jacobian of π(H ·) at each point applied to the tangent: (H[:2, :2] − uv ⊗ H[2, :2]) t / w
    jt = (tangent @ H[:2, :2].T - uv * (tangent @ H[2, :2])[:, None]) / w
    jt /= np.maximum(np.linalg.norm(jt, axis=1, keepdims=True), 1e-12)
    outward = 1.0 if signed_area(uv) > 0 else -1.0  # the tangent turned clockwise points out of a CCW ring
    return uv, outward * np.stack([jt[:, 1], -jt[:, 0]], axis=1)


def _edge_targets(
    image: np.ndarray,
    uv: np.ndarray,
    normals: np.ndarray,
    radius_px: float,
    polarity: int,
    min_strength: float,
    min_gradient: float,
) -> tuple[np.ndarray, np.ndarray, int]:
    """(usable (P,) bool, edge points (P, 2) px, polarity): the strongest edge along each normal, kept when
    above ``min_gradient`` grey levels per px and ``min_strength`` × the median of those."""
    offsets, strength, polarity = edge_offsets(image, uv, normals, radius_px=radius_px, polarity=polarity)
    good = strength > min_gradient
    used = good & (strength > min_strength * np.median(strength[good])) if good.any() else good
    return used, uv + offsets[:, None] * normals, polarity


def fit_face_to_edges(
    grey: np.ndarray,
    H0: np.ndarray,
    outline: np.ndarray,
    *,
    radii_px: tuple[float, ...] = (4.0, 2.0, 1.5),
    iterations: int = 2,
    blur_px: float = 1.0,
    min_strength: float = 0.3,
    min_gradient: float = 2.0,
    loss_scale_px: float = 0.5,
) -> EdgeFit:
    """Refine a plane-to-image homography until the face outline lies on the image's edges.

    Each round projects ``outline`` with the current H, finds the strongest edge of the face's
    polarity within ± radius along each sample's normal (:func:`posekit.geometry.edges.edge_offsets`),
    drops samples weaker than ``min_strength`` × the median or ``min_gradient`` grey levels per px
    (noise), and solves the 8 entries of H for the
    least point-to-line distance to those edges (scipy ``least_squares``, soft-L1 at
    ``loss_scale_px``, analytic Jacobian). ``iterations`` rounds per radius, coarse to fine.

    Args:
        grey: (H, W) grey image, any dtype.
        H0: (3, 3) initial homography, plane metres → image px.
        outline: (P, 2) closed outline in plane coordinates (metres), e.g. ``PlateTemplate.outline``.

    Returns:
        :class:`EdgeFit`.
    """
    from scipy.optimize import least_squares

    image = np.asarray(grey, dtype=np.float32)
    if blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_px)
    scale = float(np.abs(outline).max())
    T = np.diag([1.0 / scale, 1.0 / scale, 1.0])  # outline to unit size: well-scaled parameters
    xy = outline / scale
    H = np.asarray(H0, dtype=np.float64) / H0[2, 2]
    polarity = 0
    used = np.zeros(len(outline), bool)
    dist = np.zeros(len(outline))
    for radius in radii_px:
        for _ in range(iterations):
            uv, normals = _outline_normals(H, outline)
            used, target, polarity = _edge_targets(image, uv, normals, radius, polarity, min_strength, min_gradient)
            if used.sum() < 8:
                return EdgeFit(H=H, inlier_fraction=0.0, rms_px=float("inf"), polarity=polarity)
            target, n, pts = target[used], normals[used], xy[used]

            def residuals(h: np.ndarray, target=target, n=n, pts=pts) -> np.ndarray:
                return ((apply_homographies(np.append(h, 1.0).reshape(1, 3, 3), pts)[0] - target) * n).sum(axis=1)

            def jacobian(h: np.ndarray, n=n, pts=pts) -> np.ndarray:
                return homography_jacobian(h, pts, n)

            Hn = H @ np.linalg.inv(T)
            fit = least_squares(
                residuals, (Hn / Hn[2, 2]).ravel()[:8], jac=jacobian, loss="soft_l1", f_scale=loss_scale_px,
                x_scale="jac",
            )  # fmt: skip
            H = np.append(fit.x, 1.0).reshape(3, 3) @ T
            dist = np.zeros(len(outline))
            dist[used] = residuals(fit.x)
    inliers = used & (np.abs(dist) < 2 * loss_scale_px)
    rms = float(np.sqrt(np.mean(dist[inliers] ** 2))) if inliers.any() else float("inf")
    return EdgeFit(H=H / H[2, 2], inlier_fraction=float(inliers.mean()), rms_px=rms, polarity=int(polarity))


_POSE_SCALE = np.array([1e-2, 1e-2, 1e-2, 1e-3, 1e-3, 1e-3])  # typical pose steps: 0.01 rad, 1 mm


@dataclass(frozen=True)
class PoseEdgeFit:
    """What :func:`fit_plate_pose_to_edges` returns.

    Attributes:
        cam_from_obj: (4, 4) the refined pose, metres.
        inlier_fraction: share of the searched outline samples (those not set aside as side face)
            whose edge was found and fits within ``2 × loss_scale_px`` at the end.
        rms_px: RMS point-to-edge distance of those samples, px.
        polarity: +1 the face is darker than its surround, -1 brighter.
        side_fraction: share of the outline set aside because the side face shows there.
    """

    cam_from_obj: np.ndarray
    inlier_fraction: float
    rms_px: float
    polarity: int
    side_fraction: float


def _plane_homographies(cam_from_plane: np.ndarray, K: np.ndarray, depth_m: float) -> np.ndarray:
    """(2, 3, 3) plane-to-image homographies of the face (z = 0) and of the back rim (z = -depth_m)."""
    R, t = cam_from_plane[:3, :3], cam_from_plane[:3, 3]
    face = K @ np.column_stack([R[:, 0], R[:, 1], t])
    back = K @ np.column_stack([R[:, 0], R[:, 1], t - depth_m * R[:, 2]])
    return np.stack([face, back])


def _pose_matrix(x: np.ndarray) -> np.ndarray:
    """(4, 4) pose of the (6,) rotation vector and translation ``x``."""
    out = np.eye(4)
    out[:3, :3] = cv2.Rodrigues(x[:3])[0]
    out[:3, 3] = x[3:]
    return out


def fit_plate_pose_to_edges(
    grey: np.ndarray,
    cam_from_obj0: np.ndarray,
    K: np.ndarray,
    template: PlateTemplate,
    *,
    radii_px: tuple[float, ...] = (4.0, 2.0, 1.5),
    iterations: int = 2,
    blur_px: float = 1.0,
    min_strength: float = 0.3,
    min_gradient: float = 2.0,
    loss_scale_px: float = 0.5,
    max_side_band_px: float = 3.0,
) -> PoseEdgeFit:
    """Refine a flat part's 6-DoF pose until its face outline lies on the image's edges (calibrated camera).

    :func:`fit_face_to_edges` with the pose, not a homography, as the unknown, which lets the fit
    know where the plate's side face shows. Tilted towards the camera, a plate shows a band of side
    face beyond its outline: there the silhouette is the back rim, the outline is the crease between
    face and side (often of little contrast), and the strongest edge may be either. Outline samples
    whose band (the back rim's projection beyond the outline, px, at the current pose; the body is
    taken as the outline swept ``template.thickness_m`` back) is wider than ``max_side_band_px`` are
    set aside; narrower bands blur into one edge and are kept. The other arguments are those of
    :func:`fit_face_to_edges`.

    Args:
        grey: (H, W) grey image, any dtype.
        cam_from_obj0: (4, 4) initial pose, metres.
        K: (3, 3) camera matrix of ``grey`` (undistorted).
        template: the part's :class:`PlateTemplate`.

    Returns:
        :class:`PoseEdgeFit`.
    """
    from scipy.optimize import least_squares

    image = np.asarray(grey, dtype=np.float32)
    if blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_px)
    K = np.asarray(K, dtype=np.float64)
    plane = template.obj_from_plane
    pose = np.asarray(cam_from_obj0, dtype=np.float64) @ plane  # cam_from_plane
    outline = template.outline
    outline_3d = np.column_stack([outline, np.zeros(len(outline))])
    polarity = 0
    used = side = np.zeros(len(outline), bool)
    dist = np.zeros(len(outline))
    for radius in radii_px:
        for _ in range(iterations):
            H = _plane_homographies(pose, K, template.thickness_m)
            uv, normals = _outline_normals(H[0], outline)
            side = ((apply_homographies(H[1:], outline)[0] - uv) * normals).sum(axis=1) > max_side_band_px
            used, target, polarity = _edge_targets(image, uv, normals, radius, polarity, min_strength, min_gradient)
            used &= ~side
            if used.sum() < 8:
                return PoseEdgeFit(cam_from_obj0, 0.0, float("inf"), polarity, float(side.mean()))
            cam_pts = outline_3d[used] @ pose[:3, :3].T + pose[:3, 3]
            fit = least_squares(
                _pose_residuals, np.zeros(6), jac=_pose_jacobian, loss="soft_l1", f_scale=loss_scale_px,
                x_scale=_POSE_SCALE, args=(cam_pts, target[used], normals[used], K),
            )  # fmt: skip
            pose = _pose_matrix(fit.x) @ pose
            dist = np.zeros(len(outline))
            dist[used] = _pose_residuals(np.zeros(6), outline_3d[used] @ pose[:3, :3].T + pose[:3, 3],
                                         target[used], normals[used], K)  # fmt: skip
    inliers = used & (np.abs(dist) < 2 * loss_scale_px)
    rms = float(np.sqrt(np.mean(dist[inliers] ** 2))) if inliers.any() else float("inf")
    return PoseEdgeFit(
        cam_from_obj=pose @ np.linalg.inv(plane),
        inlier_fraction=float(inliers.sum() / max(1, (~side).sum())),
        rms_px=rms,
        polarity=int(polarity),
        side_fraction=float(side.mean()),
    )


def _perturbed(v: np.ndarray, cam_pts: np.ndarray) -> np.ndarray:
    """(N, 3) camera points ``cam_pts`` moved by the small pose step ``v`` = (rotation vector, translation)."""
    return cam_pts @ cv2.Rodrigues(v[:3])[0].T + v[3:]


def _pose_residuals(v: np.ndarray, cam_pts: np.ndarray, target: np.ndarray, n: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N,) signed distances, px, along the normals ``n`` from the edges ``target`` to the projected points."""
    proj = _perturbed(v, cam_pts) @ K.T
    return ((proj[:, :2] / proj[:, 2:3] - target) * n).sum(axis=1)


def _pose_jacobian(v: np.ndarray, cam_pts: np.ndarray, target: np.ndarray, n: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 6) d residual / d (rotation vector, translation) of the left step ``v``."""
    X = _perturbed(v, cam_pts)
    proj = X @ K.T
    uv = proj[:, :2] / proj[:, 2:3]
    d_uv_dX = (K[None, :2, :] - uv[:, :, None] * K[None, 2:3, :]) / proj[:, 2, None, None]  # (N, 2, 3)
    d_dX = np.einsum("ni,nij->nj", n, d_uv_dX)
    # d(Exp(ω) Y)/dω = -[Exp(ω) Y]× J_l(ω), so the rotation row is ((X - τ) × dr/dX) J_l(ω)
    return np.concatenate([np.cross(X - v[3:], d_dX) @ _left_jacobian(v[:3]), d_dX], axis=1)


def _left_jacobian(omega: np.ndarray) -> np.ndarray:
    """(3, 3) left Jacobian of SO(3) at the rotation vector ``omega``."""
    theta = float(np.linalg.norm(omega))
    W = np.array([[0.0, -omega[2], omega[1]], [omega[2], 0.0, -omega[0]], [-omega[1], omega[0], 0.0]])
    if theta < 1e-8:
        return np.eye(3) + 0.5 * W
    return np.eye(3) + (1 - np.cos(theta)) / theta**2 * W + (theta - np.sin(theta)) / theta**3 * W @ W


def _initial_pose(keypoints_px: np.ndarray, template: PlateTemplate, K: np.ndarray) -> np.ndarray | None:
    """(4, 4) cam_from_obj from the finite keypoints (IPPE on the face plane), or None when it fails."""
    finite = np.isfinite(keypoints_px).all(axis=1)
    plane_pts = np.column_stack([template.keypoints_2d[finite], np.zeros(finite.sum())])
    ok, rvec, tvec = cv2.solvePnP(plane_pts, keypoints_px[finite], K, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok or not np.isfinite(tvec).all() or tvec[2, 0] <= 0:
        return None
    return _pose_matrix(np.concatenate([rvec.ravel(), tvec.ravel()])) @ np.linalg.inv(template.obj_from_plane)


def fit_keypoints_to_edges(
    grey: np.ndarray,
    keypoints_px: np.ndarray,
    template: PlateTemplate,
    K: np.ndarray | None = None,
    *,
    min_inliers: float = 0.5,
    max_shift_px: float = 16.0,
    max_side_band_px: float = 3.0,
    **fit: Any,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Keypoints of a flat face moved onto the image edges of its outline, or left where they were.

    From the finite ``keypoints_px: (K, 2)`` (at least 4), a homography refined by
    :func:`fit_face_to_edges`; then, given the camera matrix ``K``, its IPPE pose refined by
    :func:`fit_plate_pose_to_edges` (with ``max_side_band_px``; ``fit``: the keyword arguments the
    two share). The homography first: near face-on, a pose fit from a few degrees off would set
    aside a side that is not there, and with it the evidence against the tilt. The result is the
    last map's images of all template keypoints. It is rejected when under ``min_inliers`` of the
    searched outline lies on an edge or when it moves a keypoint more than ``max_shift_px``.

    Returns:
        ((K, 2) keypoints, report: ``edge_refined`` and, when a fit ran, ``edge_inlier_fraction``,
        ``edge_rms_px`` and, with ``K``, ``edge_side_fraction``).
    """
    finite = np.isfinite(keypoints_px).all(axis=1)
    if finite.sum() < 4:
        return keypoints_px, {"edge_refined": False}
    H0, _ = cv2.findHomography(template.keypoints_2d[finite], keypoints_px[finite], 0)
    if H0 is None:
        return keypoints_px, {"edge_refined": False}
    face_fit = fit_face_to_edges(grey, H0, template.outline, **fit)
    H, inlier_fraction, rms_px = face_fit.H, face_fit.inlier_fraction, face_fit.rms_px
    report: dict[str, Any] = {}
    starts = [] if K is None else [keypoints_px, apply_homographies(H[None], template.keypoints_2d)[0]]
    poses = [pose for pose in (_initial_pose(kps, template, K) for kps in starts) if pose is not None]
    if K is not None and poses:
        fits = [
            fit_plate_pose_to_edges(grey, pose, K, template, **fit, max_side_band_px=max_side_band_px) for pose in poses
        ]
        pose_fit = max(fits, key=lambda f: (round(f.inlier_fraction, 2), -f.rms_px))
        H = _plane_homographies(pose_fit.cam_from_obj @ template.obj_from_plane, K, 0.0)[0]
        inlier_fraction, rms_px = pose_fit.inlier_fraction, pose_fit.rms_px
        report["edge_side_fraction"] = round(pose_fit.side_fraction, 4)
    moved = apply_homographies(H[None], template.keypoints_2d)[0]
    shift = float(np.nanmax(np.linalg.norm(moved - keypoints_px, axis=1)))
    report = {"edge_inlier_fraction": round(inlier_fraction, 4), "edge_rms_px": round(rms_px, 4), **report}
    if inlier_fraction < min_inliers or not shift <= max_shift_px:
        return keypoints_px, {"edge_refined": False, **report}
    return moved, {"edge_refined": True, **report}
