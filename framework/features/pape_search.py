"""PAPE's search (paper 004, PAPE §II-B, II-C, II-E, III): votes, precision search, confidence, pose.

A hypothesis is a training view ``v`` and an in-plane similarity ``w`` of it: rotation ``α``,
scale ``sc`` (relative to the training images at the scene camera's focal length, so the object
is ``distance_m / sc`` away) and the image position ``t`` of the object's centre.

1. **Coarse search** (§II-C) over the coarse views, ``α`` and ``sc``: the maxima of eq. 6's voting
   table (:mod:`posekit.features.pape_coarse`).
2. **Precision search** (§II-C) around each coarse hypothesis: neighbouring dense views
   (``δv < θ_v``), finer ``α``, ``sc`` and ``t``, scored by eq. 3–4 with every scene edge point
   (the orientation density ``Φ_b`` of the scene, one blurred map per orientation bin) and the
   depth and hue kernels at the view's points. A round's grid is first ranked on a few of the
   views' points and only its best cells scored on all (``preempt_points``, ``preempt_cells``).
3. **Confidence rate** (§III, eq. 7–9) from four cue distances between the view and the scene
   under the hypothesis: edge (the view's edges the scene lacks, by a truncated chamfer distance,
   plus the scene's edges inside the silhouette the view lacks), intensity (mean absolute
   difference of gain-normalised grey levels), depth (the residual after a plane, and whether
   the scene falls away behind the outline) and surface normals (1 − mean cosine).
4. **Pose**: the view's pose turned by ``α`` about the optical axis and moved along the ray
   through ``t`` to the distance the depth gives (else ``distance_m / sc``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from posekit.features.pape import (
    HUE_LEVELS,
    EdgeFeatures,
    confidence_rate,
    edge_features,
    hue_codes,
    hue_kernel_table,
    hue_map,
    near_depth,
    orientation_kernel,
)
from posekit.features.pape_coarse import angle_bins, coarse_search, focal_ratio
from posekit.features.pape_coarse import expected_view as expected_view  # re-exported: part of this module's API
from posekit.features.pape_views import ViewSet
from posekit.geometry.camera import depth_to_point_map, optical_axis_to_ray
from posekit.geometry.normals import normals_from_point_map
from posekit.lazy import lazy_module
from posekit.types import CameraIntrinsics

cv2 = lazy_module("cv2")

__all__ = [
    "CUES",
    "Hypothesis",
    "SceneData",
    "SearchSettings",
    "cue_distances",
    "hypothesis_pose",
    "prepare_scene",
    "search_object",
    "with_particles",
]

#: The confidence cues, in the order of :attr:`SearchSettings.cue_offset` and ``cue_slope``.
CUES = ("edge", "intensity", "depth", "normal")


@dataclass(frozen=True)
class SearchSettings:
    """The search's parameters (the paper's where it gives them; see the plugins' Params)."""

    particles_scene: int = 1500
    particles_view: int = 64
    kappa: float = 4.0
    orientation_bins: int = 16
    sigma_pos_px: float = 3.0
    vote_cell_px: float = 8.0
    depth_sigma_m: float = 0.03
    depth_missing: float = 0.3
    hue_kappa: float = 2.0
    hue_missing: float = 0.5
    weight_c: float = 0.125
    alpha_deg: tuple[float, float] = (-180.0, 180.0)
    alpha_step_deg: float = 15.0
    gravity_alpha_deg: tuple[float, float] = (-15.0, 15.0)
    gravity_elevation_tol_deg: float = 25.0
    scale: tuple[float, float] = (0.5, 1.1)
    scale_step: float = 0.1
    candidates: int = 24
    refine_rounds: int = 4
    refine_points: int = 200
    preempt_points: int = 64  # K: the precision search ranks its grid on K points first (0: off)
    preempt_cells: int = 96  # M: and scores only the best M cells on all points (0: off)
    canny: tuple[float, float] = (50.0, 100.0)
    edge_truncation_px: float = 8.0
    depth_truncation_m: float = 0.03
    silhouette_band_px: int = 5
    silhouette_step_m: float = 0.005
    cue_offset: tuple[float, float, float, float] = (0.45, 0.55, 0.45, 0.35)
    cue_slope: tuple[float, float, float, float] = (-12.0, -10.0, -12.0, -12.0)


