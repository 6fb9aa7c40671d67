"""Paper-000 refiners and their peers: pose recovery on rendered depth, multi-start, starts, contracts.

The object is an L-shaped prism (10 × 7 × 4 cm, arms 3 cm thick, no proper symmetry) 0.5 m in
front of a 320×240 camera with a wall behind it; its trimesh vertex normals are averaged across
the sharp edges, which the refiners must not trust.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
from textured import COLOR_A, COLOR_B, textured_box

from posekit.errors import ConfigError, InputError
from posekit.geometry.camera import depth_pyramid, depth_to_point_map
from posekit.geometry.normals import normals_from_point_map
from posekit.geometry.render import render_scene
from posekit.geometry.se3 import (
    axis_angle_to_matrix,
    from_euler_xyz_deg,
    make_transform,
    random_rotations,
    rotation_angle_deg,
)
from posekit.geometry.sphere import fibonacci_sphere
from posekit.plugins.refiners.kiss_icp_refiner import KissICP
from posekit.plugins.refiners.multistart_icp import (
    MultiStartICP,
    centroid_start_poses,
    fibonacci_rotations,
    select_start,
    start_poses,
)
from posekit.plugins.refiners.open3d_icp import Open3dICP, _sample_colors
from posekit.plugins.refiners.point_to_point_icp import PointToPointICP
from posekit.plugins.refiners.projective_icp import ProjectiveICP, ProjectiveIcpParams
from posekit.registration import (
    LevelSamples,
    build_scene_pyramid,
    fast_normals,
    kabsch_batch,
    point_map,
    projective_icp_batch,
    render_visibility,
    score_poses,
    zbuffer_visibility,
)
from posekit.testing import check_contract
from posekit.types import CameraIntrinsics, Detection, Frame, FrameId, ObjectModel, PoseHypothesis

INTR = CameraIntrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5, width=320, height=240)
GT = make_transform(from_euler_xyz_deg([20.0, -30.0, 15.0]), [0.01, -0.005, 0.5])


def _l_model(obj_id: int = 1, *, colors: bool = False) -> ObjectModel:
    a, b, t, d = 0.10, 0.07, 0.03, 0.04
    outline = np.array([[0, 0], [a, 0], [a, t], [t, t], [t, b], [0, b]], float)
    tris = np.array([[3, 4, 5], [3, 5, 0], [3, 0, 1], [3, 1, 2]])
    mesh = trimesh.creation.extrude_triangulation(outline, tris, d)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.fix_normals()
    extra = {}
    if colors:  # a colour ramp along x and y, so that colored ICP has gradients
        v = mesh.vertices
        extra["vertex_colors"] = np.stack(
            [(v[:, 0] + 0.05) * 2000, (v[:, 1] + 0.035) * 3000, np.full(len(v), 90.0)], axis=1
        ).clip(0, 255)
    return ObjectModel.from_arrays(obj_id, mesh.vertices, mesh.faces, vertex_normals=mesh.vertex_normals, **extra)


MODEL = _l_model()
WALL = (np.array([[-1, -1, 0.65], [1, -1, 0.65], [1, 1, 0.65], [-1, 1, 0.65]], float), np.array([[0, 1, 2], [0, 2, 3]]))


@dataclasses.dataclass
class Scene:
    frame: Frame
    model: ObjectModel
    detection: Detection


def _scene(noise_m: float = 0.0, *, model: ObjectModel = MODEL, seed: int = 0, color: bool = False) -> Scene:
    out = render_scene(INTR, [(model, GT)], background=[WALL])
    depth = out.depth
    if noise_m:
        rng = np.random.default_rng(seed)
        depth = np.where(depth > 0, depth + rng.normal(0.0, noise_m, depth.shape), 0.0).astype(np.float32)
    visible = out.instance == 0
    rgb = np.full((*depth.shape, 3), 100, np.uint8)
    if color:  # the model's colour ramp at each visible pixel's object-frame point
        pts_obj = (depth_to_point_map(out.depth, INTR)[visible] - GT[:3, 3]) @ GT[:3, :3]
        rgb[visible] = np.stack(
            [(pts_obj[:, 0] + 0.05) * 2000, (pts_obj[:, 1] + 0.035) * 3000, np.full(len(pts_obj), 90.0)], axis=1
        ).clip(0, 255)
    ys, xs = np.nonzero(visible)
    box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
    frame = Frame(rgb=rgb, depth=depth, intrinsics=INTR, frame_id=FrameId(0, 0))
    return Scene(frame, model, Detection(obj_id=model.obj_id, score=1.0, bbox_xyxy=box, mask=visible))


CLEAN = _scene()
NOISY = _scene(0.0015, seed=3)  # σ = 1.5 mm


def _perturb(seed: int, shift_m: float, angle_deg: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    direction = rng.normal(size=3)
    out = GT.copy()
    out[:3, :3] = axis_angle_to_matrix(axis / np.linalg.norm(axis) * np.radians(angle_deg)) @ GT[:3, :3]
    out[:3, 3] += shift_m * direction / np.linalg.norm(direction)
    return out


def _errors(cam_from_obj: np.ndarray) -> tuple[float, float]:
    """(translation error mm, rotation error deg) against GT."""
    return float(np.linalg.norm(cam_from_obj[:3, 3] - GT[:3, 3]) * 1000), float(
        rotation_angle_deg(cam_from_obj[:3, :3], GT[:3, :3])
    )


def _hyps(scene: Scene, poses: list[np.ndarray]) -> list[PoseHypothesis]:
    return [PoseHypothesis(obj_id=1, cam_from_obj=p, detection=scene.detection) for p in poses]


def _flipped() -> np.ndarray:
    """GT turned 180° about the viewing axis through the object centre, 1 cm off: the backwards optimum."""
    out = GT.copy()
    out[:3, :3] = axis_angle_to_matrix(np.array([0.0, 0.0, np.pi])) @ GT[:3, :3]
    out[:3, 3] = GT[:3, :3] @ MODEL.center + GT[:3, 3] - out[:3, :3] @ MODEL.center + [0.005, -0.005, 0.008]
    return out


STARTS = [_perturb(0, 0.015, 12.0), _perturb(1, 0.02, 10.0), _perturb(2, 0.01, 15.0)]  # 1–2 cm, 10–15° off


# -- projective ICP ---------------------------------------------------------------------------


def test_projective_recovers_pose_from_clean_depth() -> None:
    out = ProjectiveICP().refine(frame=CLEAN.frame, hypotheses=_hyps(CLEAN, STARTS), models={1: MODEL})
    for hyp in out:
        te, re = _errors(hyp.cam_from_obj)
        assert te < 1.0 and re < 0.5, (te, re)
        d = hyp.diagnostics
        assert d.converged and d.inlier_ratio > 0.9 and d.fit_error < 1e-5 and d.iterations > 0


def test_projective_recovers_pose_from_noisy_depth() -> None:
    """σ = 1.5 mm Gaussian depth noise: bounds 3 mm and 2°."""
    out = ProjectiveICP().refine(frame=NOISY.frame, hypotheses=_hyps(NOISY, STARTS), models={1: MODEL})
    for hyp in out:
        te, re = _errors(hyp.cam_from_obj)
        assert te < 3.0 and re < 2.0, (te, re)
        assert hyp.diagnostics.extra["guard_passed"]


def test_batch_is_the_same_as_one_by_one() -> None:
    icp = ProjectiveICP()
    pts, nrm = icp.model_samples(MODEL)
    poses = np.stack(STARTS)
    scene = icp.scene_for(CLEAN.frame, MODEL, poses)
    batch = projective_icp_batch(scene, None, None, pts, nrm, poses, icp.params, model=MODEL)
    for i in range(len(poses)):
        one = projective_icp_batch(scene, None, None, pts, nrm, poses[i : i + 1], icp.params, model=MODEL)
        np.testing.assert_allclose(one.cam_from_obj[0], batch.cam_from_obj[i], atol=1e-9)
        assert one.iterations[0] == batch.iterations[i] and one.inliers[0] == batch.inliers[i]
    cam_from_obj, error, ratio, iterations = batch  # unpacks as the documented 4-tuple
    assert cam_from_obj.shape == (3, 4, 4) and error.shape == ratio.shape == iterations.shape == (3,)


def test_kernel_accepts_plain_pyramids() -> None:
    """The array interface (depth_pyramid + normals_from_point_map) gives the ScenePyramid path's result."""
    icp = ProjectiveICP({"zbuffer": False})
    pts, nrm = icp.model_samples(MODEL)
    levels = depth_pyramid(CLEAN.frame.depth, INTR, 3)
    depths = [d for d, _ in levels]
    intrs = [k for _, k in levels]
    normals = [normals_from_point_map(depth_to_point_map(d, k)) for d, k in levels]
    init = np.stack(STARTS[:1])
    plain = projective_icp_batch(depths, normals, intrs, pts, nrm, init, icp.params)
    windowed = projective_icp_batch(
        build_scene_pyramid(CLEAN.frame.depth, INTR, 3), None, None, pts, nrm, init, icp.params
    )
    np.testing.assert_allclose(plain.cam_from_obj, windowed.cam_from_obj, atol=1e-9)
    assert _errors(plain.cam_from_obj[0])[0] < 1.0


