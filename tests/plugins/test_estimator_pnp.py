"""estimators.pnp (paper 002 § 5.3): OpenCV PnP solvers, alone and in RANSAC, on keypoint detections."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posekit.datasets.objects import brake_plate
from posekit.errors import InputError
from posekit.geometry.camera import project
from posekit.geometry.planes import planarity_rms_m
from posekit.geometry.se3 import from_euler_xyz_deg, make_transform, random_rotations, rotation_angle_deg
from posekit.plugins.estimators.pnp import PnPEstimator, solve_pnp
from posekit.testing import check_contract
from posekit.types import CameraIntrinsics, Detection, Frame, ObjectModel

# the D435 preset at 1280×720 (paper 002's camera), 0.7–0.75 m above the plate
INTR = CameraIntrinsics(fx=640.0, fy=640.0, cx=639.5, cy=359.5, width=1280, height=720)
SOLVERS = ["epnp", "ippe", "iterative", "ap3p", "sqpnp"]
VARIANTS = [(s, r) for s in SOLVERS for r in (False, True)]
# paper 002's Table 2 orientations (roll, pitch, yaw) seen by a camera looking down (180° about x)
POSES = [
    make_transform(from_euler_xyz_deg([180.0 + 2.1, -46.5, 42.3]), [0.03, 0.02, 0.70]),
    make_transform(from_euler_xyz_deg([180.0 + 2.0, 43.0, 12.0]), [-0.05, 0.01, 0.71]),
    make_transform(from_euler_xyz_deg([180.0 + 0.9, 1.0, 121.1]), [0.01, -0.06, 0.74]),
    make_transform(from_euler_xyz_deg([180.0 + 0.8, 0.7, -90.0]), [0.08, 0.03, 0.745]),
]
T_TOL_M, R_TOL_DEG = 1e-4, 0.01  # "exact": 0.1 mm and 0.01° on noise-free keypoints


def frame(intr: CameraIntrinsics = INTR) -> Frame:
    return Frame(rgb=np.zeros((intr.height, intr.width, 3), np.uint8), depth=None, intrinsics=intr)


def model_with_keypoints(keypoints: np.ndarray, obj_id: int = 1) -> ObjectModel:
    """A box mesh carrying arbitrary keypoints (the estimator reads only the keypoints)."""
    mesh = trimesh.creation.box(extents=(0.15, 0.06, 0.008))
    names = [f"k{i}" for i in range(len(keypoints))]
    return ObjectModel.from_arrays(
        obj_id, mesh.vertices, mesh.faces, annotations={"keypoints": np.asarray(keypoints), "keypoint_names": names}
    )


def planar_10() -> np.ndarray:
    """10 keypoints on the top face of a 150 × 56 mm plate (a synthetic planar object, seeded)."""
    rng = np.random.default_rng(7)
    xy = rng.uniform([-0.075, -0.028], [0.075, 0.028], (10, 2))
    return np.concatenate([xy, np.full((10, 1), 0.004)], axis=1)


def nonplanar_10() -> np.ndarray:
    """The same 10 points, four of them moved 30 mm off the face (EPnP needs a non-planar set)."""
    pts = planar_10()
    pts[[1, 4, 6, 9], 2] -= 0.03
    return pts


def detection(model: ObjectModel, cam_from_obj: np.ndarray, intr: CameraIntrinsics = INTR) -> Detection:
    kps = np.asarray(model.annotations["keypoints"])
    uv = project(kps @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3], intr)
    return Detection(obj_id=model.obj_id, score=0.7, bbox_xyxy=[0, 0, 10, 10], keypoints=uv)


def errors(hyp, cam_from_obj) -> tuple[float, float]:
    t_err = float(np.linalg.norm(hyp.cam_from_obj[:3, 3] - cam_from_obj[:3, 3]))
    return t_err, float(rotation_angle_deg(hyp.cam_from_obj[:3, :3], cam_from_obj[:3, :3]))


def objects_for(solver: str) -> list[str]:
    """IPPE takes only coplanar keypoints and OpenCV's EPnP is ill-conditioned on them (see below)."""
    return {"ippe": ["plate"], "epnp": ["nonplanar"]}.get(solver, ["plate", "nonplanar"])


