"""Planes in depth data: robust support fits, robust top-face fits, and the frame of a planar model.

- :func:`fit_planes_ransac` and :func:`find_support_planes`: dominant planes of back-projected
  depth by preemptive RANSAC (batched triplet hypotheses, seeded) and a least-squares refit on the
  inliers; the second also labels each plane's support region in the image (a floor, a shelf, the
  line under a part).
- :func:`fit_height_plane`: the plane ``Z = c + a·X + b·Y`` by least squares, trimmed by the MAD
  of the residuals (paper 002 §4.3, the inclination lines).
- :func:`fit_inverse_depth_plane`: the plane ``1/z = q · ray`` by weighted least squares, trimmed
  by the MAD of the distances (a particle's top face).
- :func:`principal_plane` and :func:`planarity_rms_m`: the SVD plane of a few points (keypoints).
- :func:`planar_frame`: how a (near-)planar model lies in its own frame.

Planes are ``(n, d)`` with ``n · x + d = 0`` unless a function says otherwise.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from posekit.geometry.columns import column_mean
from posekit.lazy import lazy_module
from posekit.types import ObjectModel

cv2 = lazy_module("cv2")

__all__ = [
    "HeightPlane",
    "PlanarFrame",
    "PlaneSupport",
    "depth_edges",
    "find_support_planes",
    "fit_height_plane",
    "fit_inverse_depth_plane",
    "fit_planes_ransac",
    "on_support",
    "oriented_extents",
    "planar_frame",
    "planarity_rms_m",
    "point_directions",
    "principal_directions",
    "principal_plane",
    "support_rectangle",
    "support_tests",
]


# --------------------------------------------------------------------------------------------
# RANSAC planes and supports
# --------------------------------------------------------------------------------------------


def _plane_from_triplets(p: np.ndarray) -> np.ndarray:
    """Planes (K, 4) = (n, d) with n·x + d = 0 through each triplet ``p: (K, 3, 3)``; zero n if degenerate."""
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), 0.0)
    return np.concatenate([n, -(n * p[:, 0]).sum(axis=1, keepdims=True)], axis=1)


def principal_directions(centred: np.ndarray) -> np.ndarray:
    """(3, 3) rows: the principal directions of ``centred: (N, 3)`` (mean-free), by decreasing spread.

    The eigenvectors of the 3 × 3 scatter matrix: the right singular vectors of an SVD of the
    points (up to sign), at a fraction of its cost on thousands of points.
    """
    _, vecs = np.linalg.eigh(centred.T @ centred)
    return vecs[:, ::-1].T


def point_directions(points: np.ndarray, max_points: int = 4000) -> np.ndarray:
    """(3, 3) :func:`principal_directions` of ``points: (N, 3)`` about their mean, from at most about
    ``max_points`` of them (every k-th: thousands fix three axes)."""
    return principal_directions(points[:: max(1, len(points) // max_points)] - column_mean(points))


def _min_perimeter_rectangle(points_2d: np.ndarray) -> np.ndarray:
    """(2,) side lengths of the smallest-perimeter rectangle around ``points_2d: (N, 2)``.

    One of its sides lies along an edge of the convex hull, so the hull's edge directions are the
    candidates. (The smallest-area rectangle can be a diagonal one: an L of two equal-area
    placements ties, and the perimeter breaks the tie towards the L's own axes.)
    """
    hull = cv2.convexHull(np.ascontiguousarray(points_2d, dtype=np.float32))[:, 0, :].astype(np.float64)
    if len(hull) < 3:
        return np.ptp(points_2d, axis=0)
    edges = np.roll(hull, -1, axis=0) - hull
    length = np.linalg.norm(edges, axis=1)
    dirs = edges[length > 0] / length[length > 0, None]  # (E, 2)
    along = hull @ dirs.T  # (H, E)
    across = hull @ np.stack([-dirs[:, 1], dirs[:, 0]], axis=1).T
    w, h = np.ptp(along, axis=0), np.ptp(across, axis=0)
    k = int(np.argmin(w + h))
    return np.array([w[k], h[k]])


def oriented_extents(points: np.ndarray, trim: float = 1.0, max_points: int = 3000) -> np.ndarray:
    """(3,) extents of ``points: (N, 3)`` along a tight box, largest first, metres.

    Each principal direction in turn is taken as the box's third axis, with the smallest-perimeter
    rectangle of the points in the plane of the other two; the box with the smallest sum of sides
    wins. An L of two faces of a carton thus measures the carton, not its diagonal (its least
    principal direction can lie across the L). Points beyond the ``trim`` and 100 − ``trim``
    percentiles along any principal axis (flying pixels at an edge) are left out. Every k-th of more
    than ``max_points`` points is used (a pixel grid's points: the extents move by a pixel or so).
    """
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[:: max(1, -(-len(pts) // max_points))]
    if len(pts) < 3:
        return np.zeros(3)
    vt = point_directions(pts)
    proj = (pts - column_mean(pts)) @ vt.T  # (N, 3)
    lo, hi = np.percentile(proj, [trim, 100.0 - trim], axis=0)
    inside = np.all((proj >= lo) & (proj <= hi), axis=1)
    proj = proj[inside] if inside.sum() >= 3 else proj
    best = None
    for k in range(3):  # three candidate boxes
        sides = _min_perimeter_rectangle(proj[:, [i for i in range(3) if i != k]])
        ext = np.array([sides[0], sides[1], float(np.ptp(proj[:, k]))])
        if best is None or ext.sum() < best.sum() - 1e-12:
            best = ext
    return np.sort(best)[::-1]


def _refine_plane(points: np.ndarray) -> np.ndarray:
    """Least-squares plane (4,) of ``points: (N, 3)``, normal towards the camera (d > 0)."""
    centroid = column_mean(points)
    n = principal_directions(points - centroid)[-1]
    d = -n @ centroid
    return np.concatenate([n, [d]]) * (1.0 if d > 0 else -1.0)


def _inlier_counts(points: np.ndarray, planes: np.ndarray, distance_m: float) -> np.ndarray:
    """(K,) number of ``points: (M, 3)`` within ``distance_m`` of each of ``planes: (K, 4)``; 0 for a zero normal.

    float32 and count_nonzero: the (M, K) distance matrix is most of a RANSAC round's cost.
    """
    planes32 = planes.astype(np.float32)
    dist = points.astype(np.float32) @ planes32[:, :3].T
    dist += planes32[:, 3]
    np.abs(dist, out=dist)
    counts = np.count_nonzero(dist < distance_m, axis=0)
    counts[~planes[:, :3].any(axis=1)] = 0
    return counts


#: Preemptive scoring: every hypothesis is first scored on this share of the score points, and
#: only the best ``_PREEMPT_KEEP`` of them (at least one) on all of them (Nistér's breadth-first
#: preemption, ICCV 2003); a plane's count is always from all the score points.
_PREEMPT_SHARE = 1 / 6
_PREEMPT_KEEP = 0.1


def _best_plane(
    points: np.ndarray, rng: np.random.Generator, *, distance_m: float, iterations: int, score_points: int
) -> tuple[np.ndarray, float]:
    """The best of ``iterations`` random triplet planes of ``points: (N, 3)`` and its estimated inlier count.

    The hypotheses are scored at once on random points (a (points, hypotheses) distance matrix),
    preemptively: all of them on a sixth of the ``score_points``, the best tenth on all of them. The
    count is scaled back to all N points.
    """
    idx = rng.integers(0, len(points), size=(iterations, 3))
    cand = _plane_from_triplets(points[idx])
    subset = points[rng.choice(len(points), size=min(score_points, len(points)), replace=False)]
    keep = max(1, int(iterations * _PREEMPT_KEEP))
    if keep < iterations:
        first = _inlier_counts(subset[: max(3, int(len(subset) * _PREEMPT_SHARE))], cand, distance_m)
        cand = cand[np.argsort(-first, kind="stable")[:keep]]
    counts = _inlier_counts(subset, cand, distance_m)
    best = int(np.argmax(counts))
    return cand[best], float(counts[best] * len(points) / len(subset))


def fit_planes_ransac(
    points: np.ndarray,
    rng: np.random.Generator,
    *,
    max_planes: int,
    distance_m: float,
    min_fraction: float,
    iterations: int,
    score_points: int = 3000,
) -> list[np.ndarray]:
    """Dominant planes of ``points: (N, 3)``, each (4,) with the camera (origin) on its positive side.

    Each round takes the best of ``iterations`` random triplets (:func:`_best_plane`), refines it by
    least squares on all its inliers, removes them, and stops when a plane holds fewer than
    ``min_fraction`` of the original points.
    """
    planes: list[np.ndarray] = []
    remaining = points
    total = len(points)
    for _ in range(max_planes):
        if len(remaining) < max(3, min_fraction * total):
            break
        cand, count = _best_plane(
            remaining, rng, distance_m=distance_m, iterations=iterations, score_points=score_points
        )
        if count < min_fraction * total:
            break
        inliers = np.abs(remaining @ cand[:3] + cand[3]) < distance_m
        plane = _refine_plane(remaining[inliers])
        inliers = np.abs(remaining @ plane[:3] + plane[3]) < distance_m
        planes.append(plane)
        remaining = remaining[~inliers]
    return planes


class PlaneSupport(NamedTuple):
    """A plane found by :func:`find_support_planes` and the rectangle its support region covers.

    Attributes:
        plane: (4,) ``(n, d)``, n·x + d = 0, camera on the positive side.
        axes: (2, 3) in-plane principal directions of the support region, the longer first.
        lo, hi: (2,) metres, the region's smallest and largest coordinates ``x @ axes.T``.
        is_support: whether the region is large enough to be a support (see :func:`find_support_planes`).
    """

    plane: np.ndarray
    axes: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    is_support: bool

    @property
    def extent_m(self) -> np.ndarray:
        """(2,) size of the support region along ``axes``, metres, largest first."""
        return self.hi - self.lo


def support_rectangle(point_map: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Principal axes (2, 3) and bounds ``lo, hi`` (2,) of the largest 8-connected region of ``mask``.

    ``point_map: (h, w, 3)``, ``mask: (h, w)`` bool. The axes are the region's two principal
    directions (for a planar region: in its plane), ordered by the region's spread along them
    (max − min), the larger first. An empty mask gives zero bounds.
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.eye(3)[:2], np.zeros(2), np.zeros(2)
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h = (int(v) for v in stats[largest, :4])
    box = (slice(y, y + h), slice(x, x + w))  # the same points in the same order, gathered from the box
    pts = point_map[box][labels[box] == largest]
    if len(pts) < 3:
        return np.eye(3)[:2], np.zeros(2), np.zeros(2)
    vt = point_directions(pts)
    coords = vt[:2] @ pts.T  # (2, N): reduced along contiguous rows
    lo, hi = coords.min(axis=1), coords.max(axis=1)
    order = np.argsort(lo - hi)  # largest spread first
    return vt[:2][order], lo[order], hi[order]


def on_support(points: np.ndarray, support: PlaneSupport, *, distance_m: float, margin_m: float) -> np.ndarray:
    """Bool mask (...) of ``points: (..., 3)`` within ``distance_m`` of the support's plane and inside its
    rectangle grown by ``margin_m``: the plane taken as finite."""
    on_plane, inside = support_tests(points.reshape(-1, 3), support, distance_m=distance_m, margin_m=margin_m)
    return (on_plane & inside).reshape(points.shape[:-1])


def support_tests(
    points: np.ndarray, support: PlaneSupport, *, distance_m: float, margin_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) bool each: ``points: (N, 3)`` within ``distance_m`` of the support's infinite plane, and
    inside its rectangle grown by ``margin_m`` (in the plane's axes, whatever the distance).

    Computed in the points' dtype: pass float32 points for half the memory traffic (the tests
    are at millimetres, far above float32's resolution at a few metres).
    """
    dtype = points.dtype if points.dtype in (np.float32, np.float64) else np.float64
    basis = np.vstack([support.plane[:3], support.axes]).astype(dtype)  # distance, then the rectangle axes
    centre = np.concatenate([[-support.plane[3]], (support.lo + support.hi) / 2]).astype(dtype)
    half = np.concatenate([[distance_m], (support.hi - support.lo) / 2 + margin_m]).astype(dtype)
    dev = basis @ np.asarray(points, dtype=dtype).T  # (3, N): rows are contiguous, so the tests below are fast
    dev -= centre[:, None]
    np.abs(dev, out=dev)
    within = dev < half[:, None]
    return within[0], within[1] & within[2]


def depth_edges(depth: np.ndarray, jump: float) -> np.ndarray:
    """(H, W) bool: pixels next to a 4-neighbour whose depth differs by more than ``jump`` × z.

    ``depth: (H, W)``, 0 = missing (never an edge).
    """
    edges = np.zeros(depth.shape, dtype=bool)
    for dy, dx in ((0, 1), (1, 0)):
        a = depth[: depth.shape[0] - dy, : depth.shape[1] - dx]
        b = depth[dy:, dx:]
        cut = (a > 0) & (b > 0) & (np.abs(a - b) > jump * np.minimum(a, b))
        edges[: depth.shape[0] - dy, : depth.shape[1] - dx] |= cut
        edges[dy:, dx:] |= cut
    return edges


def find_support_planes(
    point_map: np.ndarray,
    valid: np.ndarray,
    rng: np.random.Generator,
    *,
    max_planes: int,
    distance_m: float,
    min_fraction: float,
    iterations: int,
    depth_jump: float,
    min_extent_m: float,
    margin_m: float,
    score_points: int = 3000,
) -> list[PlaneSupport]:
    """Dominant planes of an organised point map, each with its support region, largest first.

    Like :func:`fit_planes_ransac` (best triplet, least-squares refit on the inliers, stop when a
    plane holds fewer than ``min_fraction`` of the valid points), but on ``point_map: (h, w, 3)``
    with ``valid: (h, w)`` so that each plane's inliers can be labelled in the image. Its *support
    region* is the largest 8-connected region of its inliers still in the pool, cut along depth
    discontinuities (neighbours more than ``depth_jump`` × z apart); the plane is a support when the
    region spans at least ``min_extent_m`` (:func:`support_rectangle`). A floor, shelf board, shelf
    back or wall spans metres; an object's flat face spans at most the object's diameter, whatever
    else happens to lie on the same infinite plane.

    A support's inliers inside its rectangle (grown by ``margin_m``) leave the pool, so the same
    plane elsewhere (the front faces of two shelf boards, say) can be found again as another
    support; a small plane's inliers all leave it.
    """
    point_map = np.ascontiguousarray(point_map)  # a strided view would be copied by every test below
    pool = valid.copy()
    cuttable = valid & ~depth_edges(np.where(valid, point_map[..., 2], 0.0), depth_jump)
    total = int(valid.sum())
    found: list[PlaneSupport] = []
    for _ in range(max_planes):
        remaining = point_map[pool]
        if len(remaining) < max(3, min_fraction * total):
            break
        cand, count = _best_plane(
            remaining, rng, distance_m=distance_m, iterations=iterations, score_points=score_points
        )
        if count < min_fraction * total:
            break
        inliers = pool & (np.abs(point_map @ cand[:3] + cand[3]) < distance_m)
        plane = _refine_plane(point_map[inliers])
        inliers = pool & (np.abs(point_map @ plane[:3] + plane[3]) < distance_m)
        axes, lo, hi = support_rectangle(point_map, inliers & cuttable)
        support = PlaneSupport(plane, axes, lo, hi, bool(hi[0] - lo[0] >= min_extent_m))
        found.append(support)
        taken = inliers & on_support(point_map, support, distance_m=distance_m, margin_m=margin_m)
        pool &= ~(taken if support.is_support and taken.any() else inliers)
    return found


# --------------------------------------------------------------------------------------------
# Robust least-squares planes of one surface
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HeightPlane:
    """The plane ``Z = c + a·X + b·Y`` fitted by :func:`fit_height_plane`.

    Attributes:
        gradient: (2,) (a, b), the height change per metre along X and Y.
        offset_m: c.
        rms_m: RMS residual of the inliers.
        inliers: number of samples kept.
        samples: number of samples fitted.
        iterations: fits run.
    """

    gradient: np.ndarray
    offset_m: float
    rms_m: float
    inliers: int
    samples: int
    iterations: int

    def normal(self) -> np.ndarray:
        """(3,) unit upward (+Z) normal of the plane."""
        n = np.array([-self.gradient[0], -self.gradient[1], 1.0])
        return n / np.linalg.norm(n)


def fit_height_plane(
    points: np.ndarray, *, iterations: int = 6, k_sigma: float = 3.0, min_residual_m: float = 5e-4
) -> HeightPlane | None:
    """Robust least-squares fit of the height ``Z = c + a·X + b·Y`` to ``points: (N, 3)``.

    After each fit, samples whose residual exceeds ``max(k_sigma · 1.4826 · MAD, min_residual_m)``
    are dropped (MAD: the median absolute residual of the samples kept), until the kept set is
    stable. Returns None with fewer than 3 samples or a degenerate layout.
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n < 3:
        return None
    design = np.column_stack([pts[:, 0], pts[:, 1], np.ones(n)])
    keep = np.ones(n, dtype=bool)
    coef = np.zeros(3)
    done = 0
    for _ in range(max(1, iterations)):
        done += 1
        if keep.sum() < 3:
            return None
        A = design[keep]
        try:
            coef = np.linalg.solve(A.T @ A, A.T @ pts[keep, 2])
        except np.linalg.LinAlgError:  # the samples lie on a line
            return None
        if not np.all(np.isfinite(coef)):
            return None
        resid = pts[:, 2] - design @ coef
        spread = float(np.median(np.abs(resid[keep])))  # the MAD of least-squares residuals (median ≈ 0)
        new_keep = np.abs(resid) <= max(k_sigma * 1.4826 * spread, min_residual_m)
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    if keep.sum() < 3:
        return None
    resid = pts[keep, 2] - design[keep] @ coef
    return HeightPlane(
        gradient=coef[:2].copy(),
        offset_m=float(coef[2]),
        rms_m=float(np.sqrt(np.mean(resid**2))),
        inliers=int(keep.sum()),
        samples=n,
        iterations=done,
    )


def fit_inverse_depth_plane(
    rays: np.ndarray, z: np.ndarray, *, iterations: int, min_tolerance_m: float
) -> tuple[np.ndarray, float] | None:
    """Robust plane ``1/z = q · ray`` of depth samples (a plane ``n · x = d`` has ``q = n / d``).

    Weighted linear least squares, then the samples farther from the plane than
    ``max(3 · 1.4826 · MAD, min_tolerance_m)`` get weight 0, ``iterations`` times.

    Args:
        rays: (3, N) float64 rays (x, y, 1) of the samples.
        z: (N,) float64 depths, metres, > 0.

    Returns:
        (q (3,), the last tolerance in metres), or None when fewer than 3 samples keep a weight or
        the normal equations are singular.
    """
    inv = 1.0 / z
    w = np.ones(len(z))
    q = np.zeros(3)
    tol = min_tolerance_m
    for _ in range(iterations):
        if w.sum() < 3:
            return None
        try:
            q = np.linalg.solve((rays * w) @ rays.T, (rays * w) @ inv)
        except np.linalg.LinAlgError:
            return None
        below = (z * (q @ rays) - 1.0) / np.linalg.norm(q)  # distance behind the plane, metres
        spread = float(np.median(np.abs(below[w > 0])))  # the MAD of least-squares residuals (median ≈ 0)
        tol = max(3.0 * 1.4826 * spread, min_tolerance_m)
        w = (np.abs(below) <= tol).astype(np.float64)
    return q, tol


def principal_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The least-squares plane of a few points ``points: (N, 3)`` by SVD.

    Returns:
        centroid (3,); ``vt`` (3, 3), whose rows are the principal directions, the last the plane
        normal; and the RMS distance of the points from the plane (0 for fewer than 3 points).
    """
    centroid = points.mean(axis=0)
    _, sing, vt = np.linalg.svd(points - centroid)
    rms = sing[-1] / np.sqrt(len(points)) if len(sing) == 3 else 0.0
    return centroid, vt, float(rms)


def planarity_rms_m(points: np.ndarray) -> float:
    """RMS distance (metres) of ``points: (N, 3)`` from their least-squares plane (smallest singular value / √N)."""
    centred = points - points.mean(axis=0)
    sing = np.linalg.svd(centred, compute_uv=False)
    return float(sing[-1] / np.sqrt(len(points))) if len(sing) == 3 else 0.0


# --------------------------------------------------------------------------------------------
# The frame of a planar model
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlanarFrame:
    """How a (near-)planar model lies in its own frame.

    Attributes:
        canon_from_obj: (3, 3) rotation whose rows are the plate's in-plane X, in-plane Y and
            normal (towards the top face) in model coordinates.
        half_thickness_m: half the extent along the normal.
        center_obj: (3,) the model's bounding-box centre, metres.
        top_centroid_xy: (2,) area centroid of the top face in the canonical in-plane axes,
            relative to ``center_obj`` (where a silhouette's centroid falls), metres.
        principal_angle_rad: angle of the top face's major axis from the in-plane X axis,
            counter-clockwise seen from above.
        top_area_m2: area of the top face (of its outline when the faces are not flat).
        elongation: √(λ₁/λ₂) of the top face's second moments (1 for a disc or a square).
    """

    canon_from_obj: np.ndarray
    half_thickness_m: float
    center_obj: np.ndarray
    top_centroid_xy: np.ndarray
    principal_angle_rad: float
    top_area_m2: float
    elongation: float = 1.0

    @property
    def normal_obj(self) -> np.ndarray:
        """(3,) the plate normal (towards the top face) in the model frame."""
        return self.canon_from_obj[2]

    @property
    def top_center_obj(self) -> np.ndarray:
        """(3,) the centre of the top face, model frame."""
        return self.center_obj + self.half_thickness_m * self.normal_obj


_PLANAR_CACHE: weakref.WeakKeyDictionary[ObjectModel, PlanarFrame] = weakref.WeakKeyDictionary()


def _canonical_axes(model: ObjectModel) -> tuple[int, np.ndarray]:
    """(index of the thinnest box axis, canon_from_obj (3, 3)): rows in-plane X, in-plane Y, normal.

    The normal follows the model's ``up_axis`` annotation when that is the thinnest axis, else +;
    the in-plane X is the next axis in cyclic order (x → y → z → x).
    """
    thin = int(np.argmin(model.bbox_size))
    sign = 1.0
    up = model.annotations.get("up_axis")
    if up is not None:
        up_arr = np.asarray(up, dtype=np.float64).reshape(-1)
        if up_arr.shape == (3,) and abs(up_arr[thin]) > 0.9 * np.linalg.norm(up_arr):
            sign = float(np.sign(up_arr[thin]))
    normal = sign * np.eye(3)[thin]
    x_axis = np.eye(3)[(thin + 1) % 3]
    return thin, np.stack([x_axis, np.cross(normal, x_axis), normal])


def planar_frame(model: ObjectModel) -> PlanarFrame:
    """The :class:`PlanarFrame` of ``model``: its thinnest box axis is the normal (cached per model).

    The top face's area, centroid and second moments are exact sums over its triangles.
    """
    cached = _PLANAR_CACHE.get(model)
    if cached is not None:
        return cached
    thin, canon_from_obj = _canonical_axes(model)
    tris = model.vertices[model.faces] - model.center  # (M, 3, 3)
    canon = tris @ canon_from_obj.T
    cross = np.cross(canon[:, 1] - canon[:, 0], canon[:, 2] - canon[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    top = cross[:, 2] > 0.99 * np.maximum(area2, 1e-300)  # faces facing the top
    if not top.any():  # no flat top: the upward-facing faces, projected
        top = cross[:, 2] > 0
    proj_area = 0.5 * cross[top, 2]  # (T,) projected areas (equal to the areas of flat faces)
    centroids = canon[top].mean(axis=1)[:, :2]  # (T, 2)
    total = float(proj_area.sum())
    centroid = (proj_area[:, None] * centroids).sum(axis=0) / total if total > 0 else np.zeros(2)
    # second moments of the triangles (exact for triangles), about the centroid
    pts = canon[top][:, :, :2] - centroid  # (T, 3, 2)
    s = pts.sum(axis=1)
    second = (np.einsum("tki,tkj->tij", pts, pts) + np.einsum("ti,tj->tij", s, s)) / 12.0
    cov = (proj_area[:, None, None] * second).sum(axis=0)
    principal = 0.5 * math.atan2(2.0 * cov[0, 1], cov[0, 0] - cov[1, 1])
    eig = np.linalg.eigvalsh(cov)
    result = PlanarFrame(
        canon_from_obj=canon_from_obj,
        half_thickness_m=0.5 * float(model.bbox_size[thin]),
        center_obj=np.asarray(model.center, dtype=np.float64),
        top_centroid_xy=np.asarray(centroid, dtype=np.float64),
        principal_angle_rad=float(principal),
        top_area_m2=total,
        elongation=float(math.sqrt(eig[1] / eig[0])) if eig[0] > 0 else math.inf,
    )
    _PLANAR_CACHE[model] = result
    return result
