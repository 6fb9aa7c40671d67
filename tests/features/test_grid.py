"""posekit.features.grid: against the per-cell SVD loop, on planes, and its errors; the rim points."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from posekit.errors import InputError
from posekit.features.grid import (
    CHANNELS,
    cell_index,
    cell_moments,
    grid_features,
    masked_vertices,
    moment_normals,
    rim_features,
    smallest_eigenvectors,
)
from posekit.features.reference import grid_tensor_loop
from posekit.types import CameraIntrinsics

CAM = CameraIntrinsics(fx=600.0, fy=610.0, cx=319.5, cy=241.0, width=640, height=480)


def _rays() -> np.ndarray:
    u, v = np.meshgrid(np.arange(640) + 0.0, np.arange(480) + 0.0)
    return np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones_like(u)], axis=-1)


def _curved_depth(rng: np.random.Generator) -> np.ndarray:
    """A smooth bumpy surface about 0.6 m away with 0.5 mm noise and a few holes."""
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    z = 0.6 + 0.04 * np.sin(u / 55.0) * np.cos(v / 40.0) + 0.0005 * rng.standard_normal(u.shape)
    z[rng.random(z.shape) < 0.05] = 0.0
    return z.astype(np.float64)


def _random_mask(rng: np.random.Generator) -> np.ndarray:
    """A union of random ellipses, some of them thin, so that cells hold 0 to hundreds of pixels."""
    mask = np.zeros((480, 640), np.uint8)
    for _ in range(int(rng.integers(1, 5))):
        centre = (int(rng.integers(150, 490)), int(rng.integers(120, 360)))
        axes = (int(rng.integers(5, 120)), int(rng.integers(3, 90)))
        cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return mask.astype(bool) & (rng.random(mask.shape) > 0.1)


@pytest.mark.parametrize("grid", [16, 32, 7])
@pytest.mark.parametrize("seed", range(4))
def test_grid_matches_the_per_cell_svd_loop(grid: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    depth, mask = _curved_depth(rng), _random_mask(rng)
    fast = grid_features(depth, mask, CAM, grid=grid, rim=False)
    slow = grid_tensor_loop(depth, mask, CAM, grid=grid)
    assert fast.tensor.dtype == np.float32 and fast.tensor.shape == (grid, grid, len(CHANNELS))
    occupied = slow[..., 6] == 1
    assert np.array_equal(fast.tensor[..., 6] == 1, occupied)
    assert 0 < occupied.sum() < grid * grid or grid == 7
    # compare in float64 before the tensor's float32 cast: recompute through the public pieces
    points, pixels = masked_vertices(depth, mask, CAM)
    cells, _ = cell_index(pixels, grid)
    counts, centroids, cov = cell_moments(points, cells, grid * grid)
    normals = moment_normals(cov, centroids)
    np.testing.assert_array_equal(counts.reshape(grid, grid), fast.counts)
    flat = slow.reshape(-1, 7)
    ok = occupied.reshape(-1)
    np.testing.assert_allclose(centroids[ok], flat[ok, 3:6], rtol=0, atol=1e-9)
    np.testing.assert_allclose(normals[ok], flat[ok, :3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.tensor, slow, rtol=0, atol=1e-6)  # the float32 cast
    assert fast.counts.sum() == fast.n_vertices == len(points)


def test_a_tilted_plane_gives_its_normal_in_every_cell() -> None:
    n = np.array([0.2, -0.3, -1.0])
    n /= np.linalg.norm(n)
    d = 0.7  # n · x + d = 0 → z along the ray where n · (z ray) = −d
    rays = _rays()
    depth = -d / (rays @ n)
    mask = np.zeros((480, 640), bool)
    mask[100:300, 200:500] = True
    feats = grid_features(depth, mask, CAM, grid=16)
    t = feats.tensor.reshape(-1, 7).astype(np.float64)
    assert np.all(t[:, 6] == 1)
    np.testing.assert_allclose(t[:, :3], np.tile(n, (256, 1)), atol=1e-5)
    np.testing.assert_allclose(t[:, 3:6] @ n + d, 0.0, atol=1e-5)
    np.testing.assert_array_equal(feats.box_xyxy, [200, 100, 500, 300])
    assert feats.counts.sum() == feats.n_vertices == 200 * 300
    assert feats.counts.min() == (200 // 16) * (300 // 16) and feats.counts.max() == (200 // 16 + 1) * (300 // 16 + 1)


def test_cells_are_split_over_the_mask_box_even_when_it_is_not_square() -> None:
    pixels = np.array([[10, 5], [29, 5], [10, 8], [29, 8], [19, 6]])  # a 20 × 4 px box
    cells, box = cell_index(pixels, 4)
    np.testing.assert_array_equal(box, [10, 5, 30, 9])
    np.testing.assert_array_equal(cells, [0, 3, 12, 15, 1 * 4 + 1])


def test_too_few_valid_pixels_is_a_clear_error() -> None:
    depth = np.zeros((480, 640))
    mask = np.zeros((480, 640), bool)
    mask[10:20, 10:20] = True
    depth[10, 10] = 0.5
    with pytest.raises(InputError, match="1 pixels with valid depth, fewer than min_points = 3"):
        grid_features(depth, mask, CAM)
    with pytest.raises(InputError, match="0 pixels with valid depth"):
        grid_features(depth, np.zeros_like(mask), CAM)
    with pytest.raises(InputError, match="0 pixels with valid depth"):
        grid_features(np.full((480, 640), np.nan), mask, CAM)
    sparse = np.zeros((480, 640))
    sparse[10:20:3, 10:20:3] = 0.5  # 16 vertices spread so thin that no 16 × 16 cell holds 3
    with pytest.raises(InputError, match="no grid cell holds min_points = 3 of its 16 vertices"):
        grid_features(sparse, mask, CAM)
    assert smallest_eigenvectors(np.zeros((0, 3, 3))).shape == (0, 3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"grid": 0}, "grid: expected 1..256"), ({"min_points": 2}, "min_points: expected ≥ 3")],
)
def test_bad_settings_are_clear_errors(kwargs: dict, message: str) -> None:
    depth = np.full((480, 640), 0.5)
    with pytest.raises(InputError, match=message):
        grid_features(depth, np.ones((480, 640), bool), CAM, **kwargs)


def test_mismatched_shapes_are_clear_errors() -> None:
    with pytest.raises(InputError, match=r"mask: expected shape \(480, 640\)"):
        grid_features(np.ones((480, 640)), np.ones((48, 64), bool), CAM)
    with pytest.raises(InputError, match="intrinsics: 640×480 do not match the depth's 64×48"):
        grid_features(np.ones((48, 64)), np.ones((48, 64), bool), CAM)


def test_rim_points_of_an_ellipse_are_its_extreme_points_with_the_plane_normal() -> None:
    """A tilted disc's outline: an ellipse whose leftmost, rightmost and topmost points are known."""
    n = np.array([0.0, -0.5, -1.0])
    n /= np.linalg.norm(n)
    depth = -0.8 / (_rays() @ n)
    mask = np.zeros((480, 640), np.uint8)
    cv2.ellipse(mask, (320, 250), (150, 60), 0, 0, 360, 1, -1)
    rim = rim_features(depth, mask.astype(bool), CAM, window_px=7)
    assert rim.valid.all()
    np.testing.assert_allclose(rim.pixels[0], [170, 250], atol=1)
    np.testing.assert_allclose(rim.pixels[1], [470, 250], atol=1)
    np.testing.assert_allclose(rim.pixels[2], [320, 190], atol=1)
    np.testing.assert_allclose(rim.normals, np.tile(n, (3, 1)), atol=1e-6)
    for k in range(3):  # each vertex is the plane's point at (or next to) its contour pixel
        u, v = rim.pixels[k]
        ray = np.array([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, 1.0])
        assert np.linalg.norm(rim.points[k] - ray * depth[int(v), int(u)]) < 1e-9
    assert rim.vector().shape == (21,)


