"""FPFH features + RANSAC global registration + point-to-plane ICP (Open3D): a paper-004 peer.

Paper 004 (§IV) compares PAPE with a RANSAC-like correspondence search on local descriptors (its
[10], SHOT descriptors of radius 0.04 m) refined by "5 iterations for the ICP". This peer is the
Open3D version of that pipeline, as in Open3D's global-registration tutorial: the model's surface
samples and the detection region's scene points (the mask, else the box; the whole frame less its
dominant plane for a ``detectors.whole_scene`` detection) on one voxel grid, both with PCA normals
so that their descriptors agree near edges, FPFH features of radius 5 voxels,
``registration_ransac_based_on_feature_matching`` (edge-length and distance checkers), then
``registration_icp`` point-to-plane of the scene points onto the dense model samples (exact face
normals). RANSAC's source is the scene by default: its fitness is then the share of the region
explained by the model, which rejects the flipped fits that explain the model's hidden side.
``ransac_runs`` seeded runs are each refined and scored by the projective inlier ratio of paper
000 eq. (3); the best is kept (Open3D stops a run early once its confidence is met, and one run
often ends on a flip).

The voxel side defaults to the model's diameter / 25 (18 mm for a 0.45 m chair part), so that the
grid and the feature radius follow the object's size. Model clouds and features are cached per
mesh content (:class:`~posekit.modelcache.TrainedModelCache`, in memory, or as ``.npz`` files under
``cache_dir``). RANSAC runs on one thread with a seed per frame and detection, so that results repeat.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from posekit.geometry.se3 import invert
from posekit.lazy import open3d
from posekit.modelcache import TrainedModelCache
from posekit.registration import ProjectiveIcpSettings, diagnostics_from, score_poses, with_iterations
from posekit.registration.clouds import MIN_CLOUD_POINTS, detection_region, model_cloud, model_samples, scene_cloud
from posekit.stages import Estimator, Models, StageParams
from posekit.types import Detection, Frame, ObjectModel, PoseHypothesis

__all__ = ["FpfhRansacEstimator", "FpfhRansacParams", "ModelFeatures"]


class FpfhRansacParams(StageParams):
    """Parameters of the FPFH + RANSAC peer (Open3D's tutorial values where it gives them)."""

    n_model_points: int = Field(3000, ge=10, le=200_000, description="area-uniform model surface samples")
    voxel_m: float | None = Field(
        None, gt=0, description="voxel side of both clouds, m (None: the model diameter / diameter_voxels)"
    )
    diameter_voxels: float = Field(25.0, ge=2, le=1000, description="model diameter in voxels when voxel_m is None")
    normal_neighbours: int = Field(16, ge=3, le=200, description="nearest scene points of each PCA normal")
    feature_radius_voxels: float = Field(
        5.0, gt=0, description="FPFH radius in voxels (Open3D tutorial 5; paper 004 §IV: SHOT radius 0.04 m)"
    )
    feature_max_nn: int = Field(100, ge=5, le=10_000, description="FPFH neighbours at most (Open3D tutorial 100)")
    max_scene_points: int = Field(5000, ge=10, le=200_000, description="scene points kept (seeded random subset)")
    scene_plane_m: float = Field(
        0.01, ge=0, le=0.1, description="whole-scene detections: drop points this near the dominant plane, m; 0 = off"
    )
    mutual_filter: bool = Field(False, description="keep only mutual nearest feature matches (Open3D tutorial: off)")
    ransac_distance_voxels: float = Field(
        1.5, gt=0, description="RANSAC inlier distance and distance checker, voxels (Open3D tutorial 1.5)"
    )
    normal_angle_deg: float | None = Field(
        None, gt=0, le=180, description="normal checker: matched normals within this angle, degrees (None: off)"
    )
    ransac_source: Literal["scene", "model"] = Field(
        "scene", description="RANSAC source cloud (its fitness: the share of the source explained)"
    )
    ransac_n: int = Field(3, ge=3, le=10, description="correspondences per RANSAC sample (Open3D default 3)")
    edge_length_ratio: float = Field(
        0.9, gt=0, lt=1, description="edge-length checker similarity (Open3D tutorial 0.9)"
    )
    ransac_iterations: int = Field(
        100_000, ge=1, le=10_000_000, description="RANSAC iterations at most (Open3D default 100000)"
    )
    ransac_confidence: float = Field(0.999, gt=0, le=1, description="RANSAC stop confidence (Open3D default 0.999)")
    ransac_runs: int = Field(
        3, ge=1, le=100, description="seeded RANSAC + ICP runs; the best by the inlier-ratio score is kept"
    )
    icp_iterations: int = Field(
        5, ge=0, le=1000, description="point-to-plane ICP iterations (paper 004 §IV: 5); 0 = none"
    )
    icp_distance_voxels: float = Field(1.0, gt=0, description="ICP max_correspondence_distance, voxels")
    score_inlier_m: float = Field(
        0.01, gt=0, description="depth distance of an inlier in the inlier-ratio score (paper 000 eq. 3 δd), m"
    )
    cache_dir: str | None = Field(None, description="directory for the model features as .npz (None: memory only)")


@dataclass(frozen=True, eq=False)
class ModelFeatures:
    """A model's registration data, object frame.

    Attributes:
        points: (V, 3) voxel-grid cloud, metres; normals: (V, 3); features: (V, 33) FPFH.
        samples: (n, 3) dense surface samples (the ICP target and the score) and sample_normals: (n, 3).
        voxel_m: the grid's side, metres.
    """

    points: np.ndarray
    normals: np.ndarray
    features: np.ndarray
    samples: np.ndarray
    sample_normals: np.ndarray
    voxel_m: float

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "points": self.points, "normals": self.normals, "features": self.features, "samples": self.samples,
            "sample_normals": self.sample_normals, "voxel_m": np.array(self.voxel_m),
        }  # fmt: skip

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> ModelFeatures:
        fields = ("points", "normals", "features", "samples", "sample_normals")
        return cls(*(np.asarray(arrays[k], dtype=np.float64) for k in fields), voxel_m=float(arrays["voxel_m"]))


