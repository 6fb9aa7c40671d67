"""Projective association and the fit scores on hand-made cases whose answer is known by hand."""

from __future__ import annotations

import numpy as np
import pytest

from posekit.registration import (
    LevelSamples,
    associate,
    build_scene_pyramid,
    fit_metrics,
    pixel_indices,
)
from posekit.types import CameraIntrinsics

# 9 × 7 px, pixel centres at integer (u, v), principal point on pixel (4, 3)
INTR = CameraIntrinsics(fx=10.0, fy=10.0, cx=4.0, cy=3.0, width=9, height=7)
WALL = np.full((7, 9), 0.5, np.float32)  # a fronto-parallel wall 0.5 m away, normal (0, 0, -1)
DD2 = 0.05**2  # δd = 5 cm
COS_MAX = float(np.cos(np.radians(45.0)))  # δθ = 45°


def _tilted(deg: float) -> list[float]:
    """A unit normal tilted by ``deg`` from (0, 0, -1) towards +x."""
    a = np.radians(deg)
    return [float(np.sin(a)), 0.0, float(-np.cos(a))]


# object-frame samples, at the identity rotation and t = (0, 0, 0.5)
POINTS = np.array([
    [0.0, 0.0, 0.0],  # 0: on the wall, facing it            -> inlier, residual 0
    [0.0, 0.0, -0.02],  # 1: 2 cm in front of the wall          -> inlier, residual 0.02
    [0.0, 0.0, 0.0],  # 2: facing away from the camera        -> not visible
    [0.0, 0.0, -0.1],  # 3: 10 cm in front (> δd)              -> visible, rejected
    [0.01, 0.0, 0.0],  # 4: normal 60° off the wall's (> δθ)   -> visible, rejected
    [1.0, 0.0, 0.0],  # 5: projects outside the image         -> visible, unmatched
    [0.0, 0.0, 0.0],  # 6: seen at 80° grazing                -> visible, not counted with a 75° limit
])  # fmt: skip
NORMALS = np.array([
    [0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], _tilted(60.0), [0.0, 0.0, -1.0],
    _tilted(80.0),
])  # fmt: skip
ROT = np.eye(3)[None]
TRANS = np.array([[0.0, 0.0, 0.5]])


def test_association_on_a_wall() -> None:
    scene = build_scene_pyramid(WALL, INTR, 1)
    assoc = associate(0, scene, ROT, TRANS, LevelSamples.of(POINTS, NORMALS), None, DD2, COS_MAX)
    assert assoc.points.shape == (3, 1, 7) and assoc.inlier.shape == (1, 7)
    np.testing.assert_allclose(assoc.points[:, 0].T, POINTS + TRANS)
    np.testing.assert_array_equal(assoc.visible[0], [True, True, False, True, True, True, True])
    np.testing.assert_array_equal(assoc.inlier[0], [True, True, False, False, False, False, False])
    np.testing.assert_allclose(assoc.residual[0, :2], [0.0, 0.02], atol=1e-12)  # (p − q) · m, m = (0, 0, -1)
    np.testing.assert_allclose(assoc.scene_normals[:, 0, 0], [0.0, 0.0, -1.0], atol=1e-12)
    assert assoc.pull is None
    error, ratio, inliers, counted = fit_metrics(assoc)
    # e = √E / |Ω| = √(0.02²) / 2; ratio = 2 inliers of the 6 visible samples
    np.testing.assert_allclose(error, [0.01])
    np.testing.assert_allclose(ratio, [2 / 6])
    assert inliers[0] == 2 and counted[0] == 6


def test_grazing_limit_and_self_occlusion_mask() -> None:
    scene = build_scene_pyramid(WALL, INTR, 1)
    samples = LevelSamples.of(POINTS, NORMALS)
    graze = float(np.cos(np.radians(75.0)))
    limited = associate(0, scene, ROT, TRANS, samples, None, DD2, COS_MAX, cos_graze=graze)
    np.testing.assert_array_equal(limited.counted[0], [True, True, False, True, True, True, False])
    np.testing.assert_array_equal(limited.inlier, associate(0, scene, ROT, TRANS, samples, None, DD2, COS_MAX).inlier)
    hidden = np.ones((1, 7), bool)
    hidden[0, 1] = False  # the self-occlusion test hides sample 1
    masked = associate(0, scene, ROT, TRANS, samples, hidden, DD2, COS_MAX)
    assert not masked.visible[0, 1] and not masked.inlier[0, 1] and masked.inlier[0, 0]


