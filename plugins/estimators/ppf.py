"""Point pair features (Drost et al. 2010) through OpenCV's ``ppf_match_3d``, then OpenCV's ICP: a paper-004 peer.

Paper 004 (§IV) compares PAPE with classical point-cloud pose estimators refined by "5 iterations for
the ICP". This peer trains ``cv2.ppf_match_3d_PPF3DDetector`` on the model's surface samples with
face normals, matches the scene points of the detection region (the mask, else the box; the whole
frame less its dominant plane, as the peers' plane segmentation of §IV-A, for a
``detectors.whole_scene`` detection) on a voxel grid with PCA normals, refines the ``candidates``
best pose clusters with ``cv2.ppf_match_3d_ICP`` (the model samples facing the camera onto the
scene) and ranks them by the projective inlier ratio of paper 000 eq. (3).

Units: both clouds go to OpenCV in model diameters, not metres. OpenCV's pose clustering compares
translations against an absolute threshold equal to the relative sampling step, and its rotation
threshold comes out above 2π (no effect); in diameters the threshold is the intended share of the
object. The PPF model origin also sits ``clustering_offset`` diameters off the object's centre, so
that poses differing by a rotation about the centre (a box's flips) differ in translation and are
not averaged into one cluster. OpenCV quantises pair distances by the sampling step (its
``relativeDistanceStep`` is unused), so there is one step parameter.

Speed: training takes all n² point pairs, and OpenCV's hash insert walks the whole chain of equal
features, which a box's faces make long (1262 training points of a chair seat: 10 minutes); the
training cloud is therefore Drost's and OpenCV's default step 0.05, capped at ``max_training_points``.
The trained detector is cached per mesh content, in memory only (the OpenCV object cannot be saved).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from posekit.modelcache import TrainedModelCache
from posekit.registration import ProjectiveIcpSettings, diagnostics_from, score_poses, with_iterations
from posekit.registration.clouds import (
    MIN_CLOUD_POINTS,
    detection_region,
    facing_camera,
    model_cloud,
    model_samples,
    scene_cloud,
)
from posekit.stages import Estimator, Models, StageParams
from posekit.types import Detection, Frame, ObjectModel, PoseHypothesis

__all__ = ["PpfEstimator", "PpfParams", "TrainedPpf"]

#: an irrational-ish direction for the clustering offset (no symmetry axis of a box maps it onto itself)
_OFFSET_DIR = np.array([0.6, 0.5, 0.62]) / np.linalg.norm([0.6, 0.5, 0.62])
#: finest internal scene quantisation passed to ``match``: (1/x + 1)³ cells are allocated
_MIN_SCENE_QUANT = 0.01
#: fewest model points OpenCV's point-to-plane ICP step accepts
_ICP_MIN_POINTS = 6
#: the residual OpenCV's ICP reports when it never took a step (its initial 9999999999)
_NO_STEP_RESIDUAL = 1e9


class PpfParams(StageParams):
    """Parameters of the PPF peer (OpenCV's and Drost's defaults where they give them)."""

    n_model_points: int = Field(
        2000, ge=10, le=100_000, description="area-uniform model surface samples (training cloud before the grid)"
    )
    relative_sampling_step: float = Field(
        0.05, gt=0, le=0.5, description="voxel side of model and scene clouds / model diameter (Drost τ_d, OpenCV 0.05)"
    )
    max_training_points: int = Field(
        300, ge=10, le=20_000, description="training cloud cap (seeded subset): training costs O(n²) pairs or worse"
    )
    num_angles: int = Field(30, ge=4, le=360, description="PPF angle bins over 360° (Drost n_angle = 30, 12° bins)")
    scene_reference_fraction: float = Field(
        0.2, gt=0, le=1, description="share of scene points used as reference points (Drost 1/5; OpenCV sample 1/40)"
    )
    max_scene_points: int = Field(3000, ge=10, le=100_000, description="scene points kept (seeded random subset)")
    normal_neighbours: int = Field(16, ge=3, le=200, description="nearest scene points of each PCA normal")
    scene_plane_m: float = Field(
        0.01, ge=0, le=0.1, description="whole-scene detections: drop points this near the dominant plane, m; 0 = off"
    )
    candidates: int = Field(10, ge=1, le=200, description="PPF pose clusters (most votes first) refined and scored")
    top_k: int = Field(1, ge=1, le=100, description="hypotheses returned per detection (best inlier ratio first)")
    icp_iterations: int = Field(5, ge=0, le=1000, description="OpenCV ICP iterations (paper 004 §IV: 5); 0 = no ICP")
    icp_tolerance: float = Field(0.05, gt=0, description="OpenCV ICP relative error change that stops it (default)")
    icp_rejection_scale: float = Field(2.5, ge=0, description="OpenCV ICP outlier rejection, robust σ (default 2.5)")
    icp_levels: int = Field(1, ge=1, le=8, description="OpenCV ICP pyramid levels (1: all iterations at full density)")
    score_inlier_m: float = Field(
        0.01, gt=0, description="depth distance of an inlier in the ranking inlier ratio (paper 000 eq. 3 δd), m"
    )
    clustering_offset: float = Field(
        0.3, ge=0, le=2, description="PPF model origin moved this many diameters off the centre (see module notes)"
    )


@dataclass(frozen=True, eq=False)
class TrainedPpf:
    """A trained OpenCV detector and the clouds around it.

    Attributes:
        detector: the ``cv2.ppf_match_3d_PPF3DDetector``.
        origin_obj: (3,) the PPF model origin in the object frame, metres.
        diameter: the PPF unit, metres.
        training_points: number of points after the voxel grid.
        samples: (n, 3) object-frame surface samples and normals: (n, 3) (ICP and scoring).
    """

    detector: Any
    origin_obj: np.ndarray
    diameter: float
    training_points: int
    samples: np.ndarray
    normals: np.ndarray


def _cv2() -> Any:
    import cv2

    return cv2


def _orthonormal(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) nearest rotations (removes the float32 drift of OpenCV's poses)."""
    u, _, vt = np.linalg.svd(rot)
    fix = np.ones(rot.shape[:-1])
    fix[..., 2] = np.sign(np.linalg.det(u @ vt))
    return (u * fix[..., None, :]) @ vt


