"""The batched projective ICP kernel: a known pose recovered from rendered depth, scoring, input checks."""

from __future__ import annotations

import numpy as np
import pytest
from box_scene import GT, INTR, MODEL, WALL

from posekit.errors import InputError
from posekit.geometry.render import render_scene
from posekit.geometry.se3 import axis_angle_to_matrix, rotation_angle_deg
from posekit.registration import (
    ModelSampleCache,
    ProjectiveIcpSettings,
    ProjectiveRefiner,
    build_scene_pyramid,
    hypothesis_window,
    level_point_count,
    projective_icp_batch,
    score_poses,
    window_radius,
)
from posekit.types import Frame, ObjectModel

DEPTH = render_scene(INTR, [(MODEL, GT)], background=[WALL]).depth
FRAME = Frame(rgb=None, depth=DEPTH, intrinsics=INTR)
SAMPLES = ModelSampleCache(0, 3000).get(MODEL)


def _start(seed: int, shift_m: float, angle_deg: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    out = GT.copy()
    out[:3, :3] = axis_angle_to_matrix(axis / np.linalg.norm(axis) * np.radians(angle_deg)) @ GT[:3, :3]
    out[:3, 3] += shift_m * direction / np.linalg.norm(direction)
    return out


def _scene(poses: np.ndarray, levels: int = 3):
    centre, radius = window_radius(MODEL, 0.02)
    window = hypothesis_window(INTR, poses, centre, radius, align=2 ** (levels - 1))
    return build_scene_pyramid(DEPTH, INTR, levels, window=window)


def test_a_known_pose_is_recovered_from_rendered_depth() -> None:
    starts = np.stack([_start(0, 0.01, 8.0), _start(1, 0.008, 10.0)])
    params = ProjectiveIcpSettings()
    res = projective_icp_batch(_scene(starts), None, None, *SAMPLES, starts, params, model=MODEL)
    assert res.cam_from_obj.shape == (2, 4, 4) and len(res) == 2
    for b in range(2):
        te_mm = np.linalg.norm(res.cam_from_obj[b, :3, 3] - GT[:3, 3]) * 1000
        re_deg = rotation_angle_deg(res.cam_from_obj[b, :3, :3], GT[:3, :3])
        assert te_mm < 1.0 and re_deg < 0.5, (te_mm, re_deg)
    assert np.all(res.inlier_ratio > 0.9) and np.all(res.error < 1e-5) and res.converged.dtype == bool
    assert np.all(res.iterations > 0) and np.all(res.iterations <= sum(params.iterations))
    np.testing.assert_array_equal(starts[0], _start(0, 0.01, 8.0))  # the starts are not modified


def test_one_level_runs_only_its_iterations() -> None:
    starts = _start(2, 0.01, 8.0)[None]
    params = ProjectiveIcpSettings()
    coarse = projective_icp_batch(_scene(starts), None, None, *SAMPLES, starts, params, model=MODEL, run_levels=[2])
    assert 0 < coarse.iterations[0] <= params.iterations[0]
    zero = params.model_copy(update={"iterations": (0, 0, 0)})
    still = projective_icp_batch(_scene(starts), None, None, *SAMPLES, starts, zero, model=MODEL)
    np.testing.assert_array_equal(still.cam_from_obj, starts)
    assert still.iterations[0] == 0 and not still.converged[0]


def test_score_poses_separates_good_and_slid_off_poses() -> None:
    slid = GT.copy()
    slid[0, 3] += 0.07  # beside the object
    res = score_poses(FRAME, MODEL, *SAMPLES, np.stack([GT, slid]))
    assert res.inlier_ratio[0] > 0.9 and res.inlier_ratio[1] < 0.3 and 0 < res.error[0] < 1e-5
    assert np.all(res.iterations == 0)
    behind = GT.copy()
    behind[2, 3] = -0.5
    none = score_poses(FRAME, MODEL, *SAMPLES, behind[None])
    assert np.isinf(none.error[0]) and none.inlier_ratio[0] == 0 and none.inliers[0] == 0


def test_level_point_count() -> None:
    params = ProjectiveIcpSettings()  # 3000 samples, decimation 4, floor 200
    assert [level_point_count(params, lvl, 3000) for lvl in range(3)] == [3000, 750, 200]
    assert level_point_count(params, 0, 1000) == 1000


def test_input_checks() -> None:
    starts = GT[None]
    scene = _scene(starts)
    params = ProjectiveIcpSettings()
    with pytest.raises(InputError, match="levels"):
        projective_icp_batch(scene, None, None, *SAMPLES, starts, params.model_copy(update={"levels": 2}))
    with pytest.raises(InputError, match="run_levels"):
        projective_icp_batch(scene, None, None, *SAMPLES, starts, params, run_levels=[3])
    with pytest.raises(InputError, match="model_points"):
        projective_icp_batch(scene, None, None, SAMPLES[0][:, :2], SAMPLES[1], starts, params)
    with pytest.raises(InputError, match="cam_from_obj_init"):
        projective_icp_batch(scene, None, None, *SAMPLES, GT, params)
    with pytest.raises(InputError, match="normals_pyramid"):
        projective_icp_batch(scene.depths, None, None, *SAMPLES, starts, params)
    empty = projective_icp_batch(scene, None, None, *SAMPLES, np.zeros((0, 4, 4)), params)
    assert len(empty) == 0 and empty.cam_from_obj.shape == (0, 4, 4)
    with pytest.raises(ValueError, match="iterations"):
        ProjectiveIcpSettings(levels=2)


def test_projective_refiner_protocol() -> None:
    class Base:
        params = ProjectiveIcpSettings()

        def model_samples(self, model: ObjectModel) -> tuple[np.ndarray, np.ndarray]:
            return SAMPLES

        def scene_for(self, frame: Frame, model: ObjectModel, poses: np.ndarray, hypothesis: object = None) -> object:
            return _scene(poses)

    assert isinstance(Base(), ProjectiveRefiner)
    assert not isinstance(object(), ProjectiveRefiner)
