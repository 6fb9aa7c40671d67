"""An upright solid of revolution standing on a support plane, from its silhouette alone.

For an object the depth sensor does not see (black ware under a LiDAR), the mask and the support
plane around it still fix an upright cup or bowl:

1. the support plane, from the depth round the object (for example
   :func:`posekit.registration.support_around_box`);
2. the mask's outline, cast onto the plane, begins at the base's front arc (the base touches the
   table; every other outline ray passes over the object and meets the table behind it), so a
   circle fitted to the near edge of that footprint is the base (:func:`base_circle`);
3. the height and the top radius are searched so that the frustum's silhouette, the convex hull
   of its two end circles' projections, best overlaps the mask (IoU);
4. what of the mask the frustum leaves out, cast onto the plane at half the height, is the handle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posekit.geometry.camera import pixel_rays, project
from posekit.lazy import lazy_module
from posekit.types import CameraIntrinsics

cv2 = lazy_module("cv2")

__all__ = ["UprightSolid", "base_circle", "upright_from_silhouette"]


@dataclass(frozen=True)
class UprightSolid:
    """A frustum standing on the plane, camera frame, m.

    Attributes:
        base_centre: (3,) the base circle's centre, on the plane.
        up: (3,) the plane's normal, towards the camera's side.
        away: (3,) unit, horizontal: towards the handle when one shows, else away from the camera.
        radius_bottom_m, radius_top_m, height_m: the frustum.
        iou: the overlap of its silhouette with the mask.
        handle: whether a handle was seen beside the body.
    """

    base_centre: np.ndarray
    up: np.ndarray
    away: np.ndarray
    radius_bottom_m: float
    radius_top_m: float
    height_m: float
    iou: float
    handle: bool


def _outline(mask: np.ndarray) -> np.ndarray:
    """(K, 2) (row, col) of the mask's boundary pixels."""
    eroded = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return np.argwhere(mask & ~eroded)


def _on_plane(rays: np.ndarray, plane: np.ndarray, lift_m: float = 0.0) -> np.ndarray:
    """Where rays (N, 3) from the camera meet the plane raised by ``lift_m``; NaN for rays that miss it."""
    n, d = plane[:3], plane[3] - lift_m
    along = rays @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(along < 0, -d / along, np.nan)
    return rays * t[:, None]


