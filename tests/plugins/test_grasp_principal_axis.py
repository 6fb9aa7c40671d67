"""graspers.principal_axis (paper 000 §III-C) on hand-checkable cases, including the paper's Fig. 5."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

import posekit
from posekit.plugins.graspers.principal_axis import PrincipalAxisGrasper, principal_axis
from posekit.registry import get_registry
from posekit.testing import check_contract
from posekit.types import CameraIntrinsics, Frame, ObjectModel, PoseHypothesis

INTR = CameraIntrinsics(fx=300.0, fy=300.0, cx=79.5, cy=59.5, width=160, height=120)
FRAME = Frame(rgb=None, depth=np.full((120, 160), 1.0, np.float32), intrinsics=INTR)


def cup() -> ObjectModel:
    """A 90 mm wide, 110 mm tall cylinder: its principal axis is z."""
    mesh = trimesh.creation.cylinder(radius=0.045, height=0.11, sections=64)
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces, symmetries_continuous=[{"axis": [0, 0, 1]}])


def pose(R: np.ndarray, t=(0.0, 0.0, 0.6)) -> PoseHypothesis:
    cam_from_obj = np.eye(4)
    cam_from_obj[:3, :3], cam_from_obj[:3, 3] = R, t
    return PoseHypothesis(obj_id=1, cam_from_obj=cam_from_obj)


# object z along camera x: the cup lies on its side, across the image
LYING = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
# object z along camera -y: the cup stands upright in front of an upright camera
STANDING = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def test_principal_axis_of_a_cup_is_its_height() -> None:
    np.testing.assert_allclose(np.abs(principal_axis(cup())), [0, 0, 1], atol=1e-6)


def test_principal_axis_does_not_follow_the_tessellation() -> None:
    """A 120 × 100 × 30 mm plate whose two y-end walls are subdivided into thousands of vertices:
    a vertex PCA turns to y, the surface's axis stays x."""
    mesh = trimesh.creation.box(extents=(0.12, 0.10, 0.03))
    for _ in range(5):
        ends = np.flatnonzero(np.abs(mesh.face_normals[:, 1]) > 0.9)
        mesh = trimesh.Trimesh(*trimesh.remesh.subdivide(mesh.vertices, mesh.faces, face_index=ends), process=False)
    centred = mesh.vertices - mesh.vertices.mean(axis=0)
    assert abs(np.linalg.eigh(centred.T @ centred)[1][1, -1]) > 0.99  # the vertices' axis: y
    np.testing.assert_allclose(
        principal_axis(ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)), [1, 0, 0], atol=1e-9
    )


def test_fig5_lying_cup_gives_the_vertical_approach() -> None:
    grasper = PrincipalAxisGrasper({"max_width_m": 0.12})
    grasps = grasper.plan(frame=FRAME, poses=[pose(LYING)], models={1: cup()})
    best = grasps[0]
    np.testing.assert_allclose(best.approach, [0.0, 1.0, 0.0], atol=1e-9)  # along gravity (image down)
    closing = best.cam_from_gripper[:3, 0]
    assert abs(closing @ [1.0, 0.0, 0.0]) < 1e-9, "the fingers close across the cup, not along its axis"
    assert best.width == pytest.approx(0.09 + 0.01, abs=1e-3)
    # the palm stops 2 mm short of the cup: TCP 45 - 20 + 2 = 27 mm above the axis, pre-grasp 10 cm further
    np.testing.assert_allclose(best.cam_from_gripper[:3, 3], [0.0, -0.027, 0.6], atol=1e-4)
    np.testing.assert_allclose(best.pre_grasp_cam_from_gripper[:3, 3], [0.0, -0.127, 0.6], atol=1e-4)
    assert best.score == pytest.approx(1.0)
    assert len(grasps) == 7 and all(a.score >= b.score for a, b in itertools.pairwise(grasps))
    tilts = np.degrees(np.arccos(np.clip([g.approach @ best.approach for g in grasps[1:]], -1, 1)))
    np.testing.assert_allclose(sorted(tilts), [15, 15, 30, 30, 45, 45], atol=1e-6)
    np.testing.assert_allclose(best.obj_from_gripper, np.linalg.inv(pose(LYING).cam_from_obj) @ best.cam_from_gripper)


