"""6-DoF pose from 2-D keypoints and their 3-D model points by PnP, with or without RANSAC (paper 002, § 5.3).

The paper's hybrid pipelines: keypoints from a detector (YOLO-v8-pose, § 5.1) turned into a pose
by OpenCV's EPnP (§ 5.3.1), IPPE (§ 5.3.2), iterative LM (§ 5.3.3) or AP3P (§ 5.3.4), each alone or
in RANSAC (§ 5.3.5); posekit adds SQPnP. Keypoints are undistorted first (§ 5.2). Model points are
``model.annotations["keypoints"]``, image points the detection's ``keypoints`` in the same order;
of a solver's solutions the lowest reprojection RMSE wins. Solver choices and their caveats:
docs/methods/002.md, ``estimators.pnp``.
"""

from __future__ import annotations

import itertools
from typing import Any, Literal

import numpy as np
from pydantic import Field

from posekit.errors import InputError
from posekit.geometry.planes import planarity_rms_m, principal_plane
from posekit.lazy import lazy_module
from posekit.stages import Estimator, Models, StageParams
from posekit.types import Detection, Frame, ObjectModel, PoseDiagnostics, PoseHypothesis

cv2 = lazy_module("cv2")

__all__ = [
    "MIN_POINTS",
    "PnPEstimator",
    "check_pnp_inputs",
    "plausible_pose",
    "reprojection_errors_px",
    "solve_pnp",
    "solver_flag",
]

Solver = Literal["epnp", "ippe", "iterative", "ap3p", "sqpnp"]


def solver_flag(solver: str) -> int:
    """OpenCV's ``cv2.SOLVEPNP_*`` flag of a :data:`Solver` name."""
    return int(getattr(cv2, f"SOLVEPNP_{solver.upper()}"))


#: Fewest keypoints each solver accepts (OpenCV's limits; SQPnP takes 3 but is then ambiguous).
MIN_POINTS: dict[str, int] = {"epnp": 4, "ippe": 4, "iterative": 4, "ap3p": 3, "sqpnp": 4}
_RANSAC_MIN_POINTS = 4  # cv2.solvePnPRansac needs at least 4 correspondences


def reprojection_errors_px(
    R: np.ndarray, t: np.ndarray, object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray
) -> np.ndarray:
    """Pixel distance between projected model points and image points, for several poses at once.

    Args:
        R: (S, 3, 3) cam_from_obj rotations.
        t: (S, 3) translations, metres.
        object_points: (N, 3) metres, object frame.
        image_points: (N, 2) px (undistorted).
        K: (3, 3) camera matrix.

    Returns:
        (S, N) errors in px; inf for a point on or behind the camera plane.
    """
    cam = object_points[None] @ np.transpose(R, (0, 2, 1)) + t[:, None, :]  # (S, N, 3)
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * cam[..., 0] / z + K[0, 1] * cam[..., 1] / z + K[0, 2]
        v = K[1, 1] * cam[..., 1] / z + K[1, 2]
    err = np.hypot(u - image_points[None, :, 0], v - image_points[None, :, 1])
    return np.where(z > 0, err, np.inf)


def _largest_triangle(points: np.ndarray) -> np.ndarray:
    """Indices (3,) of the three of ``points: (N, 3)`` spanning the largest triangle."""
    combos = np.array(list(itertools.combinations(range(len(points)), 3)))
    p = points[combos]  # (C, 3, 3)
    area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    return combos[int(np.argmax(area))]


