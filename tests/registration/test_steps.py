"""Gauss-Newton and SVD steps against explicit Jacobians and known motions."""

from __future__ import annotations

import numpy as np

from posekit.geometry.se3 import axis_angle_to_matrix, random_rotations
from posekit.registration import (
    Association,
    JacobianBuffers,
    apply_increment,
    cap_step,
    kabsch_batch,
    point_to_plane_system,
    point_to_point_terms,
    rodrigues,
    solve_damped,
)


def _random_association(seed: int, n_hyp: int = 3, n_pts: int = 40) -> Association:
    rng = np.random.default_rng(seed)
    points = rng.normal(0.0, 0.05, (3, n_hyp, n_pts)) + np.array([0.0, 0.0, 0.5])[:, None, None]
    normals = rng.normal(size=(3, n_hyp, n_pts))
    normals /= np.linalg.norm(normals, axis=0)
    inlier = rng.random((n_hyp, n_pts)) < 0.7
    ones = np.ones((n_hyp, n_pts), bool)
    return Association(points, rng.normal(0.0, 0.01, (n_hyp, n_pts)), normals, inlier, ones, ones)


def test_point_to_plane_system_equals_the_explicit_jacobian() -> None:
    assoc = _random_association(0)
    H, g, weighted = point_to_plane_system(assoc)
    assert H.shape == (3, 6, 6) and g.shape == (3, 6) and weighted.shape == (3, 40)
    for a in range(3):
        rows = []
        for i in np.flatnonzero(assoc.inlier[a]):
            p, m = assoc.points[:, a, i], assoc.scene_normals[:, a, i]
            rows.append(np.concatenate([np.cross(p, m), m]))  # ∂r/∂(ω, υ) of r = (exp([ω]×) p + υ − q) · m
        J = np.array(rows)
        r = assoc.residual[a, assoc.inlier[a]]
        np.testing.assert_allclose(H[a], J.T @ J, atol=1e-12)
        np.testing.assert_allclose(g[a], J.T @ r, atol=1e-12)
        np.testing.assert_allclose(weighted[a], np.where(assoc.inlier[a], assoc.residual[a], 0.0))


def test_point_to_plane_system_reuses_its_buffers() -> None:
    buffers = JacobianBuffers()
    for seed, n_hyp in ((1, 4), (2, 2)):  # the second, smaller call fits in the first one's memory
        assoc = _random_association(seed, n_hyp)
        fresh = point_to_plane_system(assoc)
        reused = point_to_plane_system(assoc, buffers)
        for a, b in zip(fresh, reused, strict=True):
            np.testing.assert_array_equal(a, b)
    assert buffers.views(2, 40)[0].base is buffers.views(4, 40)[0].base


def test_point_to_point_terms_equal_the_explicit_jacobian() -> None:
    rng = np.random.default_rng(1)
    P = rng.normal(0.0, 0.1, (3, 4, 10))
    a_idx = np.array([0, 0, 2, 2, 2, 3])  # sorted by hypothesis; hypothesis 1 has none
    n_idx = np.array([1, 5, 0, 3, 9, 4])
    diff = rng.normal(0.0, 0.01, (3, 6))
    H, g = point_to_point_terms(P, (a_idx, n_idx), diff, 0.5)
    for a in range(4):
        H_ref, g_ref = np.zeros((6, 6)), np.zeros(6)
        for k in np.flatnonzero(a_idx == a):
            p = P[:, a, n_idx[k]]
            for axis in range(3):
                e = np.eye(3)[axis]
                row = np.concatenate([np.cross(p, e), e])  # ∂d_axis/∂(ω, υ) of d = exp([ω]×) p + υ − q
                H_ref += 0.5 * np.outer(row, row)
                g_ref += 0.5 * diff[axis, k] * row
        np.testing.assert_allclose(H[a], H_ref, atol=1e-12)
        np.testing.assert_allclose(g[a], g_ref, atol=1e-12)


