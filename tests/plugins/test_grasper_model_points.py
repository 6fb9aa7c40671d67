"""graspers.model_points (paper 001 §VII): annotated grasp points moved by the pose, on hand-checked cases."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posekit.datasets.models.info import write_grasp_file
from posekit.errors import ConfigError, InputError
from posekit.plugins.graspers.model_points import ModelPointsGrasper, default_closing
from posekit.testing import check_contract
from posekit.types import CameraIntrinsics, Frame, ObjectModel, PoseHypothesis

INTR = CameraIntrinsics(fx=300.0, fy=300.0, cx=79.5, cy=59.5, width=160, height=120)
FRAME = Frame(rgb=None, depth=np.full((120, 160), 1.0, np.float32), intrinsics=INTR)  # gravity: image down (+y)
# object +z up (camera −y), object y away from the camera (camera +z)
R_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
T = np.array([0.05, 0.0, 0.6])
POINTS = [  # a 200 × 30 × 20 mm bar: top, bottom, a side and an end
    {"name": "top", "position": np.array([0.0, 0.0, 0.01]), "normal": np.array([0.0, 0.0, 1.0]), "width": 0.03},
    {"name": "bottom", "position": np.array([0.0, 0.0, -0.01]), "normal": np.array([0.0, 0.0, -1.0])},
    {"name": "side", "position": np.array([0.0, 0.015, 0.0]), "normal": np.array([0.0, 1.0, 0.0]), "width": 0.02},
    {"name": "end", "position": np.array([0.1, 0.0, 0.0]), "normal": np.array([1.0, 0.0, 0.0]), "width": 0.03},
]


def bar(points=POINTS) -> ObjectModel:
    mesh = trimesh.creation.box(extents=(0.2, 0.03, 0.02))
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces, annotations={"grasp_points": list(points)})


def pose(score: float = 0.8) -> PoseHypothesis:
    cam_from_obj = np.eye(4)
    cam_from_obj[:3, :3], cam_from_obj[:3, 3] = R_UP, T
    return PoseHypothesis(obj_id=1, cam_from_obj=cam_from_obj, score=score)


def test_grasp_and_pregrasp_follow_the_pose() -> None:
    grasps = ModelPointsGrasper().plan(frame=FRAME, poses=[pose()], models={1: bar()})
    best = grasps[0]
    # the top point (0, 0, 10 mm) → camera (50, −10, 600) mm; approach against the normal = gravity
    np.testing.assert_allclose(best.cam_from_gripper[:3, 3], [0.05, -0.01, 0.6], atol=1e-12)
    np.testing.assert_allclose(best.approach, [0.0, 1.0, 0.0], atol=1e-12)
    # pre-grasp 10 cm out along the normal (paper §VII)
    np.testing.assert_allclose(best.pre_grasp_cam_from_gripper[:3, 3], [0.05, -0.11, 0.6], atol=1e-12)
    np.testing.assert_allclose(best.pre_grasp_cam_from_gripper[:3, :3], best.cam_from_gripper[:3, :3])
    # fingers close across the bar's long axis: object y → camera z
    np.testing.assert_allclose(best.cam_from_gripper[:3, :3], [[0, 1, 0], [0, 0, 1], [1, 0, 0]], atol=1e-12)
    assert best.width == pytest.approx(0.04) and best.kind == "parallel"
    assert best.score == pytest.approx(0.8)  # the pose's score × a vertical approach's 1
    np.testing.assert_allclose(best.obj_from_gripper[:3, 3], [0.0, 0.0, 0.01], atol=1e-12)
    assert best.base_from_gripper is None


def test_most_vertical_first_and_from_below_dropped() -> None:
    grasps = ModelPointsGrasper().plan(frame=FRAME, poses=[pose(1.0)], models={1: bar()})
    # top (vertical), then side and end (horizontal, 0.5 each, in annotation order); bottom comes from below
    approaches = [g.approach.round(12).tolist() for g in grasps]
    assert approaches == [[0, 1, 0], [0, 0, -1], [-1, 0, 0]]
    assert [g.score for g in grasps] == pytest.approx([1.0, 0.5, 0.5])
    only_top = ModelPointsGrasper({"max_approach_angle_deg": 89.0}).plan(frame=FRAME, poses=[pose()], models={1: bar()})
    assert len(only_top) == 1 and only_top[0].approach[1] == pytest.approx(1.0)


def test_unreachable_candidates_are_filtered() -> None:
    # robot base 0.45 m to the camera's right: the top's pre-grasp (0.463 m) and the side's (0.465 m) lie
    # outside a 0.46 m workspace, the end (grasp 0.35 m, pre-grasp 0.25 m away) inside
    grasper = ModelPointsGrasper({"robot_cam": (0.5, 0.0, 0.6), "reach_radius_m": 0.46})
    (end,) = grasper.plan(frame=FRAME, poses=[pose()], models={1: bar()})
    np.testing.assert_allclose(end.cam_from_gripper[:3, 3], [0.15, 0.0, 0.6], atol=1e-12)
    np.testing.assert_allclose(end.pre_grasp_cam_from_gripper[:3, 3], [0.25, 0.0, 0.6], atol=1e-12)
    far = ModelPointsGrasper({"robot_cam": (2.0, 0.0, 0.6)})
    assert far.plan(frame=FRAME, poses=[pose()], models={1: bar()}) == []


def test_too_wide_points_are_dropped_and_extrinsics_give_base_poses() -> None:
    grasper = ModelPointsGrasper({"max_width_m": 0.035})  # top and end (30 + 10 mm) no longer fit
    base_from_cam = np.eye(4)
    base_from_cam[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # camera +y (image down) is the base's −z
    base_from_cam[:3, 3] = [0.1, -0.5, 0.7]
    frame = Frame(rgb=None, depth=FRAME.depth, intrinsics=INTR, base_from_cam=base_from_cam)
    (side,) = grasper.plan(frame=frame, poses=[pose()], models={1: bar()})
    assert side.width == pytest.approx(0.03)
    np.testing.assert_allclose(side.base_from_gripper, base_from_cam @ side.cam_from_gripper)


def test_suction_point_has_no_width() -> None:
    cup = [{"position": np.array([0.0, 0.0, 0.01]), "normal": np.array([0.0, 0.0, 1.0]), "kind": "suction"}]
    (grasp,) = ModelPointsGrasper().plan(frame=FRAME, poses=[pose()], models={1: bar(cup)})
    assert grasp.kind == "suction" and grasp.width == 0.0


def test_given_closing_direction_is_kept() -> None:
    top = {**POINTS[0], "closing": np.array([1.0, 0.0, 0.0])}  # fingers along the bar, on purpose
    (grasp,) = ModelPointsGrasper().plan(frame=FRAME, poses=[pose()], models={1: bar([top])})
    np.testing.assert_allclose(grasp.cam_from_gripper[:3, 0], [1.0, 0.0, 0.0], atol=1e-12)


def test_default_closing_on_the_end_uses_the_second_axis() -> None:
    box = bar().vertices
    closing = default_closing(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), box)
    np.testing.assert_allclose(np.abs(closing), [[0, 0, 1], [0, 1, 0]], atol=1e-9)  # x × y(e2) = z; z × x = y


def test_no_grasp_points_is_a_clear_error() -> None:
    model = ObjectModel.from_arrays(1, bar().vertices, bar().faces, name="plain_bar")
    with pytest.raises(InputError, match=r"models\[1\] \(plain_bar\): annotations.grasp_points: no grasp points"):
        ModelPointsGrasper().plan(frame=FRAME, poses=[pose()], models={1: model})


def test_grasp_file_overrides_models_info(tmp_path) -> None:
    path = write_grasp_file(tmp_path / "grasps.json", 1, [POINTS[2]])  # only the side
    (side,) = ModelPointsGrasper({"grasp_file": str(path)}).plan(frame=FRAME, poses=[pose()], models={1: bar()})
    np.testing.assert_allclose(side.cam_from_gripper[:3, 3], [0.05, 0.0, 0.615], atol=1e-12)
    with pytest.raises(ConfigError, match=r"params.grasp_file: grasp file not found"):
        ModelPointsGrasper({"grasp_file": str(tmp_path / "missing.json")})


def test_contract() -> None:
    report = check_contract(ModelPointsGrasper)
    assert report.outputs >= 1
