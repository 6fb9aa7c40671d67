"""``min_s max_n |a_bn - g_sn|``, the symmetry search of MSSD and MSPD, pruned with an exact lower bound.

BOP's MSSD and MSPD take, for each estimate b, the minimum over the model's symmetries s of the
maximum over its points n of a distance. Checking every (b, s, n) costs B·S·N; a discretised
continuous symmetry has S in the hundreds and a model N in the thousands. The maximum over a subset
of the points is a lower bound of the maximum over all of them, so a symmetry whose subset bound
is already above the best full value found cannot win and is skipped. The answer is exactly the
exhaustive one (same arithmetic on the pairs that are evaluated); only the work differs.

The subset is the model's extreme points along 64 fixed directions: the points that move most
under a rotation, hence where the maximum usually is, which keeps the bound tight.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from posekit.metrics.points_cache import cached_for_points

__all__ = ["extreme_points", "min_over_symmetries"]

#: float64 elements in one intermediate (pairs, N, d) block.
_BLOCK_ELEMS = 2_000_000


def _fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (golden-angle spiral)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


_DIRECTIONS = _fibonacci_directions(64)


def extreme_points(points: np.ndarray) -> np.ndarray:
    """Indices of the points farthest out along 64 fixed directions from their centroid, (≤ 64,) sorted.

    Args:
        points: (N, 3) model points.
    """
    return cached_for_points("extremes", points, _extremes)


def _extremes(pts: np.ndarray) -> np.ndarray:
    return np.unique(np.argmax((pts - pts.mean(axis=0)) @ _DIRECTIONS.T, axis=0))


def min_over_symmetries(
    est: np.ndarray, gt_of: Callable[[np.ndarray, np.ndarray | None], np.ndarray], n_syms: int, subset: np.ndarray
) -> np.ndarray:
    """``min_s max_n |est[b, n] - gt_of(s)[n]|²`` for every b: squared, exact, pruned.

    Args:
        est: (B, N, d) the estimates' points (d = 3 model points, d = 2 projections).
        gt_of: ``gt_of(s_idx, point_idx)`` -> (len(s_idx), n, d), the ground truth's points under
            symmetries ``s_idx``, for the points ``point_idx`` (None: all N).
        n_syms: S, the number of symmetries (identity included).
        subset: (m,) point indices whose maximum bounds the full maximum from below.

    Returns:
        (B,) the squared min-max distance.
    """
    n_b = len(est)
    if n_syms == 1:
        return _pair_max(est, gt_of(np.zeros(1, dtype=np.int64), None), np.arange(n_b), np.zeros(n_b, np.int64))
    s_all = np.arange(n_syms)
    gt_sub = gt_of(s_all, subset)  # (S, m, d)
    bound = np.empty((n_b, n_syms))  # (B, S) squared max over the subset
    step = max(1, _BLOCK_ELEMS // max(1, gt_sub.size))
    for lo in range(0, n_b, step):
        diff = est[lo : lo + step, None, subset] - gt_sub[None]  # (b, S, m, d)
        bound[lo : lo + step] = np.einsum("bsnk,bsnk->bsn", diff, diff).max(axis=-1)
    order = np.argsort(bound, axis=1, kind="stable")
    bound_sorted = np.take_along_axis(bound, order, axis=1)
    rows = np.arange(n_b)
    best = _full(est, gt_of, rows, order[:, 0])
    pos, width = 1, 1
    while pos < n_syms:
        cols = slice(pos, pos + width)
        alive = bound_sorted[:, cols] < best[:, None]  # sorted: a row is done at its first False
        if not alive.any():
            break
        b_idx, c_idx = np.nonzero(alive)
        values = _full(est, gt_of, b_idx, order[b_idx, pos + c_idx])
        np.minimum.at(best, b_idx, values)
        pos, width = pos + width, width * 2
    return best


def _full(
    est: np.ndarray, gt_of: Callable[[np.ndarray, np.ndarray | None], np.ndarray], b_idx: np.ndarray, s_idx: np.ndarray
) -> np.ndarray:
    """Squared max distance over all points for the pairs (b_idx[k], s_idx[k]); (P,)."""
    s_unique, s_inverse = np.unique(s_idx, return_inverse=True)
    gt = gt_of(s_unique, None)  # (U, N, d)
    return _pair_max(est, gt, b_idx, s_inverse)


def _pair_max(est: np.ndarray, gt: np.ndarray, b_idx: np.ndarray, g_idx: np.ndarray) -> np.ndarray:
    """``max_n |est[b_idx[k], n] - gt[g_idx[k], n]|²`` for each pair k, in blocks; (P,)."""
    n_p, dim = est.shape[1:]
    step = max(1, _BLOCK_ELEMS // max(1, n_p * dim))
    out = np.empty(len(b_idx))
    for lo in range(0, len(b_idx), step):
        sl = slice(lo, lo + step)
        diff = est[b_idx[sl]] - gt[g_idx[sl]]  # (p, N, d)
        out[sl] = np.einsum("pnk,pnk->pn", diff, diff).max(axis=-1)
    return out