def _cloud(points: np.ndarray, normals: np.ndarray) -> Any:
    o3d = open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points)))
    cloud.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals))
    return cloud


def _fpfh(cloud: Any, radius_m: float, max_nn: int) -> Any:
    o3d = open3d()
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn)
    return o3d.pipelines.registration.compute_fpfh_feature(cloud, search)


class FpfhRansacEstimator(Estimator):
    """FPFH + RANSAC global registration, then point-to-plane ICP, one pose per detection.

    Score: the projective inlier ratio (paper 000 eq. 3, δd = ``score_inlier_m``) in [0, 1].
    Diagnostics: fit_error / inlier_ratio of that score; ``extra``: ``ransac_fitness``,
    ``ransac_correspondences``, ``icp_fitness``, ``icp_rmse_m``, ``voxel_m``, ``region``,
    ``scene_points``.
    """

    Params = FpfhRansacParams
    requires = frozenset({"depth", "mesh"})
    #: the in-memory cache shared by the instances without a cache_dir
    memory_cache: ClassVar[TrainedModelCache] = TrainedModelCache("fpfh_ransac", max_items=32)

    def __init__(self, params: StageParams | dict[str, Any] | None = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        p: FpfhRansacParams = self.params  # type: ignore[assignment]
        directory = None if p.cache_dir is None else Path(p.cache_dir)
        self.cache = self.memory_cache if directory is None else TrainedModelCache("fpfh_ransac", directory=directory)

    def voxel_of(self, model: ObjectModel) -> float:
        """The voxel side for ``model``, metres."""
        p: FpfhRansacParams = self.params  # type: ignore[assignment]
        return float(p.voxel_m) if p.voxel_m is not None else model.diameter / p.diameter_voxels

    def trained(self, model: ObjectModel) -> ModelFeatures:
        """The model's clouds and features (cached by mesh content and the params they depend on)."""
        p: FpfhRansacParams = self.params  # type: ignore[assignment]
        key = {
            "seed": self.seed, "n_model_points": p.n_model_points, "voxel_m": self.voxel_of(model),
            "feature_radius_voxels": p.feature_radius_voxels, "feature_max_nn": p.feature_max_nn,
        }  # fmt: skip
        return self.cache.get(
            model, key, lambda: self._train(model), to_arrays=ModelFeatures.to_arrays,
            from_arrays=ModelFeatures.from_arrays,
        )  # fmt: skip

    def _train(self, model: ObjectModel) -> ModelFeatures:
        p: FpfhRansacParams = self.params  # type: ignore[assignment]
        voxel = self.voxel_of(model)
        points, normals = model_cloud(model, p.n_model_points, voxel, self.seed, pca_neighbours=p.normal_neighbours)
        features = _fpfh(_cloud(points, normals), p.feature_radius_voxels * voxel, p.feature_max_nn)
        samples, sample_normals = model_samples(model, p.n_model_points, self.seed + 1)
        return ModelFeatures(points, normals, np.asarray(features.data).T.copy(), samples, sample_normals, voxel)

    def estimate(self, *, frame: Frame, detections: list[Detection], models: Models) -> list[PoseHypothesis]:
        out: list[PoseHypothesis] = []
        for index, det in enumerate(detections):
            if det.obj_id is None or det.obj_id not in models:
                continue
            hyp = self._estimate_one(frame, det, models[det.obj_id], index)
            if hyp is not None:
                out.append(hyp)
        return out

    def _estimate_one(self, frame: Frame, det: Detection, model: ObjectModel, index: int) -> PoseHypothesis | None:
        p: FpfhRansacParams = self.params  # type: ignore[assignment]
        trained = self.trained(model)
        voxel = trained.voxel_m
        mask, region = detection_region(frame, det)
        rng = self.rng(frame, index)
        points, normals = scene_cloud(
            frame, mask, voxel, normal_neighbours=p.normal_neighbours, max_points=p.max_scene_points, rng=rng,
            drop_plane_m=p.scene_plane_m if region == "scene" else 0.0,
            where=f"{type(self).__name__}: detection {index} (obj {model.obj_id}) {region}",
        )  # fmt: skip
        if len(points) < MIN_CLOUD_POINTS:
            return None
        runs = self._runs(points, normals, trained, rng)
        if not runs:  # RANSAC found no consistent match: no pose
            return None
        poses = np.stack([pose for pose, _, _ in runs])
        poses[:, :3, :3] = _orthonormal(poses[:, :3, :3])
        settings = ProjectiveIcpSettings(delta_d_m=p.score_inlier_m, n_model_points=len(trained.samples))
        fit = score_poses(frame, model, trained.samples, trained.sample_normals, poses, settings)
        fit = with_iterations(
            fit, np.full(len(runs), p.icp_iterations), np.array([icp is not None for *_, icp in runs])
        )
        best = int(np.argmax(fit.inlier_ratio))
        _, ransac, icp = runs[best]
        diag, _ = diagnostics_from(
            fit, best, settings, ransac_fitness=float(ransac.fitness),
            ransac_correspondences=len(ransac.correspondence_set),
            icp_fitness=None if icp is None else float(icp.fitness),
            icp_rmse_m=None if icp is None else float(icp.inlier_rmse), voxel_m=voxel, region=region,
            scene_points=len(points), run=best, runs=len(runs),
        )  # fmt: skip
        score = float(fit.inlier_ratio[best])
        return PoseHypothesis(model.obj_id, poses[best], score=score, detection=det, diagnostics=diag)

    def _runs(
        self, points: np.ndarray, normals: np.ndarray, trained: ModelFeatures, rng: np.random.Generator
    ) -> list[tuple[np.ndarray, Any, Any]]:
        """(cam_from_obj, RANSAC result, ICP result or None) of each seeded run that found a match."""
        p: FpfhRansacParams = self.params  # type: ignore[assignment]
        o3d = open3d()
        scene = _cloud(points, normals)
        scene_features = _fpfh(scene, p.feature_radius_voxels * trained.voxel_m, p.feature_max_nn)
        model = _cloud(trained.points, trained.normals)
        model_features = o3d.pipelines.registration.Feature()
        model_features.data = np.ascontiguousarray(trained.features.T)
        out = []
        threads = o3d.utility.get_max_threads()
        o3d.utility.set_max_threads(1)  # RANSAC and reductions in one order: the same numbers every run
        try:
            for seed in rng.integers(1 << 31, size=p.ransac_runs):
                o3d.utility.random.seed(int(seed))
                cam_from_obj, ransac = self._global((scene, scene_features), (model, model_features), trained.voxel_m)
                if len(ransac.correspondence_set):
                    refined, icp = self._icp(cam_from_obj, points, trained)
                    out.append((refined, ransac, icp))
        finally:
            o3d.utility.set_max_threads(threads)
        return out

    def _global(self, scene_pair: tuple[Any, Any], model_pair: tuple[Any, Any], voxel: float) -> tuple[np.ndarray, Any]:
        """RANSAC on FPFH matches between the (cloud, features) of the scene and the model: (cam_from_obj, result)."""
        p: FpfhRansacParams = self.params  # type: ignore[assignment]
        reg = open3d().pipelines.registration
        (scene, scene_features), (model, model_features) = scene_pair, model_pair
        distance = p.ransac_distance_voxels * voxel
        checkers = [
            reg.CorrespondenceCheckerBasedOnEdgeLength(p.edge_length_ratio),
            reg.CorrespondenceCheckerBasedOnDistance(distance),
        ]
        if p.normal_angle_deg is not None:
            checkers.append(reg.CorrespondenceCheckerBasedOnNormal(np.radians(p.normal_angle_deg)))
        criteria = reg.RANSACConvergenceCriteria(p.ransac_iterations, p.ransac_confidence)
        estimation = reg.TransformationEstimationPointToPoint(False)
        if p.ransac_source == "scene":
            result = reg.registration_ransac_based_on_feature_matching(
                scene, model, scene_features, model_features, p.mutual_filter, distance, estimation, p.ransac_n,
                checkers, criteria,
            )  # fmt: skip
            return invert(np.array(result.transformation, dtype=np.float64)), result
        result = reg.registration_ransac_based_on_feature_matching(
            model, scene, model_features, scene_features, p.mutual_filter, distance, estimation, p.ransac_n, checkers,
            criteria,
        )  # fmt: skip
        return np.array(result.transformation, dtype=np.float64), result

    def _icp(self, cam_from_obj: np.ndarray, points: np.ndarray, trained: ModelFeatures) -> tuple[np.ndarray, Any]:
        """Point-to-plane ICP of the scene points (source) onto the model samples: (cam_from_obj, result or None)."""
        p: FpfhRansacParams = self.params  # type: ignore[assignment]
        if p.icp_iterations == 0:
            return cam_from_obj, None
        o3d = open3d()
        reg = o3d.pipelines.registration
        source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points)))
        target = _cloud(trained.samples, trained.sample_normals)
        criteria = reg.ICPConvergenceCriteria(max_iteration=p.icp_iterations)
        result = reg.registration_icp(
            source, target, p.icp_distance_voxels * trained.voxel_m, invert(cam_from_obj),
            reg.TransformationEstimationPointToPlane(), criteria,
        )  # fmt: skip
        return invert(np.array(result.transformation, dtype=np.float64)), result


def _orthonormal(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) nearest rotations (removes the float drift of a library's result)."""
    u, _, vt = np.linalg.svd(rot)
    fix = np.ones(rot.shape[:-1])
    fix[..., 2] = np.sign(np.linalg.det(u @ vt))
    return (u * fix[..., None, :]) @ vt
