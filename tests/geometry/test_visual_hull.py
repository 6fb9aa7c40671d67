"""Visual hull from boxes (paper 001 §V-A) on analytic objects: a sphere and a cuboid seen from a ring of cameras."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import HalfspaceIntersection

from posekit.errors import InputError
from posekit.geometry import se3
from posekit.geometry.visual_hull import VoxelHull, carve_from_boxes, farthest_views, hull_bounds, hull_boxes

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
RADIUS_M = 0.05
CUBOID_M = np.array([[-0.04, -0.03, -0.02], [0.04, 0.03, 0.02]])
SEARCH_M = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])


def _look_at(centre: np.ndarray) -> np.ndarray:
    """cam_from_world of a camera at ``centre`` looking at the origin, image x horizontal."""
    z = -centre / np.linalg.norm(centre)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    rot = np.stack([x, np.cross(z, x), z])
    return se3.make_transform(rot, -rot @ centre)


@pytest.fixture(scope="module")
def ring() -> tuple[np.ndarray, np.ndarray]:
    """60 camera centres (V, 3) 0.45-0.6 m from the origin at 20-70° elevation, and their poses (V, 4, 4)."""
    rng = np.random.default_rng(0)
    az, el = rng.uniform(0, 2 * np.pi, 60), np.radians(rng.uniform(20, 70, 60))
    dist = rng.uniform(0.45, 0.6, 60)
    centres = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1) * dist[:, None]
    return centres, np.array([_look_at(c) for c in centres])


def _sphere_boxes(poses: np.ndarray) -> np.ndarray:
    """(V, 4) exact pixel-edge boxes of the sphere at the origin: the planes through the camera tangent to it."""
    c = poses[:, :3, 3]  # the sphere centre in each camera
    out = []
    for a in (0, 1):  # u = x/z of the tangent planes: u²(cz² - r²) - 2u cx cz + cx² - r² = 0
        qa, qb, qc = c[:, 2] ** 2 - RADIUS_M**2, -2 * c[:, a] * c[:, 2], c[:, a] ** 2 - RADIUS_M**2
        root = np.sqrt(qb**2 - 4 * qa * qc)
        out.append(K[a, a] * np.stack([(-qb - root), (-qb + root)], -1) / (2 * qa)[:, None] + K[a, 2] + 0.5)
    return np.stack([out[0][:, 0], out[1][:, 0], out[0][:, 1], out[1][:, 1]], -1)


def _point_boxes(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(V, 4) pixel-edge boxes of the projections of points (P, 3), all in front of every camera."""
    cam = np.einsum("vij,pj->vpi", poses[:, :3, :3], points) + poses[:, None, :3, 3]
    uv = cam[..., :2] / cam[..., 2:] * K[[0, 1], [0, 1]] + K[:2, 2] + 0.5
    return np.concatenate([uv.min(axis=1), uv.max(axis=1)], -1)