def test_fast_normals_equal_the_framework_normals() -> None:
    pts = point_map(NOISY.frame.depth, INTR)
    ours = np.moveaxis(fast_normals(pts), 0, -1)
    ref = normals_from_point_map(np.moveaxis(pts, 0, -1))
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_error_and_guard_at_good_and_slid_off_poses() -> None:
    icp = ProjectiveICP()
    pts, nrm = icp.model_samples(MODEL)
    slid = GT.copy()
    slid[:3, 3] += [0.06, 0.0, 0.0]  # beside the object: few samples land on it
    res = score_poses(CLEAN.frame, MODEL, pts, nrm, np.stack([GT, slid]))
    assert res.inlier_ratio[0] > 0.9 and res.inlier_ratio[1] < 0.3
    assert 0 < res.error[0] < 1e-5
    # e = √E / |Ω| (eq. 3) by its definition, from the same association; the ratio counts the samples
    # within the grazing limit only, so |Ω| may exceed that count, but never without the limit
    assert res.inliers[0] > 500 and 0 < res.visible[0] and res.inlier_ratio[0] <= 1.0
    culling = score_poses(CLEAN.frame, MODEL, pts, nrm, GT[None], ProjectiveIcpParams(max_grazing_deg=None))
    assert culling.visible[0] >= culling.inliers[0] == res.inliers[0] and culling.error[0] == res.error[0]