@pytest.mark.parametrize(("solver", "ransac"), VARIANTS)
def test_exact_keypoints_give_the_exact_pose(solver: str, ransac: bool) -> None:
    est = PnPEstimator({"solver": solver, "ransac": ransac})
    for kind in objects_for(solver):
        model = brake_plate(1) if kind == "plate" else model_with_keypoints(nonplanar_10())
        for cam_from_obj in POSES:
            (hyp,) = est.estimate(frame=frame(), detections=[detection(model, cam_from_obj)], models={1: model})
            t_err, r_err = errors(hyp, cam_from_obj)
            assert t_err < T_TOL_M and r_err < R_TOL_DEG, (kind, t_err, r_err)
            assert hyp.score == pytest.approx(0.7)
            assert hyp.diagnostics.fit_error < 1e-3  # reprojection RMSE, px
            if ransac:
                assert hyp.diagnostics.extra["inliers"] == len(model.annotations["keypoints"])
                assert hyp.diagnostics.inlier_ratio == 1.0


def test_epnp_on_the_coplanar_plate_is_exact_or_flagged_by_its_rmse() -> None:
    """OpenCV's EPnP on the plate's 5 coplanar keypoints: exact, or the planar flip with a visible RMSE."""
    model = brake_plate(1)
    est = PnPEstimator({"solver": "epnp"})
    rng = np.random.default_rng(3)
    outcomes = []
    for R in random_rotations(40, rng):
        if (R @ [0.0, 0.0, 1.0])[2] > 0:  # keep the top face towards the camera
            R = R @ np.diag([1.0, -1.0, -1.0])
        cam_from_obj = make_transform(R, [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.65, 0.8)])
        (hyp,) = est.estimate(frame=frame(), detections=[detection(model, cam_from_obj)], models={1: model})
        t_err, r_err = errors(hyp, cam_from_obj)
        exact = t_err < T_TOL_M and r_err < R_TOL_DEG
        assert exact or hyp.diagnostics.fit_error > 0.05, (t_err, r_err, hyp.diagnostics.fit_error)
        outcomes.append(exact)
    assert 0 < sum(outcomes) < len(outcomes)  # both happen: the documented ill-conditioning


@pytest.mark.parametrize("solver", SOLVERS)
def test_ransac_survives_30_percent_outliers(solver: str) -> None:
    """3 of 10 keypoints moved 20–60 px: RANSAC finds the 7 inliers and the solver on them is exact.

    Paper 002's plate has 5 keypoints, where 30 % is not a meaningful outlier rate, so this uses a
    synthetic plate with 10 keypoints (and a non-planar variant for EPnP, see above).
    """
    rng = np.random.default_rng(11)
    bad = np.array([2, 5, 8])
    for kind in objects_for(solver):
        model = model_with_keypoints(planar_10() if kind == "plate" else nonplanar_10())
        for cam_from_obj in POSES:
            det = detection(model, cam_from_obj)
            kps = det.keypoints.copy()
            kps[bad] += rng.uniform(20, 60, (3, 2)) * rng.choice([-1, 1], (3, 2))
            det = Detection(obj_id=1, score=0.5, bbox_xyxy=[0, 0, 10, 10], keypoints=kps)
            (hyp,) = PnPEstimator({"solver": solver, "ransac": True}).estimate(
                frame=frame(), detections=[det], models={1: model}
            )
            t_err, r_err = errors(hyp, cam_from_obj)
            assert t_err < T_TOL_M and r_err < R_TOL_DEG, (kind, t_err, r_err)
            assert hyp.diagnostics.extra["inliers"] == 7
            assert not set(hyp.diagnostics.extra["inlier_indices"]) & set(bad.tolist())
            assert hyp.diagnostics.inlier_ratio == pytest.approx(0.7)
    # without RANSAC the same outliers ruin the pose
    model = model_with_keypoints(planar_10())
    det = detection(model, POSES[0])
    kps = det.keypoints.copy()
    kps[bad] += 40.0
    (hyp,) = PnPEstimator({"solver": "iterative"}).estimate(
        frame=frame(), detections=[Detection(obj_id=1, score=0.5, bbox_xyxy=[0, 0, 1, 1], keypoints=kps)],
        models={1: model},
    )  # fmt: skip
    assert errors(hyp, POSES[0])[0] > 0.005


def test_distorted_keypoints_are_undistorted_first() -> None:
    dist = np.array([-0.12, 0.05, 0.001, -0.0015, 0.0])
    intr = CameraIntrinsics(fx=640.0, fy=640.0, cx=639.5, cy=359.5, width=1280, height=720, distortion=dist)
    model = brake_plate(1)
    for cam_from_obj in POSES:
        det = detection(model, cam_from_obj, intr)  # projected through the distortion model
        (hyp,) = PnPEstimator().estimate(frame=frame(intr), detections=[det], models={1: model})
        t_err, r_err = errors(hyp, cam_from_obj)
        assert t_err < T_TOL_M and r_err < R_TOL_DEG, (t_err, r_err)
        # ignoring the distortion costs 0.4–2 mm and up to 2° here, four orders of magnitude more
        (naive,) = PnPEstimator().estimate(frame=frame(), detections=[det], models={1: model})
        assert errors(naive, cam_from_obj)[0] > 2e-4


