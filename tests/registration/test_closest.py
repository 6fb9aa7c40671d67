"""The closest-sample lookup grid and the facing-aware choice among its candidates."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from posekit.registration import ClosestSampleGrid, nearest_facing


def _samples(n: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.box(extents=(0.12, 0.03, 0.01))  # a thin bar: front and back faces 10 mm apart
    pts, faces = trimesh.sample.sample_surface_even(mesh, n, seed=0)
    return np.asarray(pts), mesh.face_normals[faces]


def test_the_grid_finds_the_exact_nearest_sample_of_almost_every_point() -> None:
    pts, _ = _samples()
    grid = ClosestSampleGrid(pts, 0.002, 0.03)
    rng = np.random.default_rng(1)
    query = pts[rng.integers(0, len(pts), 4000)] + rng.normal(0.0, 0.004, (4000, 3))
    dist, idx = nearest_facing(query[None], grid.candidates(query[None]), pts, None, 0.03)
    true_dist, true_idx = cKDTree(pts).query(query)
    assert np.mean(idx[0] == true_idx) > 0.97
    assert np.all(dist[0] >= true_dist - 1e-12) and np.max(dist[0] - true_dist) < 0.002  # never far off


def test_points_outside_the_grid_or_beyond_the_reach_have_no_partner() -> None:
    pts, _ = _samples()
    grid = ClosestSampleGrid(pts, 0.002, 0.01)
    far = np.array([[[0.0, 0.0, 0.5], [0.0, 0.0, 0.014], [0.0, 0.0, 0.006]]])  # outside; 9 mm off; 1 mm off
    cand = grid.candidates(far)
    assert np.all(cand[0, 0] == -1)
    dist, idx = nearest_facing(far, cand, pts, None, 0.005)
    assert np.isinf(dist[0, :2]).all() and np.isfinite(dist[0, 2]) and idx[0, 0] == 0


def test_only_samples_facing_the_camera_pair_when_asked() -> None:
    pts, nrm = _samples()
    # a point just behind the bar's back face (z = -5 mm) seen by a camera on +z, with two candidates:
    # the nearest back-face sample (facing away) and the nearest front-face (z = +5 mm) one
    query = np.array([[[0.01, 0.0, -0.0052]]])
    back, front = (np.flatnonzero(np.isclose(pts[:, 2], z)) for z in (-0.005, 0.005))
    pick = [back[np.argmin(np.linalg.norm(pts[back] - query[0, 0], axis=1))],
            front[np.argmin(np.linalg.norm(pts[front] - query[0, 0], axis=1))]]  # fmt: skip
    cand = np.array([[pick]])
    facing = (np.einsum("ni,ni->n", nrm, pts - np.array([0.0, 0.0, 1.0])) < 0)[None]
    _, plain = nearest_facing(query, cand, pts, None, 0.03)
    dist, chosen = nearest_facing(query, cand, pts, facing, 0.03)
    assert plain[0, 0] == pick[0] and chosen[0, 0] == pick[1] and 0.0100 < dist[0, 0] < 0.013
    dist, _ = nearest_facing(query, cand[..., :1], pts, facing, 0.03)  # only the back face: no partner
    assert np.isinf(dist[0, 0])


def test_a_fine_cell_on_a_large_model_is_coarsened_to_fit() -> None:
    import posekit.registration.closest as closest

    pts, _ = _samples(200)
    old = closest.MAX_CELLS
    closest.MAX_CELLS = 20_000
    try:
        grid = ClosestSampleGrid(pts * 10.0, 0.002, 0.03)  # a 1.2 m bar
    finally:
        closest.MAX_CELLS = old
    assert np.prod(grid.shape) <= 20_000 and grid.cell_m > 0.002