def test_wide_normal_threshold_reads_the_validity_channel() -> None:
    depth = WALL.copy()
    depth[3, 4] = 0.0  # the pixel of samples 0-3 has no depth
    scene = build_scene_pyramid(depth, INTR, 1)
    samples = LevelSamples.of(POINTS[:2], NORMALS[:2])
    for cos_max in (COS_MAX, -1.0):  # δθ = 45° rejects by the zero normal, δθ = 180° by the validity channel
        assoc = associate(0, scene, ROT, TRANS, samples, None, 1.0, cos_max)  # δd = 1 m: distance passes
        assert not assoc.inlier.any()
    valid = associate(0, build_scene_pyramid(WALL, INTR, 1), ROT, TRANS, samples, None, 1.0, -1.0)
    assert valid.inlier.all()


def test_free_space_pull_towards_the_silhouette() -> None:
    depth = WALL.copy()
    depth[:, 4:] = 1.0  # the object covers columns 0-3, the background is 1 m away
    silhouette = np.zeros((7, 9), bool)
    silhouette[:, :4] = True
    scene = build_scene_pyramid(depth, INTR, 1, silhouette=silhouette)
    points = np.array([[0.04, 0.0, 0.0], [0.08, 0.0, 0.7]])  # seen in front of the background; behind it
    normals = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    assoc = associate(0, scene, ROT, TRANS, LevelSamples.of(points, normals), None, DD2, COS_MAX, pull=True)
    assert not assoc.inlier.any()
    assert assoc.pull is not None and assoc.pull_diff is not None
    np.testing.assert_array_equal(assoc.pull[0], [0])
    np.testing.assert_array_equal(assoc.pull[1], [0])  # only the sample in front of the background
    # its pixel is (5, 3); the nearest silhouette pixel (3, 3) sees the point (-0.05, 0, 0.5)
    np.testing.assert_allclose(assoc.pull_diff[:, 0], [0.09, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("distortion", [None, np.array([0.05, -0.01, 0.001, 0.0005, 0.0])])
def test_pixel_indices(distortion: np.ndarray | None) -> None:
    intr = CameraIntrinsics(fx=10.0, fy=10.0, cx=4.0, cy=3.0, width=9, height=7, distortion=distortion)
    px = np.array([[0.0, 0.1, 1.0, 0.0]])
    py = np.array([[0.0, 0.05, 0.0, 0.0]])
    pz = np.array([[0.5, 0.5, 0.5, -0.5]])  # centre, pixel (6, 4), outside, behind the camera
    flat, inside, clamped = pixel_indices(px, py, pz, intr)
    np.testing.assert_array_equal(inside, [[True, True, False, False]])
    assert flat[0, 0] == 3 * 9 + 4 and flat[0, 2] == 0 and flat[0, 3] == 0
    if distortion is None:
        assert flat[0, 1] == 4 * 9 + 6
    assert clamped[0, 2] == 3 * 9 + 8  # clamped to the last column of its row
    keep = np.array([[False, True, True, True]])
    assert not pixel_indices(px, py, pz, intr, keep)[1][0, 0]


def test_batched_association_equals_one_by_one() -> None:
    rng = np.random.default_rng(0)
    depth = (0.5 + 0.02 * rng.random((7, 9))).astype(np.float32)
    scene = build_scene_pyramid(depth, INTR, 1)
    samples = LevelSamples.of(rng.normal(0.0, 0.02, (50, 3)), np.tile([0.0, 0.0, -1.0], (50, 1)))
    rot = np.stack([np.eye(3)] * 3)
    trans = np.array([[0.0, 0.0, 0.5], [0.01, 0.0, 0.5], [0.0, -0.01, 0.52]])
    batch = associate(0, scene, rot, trans, samples, None, DD2, COS_MAX)
    for a in range(3):
        one = associate(0, scene, rot[a : a + 1], trans[a : a + 1], samples, None, DD2, COS_MAX)
        np.testing.assert_array_equal(one.inlier[0], batch.inlier[a])
        np.testing.assert_array_equal(one.residual[0], batch.residual[a])