def test_ap3p_with_five_keypoints_solves_the_largest_triangle_and_checks_all() -> None:
    model = brake_plate(1)
    for cam_from_obj in POSES:
        det = detection(model, cam_from_obj)
        for names in (None, ("corner_bottom_left", "corner_bottom_right", "corner_top_right", "corner_top_left")):
            (hyp,) = PnPEstimator({"solver": "ap3p", "keypoint_names": names}).estimate(
                frame=frame(), detections=[det], models={1: model}
            )
            assert errors(hyp, cam_from_obj)[0] < T_TOL_M
            assert hyp.diagnostics.extra["n_keypoints"] == (5 if names is None else 4)


def test_keypoint_names_select_and_order_the_points() -> None:
    model = brake_plate(1)
    cam_from_obj = POSES[2]
    det = detection(model, cam_from_obj)
    names = ("reference", "corner_top_left", "corner_bottom_right", "corner_top_right")
    (hyp,) = PnPEstimator({"solver": "sqpnp", "keypoint_names": names}).estimate(
        frame=frame(), detections=[det], models={1: model}
    )
    assert errors(hyp, cam_from_obj)[0] < T_TOL_M and hyp.diagnostics.extra["n_keypoints"] == 4


def test_missing_keypoints_are_left_out() -> None:
    model = brake_plate(1)
    det = detection(model, POSES[1])
    kps = det.keypoints.copy()
    kps[2] = np.nan  # not visible
    det = Detection(obj_id=1, score=0.5, bbox_xyxy=[0, 0, 1, 1], keypoints=kps)
    (hyp,) = PnPEstimator({"solver": "iterative"}).estimate(frame=frame(), detections=[det], models={1: model})
    assert errors(hyp, POSES[1])[0] < T_TOL_M and hyp.diagnostics.extra["n_keypoints"] == 4


def test_an_occluded_detection_is_skipped_without_losing_the_others() -> None:
    model = brake_plate(1)
    good = detection(model, POSES[1])
    kps = good.keypoints.copy()
    kps[[0, 2, 3]] = np.nan  # 2 of 5 visible: too few for the solver, a normal outcome (occlusion)
    hidden = Detection(obj_id=1, score=0.9, bbox_xyxy=[0, 0, 1, 1], keypoints=kps)
    (hyp,) = PnPEstimator({"solver": "iterative"}).estimate(frame=frame(), detections=[hidden, good], models={1: model})
    assert errors(hyp, POSES[1])[0] < T_TOL_M and hyp.score == good.score


def test_bad_inputs_raise_input_error() -> None:
    model = brake_plate(1)
    det = detection(model, POSES[0])
    f = frame()
    wrong_count = Detection(obj_id=1, score=0.5, bbox_xyxy=[0, 0, 1, 1], keypoints=det.keypoints[:4])
    with pytest.raises(InputError, match=r"detection has 4 keypoints but model 1 has 5"):
        PnPEstimator().estimate(frame=f, detections=[wrong_count], models={1: model})
    lifted = np.array(model.annotations["keypoints"])
    lifted[4, 2] += 0.02  # the reference point 20 mm off the face
    bumpy = model_with_keypoints(lifted)
    with pytest.raises(InputError, match=r"'ippe' needs coplanar model keypoints.*mm \(RMS\)"):
        PnPEstimator({"solver": "ippe"}).estimate(frame=f, detections=[detection(bumpy, POSES[0])], models={1: bumpy})
    three = ("corner_bottom_left", "corner_bottom_right", "reference")
    with pytest.raises(InputError, match=r"solver 'epnp' needs at least 4 keypoints, got 3"):
        PnPEstimator({"solver": "epnp", "keypoint_names": three}).estimate(frame=f, detections=[det], models={1: model})
    with pytest.raises(InputError, match=r"with RANSAC needs at least 4 keypoints, got 3"):
        PnPEstimator({"solver": "ap3p", "ransac": True, "keypoint_names": three}).estimate(
            frame=f, detections=[det], models={1: model}
        )
    (hyp,) = PnPEstimator({"solver": "ap3p", "keypoint_names": three}).estimate(
        frame=f, detections=[det], models={1: model}
    )  # AP3P takes 3 (and is then ambiguous: up to 4 solutions, all exact)
    assert hyp.diagnostics.fit_error < 1e-3
    with pytest.raises(InputError, match=r"params.keypoint_names: \['nose'\] not among"):
        PnPEstimator({"keypoint_names": ("nose",)}).estimate(frame=f, detections=[det], models={1: model})
    no_kps = Detection(obj_id=1, score=0.5, bbox_xyxy=[0, 0, 1, 1])
    with pytest.raises(InputError, match=r"needs detections with keypoints"):
        PnPEstimator().estimate(frame=f, detections=[no_kps], models={1: model})
    with pytest.raises(InputError, match=r"obj_id 9 has no model"):
        PnPEstimator().estimate(frame=f, detections=[Detection(obj_id=9, score=1, bbox_xyxy=[0, 0, 1, 1])],
                                models={1: model})  # fmt: skip
    with pytest.raises(InputError, match=r"annotations.keypoints"):  # the stage's requires check
        PnPEstimator().estimate(frame=f, detections=[det], models={1: ObjectModel.from_arrays(1, lifted, [[0, 1, 2]])})


