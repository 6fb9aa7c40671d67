"""Clouds of the global point-cloud registrations: voxel averaging, detection regions, scene and model clouds."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posekit.errors import InputError
from posekit.registration.clouds import (
    box_mask,
    detection_region,
    facing_camera,
    model_cloud,
    off_dominant_plane,
    scene_cloud,
    voxel_average,
)
from posekit.types import CameraIntrinsics, Detection, Frame, FrameId, ObjectModel

INTR = CameraIntrinsics(fx=100.0, fy=100.0, cx=31.5, cy=23.5, width=64, height=48)


def _tilted_wall() -> Frame:
    """A plane 0.5 m away at the centre, tilted 30° about the image's y axis: z = 0.5 + tan30° · x."""
    u = np.arange(INTR.width) - INTR.cx
    slope = np.tan(np.radians(30.0))
    depth = 0.5 / (1.0 - slope * u / INTR.fx)  # z = 0.5 + slope · x with x = z u / fx
    return Frame(rgb=None, depth=np.tile(depth, (INTR.height, 1)).astype(np.float32), intrinsics=INTR,
                 frame_id=FrameId(0, 0))  # fmt: skip


def test_voxel_average_means_per_voxel_and_keeps_two_faces_apart() -> None:
    pts = np.array([[0.001, 0.001, 0.001], [0.003, 0.003, 0.003], [0.011, 0.0, 0.0]])
    mean, normals = voxel_average(pts, 0.01)
    assert normals is None
    np.testing.assert_allclose(mean, [[0.002, 0.002, 0.002], [0.011, 0.0, 0.0]])
    # the two faces of a 4 mm plate in one 1 cm voxel: averaged, their normals would cancel
    plate = np.array([[0.005, 0.005, 0.003], [0.005, 0.005, 0.007]])
    up_down = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    mean, normals = voxel_average(plate, 0.01, up_down)
    assert len(mean) == 2
    np.testing.assert_allclose(np.sort(normals[:, 2]), [-1.0, 1.0])
    with pytest.raises(InputError, match="voxel_m"):
        voxel_average(plate, 0.0)


def test_detection_region_mask_box_and_whole_scene() -> None:
    frame = _tilted_wall()
    mask = np.zeros(frame.shape, bool)
    mask[10:20, 5:9] = True
    assert detection_region(frame, Detection(obj_id=1, score=1.0, bbox_xyxy=np.zeros(4), mask=mask))[1] == "mask"
    region, kind = detection_region(frame, Detection(obj_id=1, score=1.0, bbox_xyxy=np.array([2.2, 3.0, 7.5, 9.0])))
    assert kind == "box" and region.sum() == 6 * 6  # columns 2..7, rows 3..8 (pixel edges rounded outwards)
    whole = Detection(obj_id=1, score=1.0, bbox_xyxy=np.array([0.0, 0.0, 64.0, 48.0]))
    assert detection_region(frame, whole)[1] == "scene"
    assert box_mask(frame.shape, np.array([-5.0, -5.0, 200.0, 200.0])).all()  # clipped to the image


def test_scene_cloud_of_a_tilted_wall_has_its_normal_and_faces_the_camera() -> None:
    frame = _tilted_wall()
    pts, nrm = scene_cloud(frame, np.ones(frame.shape, bool), 0.01, normal_neighbours=12, max_points=100,
                           rng=np.random.default_rng(0))  # fmt: skip
    assert len(pts) == 100  # the subset
    want = np.array([np.sin(np.radians(30.0)), 0.0, -np.cos(np.radians(30.0))])  # (tan30, 0, -1) normalised
    np.testing.assert_allclose(nrm, np.tile(want, (100, 1)), atol=1e-6)
    assert np.all(np.einsum("ni,ni->n", nrm, pts) < 0)
    np.testing.assert_allclose(pts[:, 2], 0.5 + np.tan(np.radians(30.0)) * pts[:, 0], atol=1e-6)
    with pytest.raises(InputError, match="wall: 0 valid depth pixel"):
        scene_cloud(frame, np.zeros(frame.shape, bool), 0.01, normal_neighbours=12, max_points=100,
                    rng=np.random.default_rng(0), where="wall")  # fmt: skip


def test_scene_cloud_drops_the_dominant_plane() -> None:
    frame = _tilted_wall()
    depth = frame.depth.copy()
    depth[20:28, 28:36] -= 0.05  # a 5 cm step out of the wall
    frame = Frame(rgb=None, depth=depth, intrinsics=INTR, frame_id=FrameId(0, 0))
    pts, _ = scene_cloud(frame, np.ones(frame.shape, bool), 0.002, normal_neighbours=8, max_points=10_000,
                         rng=np.random.default_rng(0), drop_plane_m=0.01)  # fmt: skip
    assert 0 < len(pts) <= 64  # only the step's pixels are left
    grid = [[0.02 * i, 0.02 * j, 0.5] for i in range(5) for j in range(5)]  # 25 points of the plane z = 0.5
    keep = off_dominant_plane(np.array([[0.1, 0.0, 0.3], *grid]), 0.01, np.random.default_rng(1))
    assert keep.tolist() == [True] + [False] * 25


def test_model_cloud_of_a_box_and_the_back_face_cull() -> None:
    mesh = trimesh.creation.box(extents=(0.1, 0.06, 0.02))
    model = ObjectModel.from_arrays(1, mesh.vertices, mesh.faces, vertex_normals=mesh.vertex_normals)
    pts, nrm = model_cloud(model, 4000, 0.01, seed=0)
    assert np.all(np.abs(pts) <= [0.05 + 1e-9, 0.03 + 1e-9, 0.01 + 1e-9])
    # face normals (not the vertex normals trimesh averages over the corners), outward, one per voxel and face
    np.testing.assert_allclose(np.abs(nrm).max(axis=1), 1.0, atol=1e-9)
    assert np.all(np.einsum("ni,ni->n", nrm, pts) > 0)
    again, _ = model_cloud(model, 4000, 0.01, seed=0)
    np.testing.assert_array_equal(pts, again)
    pca_pts, pca_nrm = model_cloud(model, 4000, 0.01, seed=0, pca_neighbours=8)
    assert len(pca_pts) < len(pts)  # one point per voxel: the faces share the voxels along the edges
    assert np.mean(np.einsum("ni,ni->n", pca_nrm, pca_pts) > 0) > 0.95  # turned outwards
    cam_from_obj = np.eye(4)
    cam_from_obj[2, 3] = 0.5  # the box 0.5 m ahead: its −z face (towards the camera) is seen
    seen = facing_camera(cam_from_obj, pts, nrm)
    assert seen.any() and np.all(nrm[seen, 2] < 0.5)
    assert np.all(seen[nrm[:, 2] < -0.99])