@dataclass
class SceneData:
    """One frame's features and maps, shared by every object's search.

    Attributes:
        edges: every edge feature; particles: the ``L`` Monte-Carlo particles among them.
        particle_bins: (L,) orientation bin of each particle.
        phi: (H, W, B) float32 orientation density of the edges (eq. 1), saturated to [0, 1).
        depth_near: (H, W) nearer-side depth, 0 = none; depth: (H, W) the raw depth.
        hue: (H, W) float32 hue, NaN where grey; grey: (H, W) uint8; normals: (H, W, 3) float32.
        edge_dt: (H, W) float32 distance to the nearest edge pixel, px.
        pixel_maps: :func:`_pixel_maps` of ``phi``, ``depth_near`` and ``hue``.
        intrinsics: the camera.
        up_cam: (3,) the world's up direction in the camera frame, when known (gravity).
    """

    edges: EdgeFeatures
    particles: EdgeFeatures
    particle_bins: np.ndarray
    phi: np.ndarray
    depth_near: np.ndarray
    depth: np.ndarray
    hue: np.ndarray
    grey: np.ndarray
    normals: np.ndarray
    edge_dt: np.ndarray
    pixel_maps: tuple[np.ndarray, np.ndarray, np.ndarray]
    intrinsics: CameraIntrinsics
    up_cam: np.ndarray | None = None


