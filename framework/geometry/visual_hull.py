"""Visual hull from bounding boxes: boxes for every view from the boxes of a few (paper 001 §V-A).

Paper 001 picks about 10 of the camera positions by farthest-point sampling
(:func:`farthest_views`), has the user box the object in those views only, carves the volume
whose every voxel projects inside every box (:func:`carve_from_boxes`, the visual hull of the
boxes' frusta) and projects that volume into all other views (:func:`hull_boxes`).

Conventions: poses are ``cam_from_world`` (4×4, metres); ``K`` is a pinhole matrix (no
distortion); points project with pixel centres at integers (as :func:`posekit.geometry.camera.project`);
a box is the pixel-edge bounds ``[x0, y0, x1, y1]`` of its pixels (as the BOP ground truth), so a
projection ``u`` lies in a box when ``x0 ≤ u + 0.5 ≤ x1``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from posekit.errors import InputError

__all__ = ["VoxelHull", "carve_from_boxes", "farthest_views", "hull_bounds", "hull_boxes"]

_NEAR_M = 1e-6  # points closer to (or behind) the camera plane than this are "behind the camera"
_CHUNK = 1 << 20  # point × view projections per block: a few float64 arrays of this many 3-vectors (~25 MB each)


@dataclass(frozen=True, eq=False)
class VoxelHull:
    """A carved voxel grid.

    Attributes:
        occupancy: (nx, ny, nz) bool, True where the voxel is inside the hull; index (i, j, k)
            is the voxel whose minimum corner is ``origin_m + voxel_m * (i, j, k)``.
        origin_m: (3,) world coordinates of the grid's minimum corner, metres.
        voxel_m: voxel side, metres.
    """

    occupancy: np.ndarray
    origin_m: np.ndarray
    voxel_m: float

    @property
    def n_occupied(self) -> int:
        return int(np.count_nonzero(self.occupancy))

    def centres(self) -> np.ndarray:
        """(N, 3) world coordinates of the occupied voxels' centres, metres."""
        return self.origin_m + (np.argwhere(self.occupancy) + 0.5) * self.voxel_m

    def _corner_lattice(self) -> np.ndarray:
        """(nx + 1, ny + 1, nz + 1) bool: the lattice corners that belong to an occupied voxel."""
        occ = self.occupancy
        corners = np.zeros(np.add(occ.shape, 1), dtype=bool)
        for dx in (0, 1):  # a lattice corner belongs to an occupied voxel of its 8 neighbours
            for dy in (0, 1):
                for dz in (0, 1):
                    corners[dx : dx + occ.shape[0], dy : dy + occ.shape[1], dz : dz + occ.shape[2]] |= occ
        return corners

    def corner_points(self) -> np.ndarray:
        """(P, 3) world coordinates of the distinct corners of the occupied voxels, metres."""
        return self.origin_m + np.argwhere(self._corner_lattice()) * self.voxel_m

    def extreme_corners(self) -> np.ndarray:
        """(P, 3) the lowest and highest occupied corner of each z column of the lattice, metres.

        A point between two others of its column is never a vertex of the convex hull, so these
        have the same convex hull (and the same projected boxes) as :meth:`corner_points`, with
        O(n²) instead of O(n³) points.
        """
        corners = self._corner_lattice()
        i, j = np.nonzero(corners.any(axis=2))
        first = np.argmax(corners, axis=2)[i, j]
        last = corners.shape[2] - 1 - np.argmax(corners[:, :, ::-1], axis=2)[i, j]
        idx = np.unique(np.concatenate([np.stack([i, j, first], -1), np.stack([i, j, last], -1)]), axis=0)
        return self.origin_m + idx * self.voxel_m

    def surface_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """The boundary of the occupied voxels as a closed triangle mesh with outward-facing triangles.

        Returns:
            vertices (V, 3) world coordinates, metres, and faces (F, 3) int64 vertex indices.
        """
        occ = np.pad(self.occupancy, 1)
        quads = []
        for axis in range(3):  # axes (a, b, c) cyclic, so every face template keeps the right-handed winding
            b, c = (axis + 1) % 3, (axis + 2) % 3
            for side, db, dc in ((1, (0, 1, 1, 0), (0, 0, 1, 1)), (-1, (0, 0, 1, 1), (0, 1, 1, 0))):
                open_face = occ & ~np.roll(occ, -side, axis=axis)
                vox = np.argwhere(open_face) - 1  # back to unpadded voxel indices
                offs = np.zeros((4, 3), dtype=np.int64)
                offs[:, axis] = 1 if side > 0 else 0
                offs[:, b], offs[:, c] = db, dc
                quads.append(vox[:, None, :] + offs[None])
        lattice = np.concatenate(quads).reshape(-1, 3)
        if not lattice.size:
            return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
        uniq, inverse = np.unique(lattice, axis=0, return_inverse=True)
        q = inverse.reshape(-1, 4)
        faces = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]).astype(np.int64)
        return self.origin_m + uniq * self.voxel_m, faces

    def touches_bounds(self) -> bool:
        """True when an occupied voxel lies on the grid's border: the carving region cut the hull."""
        occ = self.occupancy
        faces = (occ[0], occ[-1], occ[:, 0], occ[:, -1], occ[:, :, 0], occ[:, :, -1])
        return any(bool(f.any()) for f in faces)

    def bounds_m(self) -> np.ndarray:
        """(2, 3) min and max world corner of the occupied voxels (NaN when empty), metres."""
        if not self.n_occupied:
            return np.full((2, 3), np.nan)
        idx = np.argwhere(self.occupancy)
        return self.origin_m + np.stack([idx.min(axis=0), idx.max(axis=0) + 1]) * self.voxel_m


