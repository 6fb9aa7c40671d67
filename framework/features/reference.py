"""Slow, obvious references of :mod:`posekit.features.grid`, for its tests and ``bench_grid.py``.

One Python loop over the cells and one SVD per cell, as paper 003 §3.2 describes the step. Not
for pipelines: :func:`posekit.features.grid.grid_features` computes the same tensor in one pass.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from posekit.features.grid import CHANNELS, masked_vertices
from posekit.types import CameraIntrinsics

__all__ = ["grid_tensor_loop"]


def grid_tensor_loop(
    depth_m: Any, mask: Any, intrinsics: CameraIntrinsics, *, grid: int = 16, min_points: int = 3
) -> np.ndarray:
    """The (G, G, 7) grid tensor, cell by cell: centroid, SVD normal of the centred vertices, occupancy."""
    points, pixels = masked_vertices(depth_m, mask, intrinsics)
    out = np.zeros((grid, grid, len(CHANNELS)))
    x0, y0 = pixels.min(axis=0)
    x1, y1 = pixels.max(axis=0) + 1
    # the pixel centre u + ½ lies in column floor((u + ½ − x0) · G / (x1 − x0)), in exact integers
    cols = ((2 * (pixels[:, 0] - x0) + 1) * grid) // (2 * (x1 - x0))
    rows = ((2 * (pixels[:, 1] - y0) + 1) * grid) // (2 * (y1 - y0))
    for row in range(grid):
        for col in range(grid):
            cell = points[(cols == col) & (rows == row)]
            if len(cell) < min_points:
                continue
            centroid = cell.mean(axis=0)
            normal = np.linalg.svd(cell - centroid)[2][-1]
            if abs(normal @ centroid) < 1e-6 * np.linalg.norm(centroid):
                continue  # edge-on: the cell's vertices lie in one image row or column
            if normal @ centroid > 0:
                normal = -normal
            out[row, col] = [*normal, *centroid, 1.0]
    return out
