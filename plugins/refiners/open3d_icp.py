"""Open3D ICP peer: ``registration_icp`` point-to-plane, or colored ICP (Park et al. 2017).

A peer of paper 000's projective ICP for the comparison harness, alone or inside
``refiners.multistart_icp``. The scene points of the detection region are registered to the
model's surface samples (object frame, exact normals), so Open3D estimates ``obj_from_cam``.
Fits are scored by the projective e of paper 000 eq. (3); notes in ``docs/methods/000.md``.
"""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np
from pydantic import Field

from posekit.geometry.se3 import invert
from posekit.lazy import open3d
from posekit.registration import (
    ModelSampleCache,
    ProjectiveIcpSettings,
    RegionSettings,
    diagnostics_from,
    group_by_region,
    scene_region_points,
    score_poses,
    unchanged_hypothesis,
    with_iterations,
)
from posekit.stages import Models, Refiner, StageParams
from posekit.types import Frame, ObjectModel, PoseHypothesis

__all__ = ["Open3dICP", "Open3dIcpParams"]


class Open3dIcpParams(StageParams, RegionSettings):
    """Parameters of the Open3D peer (Open3D's own defaults where it has them)."""

    max_correspondence_m: float = Field(0.03, gt=0, description="max_correspondence_distance, metres")
    max_iterations: int = Field(
        30, ge=1, le=100_000, description="ICPConvergenceCriteria.max_iteration (Open3D default 30)"
    )
    relative_fitness: float = Field(1e-6, gt=0, description="ICPConvergenceCriteria.relative_fitness (default 1e-6)")
    relative_rmse: float = Field(1e-6, gt=0, description="ICPConvergenceCriteria.relative_rmse (default 1e-6)")
    use_color: bool = Field(
        False, description="colored ICP when the frame has RGB and the model colours (texture or vertex)"
    )
    lambda_geometric: float = Field(
        0.968, gt=0, le=1, description="colored ICP weight of the geometric term (Open3D default 0.968)"
    )


