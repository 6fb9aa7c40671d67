"""Batched registration steps: point-to-plane Gauss-Newton (paper 000 eq. 1) and point-to-point SVD.

The point-to-plane energy ``E(T) = Σ ((T p − q) · m)²`` is linearised about the current pose with
the left increment ``exp([ω]×)``, ``υ``; its 6×6 normal equations are solved per hypothesis by
Cholesky (paper 000 §II-B). The point-to-point step is Kabsch / Umeyama without scale (Besl and
McKay 1992).
"""

from __future__ import annotations

import numpy as np

from posekit.lazy import lazy_module
from posekit.registration.association import Association

spatial = lazy_module("scipy.spatial")

__all__ = [
    "JacobianBuffers",
    "apply_increment",
    "cap_step",
    "kabsch_batch",
    "point_to_plane_system",
    "point_to_point_terms",
    "rodrigues",
    "solve_damped",
]


class JacobianBuffers:
    """Memory for :func:`point_to_plane_system` reused over the iterations of a level (sized by the first call).

    Fresh (7, A, N) arrays each iteration would be returned to the system and faulted in again.
    """

    def __init__(self) -> None:
        self._rows = self._rows_t = self._cols = np.empty(0)

    def views(self, n_hyp: int, n_pts: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Contiguous (7, A, N), (A, 7, N) and (A, N, 6) views of the buffers (contents undefined)."""
        size = 7 * n_hyp * n_pts
        if self._rows.size < size:
            self._rows, self._rows_t, self._cols = np.empty(size), np.empty(size), np.empty(6 * n_hyp * n_pts)
        return (
            self._rows[:size].reshape(7, n_hyp, n_pts),
            self._rows_t[:size].reshape(n_hyp, 7, n_pts),
            self._cols[: 6 * n_hyp * n_pts].reshape(n_hyp, n_pts, 6),
        )


def point_to_plane_system(
    assoc: Association, buffers: JacobianBuffers | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normal equations of the point-to-plane residuals of the inliers of an association.

    Builds J (A, 7, N) with rows ``(p × m, m)·w`` and ``r·w`` (w = 1 for an inlier, else 0);
    since w² = w, one batched product J Jᵀ holds H = Σ (p × m, m)(p × m, m)ᵀ, g = Σ r (p × m, m).
    ``buffers`` hold J between calls (then the returned residuals are a view into them).

    Returns:
        H: (A, 6, 6); g: (A, 6); weighted residuals (A, N) (r on the inliers, 0 elsewhere).
    """
    w = assoc.inlier.astype(np.float64)
    n_act, n_pts = w.shape
    if buffers is None:
        buffers = JacobianBuffers()
    Jc, J, Jt = buffers.views(n_act, n_pts)  # J built channel-first (contiguous), then one transposed copy
    px, py, pz = assoc.points
    np.multiply(assoc.scene_normals, w, out=Jc[3:6])
    mx, my, mz = Jc[3], Jc[4], Jc[5]
    np.multiply(py, mz, out=Jc[0])
    Jc[0] -= pz * my
    np.multiply(pz, mx, out=Jc[1])
    Jc[1] -= px * mz
    np.multiply(px, my, out=Jc[2])
    Jc[2] -= py * mx
    np.multiply(assoc.residual, w, out=Jc[6])
    np.copyto(J, Jc.transpose(1, 0, 2))  # (A, 7, N)
    np.copyto(Jt, J[:, :6].transpose(0, 2, 1))  # (A, N, 6)
    HH = np.matmul(J, Jt)  # (A, 7, 6), both contiguous
    H = HH[:, :6].copy()  # (A, 6, 6)
    g = HH[:, 6].copy()  # (A, 6) = Σ w r (p × m, m)
    return H, g, Jc[6]


def point_to_point_terms(
    P: np.ndarray, pulled: tuple[np.ndarray, np.ndarray], diff: np.ndarray, weight: float
) -> tuple[np.ndarray, np.ndarray]:
    """Normal-equation terms (A, 6, 6) and (A, 6) of weighted point-to-point residuals d = p − q.

    ``P`` is (3, A, N); ``pulled`` the (K,) hypothesis (sorted) and sample indices of the pulled
    samples and ``diff`` their (3, K) residuals. Component k of d has the Jacobian row
    (p × e_k, e_k), so in closed form ``H = Σ w [[|p|² I − p pᵀ, [p]×], [[p]×ᵀ, I]]`` and
    ``g = Σ w (p × d, d)``: the per-hypothesis sums of the (1, p) × (p, d) outer products are one
    ``np.add.reduceat`` over the K pulled samples.
    """
    n_hyp = P.shape[1]
    a_idx, n_idx = pulled
    p = P[:, a_idx, n_idx]  # (3, K)
    left = np.empty((4, len(a_idx)))
    left[0] = weight
    np.multiply(p, weight, out=left[1:])
    right = np.concatenate([p, diff])  # (6, K)
    outer = left[:, None, :] * right[None, :, :]  # (4, 6, K)
    hyps, first = np.unique(a_idx, return_index=True)
    sums = np.add.reduceat(outer, first, axis=2)  # (4, 6, G)
    prod = np.zeros((n_hyp, 4, 6))
    prod[hyps] = sums.transpose(2, 0, 1)  # rows: Σ w (p | d) ; Σ w p (p | d)ᵀ
    s1, s2, pd = prod[:, 0, :3], prod[:, 1:, :3], prod[:, 1:, 3:]
    s0 = np.bincount(a_idx, minlength=n_hyp) * weight  # Σ w
    H = np.zeros((n_hyp, 6, 6))
    H[:, :3, :3] = np.trace(s2, axis1=1, axis2=2)[:, None, None] * np.eye(3) - s2
    cross = np.zeros((n_hyp, 3, 3))
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -s1[:, 2], s1[:, 1], -s1[:, 0]
    cross[:, 1, 0], cross[:, 2, 0], cross[:, 2, 1] = s1[:, 2], -s1[:, 1], s1[:, 0]
    H[:, :3, 3:] = cross
    H[:, 3:, :3] = np.swapaxes(cross, 1, 2)
    H[:, 3:, 3:] = s0[:, None, None] * np.eye(3)
    g = np.empty((n_hyp, 6))
    g[:, 0] = pd[:, 1, 2] - pd[:, 2, 1]
    g[:, 1] = pd[:, 2, 0] - pd[:, 0, 2]
    g[:, 2] = pd[:, 0, 1] - pd[:, 1, 0]
    g[:, 3:] = prod[:, 0, 3:]
    return H, g


def solve_damped(H: np.ndarray, g: np.ndarray, ok: np.ndarray, damping: float) -> np.ndarray:
    """(A, 6) increment (ω, υ) solving ``(H + λ I) ξ = −g`` by batched Cholesky; modifies ``H`` and ``g``.

    Args:
        H: (A, 6, 6) and g: (A, 6) normal equations.
        ok: (A,) bool; the others get the zero increment.
        damping: Levenberg damping λ relative to the mean diagonal of H (plus 1e-12).
    """
    diag = np.trace(H, axis1=1, axis2=2) / 6.0
    H += (damping * diag + 1e-12)[:, None, None] * np.eye(6)
    H[~ok] = np.eye(6)
    g[~ok] = 0.0
    L = np.linalg.cholesky(H)
    y = np.linalg.solve(L, -g[..., None])
    return np.linalg.solve(np.swapaxes(L, 1, 2), y)[..., 0]


def cap_step(
    xi: np.ndarray, max_rad: float | None, max_m: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Trust region: (A, 6) increments scaled so that |ω| ≤ ``max_rad`` and |υ| ≤ ``max_m`` (None = no cap).

    Returns ω (A, 3), υ (A, 3) and their norms |ω| (A,) rad and |υ| (A,) m, after the cap.
    """
    omega, upsilon = xi[:, :3], xi[:, 3:]
    rot_n = np.sqrt(np.einsum("ai,ai->a", omega, omega))
    tr_n = np.sqrt(np.einsum("ai,ai->a", upsilon, upsilon))
    if max_rad is not None or max_m is not None:
        scale = np.ones(len(xi))
        if max_rad is not None:
            scale = np.minimum(scale, max_rad / np.maximum(rot_n, 1e-300))
        if max_m is not None:
            scale = np.minimum(scale, max_m / np.maximum(tr_n, 1e-300))
        omega, upsilon = omega * scale[:, None], upsilon * scale[:, None]
        rot_n, tr_n = rot_n * scale, tr_n * scale
    return omega, upsilon, rot_n, tr_n


def rodrigues(omega: np.ndarray) -> np.ndarray:
    """(A, 3, 3) rotations exp([ω]×) of (A, 3) rotation vectors (scipy's exact map, one call)."""
    if len(omega) == 0:
        return np.zeros((0, 3, 3))
    return spatial.transform.Rotation.from_rotvec(omega).as_matrix().reshape(-1, 3, 3)


def apply_increment(
    poses: np.ndarray, index: np.ndarray, rot: np.ndarray, trans: np.ndarray, omega: np.ndarray, upsilon: np.ndarray
) -> None:
    """Left-multiply ``poses[index]`` (in place) by the increment: R ← exp([ω]×) R, t ← exp([ω]×) t + υ.

    Args:
        poses: (B, 4, 4); index: (A,) int; rot: (A, 3, 3) and trans: (A, 3) the current poses[index];
        omega: (A, 3) rad; upsilon: (A, 3) m.
    """
    dR = rodrigues(omega)
    poses[index, :3, :3] = np.matmul(dR, rot)
    poses[index, :3, 3] = np.einsum("aij,aj->ai", dR, trans) + upsilon


def kabsch_batch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transforms ``dst ≈ R src + t`` of B weighted point sets (Kabsch / Umeyama, no scale).

    Args:
        src: (B, N, 3); dst: (B, N, 3); weights: (B, N) ≥ 0 (0 = not a pair).

    Returns:
        R: (B, 3, 3) proper rotations; t: (B, 3). Identity where the weights sum to 0.
    """
    wsum = weights.sum(axis=1)
    safe = np.where(wsum > 0, wsum, 1.0)
    mu_s = np.einsum("bn,bni->bi", weights, src) / safe[:, None]
    mu_d = np.einsum("bn,bni->bi", weights, dst) / safe[:, None]
    cov = np.einsum("bn,bni,bnj->bij", weights, dst - mu_d[:, None], src - mu_s[:, None])  # Σ w (d - μd)(s - μs)ᵀ
    u, _, vt = np.linalg.svd(cov)
    det = np.linalg.det(np.matmul(u, vt))
    fix = np.ones((len(src), 3))
    fix[:, 2] = np.where(det < 0, -1.0, 1.0)
    rot = np.matmul(u * fix[:, None, :], vt)
    rot[wsum <= 0] = np.eye(3)
    trans = mu_d - np.einsum("bij,bj->bi", rot, mu_s)
    trans[wsum <= 0] = 0.0
    return rot, trans