def test_rim_of_a_point_without_depth_nearby_is_not_valid() -> None:
    depth = np.full((480, 640), 0.5)
    mask = np.zeros((480, 640), bool)
    mask[200:300, 100:400] = True
    depth[190:310, 90:115] = 0.0  # no depth around the leftmost column
    rim = rim_features(depth, mask, CAM, window_px=5)
    np.testing.assert_array_equal(rim.valid, [False, True, True])
    assert np.all(rim.normals[0] == 0) and math.isclose(rim.normals[1][2], -1.0, abs_tol=1e-9)
    empty = rim_features(depth, np.zeros_like(mask), CAM)
    assert not empty.valid.any()
    with pytest.raises(InputError, match="window_px: expected an odd side"):
        rim_features(depth, mask, CAM, window_px=4)


def test_closed_form_smallest_eigenvectors_match_eigh() -> None:
    rng = np.random.default_rng(5)
    a = rng.standard_normal((500, 3, 3))
    a = a @ a.transpose(0, 2, 1) * rng.uniform(1e-8, 1.0, (500, 1, 1))  # covariances at many scales
    got = smallest_eigenvectors(a)
    want = np.linalg.eigh(a)[1][:, :, 0]
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", got, want)), 1.0, atol=1e-10)
    # repeated smallest roots (any vector of the plane is right) and the zero matrix
    special = np.array([np.diag([1.0, 1.0, 2.0]), np.zeros((3, 3)), np.diag([0.0, 3.0, 5.0])])
    out = smallest_eigenvectors(special)
    assert abs(out[0, 2]) < 1e-12 and np.isclose(np.linalg.norm(out[0]), 1.0)
    np.testing.assert_array_equal(out[1], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.abs(out[2]), [1.0, 0.0, 0.0], atol=1e-12)