def test_unusable_hypothesis_is_returned_unchanged() -> None:
    behind = GT.copy()
    behind[2, 3] = -0.5
    (out,) = ProjectiveICP().refine(frame=CLEAN.frame, hypotheses=_hyps(CLEAN, [behind]), models={1: MODEL})
    np.testing.assert_array_equal(out.cam_from_obj, behind)
    assert out.diagnostics.converged is False and "reason" in out.diagnostics.extra


def test_params_validate() -> None:
    with pytest.raises(ConfigError, match="iterations"):
        ProjectiveICP({"levels": 2})  # three iteration counts for two levels
    with pytest.raises(ConfigError, match="base"):
        MultiStartICP({"base": "refiners.no_such_icp"})
    with pytest.raises(ConfigError, match="base_params"):
        MultiStartICP({"base_params": {"no_such_param": 1}})


# -- multi-start ------------------------------------------------------------------------------


def test_multistart_escapes_the_backwards_optimum() -> None:
    scene = _scene(0.001, seed=5)
    hyps = _hyps(scene, [_flipped()])
    (single,) = ProjectiveICP().refine(frame=scene.frame, hypotheses=hyps, models={1: MODEL})
    assert _errors(single.cam_from_obj)[1] > 90.0  # the single start stays backwards
    (multi,) = MultiStartICP().refine(frame=scene.frame, hypotheses=hyps, models={1: MODEL})
    te, re = _errors(multi.cam_from_obj)
    assert te < 3.0 and re < 2.0, (te, re)
    extra = multi.diagnostics.extra
    assert extra["n_starts"] == 96 and extra["start_index"] >= 0 and extra["guard_passed"]
    assert extra["e"] == multi.diagnostics.fit_error < extra["e_single"]


def test_multistart_sequential_equals_speculative() -> None:
    hyps = _hyps(NOISY, [_flipped()])
    params = {"n": 8, "roll_samples": 2}
    a = MultiStartICP(params).refine(frame=NOISY.frame, hypotheses=hyps, models={1: MODEL})[0]
    b = MultiStartICP({**params, "speculative": False}).refine(frame=NOISY.frame, hypotheses=hyps, models={1: MODEL})[0]
    np.testing.assert_allclose(a.cam_from_obj, b.cam_from_obj, atol=1e-9)
    assert a.diagnostics.extra["start_index"] == b.diagnostics.extra["start_index"]


