"""Splitting a region that holds several touching objects: fragments by colour and shape, regrouped by a fit.

Touching objects at the same depth leave no depth jump between them, and where they meet at a
convex or flat junction no concave crease either. Their print and their faces still differ:

- :func:`fragment_region` cuts the region at colour edges (Lab gradient, lightness half-weighted
  against shading) and at normal edges (neighbouring 3-px cells whose normals differ by more than
  an angle, convex or concave), and gives the cut pixels to the nearest fragment;
- :func:`regroup_fragments` merges adjacent fragments greedily, always the pair whose merge lowers
  the partition's total cost most: the sum over groups of pixels × cost per pixel, plus
  ``group_cost_px`` per group (a group that fits nothing costs what leaving it unexplained costs).
  A label patch may fit a small object alone, but merged with the rest of its carton it fits the
  carton better; two objects that each fit well fit worse together, so they stay apart.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from posekit.features.chroma import N_BINS, region_chroma_histogram
from posekit.geometry.normals import normals_from_point_map
from posekit.geometry.segments import block_mean_point_map
from posekit.lazy import lazy_module

cv2 = lazy_module("cv2")
ndimage = lazy_module("scipy.ndimage")

__all__ = ["Fragments", "fragment_region", "region_relief", "regroup_fragments"]

#: Points kept per fragment for the extents of unions (a strided subset).
_FRAGMENT_POINTS = 400
#: Fragments smaller than this many pixels are absorbed by their neighbours.
_MIN_FRAGMENT_PX = 25

#: A group's cost: (points (k, 3), additive features (N_BINS + 2,): see :class:`Fragments`) -> (cost, what
#: it fits, whether it fits anything); lower is better. A group that fits nothing still has a cost: what
#: leaving it unexplained costs.
FitCost = Callable[[np.ndarray, np.ndarray], tuple[float, object, bool]]


class Fragments:
    """The fragments of one region, inside its box.

    Attributes:
        labels: (h, w) int32, 0 outside the region, 1..n the fragments.
        n: number of fragments.
        points: per fragment, (k, 3) a strided subset of its camera-frame points, m.
        counts: (n + 1, N_BINS + 2) additive features per label (row 0 unused): the chromaticity
            counts (:func:`~posekit.features.chroma.region_chroma_histogram`), then the pixels
            with a surface normal (:func:`normal_known`) and all pixels. They add when fragments merge.
        joinable: pairs (a < b) of touching fragments across whose boundary the surface is
            continuous in depth: only these may merge (a step means one object in front of another).
    """

    def __init__(
        self, labels: np.ndarray, n: int, points: list[np.ndarray], counts: np.ndarray, joinable: set[tuple[int, int]]
    ) -> None:
        self.labels, self.n, self.points, self.counts, self.joinable = labels, n, points, counts, joinable


def _color_edges(rgb: np.ndarray, threshold: float) -> np.ndarray:
    """(h, w) bool: pixels whose smoothed Lab gradient (ΔE per px, lightness half-weighted) exceeds ``threshold``."""
    lab = cv2.cvtColor(cv2.GaussianBlur(rgb, (3, 3), 0).astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)
    lab[..., 0] *= 0.5
    gx = cv2.Sobel(lab, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(lab, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    return np.sqrt((gx * gx + gy * gy).sum(axis=-1)) > threshold


def _normal_edges(points: np.ndarray, valid: np.ndarray, angle_deg: float, cell_px: int = 3) -> np.ndarray:
    """(h, w) bool: cells whose normal differs from the next cell's (right or below) by more than ``angle_deg``."""
    h, w = valid.shape
    sub, ok = block_mean_point_map(points, valid, cell_px)
    normals = normals_from_point_map(sub, max_depth_jump=0.03)
    has = ok & (np.abs(normals).sum(axis=-1) > 0)
    cos_max = math.cos(math.radians(angle_deg))
    marks = np.zeros(has.shape, dtype=bool)
    for dy, dx in ((0, 1), (1, 0)):
        a, b = normals[: has.shape[0] - dy, : has.shape[1] - dx], normals[dy:, dx:]
        bent = (
            has[: has.shape[0] - dy, : has.shape[1] - dx] & has[dy:, dx:] & (np.einsum("hwc,hwc->hw", a, b) < cos_max)
        )
        marks[: has.shape[0] - dy, : has.shape[1] - dx] |= bent
        marks[dy:, dx:] |= bent
    return marks.repeat(cell_px, 0).repeat(cell_px, 1)[:h, :w]