class Open3dICP(Refiner):
    """Open3D point-to-plane ICP (or colored ICP) of the detection region to sampled model points.

    Diagnostics: ``fit_error`` / ``inlier_ratio`` = the projective e and inlier ratio (paper 000
    eq. 3) at the result; ``iterations`` is Open3D's cap (it does not report the count);
    ``converged`` = the inlier guard passed; ``extra``: ``fitness``, ``inlier_rmse_m``, ``color``
    (whether colored ICP ran), ``region``.
    """

    Params = Open3dIcpParams
    requires = frozenset({"depth", "mesh"})

    def __init__(self, params: StageParams | dict[str, Any] | None = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._samples = ModelSampleCache(self.seed, self.params.n_model_points)
        self._targets: weakref.WeakKeyDictionary[ObjectModel, dict[bool, Any]] = weakref.WeakKeyDictionary()
        self.score_params = ProjectiveIcpSettings()

    def _target(self, model: ObjectModel, color: bool) -> Any:
        """The model's sample cloud (object frame) with normals, and colours when ``color``."""
        cache = self._targets.setdefault(model, {})
        if color not in cache:
            o3d = open3d()
            pts, nrm = self._samples.get(model)
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(pts)))
            cloud.normals = o3d.utility.Vector3dVector(np.array(nrm))
            if color:
                cloud.colors = o3d.utility.Vector3dVector(_sample_colors(model, np.array(pts)))
            cache[color] = cloud
        return cache[color]

    def _register(self, reg: Any, source: Any, target: Any, hyp: PoseHypothesis, color: bool, criteria: Any) -> Any:
        p: Open3dIcpParams = self.params  # type: ignore[assignment]
        init = invert(hyp.cam_from_obj)  # obj_from_cam: the scene is the source
        if color:
            est = reg.TransformationEstimationForColoredICP(lambda_geometric=p.lambda_geometric)
            return reg.registration_colored_icp(source, target, p.max_correspondence_m, init, est, criteria)
        est = reg.TransformationEstimationPointToPlane()
        return reg.registration_icp(source, target, p.max_correspondence_m, init, est, criteria)

    def refine(self, *, frame: Frame, hypotheses: list[PoseHypothesis], models: Models) -> list[PoseHypothesis]:
        o3d = open3d()
        reg = o3d.pipelines.registration
        p: Open3dIcpParams = self.params  # type: ignore[assignment]
        criteria = reg.ICPConvergenceCriteria(
            relative_fitness=p.relative_fitness, relative_rmse=p.relative_rmse, max_iteration=p.max_iterations
        )
        out: list[PoseHypothesis | None] = [None] * len(hypotheses)
        for group_index, idx in enumerate(group_by_region(hypotheses)):
            first = hypotheses[idx[0]]
            model = models[first.obj_id]
            scene, pixels, region = scene_region_points(frame, first, model, p, self.rng(frame, group_index))
            if len(scene) < 3:
                for i in idx:
                    out[i] = unchanged_hypothesis(hypotheses[i], f"fewer than 3 scene points in the {region} region")
                continue
            has_color = model.vertex_colors is not None or model.texture is not None
            color = bool(p.use_color and frame.rgb is not None and has_color)
            source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(scene))
            if color:
                assert frame.rgb is not None
                source.colors = o3d.utility.Vector3dVector(frame.rgb[pixels[:, 1], pixels[:, 0]] / 255.0)
            target = self._target(model, color)
            poses, fitness, rmse = [], [], []
            threads = o3d.utility.get_max_threads()
            o3d.utility.set_max_threads(1)  # OpenMP reductions in another order give other last digits
            try:
                results = [self._register(reg, source, target, hypotheses[i], color, criteria) for i in idx]
            finally:
                o3d.utility.set_max_threads(threads)
            for result in results:
                pose = invert(np.asarray(result.transformation))
                pose[:3, :3] = _orthonormal(pose[:3, :3])
                poses.append(pose)
                fitness.append(float(result.fitness))
                rmse.append(float(result.inlier_rmse))
            pose_arr = np.stack(poses)
            pts, nrm = self._samples.get(model)
            score = score_poses(frame, model, pts, nrm, pose_arr, self.score_params)
            score = with_iterations(score, np.full(len(idx), p.max_iterations), np.ones(len(idx), bool))
            for j, i in enumerate(idx):
                diag, _ = diagnostics_from(
                    score, j, self.score_params, fitness=fitness[j], inlier_rmse_m=rmse[j], color=color, region=region
                )
                out[i] = hypotheses[i].with_pose(pose_arr[j], diagnostics=diag)
        return [h for h in out if h is not None]


def _sample_colors(model: ObjectModel, points: np.ndarray, n_dense: int = 50_000) -> np.ndarray:
    """(N, 3) colours in [0, 1] of surface points: the texture, or vertex colours interpolated on the surface.

    A dense area-uniform sampling with barycentrically interpolated colours (fixed seed) is
    looked up at the nearest dense sample of each point.
    """
    from scipy.spatial import cKDTree

    from posekit.datasets.albedo import surface_rgb

    tris = model.vertices[model.faces]  # (F, 3, 3)
    areas = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    gen = np.random.default_rng(0)
    face = gen.choice(len(tris), size=n_dense, p=areas / areas.sum())
    u, v = gen.random(n_dense), gen.random(n_dense)
    flip = u + v > 1.0
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    bary = np.stack([1.0 - u - v, u, v], axis=1)
    dense = np.einsum("nk,nkd->nd", bary, tris[face])
    if model.texture is not None:
        colors = surface_rgb(model, face, bary).astype(np.float64)
    else:
        assert model.vertex_colors is not None
        colors = np.einsum("nk,nkc->nc", bary, model.vertex_colors[model.faces[face]].astype(np.float64)) / 255.0
    _, nearest = cKDTree(dense).query(points)
    return np.clip(colors[nearest], 0.0, 1.0)


def _orthonormal(rot: np.ndarray) -> np.ndarray:
    """Nearest rotation (removes the float drift of a library's result)."""
    u, _, vt = np.linalg.svd(rot)
    fix = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(u @ vt)))])
    return u @ fix @ vt
