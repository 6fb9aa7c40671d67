"""Depth-normal grid features of a masked object (paper 003 §3.2–3.3), vectorised over cells.

- :func:`masked_vertices`: mask ∧ depth → camera-frame vertices, computed inside the mask's box only;
- :func:`grid_features`: the vertices' box split into a fixed G × G grid; per cell the centroid,
  the normal (smallest principal axis of the cell's vertices, the SVD normal, oriented to the
  camera) and the occupancy, as one (G, G, 7) tensor (:data:`CHANNELS`);
- :func:`rim_features`: the leftmost, rightmost and topmost points of the mask's outer contour
  (the upper rim of a plate, bowl or cup), with their vertices and window normals.

All cells come from one sparse product (cell one-hot × per-vertex moments) and the closed-form
3 × 3 eigen-solver batched over cells, never a loop over cells or pixels. The paper's per-cell
SVD took 0.8 s per object at 16 × 16 and more than 4 s at 32 × 32 (§5);
:mod:`posekit.features.reference` holds the loop reference the tests compare against.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from posekit.errors import InputError
from posekit.geometry.camera import pixel_rays
from posekit.lazy import lazy_module
from posekit.types import CameraIntrinsics

cv2 = lazy_module("cv2")
sparse = lazy_module("scipy.sparse")

__all__ = [
    "CHANNELS",
    "GridFeatures",
    "RimFeatures",
    "cell_index",
    "cell_moments",
    "edge_on",
    "grid_features",
    "masked_vertices",
    "moment_normals",
    "rim_features",
    "smallest_eigenvectors",
]

#: The channels of :attr:`GridFeatures.tensor`: the cell normal, its centroid (m, camera frame), occupancy.
CHANNELS = ("nx", "ny", "nz", "x", "y", "z", "occupancy")


@dataclass(frozen=True)
class RimFeatures:
    """The rim points of a mask (paper 003 §3.3): leftmost, rightmost and topmost contour points.

    Attributes:
        pixels: (3, 2) float64 contour points (u, v), px.
        points: (3, 3) float64 camera-frame vertices, m (zeros where not valid).
        normals: (3, 3) float64 unit normals facing the camera (zeros where not valid).
        valid: (3,) bool, False when the window around the point holds too few vertices.
    """

    pixels: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    valid: np.ndarray

    def vector(self) -> np.ndarray:
        """(21,) float32: per point the vertex, the normal and the validity flag."""
        rows = np.concatenate([self.points, self.normals, self.valid[:, None].astype(np.float64)], axis=1)
        return rows.reshape(-1).astype(np.float32)


@dataclass(frozen=True)
class GridFeatures:
    """The grid representation of one masked object.

    Attributes:
        tensor: (G, G, 7) float32, channels :data:`CHANNELS`; all zeros in unoccupied cells.
        counts: (G, G) int64 vertices per cell.
        box_xyxy: (4,) float64 the vertices' box, pixel-edge coordinates (x1, y1 exclusive).
        n_vertices: vertices in the mask with valid depth.
        rim: the rim points, or None when not asked for.
    """

    tensor: np.ndarray
    counts: np.ndarray
    box_xyxy: np.ndarray
    n_vertices: int
    rim: RimFeatures | None = None


def _crop(mask: np.ndarray, depth_m: np.ndarray) -> tuple[slice, slice, np.ndarray]:
    """The mask's bounding rows and columns and the valid (mask ∧ finite depth > 0) pixels inside them."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return slice(0, 0), slice(0, 0), np.zeros((0, 0), dtype=bool)
    rs, cs = slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)
    d = depth_m[rs, cs]
    with np.errstate(invalid="ignore"):
        valid = mask[rs, cs] & (d > 0) & np.isfinite(d)
    return rs, cs, valid


