"""Per-column reductions of tall, narrow arrays (point sets ``(N, 3)``, projections ``(N, 2)``).

numpy reduces ``axis=0`` of a C-ordered ``(N, d)`` array row by row, with an inner loop of length
d: at d = 3 that is 20–40× slower than reducing a contiguous row (numpy 2.4, here: 7.3 ms against
0.3 ms for the minimum of 300k points). These take the columns as rows instead; the results are
the same numbers (the mean is a BLAS dot product, equal to ``mean(axis=0)`` to rounding).
"""

from __future__ import annotations

import numpy as np

__all__ = ["column_bounds", "column_mean"]


def column_mean(points: np.ndarray) -> np.ndarray:
    """(d,) mean of the rows of ``points: (N, d)``, N ≥ 1 (float64 for float64 input)."""
    return np.ones(len(points), dtype=points.dtype) @ points / len(points)


def column_bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(d,) smallest and (d,) largest value of each column of ``points: (N, d)``, N ≥ 1."""
    rows = np.ascontiguousarray(points.T)
    return rows.min(axis=1), rows.max(axis=1)