def test_solve_pnp_and_planarity_helpers() -> None:
    model = brake_plate(1)
    kps = np.asarray(model.annotations["keypoints"])
    assert planarity_rms_m(kps) < 1e-12
    assert planarity_rms_m(nonplanar_10()) > 0.005
    uv = detection(model, POSES[3]).keypoints
    cam_from_obj, rmse, n_solutions = solve_pnp("ippe", kps, uv, INTR.K)
    assert np.allclose(cam_from_obj, POSES[3], atol=1e-9) and rmse < 1e-6 and n_solutions == 2


@pytest.mark.parametrize(("solver", "ransac"), VARIANTS)
def test_contract_for_every_variant(solver: str, ransac: bool) -> None:
    report = check_contract(PnPEstimator, params={"solver": solver, "ransac": ransac})
    assert report.outputs == 1


def test_implausible_poses_are_no_poses() -> None:
    from posekit.plugins.estimators.pnp import plausible_pose

    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.05, 0.75]
    assert plausible_pose(pose, 20.0)
    behind, far, broken = pose.copy(), pose.copy(), pose.copy()
    behind[2, 3] = -0.75
    far[:3, 3] = [1e70, 3e69, 7e70]  # what a degenerate RANSAC sample gave on scrambled keypoints
    broken[0, 0] = np.nan
    assert not any(plausible_pose(p, 20.0) for p in (behind, far, broken))
    assert not plausible_pose(pose, 0.5)  # beyond the working range


@pytest.mark.parametrize("solver", ["ippe", "iterative"])
def test_ransac_keeps_every_keypoint_its_pose_explains(solver: str) -> None:
    """10 coplanar keypoints with 0.5 px noise and no outliers: OpenCV's best-sample consensus drops
    good points on some poses; the rescored inliers keep all 10 (and an outlier stays out)."""
    rng = np.random.default_rng(3)
    model = model_with_keypoints(planar_10())
    dropped = {True: 0, False: 0}
    for trial in range(40):
        cam_from_obj = POSES[trial % 4]
        kps = detection(model, cam_from_obj).keypoints + rng.normal(0.0, 0.5, (10, 2))
        det = Detection(obj_id=1, score=0.5, bbox_xyxy=[0, 0, 10, 10], keypoints=kps)
        for rescore in (True, False):
            est = PnPEstimator({"solver": solver, "ransac": True, "rescore_inliers": rescore})
            (hyp,) = est.estimate(frame=frame(), detections=[det], models={1: model})
            dropped[rescore] += hyp.diagnostics.extra["inliers"] < 10
    assert dropped[True] == 0
    assert dropped[False] > 0, "the case this guards against no longer happens: drop the option?"
    kps = detection(model, POSES[0]).keypoints + rng.normal(0.0, 0.5, (10, 2))
    kps[4] += 40.0
    (hyp,) = PnPEstimator({"solver": solver, "ransac": True}).estimate(
        frame=frame(), detections=[Detection(obj_id=1, score=0.5, bbox_xyxy=[0, 0, 1, 1], keypoints=kps)],
        models={1: model},
    )  # fmt: skip
    assert hyp.diagnostics.extra["inlier_indices"] == [0, 1, 2, 3, 5, 6, 7, 8, 9]