def farthest_views(cam_centres_m: Any, k: int, start: int = 0) -> np.ndarray:
    """Farthest-point sampling of camera positions (paper 001 §V-A: ~10 uniformly spread views).

    Starts at view ``start``, then repeatedly adds the view farthest from all chosen so far (ties:
    the lowest index), so the result is deterministic.

    Args:
        cam_centres_m: (V, 3) camera centres in one world frame, metres.
        k: how many views to pick, 1 ≤ k ≤ V.
        start: the first view.

    Returns:
        (k,) int64 view indices, in the order picked.

    Raises:
        InputError: bad shapes, non-finite centres, k < 1, k > V or a bad start.
    """
    centres = np.asarray(cam_centres_m, dtype=np.float64)
    if centres.ndim != 2 or centres.shape[1] != 3 or not np.all(np.isfinite(centres)):
        raise InputError(f"cam_centres_m: expected finite (V, 3) positions, got shape {centres.shape}")
    n = centres.shape[0]
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= n:
        raise InputError(f"k: expected 1 ≤ k ≤ {n} (the number of views), got {k!r}")
    if isinstance(start, bool) or not isinstance(start, (int, np.integer)) or not 0 <= start < n:
        raise InputError(f"start: expected a view index in [0, {n}), got {start!r}")
    chosen = [int(start)]
    dist = np.linalg.norm(centres - centres[start], axis=1)
    for _ in range(int(k) - 1):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(centres - centres[nxt], axis=1))
    return np.asarray(chosen, dtype=np.int64)


