"""registration.appearance: candidate poses scored against a frame's depth and colours."""

from __future__ import annotations

import numpy as np

from posekit.datasets.albedo import render_albedo_depth, render_albedo_depth_batch
from posekit.datasets.synth import Synthesizer
from posekit.geometry.render import render_scene
from posekit.registration.appearance import object_view, score_poses
from posekit.registration.twins import shape_twins, twin_poses


def _scene():
    synth = Synthesizer("retail-boxes", seed=1, width=320)
    frame = synth.render(0, 1).frame
    inst = next(g for g in frame.gt if synth.models[g.obj_id].name == "cereal_box")
    return frame, inst, synth.models[inst.obj_id]


def test_the_batch_render_matches_the_scene_renderer_pose_by_pose() -> None:
    frame, inst, model = _scene()
    poses = twin_poses(inst.cam_from_obj, shape_twins(model))
    rgb, mask, depth = render_albedo_depth_batch(model, poses, frame.intrinsics)
    for k, pose in enumerate(poses):
        out = render_scene(frame.intrinsics, [(model, pose)])
        np.testing.assert_array_equal(mask[k], out.instance == 0)
        np.testing.assert_allclose(depth[k], np.where(out.instance == 0, out.depth, 0.0), atol=1e-6)
        assert rgb[k][~mask[k]].max() == 0.0 and rgb[k][mask[k]].max() > 0.5  # the print, only on the model
    one = render_albedo_depth(model, poses[1], frame.intrinsics)
    np.testing.assert_array_equal(one[0], rgb[1])


def test_the_true_pose_wins_on_colour_and_ties_on_depth_with_its_twins() -> None:
    frame, inst, model = _scene()
    poses = twin_poses(inst.cam_from_obj, shape_twins(model))
    view = object_view(frame, model, poses[0], inst.mask_visib)
    scores = score_poses(view, model, poses)
    assert np.ptp(scores.geometry) < 0.02 and scores.geometry[0] > 0.9  # the twins fit the depth alike
    assert scores.appearance[0] == np.nanmax(scores.appearance)
    for k in range(1, len(poses)):
        pref, differing = scores.preference(0, k)
        assert differing >= 30 and pref > 0.3
        assert scores.preference(k, 0)[0] == -pref


def test_a_pose_in_front_of_the_surface_is_contradicted() -> None:
    frame, inst, model = _scene()
    near = inst.cam_from_obj.copy()
    near[:3, 3] *= 0.9  # 10 % closer to the camera: in front of what the camera saw
    view = object_view(frame, model, inst.cam_from_obj, inst.mask_visib)
    scores = score_poses(view, model, np.stack([inst.cam_from_obj, near]))
    assert scores.geometry[0] > 0.9 and scores.geometry[1] < 0.0
    assert scores.depth_preference(0, 1)[0] > 0.003  # where the two differ, the true one lies mm closer


def test_a_halved_view_sees_every_second_pixel() -> None:
    frame, inst, model = _scene()
    view = object_view(frame, model, inst.cam_from_obj, inst.mask_visib)
    half = view.halved()
    full_depth = render_albedo_depth(model, inst.cam_from_obj, view.intrinsics)[2]
    half_depth = render_albedo_depth(model, inst.cam_from_obj, half.intrinsics)[2]
    assert half_depth.shape == full_depth[::2, ::2].shape == half.depth.shape
    np.testing.assert_allclose(half_depth, full_depth[::2, ::2], atol=1e-5)
    np.testing.assert_array_equal(half.region, view.region[::2, ::2])
