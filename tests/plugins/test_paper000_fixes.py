"""Paper-000 regressions found by the Table II / Fig. 8 experiments (``benchmarks/exp_table2.py``, ``exp_fig8.py``).

1. ``estimators.bbox_center``: with a detection mask, the depth of a box centre that falls off
   the object (a non-convex outline) is not read from the background behind it.
2. ``refiners.multistart_icp`` and ``refiners.projective_icp``: the e and inlier ratio the choice
   is made on (and reported) are those of the final poses, with the self-occlusion test run at
   those poses. A mask from the poses a level started from goes stale on a noodle cup spinning
   about its axis during the level: its visible count drops, its inlier ratio rises, and with the
   relative inlier guard such a start wins over the correct pose (9–14 mm off on Carmine-noise
   frames).
3. ``refiners.projective_icp``: the inlier ratio counts only samples within ``max_grazing_deg`` of
   the viewing ray; a sensor returns no depth on the cup's flank seen from below, so counting it
   would push the right pose under the inlier guard (Table II, bottom view).
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from posekit.datasets.objects import get_object
from posekit.datasets.sensors import CAMERA_PRESETS
from posekit.datasets.synth import resting_poses
from posekit.geometry import se3
from posekit.geometry.render import render_scene
from posekit.plugins.estimators.bbox_center import BBoxCenterEstimator
from posekit.plugins.refiners.multistart_icp import MultiStartICP
from posekit.plugins.refiners.projective_icp import ProjectiveICP, ProjectiveIcpParams
from posekit.registration import projective_icp_batch, score_poses
from posekit.types import CameraIntrinsics, Detection, Frame, ObjectModel, PoseHypothesis


def _l_prism() -> ObjectModel:
    """An L-shaped prism 10 × 7 × 4 cm whose bounding-box centre is outside it."""
    outline = np.array([[0, 0], [0.10, 0], [0.10, 0.03], [0.03, 0.03], [0.03, 0.07], [0, 0.07]], float)
    tris = np.array([[3, 4, 5], [3, 5, 0], [3, 0, 1], [3, 1, 2]])
    mesh = trimesh.creation.extrude_triangulation(outline, tris, 0.04)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)


def test_bbox_center_reads_depth_on_the_mask_not_behind_it() -> None:
    intr = CameraIntrinsics(fx=400.0, fy=400.0, cx=159.5, cy=119.5, width=320, height=240)
    model = _l_prism()
    gt = se3.make_transform(np.eye(3), [0.0, 0.0, 0.5])  # the extrusion axis towards the camera
    wall = (np.array([[-1, -1, 0.8], [1, -1, 0.8], [1, 1, 0.8], [-1, 1, 0.8]], float), np.array([[0, 1, 2], [0, 2, 3]]))
    out = render_scene(intr, [(model, gt)], background=[wall])
    mask = out.instance == 0
    ys, xs = np.nonzero(mask)
    box = [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
    assert not mask[int((box[1] + box[3]) / 2), int((box[0] + box[2]) / 2)]  # the box centre sees the wall
    frame = Frame(rgb=None, depth=out.depth, intrinsics=intr)
    det = Detection(obj_id=1, score=1.0, bbox_xyxy=box, mask=mask)
    (hyp,) = BBoxCenterEstimator().estimate(frame=frame, detections=[det], models={1: model})
    assert hyp.diagnostics.extra["depth_source"] in ("window", "mask")
    assert abs(hyp.cam_from_obj[2, 3] - 0.5) < 0.05  # the front face + the guessed half extent; the wall: > 0.8
    # without a mask the paper's rule holds: the centre pixel, whatever it sees
    (bare,) = BBoxCenterEstimator().estimate(
        frame=frame, detections=[Detection(obj_id=1, score=1.0, bbox_xyxy=box)], models={1: model}
    )
    assert bare.diagnostics.extra["depth_source"] == "center" and bare.cam_from_obj[2, 3] > 0.75


def _fallen_cup_case(
    kind: str = "lying", elevation_deg: float = 45.0, max_grazing_deg: float | None = None
) -> tuple[Frame, ObjectModel, PoseHypothesis, np.ndarray]:
    """Paper 000's noodle cup resting on a floor (``kind``), 0.8 m from a Carmine 1.09 (σ = 1 mm noise).

    ``max_grazing_deg``: the sensor returns no depth where the surface is seen more obliquely.
    """
    intr = CAMERA_PRESETS["carmine-1.09"].intrinsics
    cup = get_object("cup_noodle")
    rot = next(p.rotation for p in resting_poses(cup) if p.kind == kind)
    horiz = (rot @ [0.0, 0.0, 1.0])[:2]
    if kind == "lying":
        rot = se3.from_euler_xyz([0.0, 0.0, math.radians(30.0) - math.atan2(horiz[1], horiz[0])]) @ rot
    world_from_obj = se3.make_transform(rot, [0.0, 0.0, -float((cup.vertices @ rot.T)[:, 2].min())])
    centre = world_from_obj[:3, 3]
    el, az = math.radians(elevation_deg), math.radians(120.0)
    eye = centre + 0.8 * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    cam_from_world = se3.look_at(eye, centre, [0.0, 0.0, 1.0])
    floor = np.array([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]], float)
    gt = cam_from_world @ world_from_obj
    out = render_scene(
        intr, [(cup, gt)], background=[(se3.transform_points(cam_from_world, floor), [[0, 1, 2], [0, 2, 3]])]
    )
    rng = np.random.default_rng(0)
    depth = np.where(out.depth > 0, out.depth + rng.normal(0.0, 0.001, out.depth.shape), 0.0).astype(np.float32)
    if max_grazing_deg is not None:  # the angle between the normal and the ray back to the camera
        xs, ys = np.meshgrid((np.arange(intr.width) - intr.cx) / intr.fx, (np.arange(intr.height) - intr.cy) / intr.fy)
        rays = np.dstack([xs, ys, np.ones_like(xs)])
        cos = -np.einsum("hwk,hwk->hw", out.normals, rays) / np.linalg.norm(rays, axis=2)
        depth[cos < math.cos(math.radians(max_grazing_deg))] = 0.0
    mask = (out.instance == 0) & (depth > 0)
    ys, xs = np.nonzero(mask)
    det = Detection(obj_id=1, score=1.0, bbox_xyxy=[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], mask=mask)
    frame = Frame(rgb=None, depth=depth, intrinsics=intr, base_from_cam=se3.invert(cam_from_world))
    (hyp,) = BBoxCenterEstimator().estimate(frame=frame, detections=[det], models={1: cup})
    return frame, cup, hyp, gt


def test_multistart_chooses_on_the_metrics_of_the_final_poses() -> None:
    frame, cup, hyp, gt = _fallen_cup_case()
    stage = MultiStartICP({"starts": "fibonacci", "n": 12})
    (out,) = stage.refine(frame=frame, hypotheses=[hyp], models={1: cup})
    # the reported fit is a fresh evaluation at the returned pose (z-test rendered there)
    icp = stage.icp_params
    scene = stage.base.scene_for(frame, cup, np.asarray(hyp.cam_from_obj)[None], hyp)
    pts, nrm = stage.base.model_samples(cup)
    zero = icp.model_copy(update={"iterations": (*icp.iterations[:-1], 0)})
    fresh = projective_icp_batch(scene, None, None, pts, nrm, out.cam_from_obj[None], zero, model=cup, run_levels=[0])
    np.testing.assert_allclose(out.diagnostics.fit_error, fresh.error[0], rtol=1e-9)
    np.testing.assert_allclose(out.diagnostics.inlier_ratio, fresh.inlier_ratio[0], rtol=1e-9)
    centre_err = np.linalg.norm(out.cam_from_obj[:3, 3] - gt[:3, 3])
    axis_err = math.degrees(math.acos(min(1.0, float(out.cam_from_obj[:3, 2] @ gt[:3, 2]))))
    assert centre_err < 0.002 and axis_err < 2.0, (centre_err, axis_err)


def test_projective_icp_reports_the_fit_of_its_final_pose() -> None:
    frame, cup, hyp, _ = _fallen_cup_case()
    icp = ProjectiveICP()
    (out,) = icp.refine(frame=frame, hypotheses=[hyp], models={1: cup})
    p = icp.params
    scene = icp.scene_for(frame, cup, np.asarray(hyp.cam_from_obj)[None], hyp)
    pts, nrm = icp.model_samples(cup)
    zero = p.model_copy(update={"iterations": (*p.iterations[:-1], 0)})
    fresh = projective_icp_batch(scene, None, None, pts, nrm, out.cam_from_obj[None], zero, model=cup, run_levels=[0])
    np.testing.assert_allclose(out.diagnostics.fit_error, fresh.error[0], rtol=1e-9)
    np.testing.assert_allclose(out.diagnostics.inlier_ratio, fresh.inlier_ratio[0], rtol=1e-9)
    assert out.diagnostics.extra["visible_points"] == fresh.visible[0]


def test_grazing_samples_do_not_count_against_the_right_pose() -> None:
    # upside down, seen from 80° above: the bottom, and the flank at grazing angles the sensor drops
    frame, cup, _, gt = _fallen_cup_case("upside_down", 80.0, max_grazing_deg=75.0)
    pts, nrm = ProjectiveICP().model_samples(cup)
    limited = score_poses(frame, cup, pts, nrm, gt[None])
    culling = score_poses(frame, cup, pts, nrm, gt[None], ProjectiveIcpParams(max_grazing_deg=None))
    assert limited.error[0] == culling.error[0] and limited.inliers[0] == culling.inliers[0]  # e(T) unchanged
    assert culling.inlier_ratio[0] < 0.3 <= limited.inlier_ratio[0], (culling.inlier_ratio, limited.inlier_ratio)