def test_standing_cup_colinear_with_gravity_approaches_from_the_robot() -> None:
    grasper = PrincipalAxisGrasper({"max_width_m": 0.12, "robot_cam": (0.0, 0.0, 0.0)})
    (best, *_) = grasper.plan(frame=FRAME, poses=[pose(STANDING, t=(0.1, 0.0, 0.6))], models={1: cup()})
    to_object = np.array([0.1, 0.0, 0.6]) / np.linalg.norm([0.1, 0.0, 0.6])
    assert best.approach @ to_object > np.cos(np.deg2rad(360 / 72))  # within one θ step of the ideal
    assert abs(best.approach[1]) < 1e-9, "horizontal approach"


def test_subset_delta_excludes_directions_too_wide_for_the_gripper() -> None:
    plate = trimesh.creation.box(extents=(0.20, 0.15, 0.02))  # principal axis x; 15 cm one way, 2 cm the other
    model = ObjectModel.from_arrays(1, plate.vertices, plate.faces)
    flat = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # object y along camera z, z along -y
    (best, *_) = PrincipalAxisGrasper().plan(frame=FRAME, poses=[pose(flat)], models={1: model})
    # From above, the fingers would close across 15 cm: not in Δ. Leaning the approach by φ from the
    # horizontal, the closing width is 0.02 cos φ + 0.15 sin φ, which must stay ≤ 0.085 − 0.01:
    phi = np.linspace(0, np.pi / 2, 100001)
    phi_max = phi[0.02 * np.cos(phi) + 0.15 * np.sin(phi) <= 0.075].max()  # ≈ 20.6°
    assert abs(best.approach @ [1.0, 0.0, 0.0]) < 1e-9, "orthogonal to the principal axis"
    vertical = np.arcsin(best.approach @ [0.0, 1.0, 0.0])
    assert phi_max - np.deg2rad(5) <= vertical <= phi_max, "the most vertical direction of Δ (5° steps)"
    assert best.width <= 0.085
    wide = trimesh.creation.box(extents=(0.3, 0.2, 0.2))
    wide_model = ObjectModel.from_arrays(1, wide.vertices, wide.faces)
    assert PrincipalAxisGrasper().plan(frame=FRAME, poses=[pose(np.eye(3))], models={1: wide_model}) == []


def test_gravity_from_extrinsics_and_base_frame_grasps() -> None:
    base_from_cam = np.eye(4)
    base_from_cam[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # camera looking along base +y, image down = base -z
    base_from_cam[:3, 3] = [0.0, -0.5, 0.8]
    frame = Frame(rgb=None, depth=FRAME.depth, intrinsics=INTR, base_from_cam=base_from_cam)
    (best, *_) = PrincipalAxisGrasper({"max_width_m": 0.12}).plan(frame=frame, poses=[pose(LYING)], models={1: cup()})
    np.testing.assert_allclose(base_from_cam[:3, :3] @ best.approach, [0, 0, -1], atol=1e-9)
    np.testing.assert_allclose(best.base_from_gripper, base_from_cam @ best.cam_from_gripper)


class _OnlyFromTheSide:
    @posekit.hookimpl
    def posekit_grasp_reachability(self, frame, position_cam, approaches_cam):
        return 1.0 - np.abs(approaches_cam[:, 1])  # vertical approaches are unreachable


def test_reachability_hook_replaces_the_workspace_sphere() -> None:
    registry = get_registry()
    plugin = _OnlyFromTheSide()
    registry.pm.register(plugin)
    try:
        grasps = PrincipalAxisGrasper({"max_width_m": 0.12}).plan(frame=FRAME, poses=[pose(LYING)], models={1: cup()})
    finally:
        registry.pm.unregister(plugin)
    assert abs(grasps[0].approach[1]) < np.cos(np.deg2rad(40)), "the most tilted candidate now ranks first"
    far = PrincipalAxisGrasper({"max_width_m": 0.12, "reach_radius_m": 0.5})
    assert all(g.score == 0 for g in far.plan(frame=FRAME, poses=[pose(LYING)], models={1: cup()}))


def test_contract() -> None:
    check_contract(PrincipalAxisGrasper)


def test_planned_grasp_passes_the_outcome_check() -> None:
    from posekit.datasets.models import sample_points
    from posekit.metrics.grasp import ParallelGripper, check_parallel

    model = cup()
    points, _ = sample_points(model, 20000, np.random.default_rng(0))
    gripper = ParallelGripper(max_width_m=0.12)
    grasps = PrincipalAxisGrasper({"max_width_m": 0.12}).plan(frame=FRAME, poses=[pose(LYING)], models={1: model})
    outcome = check_parallel(grasps[0], points, pose(LYING).cam_from_obj, np.array([0.0, 1.0, 0.0]), gripper)
    assert outcome.success, outcome.reason