class PpfEstimator(Estimator):
    """Drost PPF voting + OpenCV ICP per detection; top-k poses ranked by inlier ratio.

    Score: the projective inlier ratio (paper 000 eq. 3, δd = ``score_inlier_m``) in [0, 1].
    Diagnostics: fit_error / inlier_ratio of that score; ``extra``: ``votes`` (OpenCV's cluster
    votes), ``icp_residual`` (OpenCV's, normalised units), ``rank`` (the cluster's vote rank),
    ``region`` ('mask', 'box' or 'scene'), ``scene_points``, ``training_points``.
    """

    Params = PpfParams
    requires = frozenset({"depth", "mesh"})
    #: trained detectors shared by every instance (a few MB each), keyed by mesh content and params
    cache: ClassVar[TrainedModelCache] = TrainedModelCache("ppf", max_items=16)

    def _training_key(self) -> dict[str, Any]:
        p: PpfParams = self.params  # type: ignore[assignment]
        keys = ("n_model_points", "relative_sampling_step", "max_training_points", "num_angles", "clustering_offset")
        return {"seed": self.seed, **{k: getattr(p, k) for k in keys}}

    def trained(self, model: ObjectModel) -> TrainedPpf:
        """The trained detector of ``model`` (cached by mesh content and the training params)."""
        return self.cache.get(model, self._training_key(), lambda: self._train(model))

    def _train(self, model: ObjectModel) -> TrainedPpf:
        p: PpfParams = self.params  # type: ignore[assignment]
        cv2 = _cv2()
        diameter = model.diameter
        points, normals = model_cloud(model, p.n_model_points, p.relative_sampling_step * diameter, self.seed)
        if len(points) > p.max_training_points:
            keep = np.sort(np.random.default_rng([self.seed, 0x3F1]).choice(len(points), p.max_training_points, False))
            points, normals = points[keep], normals[keep]
        origin = model.center + p.clustering_offset * diameter * _OFFSET_DIR
        cloud = np.hstack([(points - origin) / diameter, normals]).astype(np.float32)
        # OpenCV quantises pair distances by the sampling step too (its relativeDistanceStep goes unused)
        step = p.relative_sampling_step
        detector = cv2.ppf_match_3d_PPF3DDetector(step, step, p.num_angles)
        detector.trainModel(cloud)
        samples, sample_normals = model_samples(model, p.n_model_points, self.seed + 1)
        for arr in (origin, samples, sample_normals):
            arr.setflags(write=False)
        return TrainedPpf(detector, origin, diameter, len(points), samples, sample_normals)

    def estimate(self, *, frame: Frame, detections: list[Detection], models: Models) -> list[PoseHypothesis]:
        out: list[PoseHypothesis] = []
        for index, det in enumerate(detections):
            if det.obj_id is None or det.obj_id not in models:
                continue
            out.extend(self._estimate_one(frame, det, models[det.obj_id], index))
        return out

    def _estimate_one(self, frame: Frame, det: Detection, model: ObjectModel, index: int) -> list[PoseHypothesis]:
        p: PpfParams = self.params  # type: ignore[assignment]
        trained = self.trained(model)
        d = trained.diameter
        mask, region = detection_region(frame, det)
        points, normals = scene_cloud(
            frame, mask, p.relative_sampling_step * d, normal_neighbours=p.normal_neighbours,
            max_points=p.max_scene_points, rng=self.rng(frame, index),
            drop_plane_m=p.scene_plane_m if region == "scene" else 0.0,
            where=f"{type(self).__name__}: detection {index} (obj {model.obj_id}) {region}",
        )  # fmt: skip
        if len(points) < MIN_CLOUD_POINTS:
            return []
        scene = np.hstack([points / d, normals]).astype(np.float32)
        extent = float((points.max(axis=0) - points.min(axis=0)).max()) / d
        quant = float(np.clip(p.relative_sampling_step / max(2.0 * extent, 1e-9), _MIN_SCENE_QUANT, 1.0))
        results = list(trained.detector.match(scene, p.scene_reference_fraction, quant))[: p.candidates]
        if not results:
            return []
        poses = np.stack([self._cam_from_obj(np.asarray(r.pose, dtype=np.float64), trained) for r in results])
        residuals = np.full(len(poses), np.nan)
        if p.icp_iterations > 0:
            for j in range(len(poses)):
                poses[j], residuals[j] = self._icp(poses[j], scene, trained)
        poses[:, :3, :3] = _orthonormal(poses[:, :3, :3])
        settings = ProjectiveIcpSettings(delta_d_m=p.score_inlier_m, n_model_points=len(trained.samples))
        fit = score_poses(frame, model, trained.samples, trained.normals, poses, settings)
        fit = with_iterations(fit, np.full(len(poses), p.icp_iterations), np.isfinite(residuals))
        votes = np.array([int(r.numVotes) for r in results])
        order = sorted(range(len(poses)), key=lambda j: (-float(fit.inlier_ratio[j]), -int(votes[j]), j))
        hyps = []
        for j in order[: p.top_k]:
            residual = float(residuals[j]) if np.isfinite(residuals[j]) else None
            diag, _ = diagnostics_from(
                fit, j, settings, votes=int(votes[j]), icp_residual=residual, rank=j, region=region,
                scene_points=len(points), training_points=trained.training_points,
            )  # fmt: skip
            score = float(fit.inlier_ratio[j])
            hyps.append(PoseHypothesis(model.obj_id, poses[j], score=score, detection=det, diagnostics=diag))
        return hyps

    @staticmethod
    def _cam_from_obj(pose_ppf: np.ndarray, trained: TrainedPpf) -> np.ndarray:
        """(4, 4) metres from OpenCV's pose, which maps the PPF model cloud onto the scene cloud (diameters)."""
        out = np.eye(4)
        out[:3, :3] = pose_ppf[:3, :3]
        out[:3, 3] = trained.diameter * pose_ppf[:3, 3] - pose_ppf[:3, :3] @ trained.origin_obj
        return out

    def _icp(self, cam_from_obj: np.ndarray, scene: np.ndarray, trained: TrainedPpf) -> tuple[np.ndarray, float]:
        """OpenCV ICP of the model samples facing the camera onto the scene cloud; (pose, residual)."""
        p: PpfParams = self.params  # type: ignore[assignment]
        visible = facing_camera(cam_from_obj, trained.samples, trained.normals)
        if visible.sum() < _ICP_MIN_POINTS:
            return cam_from_obj, float("nan")
        rot, d = cam_from_obj[:3, :3], trained.diameter
        points_cam = trained.samples[visible] @ rot.T + cam_from_obj[:3, 3]
        src = np.hstack([points_cam / d, trained.normals[visible] @ rot.T])
        icp = _cv2().ppf_match_3d_ICP(p.icp_iterations, p.icp_tolerance, p.icp_rejection_scale, p.icp_levels)
        _, residual, delta = icp.registerModelToScene(src.astype(np.float32), scene)
        step = np.asarray(delta, dtype=np.float64)
        if not np.all(np.isfinite(step)):
            return cam_from_obj, float("nan")
        step[:3, 3] *= d
        ran = bool(np.isfinite(residual) and residual < _NO_STEP_RESIDUAL)
        return step @ cam_from_obj, float(residual) if ran else float("nan")