def fragment_region(
    points: np.ndarray,
    rgb: np.ndarray | None,
    mask: np.ndarray,
    *,
    color_edge: float = 0.06,
    normal_edge_deg: float = 30.0,
    max_join_step: float = 0.01,
) -> Fragments:
    """The fragments of ``mask`` (h, w) bool, with ``points`` (h, w, 3) and ``rgb`` (h, w, 3) uint8 or None
    of its box: cut at colour edges above ``color_edge`` (Lab ΔE / 100 per px) and normal edges above
    ``normal_edge_deg``; cut pixels and fragments under 25 px join the nearest fragment. Two touching
    fragments are joinable when the median depth step across their boundary is ≤ ``max_join_step`` × z."""
    cut = _normal_edges(points, mask, normal_edge_deg)
    if rgb is not None:
        cut |= _color_edges(rgb, 100.0 * color_edge)
    core = mask & ~cut
    n, labels = cv2.connectedComponents(core.astype(np.uint8), connectivity=4)
    sizes = np.bincount(labels.ravel(), minlength=n)
    small = sizes < _MIN_FRAGMENT_PX
    small[0] = True
    keep = ~small[labels] & core
    if keep.any():
        _, (iy, ix) = ndimage.distance_transform_edt(~keep, return_indices=True)
        labels = np.where(mask, labels[iy, ix], 0)
    else:
        labels = mask.astype(np.int32)
    ids = np.unique(labels[mask])
    remap = np.zeros(int(labels.max()) + 1, dtype=np.int32)
    remap[ids] = np.arange(1, len(ids) + 1, dtype=np.int32)
    labels = remap[labels]
    n = len(ids)
    flat = labels[mask]
    counts = np.zeros((n + 1, N_BINS + 2))
    if rgb is not None:
        counts[:, :N_BINS] = region_chroma_histogram(rgb[mask], flat, n + 1)
    counts[:, N_BINS] = np.bincount(labels[normal_known(points, mask)], minlength=n + 1)
    counts[:, N_BINS + 1] = np.bincount(labels[mask], minlength=n + 1)
    pts = points[mask]
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(1, n + 2))
    subsets = []
    for i in range(n):  # a loop over fragments; each takes a strided subset of its own points
        mine = order[starts[i] : starts[i + 1]]
        step = max(1, len(mine) // _FRAGMENT_POINTS)
        subsets.append(pts[mine[::step]])
    pairs, _, steps = _boundaries(labels, np.where(mask, points[..., 2], 0.0))
    joinable = {(int(a), int(b)) for (a, b), st in zip(pairs, steps, strict=True) if st <= max_join_step}
    return Fragments(labels, n, subsets, counts, joinable)


def _boundaries(labels: np.ndarray, depth: np.ndarray, gap_px: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The touching fragment pairs and how continuous the surface is across their boundary.

    Pixel pairs up to ``gap_px`` apart with different labels (a row of missing depth between two
    pieces of one face does not part them) are pooled per label pair.

    Returns:
        (k, 2) int64 label pairs (a < b), (k,) pixel pairs seen, (k,) median relative depth step
        |z_a − z_b| / min(z_a, z_b) across the boundary.
    """
    m = int(labels.max()) + 1
    h, w = labels.shape
    keys, steps = [np.zeros(0, dtype=np.int64)], [np.zeros(0)]
    for dy in range(0, gap_px + 1):
        for dx in range(-gap_px, gap_px + 1):
            if (dy, dx) <= (0, 0):
                continue  # one of each pair of opposite shifts
            cols_a, cols_b = slice(max(0, -dx), w - max(0, dx)), slice(max(0, dx), w - max(0, -dx))
            a, b = labels[: h - dy, cols_a], labels[dy:, cols_b]
            za, zb = depth[: h - dy, cols_a], depth[dy:, cols_b]
            touch = (a != b) & (a > 0) & (b > 0) & (za > 0) & (zb > 0)
            lo, hi = np.minimum(a[touch], b[touch]), np.maximum(a[touch], b[touch])
            keys.append(lo.astype(np.int64) * m + hi)
            steps.append(np.abs(za[touch] - zb[touch]) / np.minimum(za[touch], zb[touch]))
    key, step = np.concatenate(keys), np.concatenate(steps)
    uniq, inverse, seen = np.unique(key, return_inverse=True, return_counts=True)
    order = np.lexsort((step, inverse))  # steps sorted within each pair: the median is the middle one
    starts = np.r_[0, np.cumsum(seen)[:-1]]
    median = step[order][starts + seen // 2] if len(uniq) else np.zeros(0)
    return np.stack([uniq // m, uniq % m], axis=1), seen, median


def regroup_fragments(
    frags: Fragments, cost: FitCost, *, group_cost_px: float = 50.0
) -> list[tuple[np.ndarray, float, object, bool]]:
    """Groups of fragments: (h, w) bool mask, cost per pixel, fit and whether it fits of each, lowest cost first.

    Greedy agglomeration over the fragments' adjacency: at each step the adjacent pair whose merge
    saves most, ``A_a c_a + A_b c_b + group_cost_px − (A_a + A_b) c_ab`` (A: pixels, c: cost per
    pixel), is merged, as long as the saving is positive and the union fits something. Only joinable pairs
    (see :class:`Fragments`) merge; a merged group is joinable with what either part was.
    """
    members = {i: [i] for i in range(1, frags.n + 1)}
    pts = {i: frags.points[i - 1] for i in members}
    counts = {i: frags.counts[i] for i in members}
    fit = {i: cost(pts[i], counts[i]) for i in members}
    area = dict(enumerate(np.bincount(frags.labels.ravel(), minlength=frags.n + 1).astype(np.float64)))
    neighbours: dict[int, set[int]] = {i: set() for i in members}
    for a, b in frags.joinable:
        neighbours[a].add(b)
        neighbours[b].add(a)
    pair_fit: dict[tuple[int, int], tuple[float, object, bool]] = {}

    def union_fit(a: int, b: int) -> tuple[float, object, bool]:
        key = (min(a, b), max(a, b))
        if key not in pair_fit:
            pair_fit[key] = cost(np.concatenate([pts[a], pts[b]]), counts[a] + counts[b])
        return pair_fit[key]

    while True:
        best = None
        for a in members:
            for b in neighbours[a]:
                if b <= a:
                    continue
                c, what, fits = union_fit(a, b)
                saving = area[a] * fit[a][0] + area[b] * fit[b][0] + group_cost_px - (area[a] + area[b]) * c
                if fits and saving > 0 and (best is None or saving > best[0]):
                    best = (saving, c, what, a, b)
        if best is None:
            break
        _, c, what, a, b = best
        members[a] += members.pop(b)
        pts[a] = np.concatenate([pts[a], pts.pop(b)])
        counts[a] = counts[a] + counts.pop(b)
        area[a] += area.pop(b)
        fit[a] = (c, what, True)
        fit.pop(b)
        for k in neighbours.pop(b):
            if k != a:
                neighbours[k].discard(b)
                neighbours[k].add(a)
                neighbours[a].add(k)
        neighbours[a].discard(b)
        pair_fit = {k: v for k, v in pair_fit.items() if a not in k and b not in k}
    out = []
    for g, ids in members.items():
        out.append((np.isin(frags.labels, ids), *fit[g]))
    out.sort(key=lambda item: item[1])
    return out


def region_relief(points: np.ndarray, mask: np.ndarray, ring_px: int = 2) -> float:
    """Median height, m, of a region's inner points above the plane through its outline, towards the camera.

    ``points`` (h, w, 3) camera-frame, ``mask`` (h, w) bool. The visible side of a solid convex
    object bulges towards the camera or is flat (≥ 0, about 0 for one flat face); the inside of a
    container seen through its opening lies behind its rim (< 0). 0 when the region is too thin to
    have an inside, or when it lies behind an outline that is no rim: one farther off its plane
    (90th percentile) than half that depth (a tall box's silhouette zigzags in depth, and the plane
    through it says nothing).
    """
    kernel = np.ones((2 * ring_px + 1, 2 * ring_px + 1), dtype=np.uint8)
    inner = cv2.erode(mask.astype(np.uint8), kernel) > 0
    ring_pts, inner_pts = points[mask & ~inner], points[inner]
    ring_pts = ring_pts[ring_pts[:, 2] > 0]
    inner_pts = inner_pts[inner_pts[:, 2] > 0]
    if len(ring_pts) < 10 or len(inner_pts) < 10:
        return 0.0
    centre = ring_pts.mean(axis=0)
    normal = np.linalg.svd(ring_pts - centre, full_matrices=False)[2][2]
    if normal @ -centre < 0:  # towards the camera at the origin
        normal = -normal
    relief = float(np.median((inner_pts - centre) @ normal))
    off_plane = float(np.percentile(np.abs((ring_pts - centre) @ normal), 90))
    return 0.0 if relief < 0 and off_plane > -0.5 * relief else relief


def normal_known(points: np.ndarray, valid: np.ndarray, cell_px: int = 3) -> np.ndarray:
    """(h, w) bool: the ``valid`` pixels whose ``cell_px`` block has a surface normal (block means of
    ``points`` (h, w, 3); none across a depth jump of 3 % or next to missing depth). A region of
    flying pixels between two depths at an edge has few."""
    h, w = valid.shape
    sub, ok = block_mean_point_map(points, valid, cell_px)
    has = ok & (np.abs(normals_from_point_map(sub, max_depth_jump=0.03)).sum(axis=-1) > 0)
    rows = np.minimum(np.arange(h) // cell_px, has.shape[0] - 1)[:, None]
    cols = np.minimum(np.arange(w) // cell_px, has.shape[1] - 1)[None, :]
    return valid & has[rows, cols]