def _fit_circle(ab: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares circle (Kåsa) through points (N, 2): centre (2,), radius."""
    A = np.column_stack([2 * ab, np.ones(len(ab))])
    sol, *_ = np.linalg.lstsq(A, (ab**2).sum(axis=1), rcond=None)
    centre = sol[:2]
    return centre, float(np.sqrt(max(sol[2] + centre @ centre, 0.0)))


def base_circle(
    front_ab: np.ndarray, *, tolerance_m: float, rng: np.random.Generator, trials: int = 400
) -> tuple[np.ndarray, float, int] | None:
    """The circle through most of the footprint's near-edge points ``front_ab`` (N, 2), in-plane (away, lateral), m.

    RANSAC over point triplets (batched), then a least-squares refit on the inliers. The centre must
    lie beyond the near edge (the base is behind its front arc). Returns centre (2,), radius, inliers.
    """
    if len(front_ab) < 6:
        return None
    idx = np.argsort(rng.random((trials, len(front_ab))), axis=1)[:, :3]  # (T, 3) distinct points per trial
    p = front_ab[idx]  # (T, 3, 2)
    A = np.concatenate([2 * p, np.ones((trials, 3, 1))], axis=2)
    b = (p**2).sum(axis=2)
    ok = np.abs(np.linalg.det(A)) > 1e-12
    sol = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]  # (T', 3)
    centres = sol[:, :2]
    radii = np.sqrt(np.maximum(sol[:, 2] + (centres**2).sum(axis=1), 0.0))
    resid = np.abs(np.linalg.norm(front_ab[None] - centres[:, None], axis=2) - radii[:, None])  # (T', N)
    behind = centres[:, 0] > front_ab[:, 0].min()
    counts = np.where(behind, (resid < tolerance_m).sum(axis=1), 0)
    if counts.size == 0 or counts.max() < 6:
        return None
    best = int(np.argmax(counts))
    inliers = resid[best] < tolerance_m
    centre, radius = _fit_circle(front_ab[inliers])
    return centre, radius, int(inliers.sum())


def _circle_points(centre: np.ndarray, radius: np.ndarray, e1: np.ndarray, e2: np.ndarray, k: int = 32) -> np.ndarray:
    """(C, k, 3) points on circles of centres (C, 3) and radii (C,) in the plane spanned by e1, e2."""
    ang = np.linspace(0.0, 2 * np.pi, k, endpoint=False)
    ring = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2  # (k, 3)
    return centre[:, None, :] + radius[:, None, None] * ring[None]


def _silhouette_ious(
    mask: np.ndarray, base: np.ndarray, up: np.ndarray, e1: np.ndarray, e2: np.ndarray, r_bottom: float,
    heights: np.ndarray, r_tops: np.ndarray, intrinsics: CameraIntrinsics, crop_px: int = 96,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """IoU with ``mask`` of each candidate frustum's silhouette (C,), and its projected circles (C, 64, 2), px.

    Rasterised in the mask's box, scaled so that its long side is at most ``crop_px`` (one
    ``cv2.fillConvexPoly`` per candidate: the candidates are few, the pixels many).
    """
    rows, cols = np.nonzero(mask)
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    pad = max(r1 - r0, c1 - c0) // 2
    r0, c0 = max(r0 - pad, 0), max(c0 - pad, 0)
    r1, c1 = min(r1 + pad, mask.shape[0]), min(c1 + pad, mask.shape[1])
    scale = min(1.0, crop_px / max(r1 - r0, c1 - c0))
    size = (max(round((c1 - c0) * scale), 1), max(round((r1 - r0) * scale), 1))
    small = cv2.resize(mask[r0:r1, c0:c1].astype(np.uint8), size, interpolation=cv2.INTER_AREA) > 0
    n = len(heights)
    bottom = _circle_points(np.repeat(base[None], n, axis=0), np.full(n, r_bottom), e1, e2)
    top = _circle_points(base[None] + heights[:, None] * up, r_tops, e1, e2)
    uv = project(np.concatenate([bottom, top], axis=1), intrinsics)  # (C, 64, 2)
    uv_small = (uv - [c0, r0]) * scale
    ious = np.zeros(n)
    area = small.sum()
    canvas = np.zeros(small.shape, np.uint8)
    for k in range(n):
        if not np.isfinite(uv_small[k]).all():
            continue
        hull = cv2.convexHull(np.round(uv_small[k] * 16).astype(np.int32))
        canvas[:] = 0
        cv2.fillConvexPoly(canvas, hull, 1, lineType=cv2.LINE_8, shift=4)
        inter = np.count_nonzero(canvas.astype(bool) & small)
        ious[k] = inter / (area + np.count_nonzero(canvas) - inter)
    return ious, uv


def upright_from_silhouette(
    mask: np.ndarray, plane: np.ndarray, intrinsics: CameraIntrinsics, *, min_radius_m: float = 0.01,
    max_radius_m: float = 0.25, seed: int = 0,
) -> UprightSolid | None:  # fmt: skip
    """The upright frustum on ``plane`` (4,) whose silhouette best fits ``mask`` (H, W), or None.

    None when the outline gives no base circle (too few points on one, or a radius outside
    [``min_radius_m``, ``max_radius_m``]) or the camera is not above the plane.
    """
    up = plane[:3] / np.linalg.norm(plane[:3])
    rays = pixel_rays(intrinsics)
    outline = _outline(mask)
    if len(outline) < 12:
        return None
    view = rays[outline[:, 0], outline[:, 1]].mean(axis=0)
    away = view - (view @ up) * up
    if np.linalg.norm(away) < 1e-6:  # looking straight down: any horizontal direction
        away = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    away /= np.linalg.norm(away)
    lateral = np.cross(up, away)
    hits = _on_plane(rays[outline[:, 0], outline[:, 1]], plane)
    hits = hits[np.isfinite(hits).all(axis=1)]
    if len(hits) < 12:
        return None
    ab = np.column_stack([hits @ away, hits @ lateral])
    # the near edge of the footprint: the least "away" in each lateral bin
    depth = float(np.median(np.linalg.norm(hits, axis=1)))
    pixel_m = depth / intrinsics.fx
    bins = np.floor((ab[:, 1] - ab[:, 1].min()) / (2 * pixel_m)).astype(int)
    order = np.lexsort((ab[:, 0], bins))
    first = np.ones(len(order), bool)
    first[1:] = bins[order][1:] != bins[order][:-1]
    front = ab[order][first]
    fit = base_circle(front, tolerance_m=2.5 * pixel_m, rng=np.random.default_rng(seed))
    if fit is None or not (min_radius_m <= fit[1] <= max_radius_m):
        return None
    (ca, cb), r_bottom, _ = fit
    origin = -plane[3] * up / np.linalg.norm(plane[:3])  # the plane's point nearest the camera
    base = origin + ca * away + cb * lateral  # origin is along the normal: its in-plane coordinates are 0
    coarse = _search_grid(r_bottom * np.geomspace(0.3, 6.0, 12), r_bottom * np.linspace(0.6, 2.0, 8))
    ious, _ = _silhouette_ious(mask, base, up, away, lateral, r_bottom, *coarse, intrinsics)
    k = int(np.argmax(ious))
    fine = _search_grid(coarse[0][k] * np.geomspace(0.8, 1.25, 7), coarse[1][k] * np.linspace(0.9, 1.1, 5))
    ious, _ = _silhouette_ious(mask, base, up, away, lateral, r_bottom, *fine, intrinsics)
    k = int(np.argmax(ious))
    iou, height, r_top = ious[k], fine[0][k], fine[1][k]
    away_dir, handle = _handle_direction(mask, base, up, away, lateral, r_bottom, height, r_top, intrinsics)
    return UprightSolid(base, up, away_dir, float(r_bottom), float(r_top), float(height), float(iou), handle)


def _search_grid(heights: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (height, top radius) pair: two (len(heights) · len(radii),) arrays."""
    h, r = np.meshgrid(heights, radii, indexing="ij")
    return h.ravel(), r.ravel()


