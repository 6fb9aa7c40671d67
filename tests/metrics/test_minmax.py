"""The pruned symmetry search of MSSD and MSPD equals the exhaustive min over every symmetry."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from posekit.metrics import pose_errors as pe
from posekit.metrics.minmax import extreme_points, min_over_symmetries
from posekit.metrics.symmetry import symmetry_transforms_from_info

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def _exhaustive_mssd(R_e, t_e, R_g, t_g, pts, S):
    est = np.einsum("bij,nj->bni", R_e, pts) + t_e[:, None]  # (B, N, 3)
    gt = np.einsum("ij,snj->sni", R_g, np.einsum("sij,nj->sni", S[:, :3, :3], pts) + S[:, None, :3, 3]) + t_g
    d = np.linalg.norm(est[:, None] - gt[None], axis=-1).max(axis=-1)  # (B, S)
    return d.min(axis=1)


def _exhaustive_mspd(R_e, t_e, R_g, t_g, pts, S):
    def proj(x):
        p = x @ K.T
        return p[..., :2] / p[..., 2:]

    est = proj(np.einsum("bij,nj->bni", R_e, pts) + t_e[:, None])
    gt = proj(np.einsum("ij,snj->sni", R_g, np.einsum("sij,nj->sni", S[:, :3, :3], pts) + S[:, None, :3, 3]) + t_g)
    d = np.linalg.norm(est[:, None] - gt[None], axis=-1).max(axis=-1)
    return d.min(axis=1)


def _cup_points(rng: np.random.Generator) -> np.ndarray:
    """A cylinder's surface (radius 4 cm, height 10 cm) with a handle that breaks nothing (the symmetry is given)."""
    theta = rng.uniform(0, 2 * np.pi, 3000)
    z = rng.uniform(-0.05, 0.05, 3000)
    return np.stack([0.04 * np.cos(theta), 0.04 * np.sin(theta), z], axis=1)


@pytest.mark.parametrize("case", ["continuous", "discrete", "none"])
def test_pruned_mssd_and_mspd_equal_the_exhaustive_search(case: str) -> None:
    rng = np.random.default_rng(7)
    pts = _cup_points(rng)
    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # 180° about x
    S = {
        "continuous": symmetry_transforms_from_info([flip], [{"axis": [0, 0, 1], "offset": [0, 0, 0]}], 0.01),
        "discrete": symmetry_transforms_from_info([flip]),
        "none": np.eye(4)[None],
    }[case]
    R_g = Rotation.random(random_state=1).as_matrix()
    t_g = np.array([0.02, -0.01, 0.6])
    # estimates from near-misses to far-off, and one exactly at a symmetry of the GT
    R_e = np.stack([Rotation.from_rotvec(rng.normal(size=3) * s).as_matrix() @ R_g for s in (0.02, 0.1, 0.5, 2.0)])
    R_e = np.concatenate([R_e, (R_g @ S[len(S) // 2, :3, :3])[None]])
    t_e = t_g + rng.normal(scale=0.01, size=(len(R_e), 3))
    t_e[-1] = t_g + R_g @ S[len(S) // 2, :3, 3]
    np.testing.assert_allclose(pe.mssd(R_e, t_e, R_g, t_g, pts, S), _exhaustive_mssd(R_e, t_e, R_g, t_g, pts, S),
                               rtol=1e-12, atol=1e-14)  # fmt: skip
    np.testing.assert_allclose(pe.mspd(R_e, t_e, R_g, t_g, pts, K, S), _exhaustive_mspd(R_e, t_e, R_g, t_g, pts, S),
                               rtol=1e-12, atol=1e-10)  # fmt: skip
    assert pe.mssd(R_e[-1], t_e[-1], R_g, t_g, pts, S) < 1e-12


def test_min_over_symmetries_handles_no_estimates_and_a_loose_subset() -> None:
    rng = np.random.default_rng(3)
    gt = rng.normal(size=(9, 50, 2))  # 9 symmetries' points
    est = rng.normal(size=(4, 50, 2))
    want = ((est[:, None] - gt[None]) ** 2).sum(-1).max(-1).min(-1)

    def gt_of(s_idx, p_idx):
        return gt[s_idx] if p_idx is None else gt[s_idx][:, p_idx]

    for subset in (np.array([0]), np.arange(50), np.array([3, 17, 40])):  # any subset bounds from below
        np.testing.assert_array_equal(min_over_symmetries(est, gt_of, 9, subset), want)
    assert min_over_symmetries(est[:0], gt_of, 9, np.array([0])).shape == (0,)


def test_extreme_points_are_on_the_hull_and_follow_the_content() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3))
    idx = extreme_points(pts)
    assert 8 <= len(idx) <= 64 and np.all(np.diff(idx) > 0)
    radius = np.linalg.norm(pts - pts.mean(0), axis=1)
    assert np.median(radius[idx]) > np.quantile(radius, 0.9)
    moved = pts.copy()
    moved[idx[0]] = 0.0  # same array shape, new content: not served from the cache
    assert idx[0] not in extreme_points(moved)