def test_multistart_skips_the_starts_when_the_single_start_is_good() -> None:
    (out,) = MultiStartICP({"delta_e": 1.0}).refine(
        frame=CLEAN.frame, hypotheses=_hyps(CLEAN, STARTS[:1]), models={1: MODEL}
    )
    assert out.diagnostics.extra["n_starts"] == 0 and out.diagnostics.extra["start_index"] == -1
    assert _errors(out.cam_from_obj)[0] < 1.0


def test_fibonacci_starts_count_determinism_and_coverage() -> None:
    ms = MultiStartICP(seed=7)
    rots = ms.start_rotations(MODEL, CLEAN.frame, 0)
    assert rots.shape == (24 * 4, 3, 3)
    np.testing.assert_array_equal(rots, MultiStartICP(seed=7).start_rotations(MODEL, CLEAN.frame, 3))
    assert not np.allclose(rots, MultiStartICP(seed=8).start_rotations(MODEL, CLEAN.frame, 0))  # roll offsets
    # eq. (4)-(5): the object z axis of start i·4+k points along Fibonacci direction i, rolls 90° apart
    np.testing.assert_allclose(rots[::4, :, 2], fibonacci_sphere(24), atol=1e-12)
    np.testing.assert_allclose(rotation_angle_deg(rots[0], rots[1]), 90.0, atol=1e-9)
    # near-uniform on SO(3): every rotation is within 55° of a start, better than random sets of 96
    probe = random_rotations(2000, 11)
    reach = rotation_angle_deg(probe[:, None], rots[None]).min(axis=1)
    random_reach = [rotation_angle_deg(probe[:, None], random_rotations(96, s)[None]).min(axis=1) for s in range(3)]
    assert reach.max() < 55.0 and reach.max() < min(r.max() for r in random_reach)
    assert reach.mean() < min(r.mean() for r in random_reach)


def test_symmetric_models_get_one_start_per_direction() -> None:
    sym = dataclasses.replace(MODEL, symmetries_continuous=({"axis": np.array([0.0, 1.0, 0.0])},))
    rots = MultiStartICP().start_rotations(sym, CLEAN.frame, 0)
    assert rots.shape == (24, 3, 3)
    np.testing.assert_allclose(rots[:, :, 1], fibonacci_sphere(24), atol=1e-12)  # the symmetry axis along w


def test_random_starts_are_seeded() -> None:
    ms = MultiStartICP({"starts": "random", "n": 6, "roll_samples": 1}, seed=3)
    a = ms.start_rotations(MODEL, CLEAN.frame, 0)
    assert a.shape == (6, 3, 3)
    np.testing.assert_array_equal(a, MultiStartICP({"starts": "random", "n": 6, "roll_samples": 1}, seed=3)
                                  .start_rotations(MODEL, CLEAN.frame, 0))  # fmt: skip
    assert not np.allclose(a, ms.start_rotations(MODEL, CLEAN.frame, 1))  # another hypothesis, other starts


def test_flip_starts_turn_the_seed_about_the_model_axes_and_recover_a_flipped_seed() -> None:
    ms = MultiStartICP({"starts": "flips", "delta_e": 0.0})
    seed = GT.copy()
    seed[:3, :3] = GT[:3, :3] @ np.diag([-1.0, 1.0, -1.0])  # the L-part turned over about its own y axis
    rots = ms.start_rotations(MODEL, CLEAN.frame, 0, seed[:3, :3])
    assert rots.shape == (3, 3, 3)
    np.testing.assert_allclose(rotation_angle_deg(rots, np.broadcast_to(seed[:3, :3], (3, 3, 3))), 180.0, atol=1e-9)
    np.testing.assert_allclose(rots[1], GT[:3, :3], atol=1e-12)  # y again: back to the truth
    (out,) = ms.refine(frame=CLEAN.frame, hypotheses=_hyps(CLEAN, [seed]), models={1: MODEL})
    assert _errors(out.cam_from_obj)[1] < 1.0 and out.diagnostics.extra["n_starts"] == 3
    with pytest.raises(InputError, match="seed_rotation"):
        ms.start_rotations(MODEL, CLEAN.frame, 0)