def _cameras(cams_from_world: Any, K: Any) -> tuple[np.ndarray, np.ndarray]:
    """(M, 4, 4) poses and (M, 3, 3) camera matrices, checked."""
    poses = np.asarray(cams_from_world, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or not np.all(np.isfinite(poses)):
        raise InputError(f"cams_from_world: expected finite (M, 4, 4) transforms, got shape {poses.shape}")
    mats = np.asarray(K, dtype=np.float64)
    if mats.shape == (3, 3):
        mats = np.broadcast_to(mats, (poses.shape[0], 3, 3))
    if mats.shape != (poses.shape[0], 3, 3) or not np.all(np.isfinite(mats)):
        raise InputError(f"K: expected (3, 3) or ({poses.shape[0]}, 3, 3) camera matrices, got shape {mats.shape}")
    if not np.allclose(mats[:, 2], [0.0, 0.0, 1.0]) or np.any(mats[:, 0, 0] <= 0) or np.any(mats[:, 1, 1] <= 0):
        raise InputError(f"K: expected pinhole matrices with fx, fy > 0 and last row (0, 0, 1), got {mats[0].tolist()}")
    return poses, mats


def _check_boxes(boxes_xyxy: Any, m: int) -> np.ndarray:
    boxes = np.asarray(boxes_xyxy, dtype=np.float64)
    if boxes.shape != (m, 4) or not np.all(np.isfinite(boxes)):
        raise InputError(f"boxes_xyxy: expected finite ({m}, 4) boxes, got shape {boxes.shape}")
    bad = np.flatnonzero((boxes[:, 2] <= boxes[:, 0]) | (boxes[:, 3] <= boxes[:, 1]))
    if bad.size:
        raise InputError(f"boxes_xyxy: box {int(bad[0])} is degenerate (x1 ≤ x0 or y1 ≤ y0): {boxes[bad[0]].tolist()}")
    return boxes


def _check_bounds(bounds_m: Any) -> np.ndarray:
    bounds = np.asarray(bounds_m, dtype=np.float64)
    if bounds.shape != (2, 3) or not np.all(np.isfinite(bounds)) or np.any(bounds[1] <= bounds[0]):
        raise InputError(f"bounds_m: expected [[xmin, ymin, zmin], [xmax, ymax, zmax]], min < max; got {bounds_m!r}")
    return bounds


def _project(points: np.ndarray, poses: np.ndarray, mats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (M, N, 2) (centres at integers) and depth (M, N) of world points (N, 3)."""
    img_from_world = mats @ poses[:, :3, :]  # (M, 3, 4); K's last row (0, 0, 1) keeps the depth
    pix = np.matmul(points, img_from_world[:, :, :3].transpose(0, 2, 1)) + img_from_world[:, None, :, 3]
    z = pix[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = pix[..., :2] / np.where(z > _NEAR_M, z, np.nan)[..., None]
    return uv, z


def _inside_all(points: np.ndarray, poses: np.ndarray, mats: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N,) bool: each point (N, 3) is in front of every camera and projects inside every box (one block)."""
    uv, z = _project(points, poses, mats)
    x, y = uv[..., 0] + 0.5, uv[..., 1] + 0.5  # pixel-edge coordinates of the boxes
    b = boxes[:, None, :]
    with np.errstate(invalid="ignore"):  # NaN (behind the camera) compares False
        ok = (z > _NEAR_M) & (x >= b[..., 0]) & (x <= b[..., 2]) & (y >= b[..., 1]) & (y <= b[..., 3])
    return ok.all(axis=0)


def _grid(bounds: np.ndarray, voxel_m: float) -> tuple[np.ndarray, tuple[int, int, int]]:
    """The grid's origin (3,) and shape covering ``bounds`` with voxels of side ``voxel_m``."""
    shape = np.maximum(1, np.ceil((bounds[1] - bounds[0]) / voxel_m - 1e-9)).astype(np.int64)
    return bounds[0].copy(), (int(shape[0]), int(shape[1]), int(shape[2]))


def carve_from_boxes(
    cams_from_world: Any,
    K: Any,
    boxes_xyxy: Any,
    bounds_m: Any,
    voxel_m: float,
    *,
    max_voxels: int = 50_000_000,
) -> VoxelHull:
    """The visual hull of boxes: the voxels whose centre projects inside every view's box.

    A voxel behind (or on the plane of) any camera is carved. Paper 001 §V-A carves with the
    boxes instead of silhouettes, so the hull encloses the object but is larger than it.

    Args:
        cams_from_world: (M, 4, 4) camera poses, metres.
        K: (3, 3) or (M, 3, 3) pinhole camera matrices.
        boxes_xyxy: (M, 4) the object's box in each view, pixel-edge coordinates.
        bounds_m: (2, 3) the world region to carve: min and max corners, metres
            (:func:`hull_bounds` finds a tight one).
        voxel_m: voxel side, metres (> 0).
        max_voxels: refuse grids larger than this (memory and time).

    Returns:
        The carved grid (its origin is ``bounds_m[0]``).

    Raises:
        InputError: bad shapes, degenerate boxes, bad bounds or voxel size, or a grid too large.
    """
    poses, mats = _cameras(cams_from_world, K)
    boxes = _check_boxes(boxes_xyxy, poses.shape[0])
    bounds = _check_bounds(bounds_m)
    if not (isinstance(voxel_m, (int, float, np.floating)) and np.isfinite(voxel_m) and voxel_m > 0):
        raise InputError(f"voxel_m: expected a length > 0 m, got {voxel_m!r}")
    origin, shape = _grid(bounds, float(voxel_m))
    if int(np.prod(shape)) > max_voxels:
        raise InputError(
            f"voxel_m: {voxel_m:g} m gives {shape[0]}×{shape[1]}×{shape[2]} voxels over bounds "
            f"{bounds.tolist()}, more than {max_voxels}; use larger voxels or tighter bounds"
        )
    n = int(np.prod(shape))
    occupancy = np.empty(n, dtype=bool)
    step = max(1, _CHUNK // poses.shape[0])
    for lo in range(0, n, step):  # blocks of voxels: their centres are made per block, never all at once
        idx = np.stack(np.unravel_index(np.arange(lo, min(n, lo + step)), shape), axis=-1)
        occupancy[lo : lo + step] = _inside_all(origin + (idx + 0.5) * float(voxel_m), poses, mats, boxes)
    return VoxelHull(occupancy.reshape(shape), origin, float(voxel_m))


def _finite_range(uv: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of ``uv`` over ``axis``, ignoring NaN (+inf / -inf where all are NaN)."""
    finite = np.isfinite(uv)
    return np.where(finite, uv, np.inf).min(axis=axis), np.where(finite, uv, -np.inf).max(axis=axis)


def _cells_overlap(corners: np.ndarray, poses: np.ndarray, mats: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(C,) bool: the cells (C, 8, 3) may meet every view's box (projected corner box overlaps it,
    or the cell straddles the camera plane), and none lies wholly behind a camera."""
    n = corners.shape[0]
    uv, z = _project(corners.reshape(-1, 3), poses, mats)
    uv = uv.reshape(poses.shape[0], n, 8, 2) + 0.5
    z = z.reshape(poses.shape[0], n, 8)
    front = z > _NEAR_M
    lo, hi = _finite_range(uv, axis=2)
    b = boxes[:, None, :]
    overlaps = (lo[..., 0] <= b[..., 2]) & (hi[..., 0] >= b[..., 0]) & (lo[..., 1] <= b[..., 3])
    overlaps &= hi[..., 1] >= b[..., 1]
    straddles = front.any(axis=-1) & ~front.all(axis=-1)
    return ((overlaps | straddles) & front.any(axis=-1)).all(axis=0)


def _coarse_bounds(
    poses: np.ndarray, mats: np.ndarray, boxes: np.ndarray, search: np.ndarray, cells: int
) -> np.ndarray | None:
    """One level of :func:`hull_bounds`: the kept cells' bounds grown by one cell, or None."""
    cell_m = float(np.max(search[1] - search[0])) / cells
    origin, shape = _grid(search, cell_m)
    idx = np.indices(shape).reshape(3, -1).T
    offsets = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.float64)
    keep = np.empty(idx.shape[0], dtype=bool)
    step = max(1, _CHUNK // (8 * poses.shape[0]))
    for lo in range(0, idx.shape[0], step):  # blocks of cells, each vectorised over cells × corners × views
        corners = origin + (idx[lo : lo + step, None, :] + offsets[None]) * cell_m  # (C, 8, 3)
        keep[lo : lo + step] = _cells_overlap(corners, poses, mats, boxes)
    if not keep.any():
        return None
    kept = idx[keep]
    out = origin + np.stack([kept.min(axis=0) - 1, kept.max(axis=0) + 2]) * cell_m
    return np.stack([np.maximum(out[0], search[0]), np.minimum(out[1], search[1])])


def hull_bounds(
    cams_from_world: Any,
    K: Any,
    boxes_xyxy: Any,
    search_bounds_m: Any,
    *,
    cells: int = 24,
    levels: int = 2,
) -> np.ndarray | None:
    """A tight region around the boxes' hull inside a (large) search region, for :func:`carve_from_boxes`.

    Conservative coarse carving: the search region is cut into ``cells`` cells along its longest
    side, and a cell is kept when the bounding box of its 8 projected corners overlaps every
    view's box (a cell straddling a camera plane is kept); the kept cells' bounds, grown by one
    cell and clipped to the search region, are the next level's search region. The exact hull
    lies inside the result; where the result meets ``search_bounds_m``, the hull may go on outside.

    Args:
        cams_from_world: (M, 4, 4) camera poses, metres.
        K: (3, 3) or (M, 3, 3) pinhole camera matrices.
        boxes_xyxy: (M, 4) boxes, pixel-edge coordinates.
        search_bounds_m: (2, 3) where to look, metres.
        cells: cells along the region's longest side per level, 2..256.
        levels: coarse-to-fine levels, 1..8.

    Returns:
        (2, 3) bounds in metres, or None when no cell survives (the boxes' frusta do not meet).
    """
    poses, mats = _cameras(cams_from_world, K)
    boxes = _check_boxes(boxes_xyxy, poses.shape[0])
    bounds: np.ndarray | None = _check_bounds(search_bounds_m)
    for label, value, top in (("cells", cells, 256), ("levels", levels, 8)):
        least = 2 if label == "cells" else 1
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not least <= value <= top:
            raise InputError(f"{label}: expected an integer in [{least}, {top}], got {value!r}")
    for _ in range(int(levels)):
        assert bounds is not None
        bounds = _coarse_bounds(poses, mats, boxes, bounds, int(cells))
        if bounds is None:
            return None
    return bounds


def _hull_vertices(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull of (P, 3) points: its vertices (H, 3) and edges (E, 2) as vertex indices."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    simplices = np.searchsorted(hull.vertices, hull.simplices)  # hull.vertices is sorted
    edges = np.concatenate([simplices[:, [0, 1]], simplices[:, [1, 2]], simplices[:, [0, 2]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    return points[hull.vertices], edges


def hull_boxes(hull: VoxelHull, cams_from_world: Any, K: Any, image_size: tuple[int, int]) -> np.ndarray:
    """The hull's box in every view: the projection of the occupied voxels' corners, clipped to the image.

    A box of a point set's perspective projection is the box of its convex hull's vertices, so only
    those are projected. Where the hull crosses a camera's plane, its edges are cut at the near
    plane and the (then very large) box is clipped to the image.

    Args:
        hull: from :func:`carve_from_boxes`.
        cams_from_world: (V, 4, 4) camera poses, metres.
        K: (3, 3) or (V, 3, 3) pinhole camera matrices.
        image_size: (width, height) in pixels.

    Returns:
        (V, 4) boxes ``[x0, y0, x1, y1]`` in pixel-edge coordinates; a row is NaN where the hull is
        empty, wholly behind the camera, or projects outside the image.
    """
    poses, mats = _cameras(cams_from_world, K)
    width, height = (int(v) for v in image_size)
    out = np.full((poses.shape[0], 4), np.nan)
    if not hull.n_occupied:
        return out
    verts, edges = _hull_vertices(hull.extreme_corners())
    cam = np.einsum("mij,nj->mni", poses[:, :3, :3], verts) + poses[:, None, :3, 3]  # (V, H, 3)
    # points where the hull's edges cross the near plane, so that a partly visible hull keeps its box
    za, zb = cam[:, edges[:, 0], 2], cam[:, edges[:, 1], 2]
    crosses = (za - _NEAR_M) * (zb - _NEAR_M) < 0
    with np.errstate(divide="ignore", invalid="ignore"):  # the cut lies at z = 2·near, just in front
        s = np.where(crosses, (2 * _NEAR_M - za) / (zb - za), np.nan)[..., None]
    cut = cam[:, edges[:, 0]] + s * (cam[:, edges[:, 1]] - cam[:, edges[:, 0]])  # NaN where no crossing
    pts = np.concatenate([cam, cut], axis=1)
    z = pts[..., 2]
    pix = np.einsum("mij,mnj->mni", mats, pts)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = pix[..., :2] / np.where(z > _NEAR_M, z, np.nan)[..., None] + 0.5
    seen = np.isfinite(uv).all(axis=-1).any(axis=-1)
    lo, hi = _finite_range(uv, axis=1)
    boxes = np.concatenate([lo, hi], axis=1)
    boxes = np.clip(boxes, 0.0, [width, height, width, height])
    visible = seen & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    out[visible] = boxes[visible]
    return out