def _handle_direction(
    mask: np.ndarray, base: np.ndarray, up: np.ndarray, away: np.ndarray, lateral: np.ndarray, r_bottom: float,
    height: float, r_top: float, intrinsics: CameraIntrinsics, min_share: float = 0.01,
) -> tuple[np.ndarray, bool]:  # fmt: skip
    """The horizontal direction from the axis to what of the mask the frustum leaves out (a handle).

    Without such a part (under ``min_share`` of the mask, after a 1-px erosion), ``away``: the handle
    is behind the body, or in front of it, and both lie on that axis.
    """
    bottom = _circle_points(base[None], np.array([r_bottom]), away, lateral)[0]
    top = _circle_points((base + height * up)[None], np.array([r_top]), away, lateral)[0]
    uv = project(np.concatenate([bottom, top]), intrinsics)
    body = np.zeros(mask.shape, np.uint8)
    cv2.fillConvexPoly(body, cv2.convexHull(np.round(uv * 16).astype(np.int32)), 1, lineType=cv2.LINE_8, shift=4)
    rest = cv2.erode((mask & ~body.astype(bool)).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    if rest.sum() < min_share * mask.sum():
        return away, False
    plane_mid = np.concatenate([up, [-(up @ (base + 0.5 * height * up))]])
    pts = _on_plane(pixel_rays(intrinsics)[rest], plane_mid)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return away, False
    offset = pts.mean(axis=0) - base
    offset -= (offset @ up) * up
    norm = np.linalg.norm(offset)
    return (offset / norm, True) if norm > 1e-6 else (away, False)
