"""posekit.geometry.planes: RANSAC and support planes, robust surface fits, the planar model frame."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from posekit.geometry.planes import (
    depth_edges,
    fit_height_plane,
    fit_inverse_depth_plane,
    fit_planes_ransac,
    oriented_extents,
    planar_frame,
    planarity_rms_m,
    principal_plane,
)
from posekit.types import ObjectModel


def _plane_points(rng: np.random.Generator, n: int, normal: np.ndarray, d: float) -> np.ndarray:
    """(n, 3) points on n · x + d = 0 around the point nearest the origin."""
    normal = normal / np.linalg.norm(normal)
    a = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    uv = rng.uniform(-0.3, 0.3, (n, 2))
    return -d * normal + uv[:, :1] * a + uv[:, 1:] * b


def test_ransac_finds_two_planes_largest_first() -> None:
    rng = np.random.default_rng(3)
    floor = _plane_points(rng, 3000, np.array([0.0, -0.2, -1.0]), 1.0)
    wall = _plane_points(rng, 1000, np.array([1.0, 0.0, -0.3]), 0.6)
    planes = fit_planes_ransac(
        np.concatenate([floor, wall]), rng, max_planes=3, distance_m=0.005, min_fraction=0.1, iterations=200
    )
    assert len(planes) == 2
    for plane, truth in zip(planes, ([0.0, -0.2, -1.0], [1.0, 0.0, -0.3]), strict=True):
        n = np.asarray(truth) / np.linalg.norm(truth)
        assert abs(abs(plane[:3] @ n) - 1.0) < 1e-6
        assert plane[3] > 0  # the camera on the positive side


def test_height_plane_drops_outliers() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.05, 0.05, (400, 2))
    z = 0.74 + 0.3 * xy[:, 0] - 0.1 * xy[:, 1]
    z[:40] += 0.02  # a wall
    fit = fit_height_plane(np.column_stack([xy, z]), min_residual_m=5e-4)
    assert fit is not None and fit.inliers == 360
    np.testing.assert_allclose(fit.gradient, [0.3, -0.1], atol=1e-9)
    assert fit.normal() @ np.array([0.0, 0.0, 1.0]) > 0


def test_inverse_depth_plane_recovers_q() -> None:
    rng = np.random.default_rng(1)
    n, d = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0]), 0.7  # n · x = d
    rays = np.vstack([rng.uniform(-0.2, 0.2, (2, 500)), np.ones((1, 500))])
    z = d / (n @ rays)
    z[:50] *= 1.05  # behind the plane: a support seen past the part
    found = fit_inverse_depth_plane(rays, z, iterations=2, min_tolerance_m=1e-3)
    assert found is not None
    q, tol = found
    np.testing.assert_allclose(q, n / d, rtol=1e-6)
    assert tol == pytest.approx(1e-3)
    assert fit_inverse_depth_plane(rays[:, :2], z[:2], iterations=2, min_tolerance_m=1e-3) is None


def test_principal_plane_and_planarity_agree() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.1, 0.05, 0.0], [0.0, 0.05, 0.002]])
    centroid, vt, rms = principal_plane(pts)
    np.testing.assert_allclose(centroid, pts.mean(axis=0))
    assert abs(vt[2] @ [0.0, 0.0, 1.0]) > 0.99
    assert rms == pytest.approx(planarity_rms_m(pts), rel=1e-9)
    assert principal_plane(pts[:2])[2] == 0.0


def test_depth_edges_mark_both_sides_of_a_step() -> None:
    depth = np.full((4, 6), 1.0)
    depth[:, 3:] = 1.2
    depth[0, 0] = 0.0  # missing: never an edge
    edges = depth_edges(depth, 0.03)
    assert edges[:, 2].all() and edges[:, 3].all()
    assert not edges[:, [0, 1, 4, 5]].any()


def test_planar_frame_of_a_plate() -> None:
    mesh = trimesh.creation.box(extents=(0.2, 0.1, 0.01))
    model = ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)
    geo = planar_frame(model)
    np.testing.assert_allclose(geo.canon_from_obj, np.eye(3))
    assert geo.half_thickness_m == pytest.approx(0.005)
    assert geo.top_area_m2 == pytest.approx(0.02)
    assert geo.elongation == pytest.approx(2.0)
    assert planar_frame(model) is geo  # cached


def test_preemptive_ransac_keeps_the_plane_and_counts_on_all_score_points() -> None:
    from posekit.geometry.planes import _best_plane

    rng = np.random.default_rng(5)
    plane_pts = _plane_points(rng, 4000, np.array([0.2, -0.5, -1.0]), 0.9)
    clutter = rng.uniform([-0.5, -0.5, 0.3], [0.5, 0.5, 1.5], (6000, 3))
    points = np.concatenate([plane_pts, clutter])
    plane, count = _best_plane(points, np.random.default_rng(0), distance_m=0.005, iterations=200, score_points=3000)
    n = np.array([0.2, -0.5, -1.0]) / np.linalg.norm([0.2, -0.5, -1.0])
    assert abs(abs(plane[:3] @ n) - 1.0) < 0.01
    truth = np.count_nonzero(np.abs(points @ plane[:3] + plane[3]) < 0.005)
    assert abs(count - truth) < 0.1 * truth  # estimated from 3000 of 10 000 points


def test_oriented_extents_of_an_l_of_two_carton_faces_measure_the_carton() -> None:
    # the front (16 × 10 cm) and side (16 × 6 cm) faces of a standing carton, seen across its edge
    rng = np.random.default_rng(0)
    z = rng.uniform(0.0, 0.16, 4000)
    front = np.c_[rng.uniform(0.0, 0.10, 2000), np.zeros(2000), z[:2000]]
    side = np.c_[np.zeros(2000), rng.uniform(0.0, 0.06, 2000), z[2000:]]
    rot = Rotation.from_euler("zx", [35.0, 20.0], degrees=True).as_matrix()
    ext = oriented_extents(np.r_[front, side] @ rot.T + [0.1, -0.2, 0.9])
    np.testing.assert_allclose(ext, [0.16, 0.10, 0.06], atol=0.004)
