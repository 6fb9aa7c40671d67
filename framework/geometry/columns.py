"""Per-column reductions of tall, narrow arrays (point sets ``(N, 3)``, projections ``(N, 2)``).

numpy reduces ``axis=0`` of a C-ordered ``(N, d)`` array row by row, with an inner loop of length
d: at d = 3 that is 20–40× slower than reducing a contiguous row (numpy 2.4, here: 7.3 ms against
0.3 ms for the minimum of 300k points). :func:`column_mean` takes the mean as a BLAS dot product instead,
equal to ``mean(axis=0)`` to rounding; for bounds, reduce ``points.T`` copied to C order, or
project onto ``(k, 3)`` axes as ``axes @ points.T`` and reduce along ``axis=1``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["column_mean"]


def column_mean(points: np.ndarray) -> np.ndarray:
    """(d,) mean of the rows of ``points: (N, d)``, N ≥ 1 (float64 for float64 input)."""
    return np.ones(len(points), dtype=points.dtype) @ points / len(points)