def _pixel_maps(
    padded_phi: np.ndarray, depth_near: np.ndarray, hue: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat Φ, nearer depth (NaN: none) and hue-table rows per pixel for the precision search's gathers.

    Each has one padding pixel at the end (Φ = 0, no depth, no hue) for the points outside the image;
    ``padded_phi`` is (H·W + 1, B), its last row zero.
    """
    flat_phi = padded_phi.reshape(-1)
    near = np.where(depth_near > 0, depth_near, np.nan).astype(np.float32).reshape(-1)
    rows = np.concatenate([hue_codes(hue).reshape(-1), [HUE_LEVELS]]).astype(np.int32) * (HUE_LEVELS + 1)
    return flat_phi, np.concatenate([near, [np.float32(np.nan)]]), rows


@dataclass
class Hypothesis:
    """A pose hypothesis of one object (see the module docstring).

    Attributes:
        view: index into the object's :class:`ViewSet`.
        alpha: in-plane rotation, rad; scale: ``sc``; center_px: (2,) ``t``.
        score: eq. 3–4 similarity; confidence: eq. 7 (NaN until computed); cues: (4,) distances.
        distance_m: the centre's z-depth from the depth cue (NaN: none).
    """

    view: int
    alpha: float
    scale: float
    center_px: np.ndarray
    score: float = 0.0
    confidence: float = float("nan")
    cues: np.ndarray = field(default_factory=lambda: np.full(len(CUES), np.nan))
    distance_m: float = float("nan")


def prepare_scene(
    rgb: np.ndarray,
    depth_m: np.ndarray | None,
    intrinsics: CameraIntrinsics,
    settings: SearchSettings,
    rng: np.random.Generator,
    region: tuple[int, int, int, int] | None = None,
    up_cam: np.ndarray | None = None,
) -> SceneData:
    """Features and maps of a frame; the Monte-Carlo particles from inside ``region`` only, when given.

    ``up_cam`` (the world's up in the camera frame, from the extrinsics) narrows the coarse
    search: an object resting on a horizontal plane is seen from the elevation and in-plane
    rotation its image position implies (:func:`~posekit.features.pape_coarse.expected_view`).
    """
    h, w = rgb.shape[:2]
    depth = np.zeros((h, w), np.float32) if depth_m is None else np.asarray(depth_m, np.float32)
    depth_near = near_depth(depth, 5)
    hue = hue_map(rgb)
    edges = edge_features(rgb, canny=settings.canny, depth_near=depth_near, hue=hue)
    B = settings.orientation_bins
    centres = (np.arange(B) + 0.5) * (np.pi / B)
    cols = np.clip(np.rint(edges.points[:, 0]).astype(np.int64), 0, w - 1)
    rows = np.clip(np.rint(edges.points[:, 1]).astype(np.int64), 0, h - 1)
    k = orientation_kernel(edges.orientation[:, None], centres[None, :], settings.kappa).astype(np.float32)
    phi = np.zeros((h * w + 1, B), np.float32)  # one padding pixel for _pixel_maps
    flat = rows * w + cols
    # a straight edge blurred by the position kernel peaks at 1 (an isolated point less); denser
    # texture saturates at 1, so it explains a view's point no better than one edge does
    s = settings.sigma_pos_px
    gain = np.float32(math.sqrt(2 * np.pi) * s)
    for b in range(B):
        channel = np.bincount(flat, weights=k[:, b], minlength=h * w).astype(np.float32).reshape(h, w)
        phi[:-1, b] = np.minimum(cv2.GaussianBlur(channel, (0, 0), s) * gain, 1.0).ravel()
    edge_img = np.full((h, w), 255, np.uint8)
    edge_img[rows, cols] = 0
    scene = SceneData(
        edges=edges,
        particles=edges,
        particle_bins=np.zeros(0, np.int64),
        phi=phi[:-1].reshape(h, w, B),
        depth_near=depth_near,
        depth=depth,
        hue=hue,
        grey=cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2GRAY),
        normals=normals_from_point_map(depth_to_point_map(_smooth_depth(depth, 3.0), intrinsics)).astype(np.float32),
        edge_dt=cv2.distanceTransform(edge_img, cv2.DIST_L2, 3),
        intrinsics=intrinsics,
        up_cam=None if up_cam is None else np.asarray(up_cam, np.float64) / np.linalg.norm(up_cam),
        pixel_maps=_pixel_maps(phi, depth_near, hue),
    )
    return with_particles(scene, settings, rng, region)


def with_particles(
    scene: SceneData, settings: SearchSettings, rng: np.random.Generator, region: tuple[int, int, int, int] | None
) -> SceneData:
    """``scene`` with new Monte-Carlo particles: ``L`` of its edge points, inside ``region`` when given.

    The maps stay the frame's, so one prepared frame serves the searches of several boxes.
    """
    pool = np.arange(len(scene.edges))
    if region is not None:
        x0, y0, x1, y1 = region
        p = scene.edges.points
        pool = np.flatnonzero((p[:, 0] >= x0) & (p[:, 0] < x1) & (p[:, 1] >= y0) & (p[:, 1] < y1))
    pick = np.sort(pool[rng.permutation(len(pool))[: settings.particles_scene]])
    particles = scene.edges.take(pick)
    return dataclasses.replace(
        scene, particles=particles, particle_bins=angle_bins(particles.orientation, settings.orientation_bins)
    )


def _smooth_depth(depth: np.ndarray, sigma_px: float, sigma_m: float = 0.02) -> np.ndarray:
    """(H, W) depth smoothed within surfaces (bilateral: ``sigma_m`` keeps depth steps); 0 stays 0."""
    d = np.asarray(depth, np.float32)
    smooth = cv2.bilateralFilter(d, int(2 * round(2 * sigma_px) + 1), sigma_m, sigma_px)
    return np.where(d > 0, smooth, 0.0).astype(np.float32)


def grid_scores(
    scene: SceneData,
    views: ViewSet,
    view: np.ndarray,
    alpha: np.ndarray,
    scale: np.ndarray,
    center_px: np.ndarray,
    settings: SearchSettings,
    points: int | None = None,
) -> np.ndarray:
    """(V, A, S, T) eq. 3–4 similarity of every hypothesis of a grid, with the first stored points of each view.

    What depends on the view, ``α`` and ``sc`` only (the turned and scaled points, orientation bins,
    predicted depths) is computed once for all the grid's ``t``.

    Args:
        view, alpha, scale: (V,) view indices, (A,) rad, (S,) ``sc``; center_px: (T, 2).
        points: how many of each view's points (its first, in their random order); default ``refine_points``.
    """
    P = min(views.points.shape[1], settings.refine_points if points is None else points)
    similarity, centre = _grid_axes(view, alpha, scale, center_px)
    return _normalised(views, settings, similarity[0], _point_sums(scene, views, settings, similarity, centre, 0, P), P)


def _grid_axes(
    view: np.ndarray, alpha: np.ndarray, scale: np.ndarray, center_px: np.ndarray
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """A grid's (V,), (A,), (S,) and (T, 2) values as :func:`_point_sums`'s arguments, broadcasting to (V, A, S, T)."""
    x, y = (center_px[:, k][None, None, None, :] for k in (0, 1))
    return (view[:, None, None, None], alpha[None, :, None, None], scale[None, None, :, None]), (x, y)


def _normalised(views: ViewSet, settings: SearchSettings, view: np.ndarray, total: np.ndarray, P: int) -> np.ndarray:
    """Eq. 3–4's score from the sum over a view's first ``P`` points: their mean, times ``n^(1−c)`` of its ``n``."""
    n = np.maximum(views.count[view], 1).astype(np.float64)
    return total / np.minimum(n, P) * np.power(n, 1.0 - settings.weight_c)


def _point_sums(
    scene: SceneData,
    views: ViewSet,
    settings: SearchSettings,
    similarity: tuple[np.ndarray, np.ndarray, np.ndarray],
    centre: tuple[np.ndarray, np.ndarray],
    lo: int,
    hi: int,
) -> np.ndarray:
    """Sum of eq. 3's kernel products over the view points ``lo:hi`` of hypotheses broadcast together (shape X).

    Args:
        similarity: view indices (int), ``α`` (rad) and ``sc``; centre: ``t``'s x and y, px.
    """
    view, alpha, scale = similarity
    h, w = scene.depth.shape
    B = settings.orientation_bins
    p = views.points[view, lo:hi] * np.float32(focal_ratio(scene, views))  # (..., P, 2) float32
    c, s = (f(alpha).astype(np.float32)[..., None] for f in (np.cos, np.sin))
    sc = scale.astype(np.float32)[..., None]
    # in place where an array is (X..., P): these are the large ones
    col = np.add(centre[0].astype(np.float32)[..., None], sc * (c * p[..., 0] - s * p[..., 1]))
    row = np.add(centre[1].astype(np.float32)[..., None], sc * (s * p[..., 0] + c * p[..., 1]))
    col, row = (np.rint(a, out=a).astype(np.int32) for a in (col, row))
    # a negative index viewed as unsigned is past the image, so one comparison checks both sides
    valid = col.view(np.uint32) < w
    valid &= row.view(np.uint32) < h
    count = views.count[view]
    if np.any(count < hi):  # padding slots among the points
        valid &= np.arange(lo, hi) < count[..., None]
    row *= w
    row += col
    pixel = np.where(valid, row, h * w)  # the maps' padding entry: Φ = 0, no depth
    b = views.orientation[view, lo:hi] + alpha.astype(np.float32)[..., None]
    b *= np.float32(B / np.pi)
    bins = np.floor(b, out=b).astype(np.int32)
    bins %= B
    flat_phi, flat_depth, hue_rows = scene.pixel_maps
    index = pixel * B
    index += bins
    out = np.take(flat_phi, index)
    pred = np.float32(views.distance_m) / scale.astype(np.float32)[..., None] + views.rel_depth[view, lo:hi]
    kd = np.take(flat_depth, pixel)
    kd -= np.where(np.isfinite(pred), pred, np.float32(np.nan))
    kd /= np.float32(settings.depth_sigma_m)
    np.square(kd, out=kd)
    kd *= np.float32(-0.5)
    with np.errstate(invalid="ignore"):
        np.exp(kd, out=kd)
    np.copyto(kd, np.float32(settings.depth_missing), where=np.isnan(kd))  # NaN: no depth at the pixel or point
    out *= kd
    hue = np.take(hue_rows, pixel)
    hue += views.hue_code[view, lo:hi]
    out *= np.take(hue_kernel_table(settings.hue_kappa, settings.hue_missing), hue)
    return np.sum(out.reshape(-1, hi - lo), axis=1, dtype=np.float64).reshape(valid.shape[:-1])


def _neighbours(views: ViewSet, v: int, reach_deg: tuple[float, float]) -> np.ndarray:
    """Views of the same rest within ``reach`` (azimuth, elevation) degrees of view ``v``."""
    daz = np.abs((views.azimuth_deg - views.azimuth_deg[v] + 180.0) % 360.0 - 180.0)
    del_ = np.abs(views.elevation_deg - views.elevation_deg[v])
    near = (views.rest == views.rest[v]) & (daz <= reach_deg[0] + 1e-3) & (del_ <= reach_deg[1] + 1e-3)
    return np.flatnonzero(near)


def _best_cell(
    scene: SceneData,
    views: ViewSet,
    grid: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    settings: SearchSettings,
) -> tuple[tuple[int, int, int, int], float]:
    """The (view, α, sc, t) indices of the best hypothesis of a :func:`grid_scores` grid on all points, and its score.

    With ``preempt_points`` K and ``preempt_cells`` M (neither 0), every cell is first scored on
    its view's first K points and only the best M on the others too; otherwise every cell on all.
    """
    K, M = settings.preempt_points, settings.preempt_cells
    P = min(views.points.shape[1], settings.refine_points)
    shape = tuple(len(g) for g in grid)
    if K <= 0 or M <= 0 or K >= P or M >= math.prod(shape):
        scores = grid_scores(scene, views, *grid, settings)
        cell = np.unravel_index(int(np.argmax(scores)), shape)
        return tuple(int(i) for i in cell), float(scores[cell])
    similarity, centre = _grid_axes(*grid)
    first = np.broadcast_to(_point_sums(scene, views, settings, similarity, centre, 0, K), shape).reshape(-1)
    ranked = _normalised(views, settings, np.repeat(grid[0], first.size // shape[0]), first, K)
    keep = np.sort(np.argpartition(-ranked, M - 1)[:M])  # ascending: ties go to the first cell, as in argmax
    vi, ai, si, ti = np.unravel_index(keep, shape)
    view, alpha, scale, xy = grid
    rest = _point_sums(scene, views, settings, (view[vi], alpha[ai], scale[si]), (xy[ti, 0], xy[ti, 1]), K, P)
    full = _normalised(views, settings, view[vi], first[keep] + rest, P)
    k = int(np.argmax(full))
    return (int(vi[k]), int(ai[k]), int(si[k]), int(ti[k])), float(full[k])


def _refine(scene: SceneData, views: ViewSet, hyp: Hypothesis, settings: SearchSettings) -> Hypothesis:
    """Precision search (§II-C): a joint grid over neighbouring views, α, sc and t, halving its steps.

    The first round reaches half a coarse spacing (``δv < θ_v``), the later ones one dense step.
    """
    reach = (1.5 * views.azimuth_step_deg, 1.5 * views.elevation_step_deg)
    d_alpha = math.radians(0.5 * settings.alpha_step_deg)
    d_sc = 0.5 * settings.scale_step
    d_t = 0.75 * settings.vote_cell_px
    best = hyp
    step3 = np.array([-1.0, 0.0, 1.0])
    shifts = np.stack(np.meshgrid(step3, step3, indexing="ij"), axis=-1).reshape(-1, 2)
    for _ in range(settings.refine_rounds):
        cand = _neighbours(views, best.view, reach)
        alpha = best.alpha + d_alpha * step3
        scale = np.clip(best.scale + d_sc * step3, *settings.scale)
        centre = best.center_px[None] + d_t * shifts
        (vi, ai, si, ti), score = _best_cell(scene, views, (cand, alpha, scale, centre), settings)
        best = Hypothesis(int(cand[vi]), float(alpha[ai]), float(scale[si]), centre[ti], score)
        reach = (views.azimuth_step_deg, views.elevation_step_deg)
        d_alpha, d_sc, d_t = 0.5 * d_alpha, 0.5 * d_sc, 0.5 * d_t
    return best


def _crop_affine(scene: SceneData, views: ViewSet, hyp: Hypothesis) -> np.ndarray:
    """(2, 3) affine from cue-crop pixels to scene pixels under ``hyp``."""
    S = views.cue_mask.shape[1]
    a = hyp.scale * focal_ratio(scene, views) * views.cue_px
    c, s = math.cos(hyp.alpha), math.sin(hyp.alpha)
    A = a * np.array([[c, -s], [s, c]])
    b = hyp.center_px + A @ np.array([0.5 - 0.5 * S, 0.5 - 0.5 * S])
    return np.concatenate([A, b[:, None]], axis=1)


def _warp(image: np.ndarray, M: np.ndarray, S: int, nearest: bool = False) -> np.ndarray:
    flags = (cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR) | cv2.WARP_INVERSE_MAP
    return cv2.warpAffine(image, M, (S, S), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _view_points(scene: SceneData, views: ViewSet, hyp: Hypothesis) -> np.ndarray:
    """(n, 2) the view's edge points mapped into the scene by ``hyp``."""
    n = int(views.count[hyp.view])
    p = views.points[hyp.view, :n].astype(np.float64) * (focal_ratio(scene, views) * hyp.scale)
    c, s = math.cos(hyp.alpha), math.sin(hyp.alpha)
    return hyp.center_px + p @ np.array([[c, s], [-s, c]])


def hypothesis_region(scene: SceneData, views: ViewSet, hyp: Hypothesis) -> tuple[np.ndarray, np.ndarray]:
    """The view's silhouette under ``hyp``: (h, w) bool mask inside its box, and the box (4,) int xyxy.

    The box is the silhouette's, clipped to the image (empty, x1 = x0, when none of it is inside).
    """
    S = views.cue_mask.shape[1]
    M = _crop_affine(scene, views, hyp)
    corners = np.array([[-0.5, -0.5, 1.0], [S - 0.5, -0.5, 1.0], [-0.5, S - 0.5, 1.0], [S - 0.5, S - 0.5, 1.0]])
    xy = corners @ M.T
    h, w = scene.depth.shape
    x0, y0 = (int(np.clip(np.floor(v), 0, lim)) for v, lim in zip(xy.min(axis=0), (w, h), strict=True))
    x1, y1 = (int(np.clip(np.ceil(v), 0, lim)) for v, lim in zip(xy.max(axis=0), (w, h), strict=True))
    box = np.array([x0, y0, max(x1, x0), max(y1, y0)])
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 0), bool), box
    shifted = M - np.array([[0.0, 0.0, x0], [0.0, 0.0, y0]])
    warped = cv2.warpAffine(
        views.cue_mask[hyp.view].astype(np.uint8), shifted, (x1 - x0, y1 - y0), flags=cv2.INTER_NEAREST
    )
    rows, cols = np.nonzero(warped)
    if len(rows) == 0:
        return np.zeros((0, 0), bool), np.array([x0, y0, x0, y0])
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    return warped[r0:r1, c0:c1] > 0, np.array([x0 + c0, y0 + r0, x0 + c1, y0 + r1])


