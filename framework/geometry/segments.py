"""Object regions of a depth image without a model: support planes out, cut at depth jumps and creases.

- :func:`support_free_segments`: RANSAC support planes (:func:`~posekit.geometry.planes.find_support_planes`)
  removed inside their rectangles, the rest cut at depth discontinuities (and any extra edges)
  into 8-connected regions; regions too small, or lying mostly on a support's infinite plane, are
  dropped;
- :func:`curved_support_pixels`: the parts of a support that bend away from its plane (a sagging,
  creased tablecloth), grown from the plane's inliers over smooth, support-facing cells;
- :func:`concave_creases`: pixels where the surface folds away from the camera between two
  neighbours (a cup standing on a plate, a part against a wall), by the convexity test of
  locally convex connected patches (Stein et al., CVPR 2014): the pair is concave when
  ``(n_a − n_b) · (p_a − p_b) < 0``. A rim or an edge of a box is convex and is not cut.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from posekit.geometry.normals import normals_from_point_map
from posekit.geometry.planes import PlaneSupport, depth_edges, find_support_planes, on_support, support_tests
from posekit.lazy import lazy_module

cv2 = lazy_module("cv2")
ndimage = lazy_module("scipy.ndimage")

__all__ = [
    "SegmentSettings",
    "Segments",
    "block_mean_point_map",
    "concave_creases",
    "crease_edges",
    "curved_support_pixels",
    "depthless_regions",
    "far_side_edges",
    "merge_interiors",
    "segment_settings",
    "support_free_segments",
]


#: Width of the bands that cut regions apart (depth jumps, creases), px: closed before holes are filled.
_BAND_PX = 3


@dataclass(frozen=True)
class SegmentSettings:
    """How :func:`support_free_segments` finds the supports and cuts the rest.

    Attributes:
        max_planes: planes sought; distance_m: RANSAC inlier distance, m; min_fraction: smallest
            share of the sampled points a plane must hold; iterations: triplet hypotheses per plane.
        sample_stride: pixel stride of the points used for RANSAC.
        min_extent_m: a plane is a support when its region spans at least this, m.
        margin_m: growth of a support's rectangle, m.
        depth_jump: neighbours farther apart than this × z are cut apart.
        max_coplanar_fraction: a region with more of its pixels on one support's plane is part of it.
        min_area_px: smallest region, px at 640×480 (scaled with the image area).
        max_depth_m: depth beyond this is ignored, m.
        cut_both_sides: a depth jump cuts the pixels on both of its sides (False: only the far,
            occluded side, so that a thin near edge such as a cup's rim stays whole).
        curved_below_m: how far below its plane a support may curve (0: a support is its plane only).
        bridge_px: necks narrower than about 2 × this + 1 px are cut (touching objects joined by a
            sliver; 0: regions are plain connected components).
        regrow_px: pixels of the extra edges (creases) within this distance of a region join it once
            the regions are found, so that a cut band does not eat into the objects' masks (0: never).
    """

    max_planes: int = 10
    distance_m: float = 0.01
    min_fraction: float = 0.005
    iterations: int = 200
    sample_stride: int = 4
    min_extent_m: float = 0.0
    margin_m: float = 0.02
    depth_jump: float = 0.03
    max_coplanar_fraction: float = 0.8
    min_area_px: float = 150.0
    max_depth_m: float = 3.0
    cut_both_sides: bool = True
    curved_below_m: float = 0.0
    bridge_px: int = 0
    regrow_px: int = 0


def _cut_bridges(keep: np.ndarray, radius_px: int) -> tuple[int, np.ndarray, np.ndarray]:
    """Connected regions of ``keep`` (H, W) bool once necks narrower than ~2 × ``radius_px`` + 1 px are cut.

    The mask is opened with a disc (bridges between touching objects vanish, so do thin parts such
    as a screwdriver's shaft), the cores are labelled, and every other pixel goes to the nearest core
    of its own connected region: a bridge is shared out between the objects it joined, a shaft
    returns to its handle. A region with no core keeps its own label.

    Returns:
        the label count, (H, W) int32 labels and (n, 5) stats, as ``cv2.connectedComponentsWithStats``.
    """
    size = 2 * int(radius_px) + 1
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    core = cv2.morphologyEx(keep.astype(np.uint8), cv2.MORPH_OPEN, disc)
    n_core, core_labels, core_stats, _ = cv2.connectedComponentsWithStats(core, connectivity=8)
    small = core_stats[:, cv2.CC_STAT_AREA] < 4 * size * size  # a wide spot of a shaft is not an object
    small[0] = True
    if small[1:].any():
        core = (~small[core_labels]).astype(np.uint8)
        n_core, core_labels = cv2.connectedComponents(core, connectivity=8)
    n_orig, orig, orig_stats, _ = cv2.connectedComponentsWithStats(keep.astype(np.uint8), connectivity=8)
    # each core lies inside one region of ``keep``: a region with one core is that core's, one with
    # none keeps its own label, and in one with several every pixel takes its nearest core (in its box)
    in_core = core > 0
    region_of_core = np.zeros(n_core, dtype=np.int64)
    region_of_core[core_labels[in_core]] = orig[in_core]
    cores_in = np.bincount(region_of_core[1:], minlength=n_orig)
    lut = np.zeros(n_orig, dtype=np.int64)
    lut[region_of_core[1:]] = np.arange(1, n_core)  # the region's core where it has exactly one
    lut[cores_in == 0] = np.arange(n_orig)[cores_in == 0] + (n_core - 1)
    lut[cores_in > 1] = 0
    lut[0] = 0
    labels = lut[orig].astype(np.int32)
    for region in np.flatnonzero(cores_in > 1):
        x, y, w, h = (int(v) for v in orig_stats[region, :4])
        box = (slice(y, y + h), slice(x, x + w))
        mine = orig[box] == region
        _, (by, bx) = ndimage.distance_transform_edt(~(mine & in_core[box]), return_indices=True)
        labels[box][mine] = core_labels[box][by[mine], bx[mine]]
    present = np.zeros(int(labels.max()) + 1, dtype=bool)
    present[labels.ravel()] = True
    present[0] = True
    labels = (np.cumsum(present) - 1).astype(np.int32)[labels]  # compact: 0 stays 0
    n = int(labels.max()) + 1
    return n, labels, _label_stats(labels, n)


def _label_stats(labels: np.ndarray, n: int) -> np.ndarray:
    """(n, 5) ``cv2.connectedComponentsWithStats``-style stats (x, y, w, h, area) of labels 0..n − 1
    (each label's box from ``ndimage.find_objects``: one pass over the image)."""
    stats = np.zeros((n, 5), dtype=np.int64)
    stats[:, 4] = np.bincount(labels.ravel(), minlength=n)[:n]
    for k, box in enumerate(ndimage.find_objects(labels, max_label=n - 1), start=1):  # per label, not pixel
        if box is not None:
            rows, cols = box
            stats[k, :4] = [cols.start, rows.start, cols.stop - cols.start, rows.stop - rows.start]
    stats[0, :4] = [0, 0, labels.shape[1], labels.shape[0]]
    return stats


def _regrow(labels: np.ndarray, band: np.ndarray, radius_px: int, z: np.ndarray, jump: float) -> np.ndarray:
    """``labels`` (H, W) with each ``band`` pixel given its nearest region's label, within ``radius_px``
    and when its depth ``z`` (H, W) is within ``jump`` × z of that region's nearest pixel."""
    if not band.any() or not labels.any():
        return labels
    # only labels within radius_px of a band pixel matter: the band's box grown by that is exact
    ys, xs = np.nonzero(band)
    r = int(np.ceil(radius_px)) + 1
    y0, x0 = max(int(ys.min()) - r, 0), max(int(xs.min()) - r, 0)
    box = (slice(y0, int(ys.max()) + r + 1), slice(x0, int(xs.max()) + r + 1))
    lab, zb = labels[box], z[box]
    dist, (iy, ix) = ndimage.distance_transform_edt(lab == 0, return_indices=True)
    fill = band[box] & (lab == 0) & (dist <= radius_px)
    fill &= np.abs(zb - zb[iy, ix]) <= jump * zb
    out = labels.copy()
    out[box][fill] = lab[iy[fill], ix[fill]]
    return out


def segment_settings(params: Any, *, min_extent_m: float, cut_both_sides: bool = True) -> SegmentSettings:
    """The settings of a detector whose Params name them ``max_planes``, ``plane_distance_m``,
    ``min_plane_fraction``, ``ransac_iterations``, ``plane_sample_stride``, ``support_margin_m``,
    ``depth_jump``, ``max_coplanar_fraction``, ``min_area_px`` and ``max_depth_m`` (and optionally
    ``support_curve_m``, ``bridge_px`` and ``regrow_px``)."""
    p = params
    return SegmentSettings(
        max_planes=p.max_planes,
        distance_m=p.plane_distance_m,
        min_fraction=p.min_plane_fraction,
        iterations=p.ransac_iterations,
        sample_stride=p.plane_sample_stride,
        min_extent_m=min_extent_m,
        margin_m=p.support_margin_m,
        depth_jump=p.depth_jump,
        max_coplanar_fraction=p.max_coplanar_fraction,
        min_area_px=p.min_area_px,
        max_depth_m=p.max_depth_m,
        cut_both_sides=cut_both_sides,
        curved_below_m=float(getattr(p, "support_curve_m", 0.0)),
        bridge_px=int(getattr(p, "bridge_px", 0)),
        regrow_px=int(getattr(p, "regrow_px", 0)),
    )


@dataclass(frozen=True)
class Segments:
    """The regions of one depth image.

    Attributes:
        labels: (H, W) int32 region label, 0 = none; only the labels in ``kept`` are regions.
        kept: the labels that passed the area and coplanarity tests, in label order.
        stats: (n, 5) ``cv2.connectedComponentsWithStats`` stats (x, y, w, h, area) per label.
        coplanar: (n,) largest share of a label's pixels on one support's infinite plane (or support-like, on a
            curved support: see :func:`curved_support_pixels`).
        points: (H, W, 3) float64 camera-frame point map, m (zeros where depth is missing).
        supports: the support planes removed.
    """

    labels: np.ndarray
    kept: list[int]
    stats: np.ndarray
    coplanar: np.ndarray
    points: np.ndarray
    supports: list[PlaneSupport]

    def mask(self, label: int) -> np.ndarray:
        """(H, W) bool mask of one label, written only inside its box."""
        x, y, w, h = (int(v) for v in self.stats[label, :4])
        out = np.zeros(self.labels.shape, dtype=bool)
        out[y : y + h, x : x + w] = self.labels[y : y + h, x : x + w] == label
        return out

    def filled_mask(self, label: int) -> np.ndarray:
        """(H, W) bool mask of one label with the holes it encloses filled (other kept regions stay theirs).

        A plate is a ring above the table (its flat centre lies within the plane distance of it);
        the filled ring is the plate. A cup standing on it may hide part of the ring, so a hole
        counts as enclosed when the label and the other kept regions close it together, across
        the cut bands between them; the cup's pixels stay the cup's.
        """
        x, y, w, h = (int(v) for v in self.stats[label, :4])
        box = self.labels[y : y + h, x : x + w]
        own = box == label
        others = (box != 0) & ~own & np.isin(box, self.kept)
        # the regions are cut apart by 1–3 px bands (depth jumps, creases): close those before filling
        grown = ndimage.binary_dilation(own | others, iterations=_BAND_PX)
        holes = ndimage.binary_fill_holes(grown) & ~grown
        holes = ndimage.binary_dilation(holes, iterations=_BAND_PX) & ~own & ~others
        out = np.zeros(self.labels.shape, dtype=bool)
        out[y : y + h, x : x + w] = own | holes
        return out

    def box_xyxy(self, label: int) -> np.ndarray:
        """(4,) float64 pixel-edge box of one label."""
        x, y, w, h = (float(v) for v in self.stats[label, :4])
        return np.array([x, y, x + w, y + h])


def far_side_edges(depth: np.ndarray, jump: float) -> np.ndarray:
    """(H, W) bool: the farther pixel of each 8-neighbour pair whose depths differ by more than ``jump`` × z.

    ``depth: (H, W)``, 0 = missing (never an edge). The nearer pixel, the occluding surface's
    outline, is kept; the diagonal pairs make the one-pixel cut tight for 8-connected regions.
    """
    h, w = depth.shape
    edges = np.zeros(depth.shape, dtype=bool)
    padded = np.pad(depth, 1)
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = depth
        b = padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]  # the neighbour at (y + dy, x + dx)
        cut = (a > 0) & (b > 0) & (np.abs(a - b) > jump * np.minimum(a, b))
        far_a, far_b = cut & (a > b), cut & (b > a)
        edges |= far_a
        # mark the neighbour: shift far_b back by (dy, dx)
        pb = np.pad(far_b, 1)
        edges |= pb[1 - dy : 1 - dy + h, 1 - dx : 1 - dx + w]
    return edges


def merge_interiors(segments: Segments, min_inside: float = 0.8) -> Segments:
    """The segments with each region seen *through* another's opening merged into it.

    A cup's or bowl's inner wall is cut from its rim by the depth jump at the rim and comes out
    as a region of its own, enclosed by the outer wall's ring. A region B joins region A when at
    least ``min_inside`` of B's pixels lie inside A's closed outline (A grown across the cut bands,
    holes filled) and B is farther than A (median depth): the inside of a container. A cup standing
    on a plate is nearer than the plate and stays apart. Larger regions claim first.
    """
    labels, stats = segments.labels.copy(), segments.stats.copy()
    z = segments.points[..., 2]
    merged: set[int] = set()
    for a in sorted(segments.kept, key=lambda k: -int(stats[k, cv2.CC_STAT_AREA])):
        if a in merged:
            continue
        x, y, w, h = (int(v) for v in stats[a, :4])
        box = labels[y : y + h, x : x + w]
        own = box == a
        closed = ndimage.binary_fill_holes(ndimage.binary_dilation(own, iterations=_BAND_PX)) & ~own
        if not closed.any():
            continue
        z_a = float(np.median(z[y : y + h, x : x + w][own]))
        for b in np.unique(box[closed]):
            b = int(b)
            if b in (0, a) or b in merged or b not in segments.kept:
                continue
            inside = np.count_nonzero(box[closed] == b) / max(1, int(stats[b, cv2.CC_STAT_AREA]))
            bx, by, bw, bh = (int(v) for v in stats[b, :4])
            mine = labels[by : by + bh, bx : bx + bw] == b
            if inside < min_inside or float(np.median(z[by : by + bh, bx : bx + bw][mine])) <= z_a:
                continue
            labels[by : by + bh, bx : bx + bw][mine] = a
            x0, y0 = min(x, bx), min(y, by)
            x1, y1 = max(x + w, bx + bw), max(y + h, by + bh)
            stats[a] = [x0, y0, x1 - x0, y1 - y0, stats[a, 4] + stats[b, 4]]
            merged.add(b)
    kept = [k for k in segments.kept if k not in merged]
    return Segments(labels, kept, stats, segments.coplanar, segments.points, segments.supports)


def support_free_segments(
    points: np.ndarray,
    valid: np.ndarray,
    rng: np.random.Generator,
    settings: SegmentSettings,
    extra_edges: np.ndarray | None = None,
) -> Segments:
    """The regions of ``points`` (H, W, 3) once the support planes are gone.

    Args:
        points: (H, W, 3) float64 camera-frame point map, m; valid: (H, W) bool usable depth.
        rng: seeds the RANSAC; settings: see :class:`SegmentSettings`.
        extra_edges: (H, W) bool pixels also cut (for example :func:`concave_creases`), or None.
    """
    s = settings
    valid = valid & (points[..., 2] <= s.max_depth_m)
    stride = s.sample_stride
    supports = find_support_planes(
        points[::stride, ::stride],
        valid[::stride, ::stride],
        rng,
        max_planes=s.max_planes,
        distance_m=s.distance_m,
        min_fraction=s.min_fraction,
        iterations=s.iterations,
        depth_jump=s.depth_jump,
        min_extent_m=s.min_extent_m,
        margin_m=s.margin_m,
    )
    background = [p for p in supports if p.is_support]  # a small plane is an object's own face: kept
    flat = points.reshape(-1, 3).astype(np.float32)
    on_rect = np.zeros(len(flat), dtype=bool)
    on_planes = []  # each support's infinite plane, for the coplanarity test below
    for support in background:  # on a support, inside its rectangle: removed
        on_plane, inside = support_tests(flat, support, distance_m=s.distance_m, margin_m=s.margin_m)
        on_rect |= on_plane & inside
        on_planes.append(on_plane)
    keep = valid & ~on_rect.reshape(valid.shape)
    support_like = None
    if s.curved_below_m > 0 and background:
        curved, support_like = curved_support_pixels(
            points, valid, on_rect.reshape(valid.shape), background, distance_m=s.distance_m, below_m=s.curved_below_m
        )
        keep &= ~curved
    z = np.where(valid, points[..., 2], 0.0)
    keep &= ~(depth_edges(z, s.depth_jump) if s.cut_both_sides else far_side_edges(z, s.depth_jump))
    surface = keep.copy()  # what is neither support nor a depth discontinuity
    if extra_edges is not None:
        keep &= ~extra_edges
    if s.bridge_px > 0:
        n, labels, stats = _cut_bridges(keep, s.bridge_px)
    else:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(keep.astype(np.uint8), connectivity=8)
    if s.regrow_px > 0 and extra_edges is not None:  # the cut bands go back to the regions they parted
        labels = _regrow(labels, surface & extra_edges, s.regrow_px, z, s.depth_jump)
        stats = _label_stats(labels, n)
    # largest share of a region's pixels on one support's infinite plane: ~1 for a piece of the
    # support beyond its rectangle, a slice for an object crossing the plane
    area = np.maximum(stats[:, cv2.CC_STAT_AREA], 1)
    coplanar = np.zeros(n)
    flat_labels = labels.ravel()
    for on_plane in on_planes:
        coplanar = np.maximum(coplanar, np.bincount(flat_labels[on_plane], minlength=n) / area)
    if support_like is not None:  # the same for the curved support: its slivers are support-like throughout
        coplanar = np.maximum(coplanar, np.bincount(flat_labels[support_like.ravel()], minlength=n) / area)
    min_area = s.min_area_px * valid.size / (640 * 480)
    good = (stats[:, cv2.CC_STAT_AREA] >= min_area) & (coplanar <= s.max_coplanar_fraction)
    kept = [int(k) for k in np.flatnonzero(good[1:]) + 1]
    return Segments(labels, kept, stats, coplanar, points, background)


#: Cells of :func:`curved_support_pixels`: block size, px, and the normal smoothing, blocks.
_CURVE_BLOCK_PX, _CURVE_SMOOTH = 4, 5
#: A pixel of a curved support is within this share of the plane distance of the local surface.
_CURVE_BAND = 0.6


def _smoothed_block_normals(
    points: np.ndarray, valid: np.ndarray, block_px: int, smooth: int
) -> tuple[np.ndarray, ...]:
    """Block means (h, w, 3), their validity (h, w) and normals (h, w, 3) of box-smoothed block means."""
    sub, sub_ok = block_mean_point_map(points, valid, block_px)
    weight = sub_ok.astype(np.float64)
    size = (int(smooth), int(smooth))
    count = cv2.boxFilter(weight, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    sums = cv2.boxFilter(sub * weight[..., None], -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    smooth_pts = np.where(sub_ok[..., None], sums / np.maximum(count, 1e-12)[..., None], 0.0)
    return sub, sub_ok, normals_from_point_map(smooth_pts, max_depth_jump=0.03)


def _steps(height: np.ndarray, ok: np.ndarray, max_step_m: np.ndarray) -> np.ndarray:
    """(h, w) bool: cells whose height differs from a valid 4-neighbour's by more than ``max_step_m`` (h, w)."""
    out = np.zeros(height.shape, dtype=bool)
    for dy, dx in ((0, 1), (1, 0)):
        a, b = height[: height.shape[0] - dy, : height.shape[1] - dx], height[dy:, dx:]
        both = ok[: ok.shape[0] - dy, : ok.shape[1] - dx] & ok[dy:, dx:]
        limit = np.minimum(max_step_m[: height.shape[0] - dy, : height.shape[1] - dx], max_step_m[dy:, dx:])
        step = both & (np.abs(a - b) > limit)
        out[: height.shape[0] - dy, : height.shape[1] - dx] |= step
        out[dy:, dx:] |= step
    return out


def curved_support_pixels(
    points: np.ndarray,
    valid: np.ndarray,
    on_plane: np.ndarray,
    supports: list[PlaneSupport],
    *,
    distance_m: float,
    below_m: float,
    above_m: float = 0.02,
    max_tilt_deg: float = 25.0,
    min_seed_fraction: float = 0.2,
    max_step_m: float = 0.005,
) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) bool each: pixels of the supports' surfaces where they bend away from their planes,
    and every support-like pixel (facing like the support and near its plane, seeded or not, steps
    or not: a sliver of noisy cloth cut off at the table's far edge is one).

    A cloth-covered or warped table is planar only in part: RANSAC's plane keeps the flat middle,
    and the sagging rest would join the objects on it. The surface is followed on 4-px cells
    (block means, normals of 3-block box-smoothed means): a cell is a support candidate when its
    normal is within ``max_tilt_deg`` of the plane's and it lies at most ``below_m`` below the plane
    and ``above_m`` above it (RANSAC's plane runs through a sagging cloth, below its middle; a
    standing object's top face is higher), and no neighbour's height differs from its own by more
    than ``max_step_m`` × max(1, z²) (z in m: structured-light noise and depth steps grow with z²;
    a tool lying flat is 1–3 cm proud of the cloth, whose height changes by under a millimetre from
    cell to cell). 4-connected candidates form
    regions; a region whose cells are at least ``min_seed_fraction`` plane inliers (``on_plane``)
    is support. Cut cells (a depth jump zeroes their normal) and upright faces stop the growth, so
    a box lying on the cloth stays apart. A pixel of a support cell (or a cell next to one) is
    removed when it is within ``distance_m`` of its cell's mean height: an object's foot in the
    cell is kept.

    Args:
        points: (H, W, 3) camera-frame point map, m; valid: (H, W) bool usable depth.
        on_plane: (H, W) bool pixels already removed as the supports' plane inliers (the seeds).
        supports: the support planes (``plane`` (4,) with the camera on the positive side).
    """
    b = _CURVE_BLOCK_PX
    h, w = valid.shape
    sub, sub_ok, normals = _smoothed_block_normals(points, valid, b, _CURVE_SMOOTH)
    seeds = block_fraction(on_plane, valid, b)
    cos_tilt = math.cos(math.radians(max_tilt_deg))
    step_m = max_step_m * np.maximum(sub[..., 2], 1.0) ** 2  # depth noise and steps grow with z²
    removed_cells = np.zeros(sub_ok.shape, dtype=bool)
    like_cells = np.zeros(sub_ok.shape, dtype=bool)
    cell_height = np.zeros(sub_ok.shape)
    cell_plane = np.zeros(sub_ok.shape, dtype=np.int64)
    for i, support in enumerate(supports):  # a few planes: the loop is over supports, the work is per image
        n, d = support.plane[:3], float(support.plane[3])
        height = sub @ n + d
        cand = sub_ok & (normals @ n > cos_tilt) & (height > -below_m) & (height < above_m)
        like_cells |= cand  # support-like, whether or not the growth reaches it
        cand &= ~_steps(height, sub_ok, step_m)  # a flat object's rim stops the growth
        count, labels = cv2.connectedComponents(cand.astype(np.uint8), connectivity=4)
        cells = np.bincount(labels.ravel(), minlength=count)
        seeded = np.bincount(labels.ravel(), weights=seeds.ravel(), minlength=count)
        good = seeded >= min_seed_fraction * np.maximum(cells, 1)
        good[0] = False
        mine = good[labels] & ~removed_cells
        removed_cells |= mine
        cell_height[mine] = height[mine]
        cell_plane[mine] = i
    like = valid & _cells_to_pixels(like_cells, b, (h, w))
    if not removed_cells.any():
        return np.zeros((h, w), dtype=bool), like
    # every cell takes its nearest support cell's height, then the 5-cell median: the surface under a
    # thin object (a screwdriver's shaft lifts its cells' means) and at an object's foot
    _, (iy, ix) = ndimage.distance_transform_edt(~removed_cells, return_indices=True)
    surface = cv2.medianBlur(cell_height[iy, ix].astype(np.float32), 5)
    near = ndimage.binary_dilation(removed_cells, iterations=1)
    planes = np.array([s.plane for s in supports], dtype=np.float32)[cell_plane[iy, ix]]  # the owner cell's
    # per pixel, in float32 whole-image operations: its cell's plane (h, w, 4) and surface height
    px_plane = _cells_to_pixels(np.concatenate([planes, surface[..., None]], axis=-1), b, (h, w))
    px_height = np.einsum("hwc,hwc->hw", points.astype(np.float32), px_plane[..., :3]) + px_plane[..., 3]
    near_px = _cells_to_pixels(near, b, (h, w))
    return valid & near_px & (np.abs(px_height - px_plane[..., 4]) < _CURVE_BAND * distance_m), like


def _cells_to_pixels(cells: np.ndarray, block_px: int, shape: tuple[int, int]) -> np.ndarray:
    """(H, W[, C]) each pixel's value of its ``block_px`` cell in ``cells`` (h, w[, C]) (bool or float32)."""
    hh, ww = cells.shape[:2]
    b = int(block_px)
    src = cells.astype(np.uint8) if cells.dtype == bool else np.ascontiguousarray(cells)
    out = cv2.resize(src, (ww * b, hh * b), interpolation=cv2.INTER_NEAREST)[: shape[0], : shape[1]]
    if src.ndim == 3 and out.ndim == 2:  # OpenCV drops a single channel's axis
        out = out[..., None]
    return out.astype(bool) if cells.dtype == bool else out


def crease_edges(points: np.ndarray, valid: np.ndarray, params: Any) -> np.ndarray | None:
    """:func:`concave_creases` with a detector's ``crease_angle_deg`` (None: no creases),
    ``crease_smooth_blocks``, ``crease_stride_px``, ``crease_baseline_px`` and ``depth_jump``."""
    p = params
    if p.crease_angle_deg is None:
        return None
    return concave_creases(
        points,
        valid,
        smooth_px=p.crease_smooth_blocks,
        stride_px=p.crease_stride_px,
        baseline_px=p.crease_baseline_px,
        min_angle_deg=p.crease_angle_deg,
        max_depth_jump=p.depth_jump,
    )


def block_fraction(mask: np.ndarray, valid: np.ndarray, block_px: int) -> np.ndarray:
    """(h, w) float32: the share of each ``block_px`` square's ``valid`` pixels that are in ``mask``
    (both (H, W) bool; 0 where none is valid), with h = ⌈H / block_px⌉ and w likewise."""
    b = int(block_px)
    h, w = valid.shape
    hh, ww = -(-h // b), -(-w // b)
    both = np.stack([valid & mask, valid], axis=-1).astype(np.float32)
    if hh * b != h or ww * b != w:
        both = cv2.copyMakeBorder(both, 0, hh * b - h, 0, ww * b - w, cv2.BORDER_CONSTANT, value=0)
    sums = cv2.resize(both, (ww, hh), interpolation=cv2.INTER_AREA).reshape(hh, ww, 2)
    return np.where(sums[..., 1] > 0, sums[..., 0] / np.maximum(sums[..., 1], 1e-30), 0.0).astype(np.float32)


def block_mean_point_map(points: np.ndarray, valid: np.ndarray, block_px: int) -> tuple[np.ndarray, np.ndarray]:
    """The mean valid point of each ``block_px`` square: (h, w, 3) float64 and its (h, w) validity.

    h = ⌈H / block_px⌉ and w likewise; a block without a valid pixel is invalid (zeros). The sums
    run in float32 (OpenCV's area resize of the zero-padded map: 7× numpy's strided sums; 0.1 µm).
    """
    b = int(block_px)
    h, w = valid.shape
    hh, ww = -(-h // b), -(-w // b)
    weight = valid.astype(np.float32)
    pts = np.where(valid[..., None], points, 0.0).astype(np.float32)
    if hh * b != h or ww * b != w:
        pad = (0, hh * b - h, 0, ww * b - w, cv2.BORDER_CONSTANT)
        weight, pts = cv2.copyMakeBorder(weight, *pad, value=0), cv2.copyMakeBorder(pts, *pad, value=0)
    count = cv2.resize(weight, (ww, hh), interpolation=cv2.INTER_AREA).reshape(hh, ww)
    sums = cv2.resize(pts, (ww, hh), interpolation=cv2.INTER_AREA).reshape(hh, ww, 3)
    ok = count > 0.5 / (b * b)
    mean = sums.astype(np.float64) / np.maximum(count, 1e-30)[..., None]
    return np.where(ok[..., None], mean, 0.0), ok


def concave_creases(
    points: np.ndarray,
    valid: np.ndarray,
    *,
    smooth_px: int = 3,
    stride_px: int = 3,
    baseline_px: int = 2,
    min_angle_deg: float = 40.0,
    max_depth_jump: float = 0.03,
) -> np.ndarray:
    """(H, W) bool: pixels at a concave crease, where the surface folds away from the camera.

    The test runs on the mean points of ``stride_px`` squares, smoothed over ``smooth_px`` of them
    (depth noise of a few mm turns 1-px normals by tens of degrees). Each sample and
    its neighbours ``baseline_px`` samples to the right and below form a crease pair when their
    normals differ by more than ``min_angle_deg`` and ``(n_a − n_b) · (p_a − p_b) < 0`` (concave; a
    convex ridge such as a rim is left whole). A crease pair marks the full-resolution pixels of
    both samples' cells.

    Args:
        points: (H, W, 3) camera-frame point map, m; valid: (H, W) bool usable depth.
        max_depth_jump: neighbours farther apart than this × z give no normal (a discontinuity).
    """
    h, w = valid.shape
    sub, sub_ok = block_mean_point_map(points, valid, stride_px)
    if smooth_px > 1:  # a box filter of the block means over smooth_px blocks
        size = (int(smooth_px), int(smooth_px))
        weight = sub_ok.astype(np.float64)
        count = cv2.boxFilter(weight, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
        sums = cv2.boxFilter(sub * weight[..., None], -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
        sub = np.where(sub_ok[..., None], sums / np.maximum(count, 1e-12)[..., None], 0.0)
    normals = normals_from_point_map(sub, max_depth_jump=max_depth_jump)
    sh, sw = sub.shape[:2]
    k = int(baseline_px)
    cos_min = math.cos(math.radians(min_angle_deg))
    marks = np.zeros((sh, sw), dtype=bool)
    has = np.abs(normals).sum(axis=-1) > 0
    for dy, dx in ((0, k), (k, 0)):
        pa, pb = sub[: sh - dy, : sw - dx], sub[dy:, dx:]
        na, nb = normals[: sh - dy, : sw - dx], normals[dy:, dx:]
        bent = np.einsum("hwc,hwc->hw", na, nb) < cos_min
        concave = np.einsum("hwc,hwc->hw", na - nb, pa - pb) < 0
        cut = has[: sh - dy, : sw - dx] & has[dy:, dx:] & bent & concave
        marks[: sh - dy, : sw - dx] |= cut
        marks[dy:, dx:] |= cut
    full = np.zeros((h, w), dtype=bool)
    cells = marks.repeat(stride_px, axis=0).repeat(stride_px, axis=1)  # sample i covers rows i·s .. i·s + s − 1
    full[: min(h, cells.shape[0]), : min(w, cells.shape[1])] = cells[:h, :w]
    return full & valid


@dataclass(frozen=True)
class DepthlessRegion:
    """A region without depth lying on a support: its mask (H, W), box (4,) px, the share of its ring on
    the support (``support_share``), and its size across, m (from the ring's depth)."""

    mask: np.ndarray
    box_xyxy: np.ndarray
    support_share: float
    extent_m: float


def depthless_regions(
    valid: np.ndarray, points: np.ndarray, supports: list[PlaneSupport], fx: float, *, min_area_px: int,
    extent_m: tuple[float, float], min_on_support: float, distance_m: float, ring_px: int = 4,
) -> list[DepthlessRegion]:  # fmt: skip
    """The holes of the depth image that a support surrounds: objects the sensor does not see (black ware).

    ``valid`` (H, W) bool marks the pixels with depth, ``points`` (H, W, 3) their camera-frame points.
    A hole (an 8-connected region without depth) is kept when it keeps off the image border, covers at
    least ``min_area_px``, at least ``min_on_support`` of the valid pixels in a ``ring_px`` ring round it
    lie on one of ``supports`` (within ``distance_m`` of its plane, inside its rectangle), and its size
    across, at the ring's median depth, lies within ``extent_m``. The loop runs over the few holes that
    pass the area test, each inside its box.
    """
    if not supports:
        return []
    h, w = valid.shape
    _, labels, stats, _ = cv2.connectedComponentsWithStats((~valid).astype(np.uint8), connectivity=8)
    out = []
    for k in np.flatnonzero(stats[:, 4] >= min_area_px):
        x, y, bw, bh = (int(v) for v in stats[k, :4])
        if k == 0 or x == 0 or y == 0 or x + bw >= w or y + bh >= h:
            continue  # label 0 is the valid depth; a hole on the image border is not enclosed
        x0, y0, x1, y1 = max(x - ring_px, 0), max(y - ring_px, 0), min(x + bw + ring_px, w), min(y + bh + ring_px, h)
        hole = labels[y0:y1, x0:x1] == k
        ring = ndimage.binary_dilation(hole, iterations=ring_px) & ~hole & valid[y0:y1, x0:x1]
        pts = points[y0:y1, x0:x1][ring]
        if len(pts) < 8:
            continue
        share = max(float(on_support(pts, sp, distance_m=distance_m, margin_m=0.0).mean()) for sp in supports)
        across = float(np.median(pts[:, 2])) * max(bw, bh) / fx
        if share < min_on_support or not extent_m[0] <= across <= extent_m[1]:
            continue
        mask = np.zeros((h, w), dtype=bool)
        mask[y0:y1, x0:x1] = hole
        out.append(DepthlessRegion(mask, np.array([x, y, x + bw, y + bh], dtype=float), share, across))
    return out