def _cuboid_corners() -> np.ndarray:
    lo, hi = CUBOID_M
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _exact_hull_vertices(poses: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(H, 3) vertices of the exact visual hull of the boxes: each box side is a plane through its camera."""
    rows = []
    for pose, (x0, y0, x1, y1) in zip(poses, boxes, strict=True):
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5  # pixel-edge principal point
        for n_cam in ([-fx, 0, x0 - cx], [fx, 0, cx - x1], [0, -fy, y0 - cy], [0, fy, cy - y1]):  # n·x_cam ≤ 0
            n_world = np.asarray(n_cam) @ pose[:3, :3]
            rows.append([*n_world, float(np.asarray(n_cam) @ pose[:3, 3])])
    return HalfspaceIntersection(np.array(rows), np.zeros(3)).intersections


@pytest.mark.parametrize("shape", ["sphere", "cuboid"])
def test_hull_boxes_match_the_exact_hull_and_enclose_the_object(ring, shape: str) -> None:
    centres, poses = ring
    truth = _sphere_boxes(poses) if shape == "sphere" else _point_boxes(poses, _cuboid_corners())
    chosen = farthest_views(centres, 10)  # paper 001 §V-A: about 10 views by farthest-point sampling
    held_out = np.setdiff1d(np.arange(len(poses)), chosen)
    bounds = hull_bounds(poses[chosen], K, truth[chosen], SEARCH_M)
    assert bounds is not None
    hull = carve_from_boxes(poses[chosen], K, truth[chosen], bounds, 0.002)
    assert hull.n_occupied > 1000 and not hull.touches_bounds()
    boxes = hull_boxes(hull, poses, K, SIZE)
    exact = _point_boxes(poses, _exact_hull_vertices(poses[chosen], truth[chosen]))
    # the voxel hull's boxes are the exact hull's within 3 px (2 mm voxels are ~2 px here), in every view
    assert np.abs(boxes - exact).max() < 3.0
    assert np.abs(boxes[chosen] - truth[chosen]).max() < 3.0
    # the hull encloses the object: no held-out box is smaller than the object's true box by a voxel
    grow = (boxes[held_out] - truth[held_out]) * [-1, -1, 1, 1]
    assert grow.min() > -2.0
    # a box of boxes is larger than the object in views between the boxed ones, but not by much here
    # (measured: sphere median 4.6 px, max 12 px; cuboid median 1.1 px, max 11 px, on ~100 px objects)
    assert np.median(grow) < 6.0 and grow.max() < 15.0


def test_farthest_views_is_deterministic_and_spread() -> None:
    line = np.column_stack([np.arange(11.0), np.zeros(11), np.zeros(11)])
    assert farthest_views(line, 3).tolist() == [0, 10, 5]
    assert farthest_views(line, 3, start=4).tolist() == [4, 10, 0]
    with pytest.raises(InputError, match="k: expected"):
        farthest_views(line, 12)
    with pytest.raises(InputError, match="cam_centres_m"):
        farthest_views(np.full((3, 3), np.nan), 2)


def test_surface_mesh_is_closed_and_has_the_hull_volume() -> None:
    import trimesh

    occ = np.zeros((5, 6, 4), dtype=bool)
    occ[1:4, 1:5, 0:3] = True
    occ[2, 2, 3] = True  # a bump on the border
    hull = VoxelHull(occ, np.array([0.1, -0.2, 0.0]), 0.01)
    verts, faces = hull.surface_mesh()
    mesh = trimesh.Trimesh(verts, faces, process=True)
    assert mesh.is_watertight and mesh.volume == pytest.approx(hull.n_occupied * 1e-6, rel=1e-9)
    assert hull.touches_bounds()
    # the column extremes have the convex hull of all corners
    assert set(map(tuple, np.round(hull.extreme_corners(), 9))) <= set(map(tuple, np.round(hull.corner_points(), 9)))
    np.testing.assert_allclose(hull.bounds_m(), [[0.11, -0.19, 0.0], [0.14, -0.15, 0.04]], atol=1e-12)


def test_two_parallel_views_leave_the_depth_open() -> None:
    poses = np.array([_look_at(np.array([0.5, 0.0, 0.0])), _look_at(np.array([0.6, 0.0, 0.0]))])
    boxes = _sphere_boxes(poses)
    search = np.array([[-0.3, -0.3, -0.3], [0.3, 0.3, 0.3]])
    bounds = hull_bounds(poses, K, boxes, search)
    hull = carve_from_boxes(poses, K, boxes, bounds, 0.005)
    assert hull.touches_bounds()  # the cone runs along x through the whole region


def test_hull_outside_or_behind_the_camera_has_no_box(ring) -> None:
    _, poses = ring
    boxes = _sphere_boxes(poses[:6])
    hull = carve_from_boxes(poses[:6], K, boxes, [[-0.1] * 3, [0.1] * 3], 0.004)
    away = se3.invert(se3.make_transform(np.eye(3), [0.0, 0.0, 0.5]))  # at z = 0.5 looking up, away
    side = _look_at(np.array([0.5, 0.0, 0.0])) @ se3.make_transform(np.eye(3), [0.0, 0.0, 0.0])
    side[:3, 3] += [1.0, 0.0, 0.0]  # the hull far to the camera's left
    out = hull_boxes(hull, np.array([away, side, poses[0]]), K, SIZE)
    assert np.isnan(out[:2]).all() and np.isfinite(out[2]).all()


def test_bad_input_gives_input_errors(ring) -> None:
    _, poses = ring
    boxes = _sphere_boxes(poses[:3])
    with pytest.raises(InputError, match="box 1 is degenerate"):
        carve_from_boxes(poses[:3], K, boxes * [1, 1, 1, 1] - [[0] * 4, [0, 0, 1e3, 0], [0] * 4], SEARCH_M, 0.01)
    with pytest.raises(InputError, match="K: expected pinhole"):
        carve_from_boxes(poses[:3], np.zeros((3, 3)), boxes, SEARCH_M, 0.01)
    with pytest.raises(InputError, match="voxel_m"):
        carve_from_boxes(poses[:3], K, boxes, SEARCH_M, -1.0)
    with pytest.raises(InputError, match="more than"):
        carve_from_boxes(poses[:3], K, boxes, SEARCH_M, 0.0005)
    with pytest.raises(InputError, match="bounds_m"):
        carve_from_boxes(poses[:3], K, boxes, [[0, 0, 0], [0, 1, 1]], 0.01)
    apart = boxes.copy()
    apart[0] = [0, 0, 5, 5]  # a box in a corner: its frustum misses the others'
    assert hull_bounds(poses[:3], K, apart, [[-0.1] * 3, [0.1] * 3]) is None