def _check(depth_m: Any, mask: Any, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    depth = np.asarray(depth_m)
    m = np.asarray(mask)
    if depth.ndim != 2:
        raise InputError(f"depth_m: expected an (H, W) depth image in metres, got shape {depth.shape}")
    if m.shape != depth.shape:
        raise InputError(f"mask: expected shape {depth.shape} (the depth's), got {m.shape}")
    if (intrinsics.height, intrinsics.width) != depth.shape:
        size = f"{depth.shape[1]}×{depth.shape[0]}"
        raise InputError(f"intrinsics: {intrinsics.width}×{intrinsics.height} do not match the depth's {size}")
    return depth, m.astype(bool, copy=False)


def masked_vertices(depth_m: Any, mask: Any, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """The camera-frame vertices of the mask's pixels with valid depth (the paper's mask AND depth).

    Args:
        depth_m: (H, W) depth, m (0, negative or non-finite = missing); mask: (H, W) bool.
        intrinsics: the camera, matching the image size.

    Returns:
        points: (N, 3) float64 m, camera frame, row-major pixel order; pixels: (N, 2) int64 (u, v).
    """
    depth, m = _check(depth_m, mask, intrinsics)
    rs, cs, valid = _crop(m, depth)
    points = _crop_points(depth, intrinsics, rs, cs, valid)
    rows, cols = np.nonzero(valid)
    return points, np.stack([cols + cs.start, rows + rs.start], axis=-1).astype(np.int64)


def _crop_points(
    depth: np.ndarray, intrinsics: CameraIntrinsics, rs: slice, cs: slice, valid: np.ndarray
) -> np.ndarray:
    """(N, 3) float64 camera-frame points of the crop's valid pixels, row-major."""
    z = depth[rs, cs][valid].astype(np.float64)
    return pixel_rays(intrinsics)[rs, cs][valid] * z[:, None]


def _cell_table(span: int, grid: int) -> np.ndarray:
    """(span,) int64: the cell of each pixel of a box ``span`` px wide, floor((i + ½) · G / span) exactly."""
    return ((2 * np.arange(span, dtype=np.int64) + 1) * grid) // (2 * span)


def cell_index(pixels: np.ndarray, grid: int) -> tuple[np.ndarray, np.ndarray]:
    """The G × G cell of every pixel over the pixels' own box (row-major cell index).

    Args:
        pixels: (N, 2) int (u, v), N ≥ 1; grid: cells per side G.

    Returns:
        cells: (N,) int64 in [0, G²), cell = row · G + column; box_xyxy: (4,) float64 pixel-edge box.
    """
    lo = pixels.min(axis=0)
    hi = pixels.max(axis=0) + 1
    rows = _cell_table(int(hi[1] - lo[1]), grid)[pixels[:, 1] - lo[1]]
    cols = _cell_table(int(hi[0] - lo[0]), grid)[pixels[:, 0] - lo[0]]
    return rows * grid + cols, np.array([lo[0], lo[1], hi[0], hi[1]], dtype=np.float64)


def cell_moments(points: np.ndarray, cells: np.ndarray, n_cells: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-cell count, centroid and covariance of the points, in one sparse product.

    The points are centred on their mean first, so the second moments keep their precision.

    Args:
        points: (N, 3) float64; cells: (N,) int in [0, n_cells).

    Returns:
        counts: (C,) int64; centroids: (C, 3) float64 (zeros in empty cells);
        covariances: (C, 3, 3) float64, the biased (1/n) covariance (zeros in empty cells).
    """
    n = len(points)
    origin = points.mean(axis=0) if n else np.zeros(3)
    q = points - origin
    moments = np.empty((n, 10))
    moments[:, 0] = 1.0
    moments[:, 1:4] = q
    for k, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        np.multiply(q[:, i], q[:, j], out=moments[:, 4 + k])
    one_hot = sparse.csc_matrix((np.ones(n), cells, np.arange(n + 1)), shape=(n_cells, n))
    sums = one_hot @ moments  # (C, 10)
    counts = np.rint(sums[:, 0]).astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.where(counts > 0, 1.0 / np.maximum(sums[:, 0], 1.0), 0.0)
    mean_q = sums[:, 1:4] * inv[:, None]
    second = sums[:, 4:] * inv[:, None]
    xx, xy, xz, yy, yz, zz = (second[:, k] for k in range(6))
    cov = np.stack([xx, xy, xz, xy, yy, yz, xz, yz, zz], axis=1).reshape(-1, 3, 3)
    cov -= mean_q[:, :, None] * mean_q[:, None, :]
    centroids = np.where(counts[:, None] > 0, mean_q + origin, 0.0)
    return counts, centroids, cov


def smallest_eigenvectors(a: np.ndarray) -> np.ndarray:
    """Unit eigenvectors of the smallest eigenvalue of (C, 3, 3) symmetric matrices, in closed form.

    The eigenvalue from the trigonometric solution of the characteristic cubic (Smith 1961), the
    vector as the longest cross product of two rows of ``A − λ I``. Matrices with a repeated
    smallest eigenvalue (no unique direction) get numpy's ``eigh`` answer, the zero matrix (0, 0, 1).
    """
    a00, a11, a22 = a[:, 0, 0], a[:, 1, 1], a[:, 2, 2]
    a01, a02, a12 = a[:, 0, 1], a[:, 0, 2], a[:, 1, 2]
    q = (a00 + a11 + a22) / 3.0
    p1 = a01**2 + a02**2 + a12**2
    p = np.sqrt(((a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1) / 6.0)
    safe = np.where(p > 0, p, 1.0)
    b00, b11, b22 = (a00 - q) / safe, (a11 - q) / safe, (a22 - q) / safe
    b01, b02, b12 = a01 / safe, a02 / safe, a12 / safe
    det = b00 * (b11 * b22 - b12**2) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    phi = np.arccos(np.clip(det / 2.0, -1.0, 1.0)) / 3.0
    lam = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)  # the smallest root
    m = a - lam[:, None, None] * np.eye(3)
    crosses = np.stack([np.cross(m[:, 0], m[:, 1]), np.cross(m[:, 0], m[:, 2]), np.cross(m[:, 1], m[:, 2])], axis=1)
    norms = np.linalg.norm(crosses, axis=2)
    best = np.argmax(norms, axis=1)
    top = norms[np.arange(len(a)), best]
    out = crosses[np.arange(len(a)), best] / np.where(top > 0, top, 1.0)[:, None]
    # a repeated smallest root leaves every cross product ~0: no unique axis in closed form
    scale = np.maximum(np.abs(a).reshape(len(a), 9).max(axis=1, initial=0.0), 1e-300)
    weak = top <= 1e-10 * scale**2
    out[weak & (scale <= 1e-300)] = (0.0, 0.0, 1.0)  # the zero matrix: any axis
    weak &= scale > 1e-300
    if weak.any():
        out[weak] = np.linalg.eigh(a[weak])[1][:, :, 0]
    return out


def moment_normals(covariances: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """Unit normals (smallest principal axis) of (C, 3, 3) covariances, flipped to face the camera.

    Facing the camera means ``n · centroid < 0`` (the camera at the origin). Returns (C, 3) float64.
    """
    normals = smallest_eigenvectors(covariances)
    flip = np.einsum("ij,ij->i", normals, centroids) > 0
    normals[flip] *= -1.0
    return normals


def edge_on(normals: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """(C,) bool: normals at 90° (within 1e-6 rad) to the ray through their centroid.

    A cell whose vertices all lie in one image row or column has such a normal: it spans the plane
    of those pixels' rays, not the surface, so it carries no orientation.
    """
    dist = np.linalg.norm(centroids, axis=1)
    return np.abs(np.einsum("ij,ij->i", normals, centroids)) < 1e-6 * np.maximum(dist, 1e-12)


def grid_features(
    depth_m: Any,
    mask: Any,
    intrinsics: CameraIntrinsics,
    *,
    grid: int = 16,
    min_points: int = 3,
    rim: bool = True,
    rim_window_px: int = 7,
) -> GridFeatures:
    """The (G, G, 7) grid tensor of a masked object (paper 003 §3.2, Figs. 3–4).

    Args:
        depth_m: (H, W) depth, m; mask: (H, W) bool object mask; intrinsics: the camera.
        grid: cells per side (the paper's 16; 32 finer).
        min_points: vertices a cell needs for a normal (3: a plane); fewer leave it unoccupied, as
            does an :func:`edge_on` normal.
        rim: also extract :func:`rim_features`; rim_window_px: their window side, px.

    Raises:
        InputError: when the mask holds fewer than ``min_points`` vertices with valid depth, or no
            cell holds that many.
    """
    if not 1 <= grid <= 256:
        raise InputError(f"grid: expected 1..256 cells per side, got {grid!r}")
    if min_points < 3:
        raise InputError(f"min_points: expected ≥ 3 (a normal needs a plane), got {min_points!r}")
    depth, m = _check(depth_m, mask, intrinsics)
    rs, cs, valid = _crop(m, depth)
    points = _crop_points(depth, intrinsics, rs, cs, valid)
    if len(points) < min_points:
        raise InputError(f"mask: {len(points)} pixels with valid depth, fewer than min_points = {min_points}")
    rows, cols = np.flatnonzero(valid.any(axis=1)), np.flatnonzero(valid.any(axis=0))
    r0, c0 = rows[0], cols[0]
    table = _cell_table(rows[-1] + 1 - r0, grid)[:, None] * grid + _cell_table(cols[-1] + 1 - c0, grid)[None, :]
    cells = table[valid[r0 : rows[-1] + 1, c0 : cols[-1] + 1]]
    box = np.array([c0 + cs.start, r0 + rs.start, cols[-1] + 1 + cs.start, rows[-1] + 1 + rs.start], dtype=np.float64)
    counts, centroids, cov = cell_moments(points, cells, grid * grid)
    tensor = np.zeros((grid * grid, len(CHANNELS)))
    full = np.flatnonzero(counts >= min_points)
    if len(full) == 0:
        raise InputError(f"mask: no grid cell holds min_points = {min_points} of its {len(points)} vertices")
    normals = moment_normals(cov[full], centroids[full])
    facing = ~edge_on(normals, centroids[full])
    keep = full[facing]
    tensor[keep, :3] = normals[facing]
    tensor[keep, 3:6] = centroids[keep]
    tensor[keep, 6] = 1.0
    rim_out = rim_features(depth_m, mask, intrinsics, window_px=rim_window_px) if rim else None
    return GridFeatures(
        tensor=tensor.reshape(grid, grid, len(CHANNELS)).astype(np.float32),
        counts=counts.reshape(grid, grid),
        box_xyxy=box,
        n_vertices=len(points),
        rim=rim_out,
    )


def _outer_contour(mask_crop: np.ndarray) -> np.ndarray | None:
    """(M, 2) int (u, v) of the largest outer contour of a cropped mask, or None without one."""
    contours, _ = cv2.findContours(mask_crop.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    return max(contours, key=cv2.contourArea).reshape(-1, 2)


def _middle_of_extreme(contour: np.ndarray, axis: int, side: int) -> np.ndarray:
    """The contour point in the middle of the run at the extreme of ``axis`` (side −1: min, 1: max)."""
    coord = contour[:, axis] * side
    run = contour[coord == coord.max()]
    return run[np.argsort(run[:, 1 - axis], kind="stable")[len(run) // 2]]


def rim_features(
    depth_m: Any, mask: Any, intrinsics: CameraIntrinsics, *, window_px: int = 7, min_points: int = 3
) -> RimFeatures:
    """The rim points of a mask's outer contour (paper 003 §3.3, Fig. 5): leftmost, rightmost, topmost.

    Where the contour runs along the extreme row or column, the middle of that run is taken.
    Each point's vertex is the valid mask pixel nearest to it in a ``window_px`` square around it;
    its normal is the smallest principal axis of that window's vertices, facing the camera.

    Args:
        depth_m: (H, W) depth, m; mask: (H, W) bool; intrinsics: the camera.
        window_px: odd side of the window, px; min_points: vertices a window needs for a normal.
    """
    depth, m = _check(depth_m, mask, intrinsics)
    if window_px < 3 or window_px % 2 == 0:
        raise InputError(f"window_px: expected an odd side ≥ 3, got {window_px!r}")
    rs, cs, valid = _crop(m, depth)
    contour = _outer_contour(m[rs, cs]) if valid.size else None
    if contour is None:
        zeros = np.zeros((3, 3))
        return RimFeatures(np.zeros((3, 2)), zeros, zeros.copy(), np.zeros(3, dtype=bool))
    picks = np.stack([_middle_of_extreme(contour, 0, -1), _middle_of_extreme(contour, 0, 1),
                      _middle_of_extreme(contour, 1, -1)])  # fmt: skip
    r = window_px // 2
    offsets = np.arange(-r, r + 1)
    h, w = valid.shape
    wu = picks[:, 0, None, None] + offsets[None, None, :]  # (3, 1, k)
    wv = picks[:, 1, None, None] + offsets[None, :, None]  # (3, k, 1)
    inside = (wu >= 0) & (wu < w) & (wv >= 0) & (wv < h)  # (3, k, k)
    wu_c, wv_c = np.clip(wu, 0, w - 1), np.clip(wv, 0, h - 1)
    ok = inside & valid[wv_c, wu_c]
    rows, cols = wv_c + rs.start, wu_c + cs.start
    pts = pixel_rays(intrinsics)[rows, cols] * depth[rows, cols, None].astype(np.float64)  # (3, k, k, 3)
    pts = np.where(ok[..., None], pts, 0.0).reshape(3, -1, 3)
    ok = ok.reshape(3, -1)
    n = ok.sum(axis=1)
    dist = (wu - picks[:, 0, None, None]) ** 2 + (wv - picks[:, 1, None, None]) ** 2
    nearest = np.argmin(np.where(ok, dist.reshape(3, -1), np.iinfo(np.int64).max), axis=1)
    vertex = pts[np.arange(3), nearest]
    mean = pts.sum(axis=1) / np.maximum(n, 1)[:, None]
    q = np.where(ok[..., None], pts - mean[:, None], 0.0)
    cov = np.einsum("bni,bnj->bij", q, q) / np.maximum(n, 1)[:, None, None]
    normals = moment_normals(cov, mean)
    good = n >= min_points
    pixels = (picks + np.array([cs.start, rs.start])).astype(np.float64)
    return RimFeatures(pixels, np.where(good[:, None], vertex, 0.0), np.where(good[:, None], normals, 0.0), good)