def test_start_poses_keep_the_model_centre() -> None:
    rots = fibonacci_rotations(5, 2, rng=0)
    poses = start_poses(GT, rots, MODEL.center + 0.01)
    centre = GT[:3, :3] @ (MODEL.center + 0.01) + GT[:3, 3]
    np.testing.assert_allclose(np.einsum("bij,j->bi", poses[:, :3, :3], MODEL.center + 0.01) + poses[:, :3, 3],
                               np.broadcast_to(centre, (10, 3)), atol=1e-12)  # fmt: skip


def test_selection_guard() -> None:
    error = np.array([1e-5, 1e-7, 2e-5, np.inf])
    ratio = np.array([0.9, 0.2, 0.95, 1.0])
    assert select_start(error, ratio, 0.3) == (0, True)  # the lowest e (index 1) slid off
    assert select_start(error, ratio, 0.3, relative=0.99) == (2, True)  # only 0.95 is within 1 % of the best
    assert select_start(np.array([1e-5, 2e-5]), np.array([0.1, 0.2]), 0.3) == (1, False)


# -- peers --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("cls", "te_max", "re_max"),
    [(PointToPointICP, 1.0, 1.0), (Open3dICP, 1.0, 0.5), (KissICP, 2.0, 2.0)],
)
def test_peers_recover_the_easy_case(cls: type, te_max: float, re_max: float) -> None:
    out = cls().refine(frame=CLEAN.frame, hypotheses=_hyps(CLEAN, STARTS[:2]), models={1: MODEL})
    for hyp in out:
        te, re = _errors(hyp.cam_from_obj)
        assert te < te_max and re < re_max, (cls.__name__, te, re)
        assert hyp.diagnostics.inlier_ratio > 0.8


def test_point_to_point_from_the_scene_is_not_pulled_by_a_partial_view() -> None:
    # only the left half of the object is in the region (occluded, or cut by the box): pairing every
    # model sample with its nearest scene point would drag the right half's samples onto the cut
    cut = CLEAN.detection.mask & (np.arange(INTR.width)[None] < np.median(np.nonzero(CLEAN.detection.mask)[1]))
    det = dataclasses.replace(CLEAN.detection, mask=cut)
    hyps = [PoseHypothesis(obj_id=1, cam_from_obj=_perturb(s, 0.005, 4.0), score=1.0, detection=det) for s in (1, 2)]
    icp = PointToPointICP({"pairing": "scene_to_model"})
    for hyp in icp.refine(frame=CLEAN.frame, hypotheses=hyps, models={1: MODEL}):
        te, re = _errors(hyp.cam_from_obj)
        assert te < 1.0 and re < 1.0, (te, re)
        assert hyp.diagnostics.extra["fitness"] > 0.95  # nearly every scene point found its partner


def test_peers_run_inside_the_multistart() -> None:
    for base in ("refiners.open3d_icp", "refiners.kiss_icp"):
        ms = MultiStartICP({"base": base, "n": 4, "roll_samples": 1, "delta_e": 0.0})
        (out,) = ms.refine(frame=CLEAN.frame, hypotheses=_hyps(CLEAN, STARTS[:1]), models={1: MODEL})
        extra = out.diagnostics.extra
        assert extra["n_starts"] == 4 and extra["base"] == base
        te, re = _errors(out.cam_from_obj)
        assert te < 2.0 and re < 2.0, (base, te, re)


def test_colored_icp() -> None:
    model = _l_model(colors=True)
    scene = _scene(model=model, color=True)
    (out,) = Open3dICP({"use_color": True}).refine(
        frame=scene.frame, hypotheses=_hyps(scene, STARTS[:1]), models={1: model}
    )
    assert out.diagnostics.extra["color"] is True
    te, re = _errors(out.cam_from_obj)
    assert te < 2.0 and re < 2.0, (te, re)
    (plain,) = Open3dICP({"use_color": True}).refine(  # no model colours: point-to-plane, and it says so
        frame=CLEAN.frame, hypotheses=_hyps(CLEAN, STARTS[:1]), models={1: MODEL}
    )
    assert plain.diagnostics.extra["color"] is False


def test_kabsch_recovers_a_known_transform() -> None:
    rng = np.random.default_rng(0)
    src = rng.normal(size=(2, 50, 3))
    rot = random_rotations(2, 1)
    dst = np.einsum("bij,bnj->bni", rot, src) + np.array([[0.1, 0.2, 0.3], [-1.0, 0.0, 2.0]])[:, None]
    weights = np.ones((2, 50))
    weights[1, :10] = 0.0
    dst[1, :10] += 5.0  # outliers with zero weight
    r, t = kabsch_batch(src, dst, weights)
    np.testing.assert_allclose(r, rot, atol=1e-10)
    np.testing.assert_allclose(t, [[0.1, 0.2, 0.3], [-1.0, 0.0, 2.0]], atol=1e-10)


