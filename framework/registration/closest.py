"""Closest model samples of many query points: a precomputed lookup grid, or exact k-d tree queries.

Point-to-point ICP pairs every scene point with its nearest model sample at every iteration. A
k-d tree query costs about a microsecond per point; :class:`ClosestSampleGrid` instead stores,
for each cell of a regular grid over the model's box (grown by the pairing reach), the ``k``
samples nearest to the cell's centre, so that one lookup is an array gather. The candidates of a
point are then ranked by their exact distances to it; the nearest of them is the true nearest
sample unless the point lies far from its cell's centre and between two samples, which a cell
much smaller than the sample spacing makes rare.
"""

from __future__ import annotations

import math

import numpy as np

from posekit.lazy import lazy_module

spatial = lazy_module("scipy.spatial")

__all__ = ["ClosestSampleGrid", "nearest_facing"]

#: largest grid built, cells (int16 candidates: 4 per cell → 64 MB); a finer cell is coarsened to fit
MAX_CELLS = 8_000_000


class ClosestSampleGrid:
    """The ``k`` samples nearest to each cell centre of a grid around ``points`` (object frame).

    Args:
        points: (N, 3) model samples, metres.
        cell_m: the grid's cell side, metres (coarsened when the grid would exceed :data:`MAX_CELLS`).
        reach_m: how far beyond the samples' box the grid extends (the pairing distance), metres.
        k: candidates per cell.
    """

    def __init__(self, points: np.ndarray, cell_m: float, reach_m: float, k: int = 4) -> None:
        points = np.asarray(points, dtype=np.float64)
        self.k = int(min(k, len(points)))
        self.origin = points.min(axis=0) - reach_m
        extent = points.max(axis=0) + reach_m - self.origin
        cell = float(cell_m)
        while math.prod(int(np.ceil(e / cell)) + 1 for e in extent) > MAX_CELLS:
            cell *= 1.25
        self.cell_m = cell
        self.shape = tuple(int(np.ceil(e / cell)) + 1 for e in extent)
        centres = self.origin + cell * np.stack(np.meshgrid(*(np.arange(n) for n in self.shape), indexing="ij"), -1)
        tree = spatial.cKDTree(points)
        near, _ = tree.query(centres.reshape(-1, 3), k=1, distance_upper_bound=reach_m + cell)
        table = np.full((len(near), self.k), -1, dtype=np.int16 if len(points) < 2**15 else np.int32)
        useful = np.isfinite(near)  # cells farther than the reach from every sample pair with nothing
        _, idx = tree.query(centres.reshape(-1, 3)[useful], k=self.k)
        table[useful] = idx.reshape(-1, self.k)
        self.table = table
        self._shape = np.array(self.shape)
        self._strides = np.array([self.shape[1] * self.shape[2], self.shape[2], 1])

    def candidates(self, local: np.ndarray) -> np.ndarray:
        """(..., k) sample indices near each of ``local: (..., 3)`` object-frame points; -1 = none (outside)."""
        ijk = np.rint((local - self.origin) * (1.0 / self.cell_m)).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < self._shape), axis=-1)
        flat = np.where(inside, ijk @ self._strides, 0)
        out = self.table[flat].astype(np.int64)
        out[~inside] = -1
        return out


def nearest_facing(
    local: np.ndarray,
    candidates: np.ndarray,
    points: np.ndarray,
    facing: np.ndarray | None,
    max_distance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The nearest candidate of each query point, optionally only among samples facing the camera.

    Args:
        local: (A, M, 3) query points of A poses, object frame; candidates: (A, M, k) sample
            indices (-1 = none).
        points: (N, 3) the samples.
        facing: (A, N) bool, which samples face the camera in each pose (None: all may pair).
        max_distance: candidates farther away are not partners, metres.

    Returns:
        dist: (A, M) metres (inf = no partner); index: (A, M) sample index (0 where none).
    """
    ok = candidates >= 0
    safe = np.where(ok, candidates, 0)
    diff = points[safe] - local[:, :, None]
    d2 = np.einsum("amki,amki->amk", diff, diff)
    ok &= d2 <= max_distance**2
    if facing is not None:
        ok &= np.take_along_axis(facing, safe.reshape(len(facing), -1), axis=1).reshape(safe.shape)
    d2 = np.where(ok, d2, np.inf)
    best = np.argmin(d2, axis=-1)[..., None]
    dist = np.sqrt(np.take_along_axis(d2, best, axis=-1)[..., 0])
    return dist, np.where(np.isfinite(dist), np.take_along_axis(safe, best, axis=-1)[..., 0], 0)
