"""refiners.multistart_icp: the start set turned to the mask's long axis (``lattice: mask_axis``), and the
two-sided choice (``relative_explained``)."""

from __future__ import annotations

import numpy as np
import trimesh

from posekit.geometry.render import render_scene
from posekit.geometry.se3 import look_at
from posekit.plugins.refiners.multistart_icp import (
    MultiStartICP,
    elongated_axis,
    fibonacci_rotations,
    mask_axis_lattice,
)
from posekit.types import CameraIntrinsics, Detection, Frame, ObjectModel, PoseHypothesis

INTR = CameraIntrinsics(fx=500.0, fy=500.0, cx=159.5, cy=119.5, width=320, height=240)


def _bar() -> ObjectModel:
    mesh = trimesh.creation.box(extents=(0.20, 0.03, 0.02))  # a screwdriver-like bar, long along x
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)


def _frame(model: ObjectModel, yaw_deg: float) -> tuple[Frame, np.ndarray, np.ndarray]:
    cam_from_world = look_at(eye=[0.0, -0.5, 0.4], target=[0.0, 0.0, 0.0], up=[0, 0, 1])
    world_from_obj = np.eye(4)
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    world_from_obj[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose = cam_from_world @ world_from_obj
    out = render_scene(INTR, [(model, pose)])
    frame = Frame(rgb=None, depth=out.depth.astype(np.float32), intrinsics=INTR)
    return frame, out.instance == 0, pose


def test_one_start_lays_the_long_axis_along_the_mask() -> None:
    bar = _bar()
    np.testing.assert_allclose(np.abs(elongated_axis(bar)), [1.0, 0.0, 0.0], atol=1e-6)
    for yaw in (0.0, 35.0, 110.0):
        frame, mask, pose = _frame(bar, yaw)
        rotations = fibonacci_rotations(24, 4, rng=np.random.default_rng(0))
        turned = mask_axis_lattice(rotations, bar, frame, mask)
        true_axis = pose[:3, 0]  # the bar's x in the camera frame
        first = turned[0] @ elongated_axis(bar)
        assert abs(float(first @ true_axis)) > np.cos(np.radians(8.0)), (yaw, first, true_axis)
        # the set is turned as a whole: the angles between its starts stay the paper's
        rel = np.swapaxes(turned[1:], 1, 2) @ turned[0]
        np.testing.assert_allclose(rel, np.swapaxes(rotations[1:], 1, 2) @ rotations[0], atol=1e-9)


def test_a_model_that_is_not_elongated_keeps_its_lattice() -> None:
    mesh = trimesh.creation.box(extents=(0.08, 0.07, 0.06))
    cube = ObjectModel.from_arrays(2, mesh.vertices, mesh.faces)
    assert elongated_axis(cube) is None
    frame, mask, _ = _frame(cube, 20.0)
    rotations = fibonacci_rotations(24, 4, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(mask_axis_lattice(rotations, cube, frame, mask), rotations)
    np.testing.assert_array_equal(mask_axis_lattice(rotations, _bar(), frame, None), rotations)


def test_a_peer_base_gets_the_two_sided_choice_too() -> None:
    bar = _bar()
    frame, mask, pose = _frame(bar, 35.0)
    det = Detection(obj_id=1, score=1.0, bbox_xyxy=np.array([0.0, 0.0, 320.0, 240.0]), mask=mask)
    hyp = PoseHypothesis(obj_id=1, cam_from_obj=pose, score=1.0, detection=det)
    stage = MultiStartICP({"base": "refiners.open3d_icp", "n": 2, "roll_samples": 1, "relative_explained": 0.97})
    (out,) = stage.refine(frame=frame, hypotheses=[hyp], models={1: bar})
    assert out.diagnostics.extra["n_starts"] > 0  # the starts ran (the exact start was not taken as converged)
    assert 0.9 < out.diagnostics.extra["explained"] <= 1.0