# -- the shared contract ------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [ProjectiveICP, PointToPointICP, MultiStartICP, Open3dICP, KissICP])
def test_contract(cls: type) -> None:
    report = check_contract(cls)
    assert report.checks[-1] == "determinism" and report.outputs == 1


def test_occlusion_rays_agree_with_the_rendered_zbuffer() -> None:
    # the L-prism seen into its inner corner (second pose) hides part of one arm behind the other
    icp = ProjectiveICP()
    pts, nrm = icp.model_samples(MODEL)
    poses = np.stack([GT, make_transform(from_euler_xyz_deg([60.0, 0.0, 45.0]), [0.0, 0.0, 0.5])])
    samples = LevelSamples.of(pts[:1500], nrm[:1500])
    rays = zbuffer_visibility(MODEL, poses, samples, 0.01)
    render = render_visibility(MODEL, poses, INTR, samples, 0.01)
    facing = (
        np.einsum(
            "aij,nj,ani->an",
            poses[:, :3, :3],
            nrm[:1500],
            pts[None, :1500] @ np.swapaxes(poses[:, :3, :3], 1, 2) + poses[:, None, :3, 3],
        )
        < 0
    )
    assert np.mean(rays[facing] == render[facing]) > 0.95  # they differ only next to the occluding edges
    assert (~rays[1][facing[1]]).sum() > 20  # the second view does hide samples


def test_centroid_starts_sit_behind_the_mask_centroid() -> None:
    rotations = np.stack([GT[:3, :3], from_euler_xyz_deg([0.0, 90.0, 0.0]) @ GT[:3, :3]])
    placed = centroid_start_poses(rotations, MODEL, NOISY.frame, NOISY.detection.mask, push=0.25)
    assert placed is not None
    np.testing.assert_allclose(placed[:, :3, :3], rotations)
    centres = placed[:, :3, :3] @ MODEL.center + placed[:, :3, 3]
    # within 2 cm: the visible part of the L has its centroid off the box centre, well inside the 5 cm basin
    assert np.linalg.norm(centres[0] - (GT[:3, :3] @ MODEL.center + GT[:3, 3])) < 0.02
    ray = centres[0] / np.linalg.norm(centres[0])
    assert (centres[1] - centres[0]) @ ray != pytest.approx(0.0)  # each rotation's own push along the ray
    no_depth = dataclasses.replace(NOISY.frame, depth=np.zeros_like(NOISY.frame.depth))
    assert centroid_start_poses(rotations, MODEL, no_depth, NOISY.detection.mask) is None


def test_mask_centroid_starts_recover_a_hypothesis_far_off_the_object() -> None:
    """The box-centre position can be 5–15 cm off an elongated part: beyond the δd = 5 cm basin of
    every start placed there, not of starts placed at the mask's centroid."""
    far = GT.copy()
    far[:3, 3] += [0.0, 0.0, 0.09]  # 9 cm behind the object
    hyp = _hyps(NOISY, [far])
    plain = MultiStartICP({"n": 8}).refine(frame=NOISY.frame, hypotheses=hyp, models={1: MODEL})[0]
    placed = MultiStartICP({"n": 8, "start_position": "mask_centroid"}).refine(
        frame=NOISY.frame, hypotheses=hyp, models={1: MODEL}
    )[0]
    t_plain, _ = _errors(plain.cam_from_obj)
    t_placed, r_placed = _errors(placed.cam_from_obj)
    assert t_plain > 20.0
    assert t_placed < 3.0 and r_placed < 2.0


def test_colored_icp_reads_a_textured_model_at_its_texels() -> None:
    model = textured_box()
    # the centres of the +z face's four cells (u along +x, v along +y): A B / B A from the top
    points = np.array([[-0.025, 0.025, 0.05], [0.025, 0.025, 0.05], [-0.025, -0.025, 0.05], [0.025, -0.025, 0.05]])
    colors = _sample_colors(model, points)
    np.testing.assert_allclose(colors * 255, [COLOR_A, COLOR_B, COLOR_B, COLOR_A], atol=0.5)