def _edge_distance(
    scene: SceneData,
    views: ViewSet,
    hyp: Hypothesis,
    settings: SearchSettings,
    silhouette: tuple[np.ndarray, np.ndarray],
) -> float:
    """Eq. 9 for edges: the view's edges the scene lacks plus the scene's edges the view lacks, over the view's count.

    A view point counts as missing by its distance to the nearest scene edge, truncated at
    ``edge_truncation_px`` and divided by it (a directed chamfer distance); a scene edge
    pixel inside the silhouette (shrunk by the truncation distance) and farther than it from every
    view point counts as extra: the texture a textureless part does not have. ``silhouette``:
    :func:`hypothesis_region` of ``hyp``.
    """
    q = _view_points(scene, views, hyp)
    n = len(q)
    h, w = scene.depth.shape
    col, row = np.rint(q[:, 0]).astype(np.int64), np.rint(q[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    tr = settings.edge_truncation_px
    near = np.minimum(scene.edge_dt[row[inside], col[inside]], tr) / tr
    missing = float(near.sum() + np.count_nonzero(~inside))
    region, (x0, y0, x1, y1) = silhouette
    extra = 0.0
    if region.size:
        core = cv2.erode(region.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=int(tr)) > 0
        drawn = np.full(region.shape, 255, np.uint8)
        keep = inside & (col >= x0) & (col < x1) & (row >= y0) & (row < y1)
        drawn[row[keep] - y0, col[keep] - x0] = 0
        far = cv2.distanceTransform(drawn, cv2.DIST_L2, 3) > tr
        extra = float(np.count_nonzero(core & far & (scene.edge_dt[y0:y1, x0:x1] == 0)))
    return (missing + extra) / max(n, 1)


def cue_distances(
    scene: SceneData, views: ViewSet, hyp: Hypothesis, settings: SearchSettings, min_confidence: float = 0.0
) -> np.ndarray:
    """(4,) edge, intensity, depth and normal distances of ``hyp`` (:data:`CUES`; NaN: not measurable).

    Also sets ``hyp.distance_m`` from the depth cue. Once the cues measured hold eq. 7's confidence
    below ``min_confidence`` (a NaN cue counts 1, the most any can), the others are left NaN.
    """
    v = hyp.view
    S = views.cue_mask.shape[1]
    M = _crop_affine(scene, views, hyp)
    mask = views.cue_mask[v]
    out = np.full(len(CUES), np.nan)
    n = int(views.count[v])
    if not mask.any() or n == 0:
        out[0] = 1.0  # nothing of the view to compare: the worst edge distance
        return out
    silhouette = hypothesis_region(scene, views, hyp)
    out[0] = _edge_distance(scene, views, hyp, settings, silhouette)
    if _confidence(out, settings) < min_confidence:
        return out
    # intensity: mean absolute difference of the mean-normalised grey levels on the view's mask
    g_s = _warp(scene.grey, M, S).astype(np.float64)[mask]
    g_v = views.cue_grey[v].astype(np.float64)[mask]
    if g_s.mean() > 1.0 and g_v.mean() > 1.0:
        out[1] = float(np.mean(np.abs(g_s / g_s.mean() - g_v / g_v.mean())))
    if _confidence(out, settings) < min_confidence:
        return out
    # depth: the scene's depth against the view's relative depth at the fitted distance
    d_s = _warp(scene.depth, M, S, nearest=True)[mask].astype(np.float64)
    rel = views.cue_depth[v].astype(np.float64)[mask]
    ok = d_s > 0
    if ok.sum() >= max(5, 0.2 * mask.sum()):
        hyp.distance_m = float(np.median(d_s[ok] - rel[ok]))
        inside = _depth_distance(d_s[ok] - rel[ok], np.argwhere(mask)[ok], settings.depth_truncation_m)
        region, box = silhouette
        step = _silhouette_step(scene, region, box, settings) if region.size else float("nan")
        out[2] = inside if np.isnan(step) else 0.5 * (inside + step)
        # normals: the view's normals turned by the hypothesis against the scene's
        n_s = _warp(scene.normals, M, S, nearest=True)[mask].astype(np.float64)
        R = hypothesis_rotation(scene, views, hyp) @ views.cam_from_obj[v, :3, :3].T
        n_v = (views.cue_normal[v].astype(np.float64)[mask] / 127.0) @ R.T
        good = ok & (np.linalg.norm(n_s, axis=1) > 0.5)
        if good.sum() >= 5:
            cos = np.clip(np.sum(n_s[good] * n_v[good], axis=1), 0.0, 1.0)
            out[3] = float(1.0 - cos.mean())
    return out


def _confidence(cues: np.ndarray, settings: SearchSettings) -> float:
    """Eq. 7's confidence rate of (4,) cue distances (NaN: left out)."""
    return float(confidence_rate(cues, np.asarray(settings.cue_offset), np.asarray(settings.cue_slope)))


def _depth_distance(offset_m: np.ndarray, pixels: np.ndarray, truncation_m: float) -> float:
    """Mean truncated residual of the scene-minus-view depth after a robust plane in the crop pixels.

    A plane (not just an offset) absorbs the few degrees of tilt between the nearest training view
    and the real one, which on a 40 cm board move the ends by centimetres.
    """
    A = np.concatenate([pixels.astype(np.float64), np.ones((len(pixels), 1))], axis=1)
    w = np.ones(len(offset_m))
    for _ in range(3):
        coef, *_ = np.linalg.lstsq(A * w[:, None], offset_m * w, rcond=None)
        res = np.abs(offset_m - A @ coef)
        w = (res < truncation_m).astype(np.float64)
        if w.sum() < 3:
            break
    return float(np.minimum(res, truncation_m).mean() / truncation_m)


def _silhouette_step(scene: SceneData, region: np.ndarray, box: np.ndarray, settings: SearchSettings) -> float:
    """Share of a band just outside the silhouette that is not behind the object's surface.

    Past an object's outline the scene is farther than the object's surface (extrapolated by a
    robust plane); a hypothesis laid over a larger flat part, or the floor, has the same surface
    continue past its outline. NaN when too few band pixels have depth.
    """
    pad = int(settings.silhouette_band_px) + 2
    h, w = scene.depth.shape
    x0, y0, x1, y1 = (int(v) for v in box)
    X0, Y0, X1, Y1 = max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, w), min(y1 + pad, h)
    mask = np.zeros((Y1 - Y0, X1 - X0), np.uint8)
    mask[y0 - Y0 : y1 - Y0, x0 - X0 : x1 - X0] = region
    kernel = np.ones((3, 3), np.uint8)
    band = (cv2.dilate(mask, kernel, iterations=int(settings.silhouette_band_px)) > 0) & ~(cv2.dilate(mask, kernel) > 0)
    inner = cv2.erode(mask, kernel, iterations=2) > 0
    depth = scene.depth[Y0:Y1, X0:X1]
    rr, cc = np.nonzero(inner & (depth > 0))
    br, bc = np.nonzero(band & (depth > 0))
    if len(rr) < 10 or len(br) < 10:
        return float("nan")
    A = np.stack([cc, rr, np.ones(len(rr))], axis=1).astype(np.float64)
    z = depth[rr, cc].astype(np.float64)
    keep = np.ones(len(z), bool)
    for _ in range(2):
        coef, *_ = np.linalg.lstsq(A[keep], z[keep], rcond=None)
        res = np.abs(z - A @ coef)
        keep = res <= max(3.0 * float(np.median(res)), 1e-3)
    behind = depth[br, bc] - (np.stack([bc, br, np.ones(len(br))], axis=1) @ coef)
    return float(np.mean(behind < settings.silhouette_step_m))


def _ray(intr: CameraIntrinsics, px: np.ndarray) -> np.ndarray:
    r = np.array([(px[0] - intr.cx) / intr.fx, (px[1] - intr.cy) / intr.fy, 1.0])
    return r / np.linalg.norm(r)


def hypothesis_rotation(scene: SceneData, views: ViewSet, hyp: Hypothesis) -> np.ndarray:
    """(3, 3) ``cam_from_obj`` rotation: the view's, turned by ``α`` about the axis, then onto the ray."""
    c, s = math.cos(hyp.alpha), math.sin(hyp.alpha)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    ray = _ray(scene.intrinsics, hyp.center_px)
    return optical_axis_to_ray(ray) @ rz @ views.cam_from_obj[hyp.view, :3, :3]


def hypothesis_pose(scene: SceneData, views: ViewSet, hyp: Hypothesis, model_center: np.ndarray) -> np.ndarray:
    """(4, 4) ``cam_from_obj`` of ``hyp`` (the depth cue's distance when measured, else ``distance_m / sc``)."""
    R = hypothesis_rotation(scene, views, hyp)
    ray = _ray(scene.intrinsics, hyp.center_px)
    if np.isfinite(hyp.distance_m):
        centre = ray * (hyp.distance_m / ray[2])
    else:
        centre = ray * (views.distance_m / hyp.scale)
    pose = np.eye(4)
    pose[:3, :3] = R
    pose[:3, 3] = centre - R @ np.asarray(model_center, dtype=np.float64)
    return pose


def search_object(
    scene: SceneData,
    views: ViewSet,
    settings: SearchSettings,
    *,
    coarse_only: bool = False,
    min_confidence: float = 0.0,
) -> list[Hypothesis]:
    """The object's hypotheses, refined and with their confidence (eq. 7), best first.

    Those below ``min_confidence`` are left out, their cues measured only until that is certain.
    """
    if len(scene.particles) == 0:
        return []
    peaks = coarse_search(scene, views, settings, np.flatnonzero(views.coarse))
    hyps = [Hypothesis(v, alpha, sc, np.array([x, y]), score) for score, v, alpha, sc, x, y in peaks]
    if not coarse_only:
        hyps = [_refine(scene, views, h, settings) for h in hyps]
    for h in hyps:
        h.cues = cue_distances(scene, views, h, settings, min_confidence)
        h.confidence = _confidence(h.cues, settings)
    hyps = [h for h in hyps if h.confidence >= min_confidence]
    hyps.sort(key=lambda h: -h.confidence)
    return hyps