def _plane_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(plane_from_obj rotation (3, 3), translation (3,)) putting ``points: (N, 3)`` on z = 0, centred."""
    centroid, vt, _ = principal_plane(points)
    R = vt if np.linalg.det(vt) > 0 else vt * np.array([[1.0], [1.0], [-1.0]])
    return R, -R @ centroid


def _generic(solver: str, object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray) -> tuple[Any, Any]:
    """All solutions of one OpenCV solver: rotations (S, 3, 3) and translations (S, 3) (S may be 0)."""
    obj, img = object_points.reshape(-1, 1, 3), image_points.reshape(-1, 1, 2)
    try:
        if solver == "ap3p" and len(obj) == 3:  # solvePnPGeneric wants 4 points for AP3P
            count, rvecs, tvecs = cv2.solveP3P(obj, img, K, None, flags=cv2.SOLVEPNP_AP3P)
        else:
            count, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, None, flags=solver_flag(solver))
    except cv2.error:  # degenerate input (e.g. collinear points): no solution
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    if not count:
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    R = np.stack([cv2.Rodrigues(np.asarray(r, dtype=np.float64))[0] for r in rvecs])
    t = np.stack([np.asarray(v, dtype=np.float64).reshape(3) for v in tvecs])
    return R, t


def solve_pnp(
    solver: str, object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, float, int] | None:
    """Pose from correspondences with one solver; the lowest-RMSE solution when it returns several.

    Args:
        solver: a :data:`Solver` name.
        object_points: (N, 3) metres, object frame; N ≥ :data:`MIN_POINTS` of the solver.
        image_points: (N, 2) undistorted px.
        K: (3, 3) camera matrix.

    Returns:
        (cam_from_obj (4, 4), reprojection RMSE px over the N points, number of solutions), or
        None when the solver finds none.
    """
    obj = np.ascontiguousarray(object_points, dtype=np.float64)
    img = np.ascontiguousarray(image_points, dtype=np.float64)
    if solver == "ap3p" and len(obj) > 4:
        sub = _largest_triangle(obj)
        R, t = _generic(solver, obj[sub], img[sub], K)
    elif solver == "ippe":
        # OpenCV's IPPE is reliable only for points on z = 0 (on another plane it can return the
        # pose mirrored through that plane): solve in the points' own plane frame, then map back
        plane_R, plane_t = _plane_frame(obj)
        R, t = _generic(solver, obj @ plane_R.T + plane_t, img, K)
        t = t + R @ plane_t
        R = R @ plane_R
    else:
        R, t = _generic(solver, obj, img, K)
    if len(R) == 0:
        return None
    err = reprojection_errors_px(R, t, obj, img, K)  # (S, N)
    rmse = np.sqrt(np.mean(err**2, axis=1))
    best = int(np.argmin(rmse))
    if not np.isfinite(rmse[best]):
        return None
    cam_from_obj = np.eye(4)
    cam_from_obj[:3, :3], cam_from_obj[:3, 3] = R[best], t[best]
    return cam_from_obj, float(rmse[best]), len(R)


def check_pnp_inputs(
    solver: str, ransac: bool, object_points: np.ndarray, *, planarity_tolerance_m: float, where: str
) -> None:
    """Raise InputError when ``object_points: (N, 3)`` cannot go through ``solver`` (count, planarity)."""
    n = len(object_points)
    need = max(MIN_POINTS[solver], _RANSAC_MIN_POINTS if ransac else 0)
    if n < need:
        how = "with RANSAC " if ransac else ""
        raise InputError(f"{where}: solver {solver!r} {how}needs at least {need} keypoints, got {n}")
    if solver == "ippe":
        rms = planarity_rms_m(object_points)
        if rms > planarity_tolerance_m:
            raise InputError(
                f"{where}: solver 'ippe' needs coplanar model keypoints, but they lie {rms * 1e3:.3g} mm (RMS) "
                f"off their best plane (planarity_tolerance_m = {planarity_tolerance_m:g}); use another solver"
            )


class PnPEstimator(Estimator):
    """OpenCV PnP (EPnP, IPPE, iterative, AP3P, SQPnP), optionally inside RANSAC, on detection keypoints."""

    class Params(StageParams):
        solver: Solver = Field(
            "iterative", description="OpenCV SOLVEPNP_* solver (paper 002 § 5.3.1–5.3.4, SQPnP added; § 5.3.3: LM)"
        )
        ransac: bool = Field(False, description="wrap the solver in cv2.solvePnPRansac (paper 002 § 5.3.5)")
        reprojection_threshold_px: float = Field(
            8.0, gt=0, description="RANSAC inlier threshold, px (OpenCV's default; the paper gives none)"
        )
        ransac_iterations: int = Field(100, ge=1, le=100_000, description="RANSAC iterations (OpenCV's default)")
        ransac_confidence: float = Field(0.99, gt=0, lt=1, description="RANSAC confidence (OpenCV's default)")
        rescore_inliers: bool = Field(
            True,
            description="RANSAC inliers: every keypoint its pose reprojects within the threshold (Chum et al. 2003 LO)",
        )
        keypoint_names: tuple[str, ...] | None = Field(
            None, description="subset and order of the model's keypoint_names (None: all, as the paper's five)"
        )
        planarity_tolerance_m: float = Field(
            5e-4, ge=0, description="IPPE refuses model keypoints farther (RMS) than this from a plane, m"
        )
        max_distance_m: float = Field(
            20.0, gt=0, le=1e4,
            description="a pose farther than this (m), behind the camera or not finite is no pose (bad RANSAC samples)",
        )  # fmt: skip

    requires = frozenset({"keypoints"})

    def estimate(self, *, frame: Frame, detections: list[Detection], models: Models) -> list[PoseHypothesis]:
        p = self.params
        intr = frame.intrinsics
        K = intr.K
        out: list[PoseHypothesis] = []
        for i, det in enumerate(detections):
            where = f"{type(self).__name__}: detection {i}"
            model = _model_of(det, models, where)
            object_points, image_points = self._correspondences(det, model, where)
            # the model's keypoints must suit the solver (a configuration problem: raise) ...
            check_pnp_inputs(
                p.solver, p.ransac, object_points, planarity_tolerance_m=p.planarity_tolerance_m, where=where
            )
            # ... but too few *visible* ones is a normal outcome (occlusion): skip that detection only
            visible = np.isfinite(image_points).all(axis=1)
            if visible.sum() < max(MIN_POINTS[p.solver], _RANSAC_MIN_POINTS if p.ransac else 0):
                continue
            object_points, image_points = object_points[visible], image_points[visible]
            if intr.distortion is not None:  # paper 002 § 5.2: undistort, then solve with zero distortion
                image_points = cv2.undistortPoints(image_points.reshape(-1, 1, 2), K, intr.distortion, P=K)[:, 0]
            hyp = self._solve(det, model, object_points, image_points, K)
            if hyp is not None:
                out.append(hyp)
        return out

    def _correspondences(self, det: Detection, model: ObjectModel, where: str) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) model points and (N, 2) image points (NaN when not visible) after the name selection."""
        model_kps = np.asarray(model.annotations["keypoints"], dtype=np.float64).reshape(-1, 3)
        if det.keypoints is None:
            raise InputError(f"{where}: keypoints: this estimator needs detections with keypoints, got None")
        if len(det.keypoints) != len(model_kps):
            raise InputError(
                f"{where}: keypoints: the detection has {len(det.keypoints)} keypoints but model {model.obj_id} "
                f"has {len(model_kps)} (annotations.keypoints); they must match one to one, in order"
            )
        index = np.arange(len(model_kps))
        if self.params.keypoint_names is not None:
            names = list(model.annotations.get("keypoint_names") or [])
            unknown = [n for n in self.params.keypoint_names if n not in names]
            if unknown:
                raise InputError(
                    f"{where}: params.keypoint_names: {unknown} not among model {model.obj_id}'s keypoint_names {names}"
                )
            index = np.array([names.index(n) for n in self.params.keypoint_names], dtype=int)
        return model_kps[index], np.asarray(det.keypoints, dtype=np.float64)[index]

    def _solve(
        self, det: Detection, model: ObjectModel, object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray
    ) -> PoseHypothesis | None:
        p = self.params
        n = len(object_points)
        inliers = np.arange(n)
        if p.ransac:
            try:
                ok, rvec, tvec, found = cv2.solvePnPRansac(
                    object_points.reshape(-1, 1, 3),
                    image_points.reshape(-1, 1, 2),
                    K,
                    None,
                    iterationsCount=p.ransac_iterations,
                    reprojectionError=p.reprojection_threshold_px,
                    confidence=p.ransac_confidence,
                    flags=solver_flag(p.solver),
                )
            except cv2.error:
                return None
            if not ok or found is None or len(found) == 0:
                return None
            inliers = np.sort(np.asarray(found).ravel())
            if p.rescore_inliers:
                inliers = self._rescored(inliers, _pose_of(rvec, tvec), object_points, image_points, K)
        result = None
        if len(inliers) >= MIN_POINTS[p.solver]:
            result = solve_pnp(p.solver, object_points[inliers], image_points[inliers], K)
        if result is not None and p.ransac and p.rescore_inliers:  # the refit may explain more keypoints
            more = self._rescored(inliers, result[0], object_points, image_points, K)
            if len(more) > len(inliers):
                inliers = more
                result = solve_pnp(p.solver, object_points[inliers], image_points[inliers], K) or result
        if result is None and p.ransac:  # too few inliers for the solver: keep RANSAC's own pose
            cam_from_obj = _pose_of(rvec, tvec)
            result = (cam_from_obj, _rmse(cam_from_obj, object_points[inliers], image_points[inliers], K), 1)
        if result is None or not plausible_pose(result[0], p.max_distance_m):
            return None
        cam_from_obj, rmse, n_solutions = result
        extra: dict[str, Any] = {
            "solver": p.solver,
            "ransac": p.ransac,
            "n_keypoints": n,
            "solutions": n_solutions,
            "reprojection_rmse_px": rmse,
            "reprojection_rmse_all_px": _rmse(cam_from_obj, object_points, image_points, K) if p.ransac else rmse,
        }
        if p.ransac:
            extra["inliers"] = len(inliers)
            extra["inlier_indices"] = inliers.tolist()
        return PoseHypothesis(
            obj_id=model.obj_id,
            cam_from_obj=cam_from_obj,
            score=det.score,
            detection=det,
            diagnostics=PoseDiagnostics(
                fit_error=rmse,
                inlier_ratio=len(inliers) / n if p.ransac else None,
                converged=True,
                extra=extra,
            ),
        )

    def _rescored(
        self,
        found: np.ndarray,
        cam_from_obj: np.ndarray,
        object_points: np.ndarray,
        image_points: np.ndarray,
        K: np.ndarray,
    ) -> np.ndarray:
        """Indices of the keypoints ``cam_from_obj`` reprojects within the threshold, when they outnumber ``found``.

        OpenCV returns the consensus of its best minimal sample; on a few noisy, nearly coplanar
        keypoints that sample's pose can miss good points by more than the threshold while the
        refined pose explains them (of the brake plate's 9 clean keypoints it dropped 2–3 in half the frames).
        """
        err = reprojection_errors_px(cam_from_obj[None, :3, :3], cam_from_obj[None, :3, 3], object_points,
                                     image_points, K)[0]  # fmt: skip
        rescored = np.flatnonzero(err < self.params.reprojection_threshold_px)
        return rescored if len(rescored) > len(found) else found

    @staticmethod
    def contract_scene() -> Any:
        """The brake plate seen from 0.75 m with exact keypoints (the default scene has no keypoints)."""
        from posekit.testing.scenes import default_plate_scene

        return default_plate_scene()