def test_one_gauss_newton_step_recovers_a_small_motion_of_three_planes() -> None:
    # samples on three orthogonal walls, displaced by a small known motion; one step undoes it to first order
    rng = np.random.default_rng(2)
    walls = [np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])]
    q = np.concatenate([rng.uniform(0.0, 0.1, (30, 3)) * (1 - w) for w in walls]) + np.array([0.0, 0.0, 0.5])
    m = np.concatenate([np.tile(w, (30, 1)) for w in walls])
    omega_true, upsilon_true = np.array([0.002, -0.001, 0.003]), np.array([0.001, 0.002, -0.001])
    p = q @ axis_angle_to_matrix(-omega_true).T - upsilon_true  # the model moved away by the inverse motion
    residual = np.einsum("ni,ni->n", p - q, m)
    ones = np.ones((1, len(p)), bool)
    assoc = Association(p.T[:, None, :].copy(), residual[None], m.T[:, None, :].copy(), ones, ones, ones)
    H, g, _ = point_to_plane_system(assoc)
    xi = solve_damped(H, g, np.array([True]), 0.0)
    np.testing.assert_allclose(xi[0, :3], omega_true, atol=2e-5)
    np.testing.assert_allclose(xi[0, 3:], axis_angle_to_matrix(omega_true) @ upsilon_true, atol=2e-5)


def test_solve_damped_and_the_skipped_hypotheses() -> None:
    rng = np.random.default_rng(3)
    A = rng.normal(size=(2, 6, 6))
    H = np.matmul(A, np.swapaxes(A, 1, 2)) + 6 * np.eye(6)
    g = rng.normal(size=(2, 6))
    expected = np.linalg.solve(H[0] + 1e-12 * np.eye(6), -g[0])
    xi = solve_damped(H.copy(), g.copy(), np.array([True, False]), 0.0)
    np.testing.assert_allclose(xi[0], expected, rtol=1e-9)
    np.testing.assert_array_equal(xi[1], np.zeros(6))


def test_cap_step() -> None:
    xi = np.array([[0.5, 0.0, 0.0, 0.001, 0.0, 0.0], [0.01, 0.0, 0.0, 0.0, 0.05, 0.0]])
    omega, upsilon, rot_n, tr_n = cap_step(xi, 0.1, 0.01)
    np.testing.assert_allclose(rot_n, [0.1, 0.002])  # scaled by 0.2 (rotation cap), then 0.2 (translation cap)
    np.testing.assert_allclose(tr_n, [0.0002, 0.01])
    np.testing.assert_allclose(omega[0], [0.1, 0.0, 0.0])
    np.testing.assert_allclose(upsilon[1], [0.0, 0.01, 0.0])
    free = cap_step(xi, None, None)
    np.testing.assert_array_equal(free[0], xi[:, :3])
    np.testing.assert_array_equal(free[1], xi[:, 3:])


def test_rodrigues_and_apply_increment() -> None:
    omega = np.array([[0.3, -0.2, 0.1], [0.0, 0.0, 0.0]])
    R = rodrigues(omega)
    np.testing.assert_allclose(R[0], axis_angle_to_matrix(omega[0]), atol=1e-12)
    np.testing.assert_allclose(R[1], np.eye(3), atol=1e-15)
    assert rodrigues(np.zeros((0, 3))).shape == (0, 3, 3)
    poses = np.stack([np.eye(4)] * 3)
    poses[:, :3, 3] = [0.0, 0.0, 0.5]
    index = np.array([0, 2])
    upsilon = np.array([[0.01, 0.0, 0.0], [0.0, 0.0, 0.0]])
    apply_increment(poses, index, poses[index, :3, :3], poses[index, :3, 3], omega, upsilon)
    np.testing.assert_allclose(poses[0, :3, :3], R[0], atol=1e-12)
    np.testing.assert_allclose(poses[0, :3, 3], R[0] @ [0.0, 0.0, 0.5] + [0.01, 0.0, 0.0], atol=1e-12)
    untouched = np.eye(4)
    untouched[2, 3] = 0.5
    np.testing.assert_array_equal(poses[1], untouched)


def test_kabsch_weights_and_empty_sets() -> None:
    rng = np.random.default_rng(4)
    src = rng.normal(size=(2, 30, 3))
    rot = random_rotations(2, 5)
    dst = np.einsum("bij,bnj->bni", rot, src) + np.array([0.1, -0.2, 0.3])
    weights = np.ones((2, 30))
    weights[1] = 0.0  # no pairs: identity
    r, t = kabsch_batch(src, dst, weights)
    np.testing.assert_allclose(r[0], rot[0], atol=1e-10)
    np.testing.assert_allclose(t[0], [0.1, -0.2, 0.3], atol=1e-10)
    np.testing.assert_array_equal(r[1], np.eye(3))
    np.testing.assert_array_equal(t[1], np.zeros(3))
    mirrored = src.copy()
    mirrored[..., 2] *= -1  # a reflection is no rotation: the result stays proper
    r_m, _ = kabsch_batch(src, mirrored, np.ones((2, 30)))
    np.testing.assert_allclose(np.linalg.det(r_m), [1.0, 1.0], atol=1e-12)
