"""Fit scores and diagnostics, the sample cache and the scene regions."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posekit.registration import (
    MIN_INLIERS,
    Association,
    IcpBatchResult,
    ModelSampleCache,
    ProjectiveIcpSettings,
    RegionSettings,
    detection_mask,
    diagnostics_from,
    fit_metrics,
    group_by_region,
    group_hypotheses,
    region_mask,
    scene_region_points,
    unchanged_hypothesis,
    with_iterations,
)
from posekit.types import CameraIntrinsics, Detection, Frame, FrameId, ObjectModel, PoseHypothesis

INTR = CameraIntrinsics(fx=100.0, fy=100.0, cx=31.5, cy=23.5, width=64, height=48)
BOX = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
MODEL = ObjectModel.from_arrays(1, BOX.vertices, BOX.faces, vertex_normals=BOX.vertex_normals)


def _result(n: int = 3) -> IcpBatchResult:
    return IcpBatchResult(
        np.stack([np.eye(4)] * n), np.array([1e-6, np.inf, 2e-6])[:n], np.array([0.8, 0.0, 0.2])[:n],
        np.array([5, 0, 7])[:n], np.array([True, False, True])[:n], np.array([100, 0, 50])[:n],
        np.array([120, 10, 250])[:n],
    )  # fmt: skip


def test_fit_metrics_without_inliers() -> None:
    none = np.zeros((1, 4), bool)
    assoc = Association(np.zeros((3, 1, 4)), np.ones((1, 4)), np.zeros((3, 1, 4)), none, none, none)
    error, ratio, count, counted = fit_metrics(assoc)
    assert np.isinf(error[0]) and ratio[0] == 0 and count[0] == 0 and counted[0] == 0


def test_batch_result_and_diagnostics() -> None:
    res = _result()
    poses, error, ratio, iterations = res  # unpacks as four arrays
    assert poses.shape == (3, 4, 4) and len(res) == 3 and error is res.error and ratio is res.inlier_ratio
    assert iterations is res.iterations
    part = res.take(np.array([2, 0]))
    np.testing.assert_array_equal(part.inliers, [50, 100])
    params = ProjectiveIcpSettings()  # min_inlier_fraction 0.3
    good, passed = diagnostics_from(res, 0, params, levels=3)
    assert passed and good.converged and good.fit_error == 1e-6 and good.iterations == 5
    assert good.extra == {"e": 1e-6, "inliers": 100, "visible_points": 120, "guard_passed": True, "levels": 3}
    empty, passed = diagnostics_from(res, 1, params)
    assert not passed and empty.fit_error is None and empty.extra["e"] is None
    low, passed = diagnostics_from(res, 2, params)  # converged, but the inlier ratio is under the guard
    assert not passed and low.converged is False
    assert MIN_INLIERS == 6
    other = with_iterations(res, [1, 2, 3], [False, False, False])
    np.testing.assert_array_equal(other.iterations, [1, 2, 3])
    np.testing.assert_array_equal(other.error, res.error)


def test_unchanged_hypothesis_and_detection_mask() -> None:
    mask = np.zeros((48, 64), bool)
    hyp = PoseHypothesis(obj_id=1, cam_from_obj=np.eye(4), detection=Detection(1, 1.0, [0, 0, 4, 4], mask=mask))
    out = unchanged_hypothesis(hyp, "because")
    np.testing.assert_array_equal(out.cam_from_obj, hyp.cam_from_obj)
    assert out.diagnostics.converged is False and out.diagnostics.extra == {"reason": "because"}
    assert detection_mask(hyp, True) is hyp.detection.mask and detection_mask(hyp, False) is None
    assert detection_mask(PoseHypothesis(obj_id=1, cam_from_obj=np.eye(4)), True) is None


def test_model_sample_cache() -> None:
    cache = ModelSampleCache(3, 500)
    pts, nrm = cache.get(MODEL)
    assert pts.shape == nrm.shape == (500, 3) and not pts.flags.writeable
    assert cache.get(MODEL)[0] is pts  # kept per model
    np.testing.assert_array_equal(ModelSampleCache(3, 500).get(MODEL)[0], pts)  # seeded
    assert not np.array_equal(ModelSampleCache(4, 500).get(MODEL)[0], pts)
    np.testing.assert_allclose(np.abs(nrm).max(axis=1), 1.0)  # face normals of a box are axis-aligned
    _, vertex = ModelSampleCache(3, 500, face_normals=False).get(MODEL)
    assert np.abs(vertex).max(axis=1).min() < 0.99  # vertex normals are averaged across the edges


def _frame() -> Frame:
    depth = np.full((48, 64), 1.0, np.float32)
    depth[16:32, 24:40] = 0.5
    return Frame(rgb=None, depth=depth, intrinsics=INTR, frame_id=FrameId(0, 0))


def test_regions() -> None:
    frame = _frame()
    mask = np.zeros((48, 64), bool)
    mask[18:30, 26:38] = True
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 0.52]
    det = Detection(1, 1.0, [24.2, 16.0, 39.6, 31.9], mask=mask)
    with_mask = PoseHypothesis(obj_id=1, cam_from_obj=pose, detection=det)
    assert region_mask(frame, with_mask, MODEL, "auto", 0.02)[1] == "mask"
    box_mask, kind = region_mask(frame, with_mask, MODEL, "box", 0.02)
    assert kind == "box" and box_mask.sum() == 16 * 16 and box_mask[16, 24] and box_mask[31, 39]
    bare = PoseHypothesis(obj_id=1, cam_from_obj=pose)
    assert region_mask(frame, bare, MODEL, "auto", 0.02)[1] == "radius"
    pts, pixels, kind = scene_region_points(frame, with_mask, MODEL, RegionSettings(), np.random.default_rng(0))
    assert kind == "mask" and len(pts) == mask.sum() and np.all(mask[pixels[:, 1], pixels[:, 0]])
    near, _, kind = scene_region_points(frame, bare, MODEL, RegionSettings(), np.random.default_rng(0))
    radius = np.linalg.norm([0.02] * 3) + RegionSettings().radius_margin_m  # the box's bounding sphere, grown
    assert kind == "radius" and len(near) > 0 and np.all(np.linalg.norm(near - pose[:3, 3], axis=1) <= radius)
    few = RegionSettings(max_scene_points=10)
    a = scene_region_points(frame, with_mask, MODEL, few, np.random.default_rng(1))[0]
    b = scene_region_points(frame, with_mask, MODEL, few, np.random.default_rng(1))[0]
    assert len(a) == 10 and np.array_equal(a, b)
    with pytest.raises(ValueError):
        RegionSettings(region="everywhere")


def test_a_box_region_can_drop_the_support_it_rests_on() -> None:
    from posekit.geometry.render import render_scene
    from posekit.geometry.se3 import from_euler_xyz_deg, make_transform

    intr = CameraIntrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5, width=320, height=240)
    cam_from_table = make_transform(from_euler_xyz_deg([130.0, 0.0, 0.0]), [0.0, 0.0, 0.6])  # seen at 40° elevation
    table = (np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) @ cam_from_table[:3, :3].T
             + cam_from_table[:3, 3], np.array([[0, 1, 2], [0, 2, 3]]))  # fmt: skip
    flat = trimesh.creation.box(extents=(0.12, 0.03, 0.012))  # a 12 mm thin bar lying on the table
    bar = ObjectModel.from_arrays(1, flat.vertices, flat.faces, vertex_normals=flat.vertex_normals)
    pose = cam_from_table @ make_transform(from_euler_xyz_deg([0.0, 0.0, 30.0]), [0.0, 0.0, 0.006])
    out = render_scene(intr, [(bar, pose)], background=[table])
    ys, xs = np.nonzero(out.instance == 0)
    det = Detection(1, 1.0, [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])
    frame = Frame(rgb=np.zeros((240, 320, 3), np.uint8), depth=out.depth, intrinsics=intr, frame_id=FrameId(0, 0))
    hyp = PoseHypothesis(obj_id=1, cam_from_obj=pose, detection=det)
    settings = RegionSettings(max_scene_points=100_000)
    everything, _, kind = scene_region_points(frame, hyp, bar, settings, np.random.default_rng(0))
    assert kind == "box" and len(everything) > 2 * len(xs)  # the thin diagonal bar fills little of its box
    kept, pixels, _ = scene_region_points(frame, hyp, bar, settings.model_copy(update={"support_gap_m": 0.004}),
                                          np.random.default_rng(0))  # fmt: skip
    on_bar = out.instance[pixels[:, 1], pixels[:, 0]] == 0
    assert on_bar.all() and len(kept) > 0.6 * len(xs)  # only the bar, and most of it (its top and upper sides)


def test_grouping() -> None:
    mask = np.zeros((48, 64), bool)
    det_a = Detection(1, 1.0, [0, 0, 4, 4], mask=mask)
    det_b = Detection(1, 1.0, [0, 0, 4, 4], mask=mask.copy())
    pose = np.eye(4)
    moved = pose.copy()
    moved[0, 3] = 0.1
    hyps = [
        PoseHypothesis(obj_id=1, cam_from_obj=pose, detection=det_a),
        PoseHypothesis(obj_id=1, cam_from_obj=moved, detection=det_a),
        PoseHypothesis(obj_id=1, cam_from_obj=pose, detection=det_b),
        PoseHypothesis(obj_id=2, cam_from_obj=pose),
        PoseHypothesis(obj_id=2, cam_from_obj=moved),
        PoseHypothesis(obj_id=2, cam_from_obj=pose),
    ]
    assert group_by_region(hyps) == [[0, 1], [2], [3, 5], [4]]
    assert list(group_hypotheses(hyps, by_mask=False).values()) == [[0, 1, 2], [3, 4, 5]]
    assert list(group_hypotheses(hyps, by_mask=True).values()) == [[0, 1], [2], [3, 4, 5]]