def plausible_pose(cam_from_obj: np.ndarray, max_distance_m: float) -> bool:
    """Whether ``cam_from_obj: (4, 4)`` is finite, in front of the camera (t_z > 0) and within ``max_distance_m``."""
    t = cam_from_obj[:3, 3]
    return bool(np.isfinite(cam_from_obj).all() and t[2] > 0 and np.linalg.norm(t) <= max_distance_m)


def _pose_of(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """(4, 4) cam_from_obj of an OpenCV Rodrigues vector and translation."""
    cam_from_obj = np.eye(4)
    cam_from_obj[:3, :3] = cv2.Rodrigues(rvec)[0]
    cam_from_obj[:3, 3] = np.asarray(tvec, dtype=np.float64).ravel()
    return cam_from_obj


def _rmse(cam_from_obj: np.ndarray, object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray) -> float:
    """Reprojection RMSE (px) of one pose on (N, 3) / (N, 2) correspondences."""
    err = reprojection_errors_px(cam_from_obj[None, :3, :3], cam_from_obj[None, :3, 3], object_points, image_points, K)
    return float(np.sqrt(np.mean(err**2)))


def _model_of(det: Detection, models: Models, where: str) -> ObjectModel:
    if det.obj_id is None or det.obj_id not in models:
        raise InputError(f"{where}: obj_id {det.obj_id!r} has no model (models: {sorted(models)})")
    model = models[det.obj_id]
    if "keypoints" not in model.annotations:
        raise InputError(f"{where}: model {model.obj_id}: annotations.keypoints: missing")
    return model
