"""KISS-ICP peer (Vizzo et al. 2023): point-to-point ICP with a robust kernel on a voxel hash map.

A peer of paper 000's projective ICP for the comparison harness, alone or inside
``refiners.multistart_icp``, through kiss-icp's ``VoxelHashMap`` and ``Registration``: the map is
the model's samples, the registered points the voxel-downsampled scene region, the voxel size a
fraction of the model diameter. Fits are scored by the projective e of paper 000 eq. (3); notes in
``docs/methods/000.md``.
"""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np
from pydantic import Field

from posekit.geometry.se3 import invert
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

__all__ = ["KissICP", "KissIcpParams"]


class KissIcpParams(StageParams, RegionSettings):
    """Parameters of the KISS-ICP peer (kiss-icp's defaults where they carry over)."""

    voxel_fraction: float = Field(
        0.1, gt=0, description="map voxel size as a fraction of the model diameter (the capture range follows it)"
    )
    voxel_size_m: float | None = Field(None, gt=0, description="fixed voxel size in metres (overrides the fraction)")
    max_points_per_voxel: int = Field(
        20, ge=1, le=10_000, description="VoxelHashMap max_points_per_voxel (kiss-icp default 20)"
    )
    source_voxel_factor: float = Field(
        0.5, gt=0, description="scene points are voxel-downsampled at this × the voxel size (kiss-icp: 0.5)"
    )
    max_correspondence_factor: float = Field(
        3.0, gt=0, description="max correspondence distance = this × the voxel size (kiss-icp's 3σ threshold)"
    )
    kernel_factor: float = Field(1.0, gt=0, description="robust kernel scale = this × the voxel size (kiss-icp: σ/3)")
    max_iterations: int = Field(
        500, ge=1, le=100_000, description="Registration max_num_iterations (kiss-icp default 500)"
    )
    convergence_criterion: float = Field(1e-4, gt=0, description="Registration convergence_criterion (default 1e-4)")


class KissICP(Refiner):
    """KISS-ICP (robust point-to-point on a voxel hash map of the model) of the detection region.

    Diagnostics: ``fit_error`` / ``inlier_ratio`` = the projective e and inlier ratio (paper 000
    eq. 3) at the result; ``iterations`` is the cap (kiss-icp does not report the count);
    ``converged`` = the inlier guard passed; ``extra``: ``voxel_size_m``, ``region``.
    """

    Params = KissIcpParams
    requires = frozenset({"depth", "mesh"})

    def __init__(self, params: StageParams | dict[str, Any] | None = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._samples = ModelSampleCache(self.seed, self.params.n_model_points)
        self._maps: weakref.WeakKeyDictionary[ObjectModel, tuple[Any, float]] = weakref.WeakKeyDictionary()
        self._registration: Any = None
        self.score_params = ProjectiveIcpSettings()

    def voxel_size(self, model: ObjectModel) -> float:
        """The map voxel size for ``model``, metres."""
        p: KissIcpParams = self.params  # type: ignore[assignment]
        return float(p.voxel_size_m) if p.voxel_size_m is not None else p.voxel_fraction * model.diameter

    def _map(self, model: ObjectModel) -> tuple[Any, float]:
        hit = self._maps.get(model)
        if hit is None:
            from kiss_icp.mapping import VoxelHashMap

            p: KissIcpParams = self.params  # type: ignore[assignment]
            voxel = self.voxel_size(model)
            pts, _ = self._samples.get(model)
            voxel_map = VoxelHashMap(voxel_size=voxel, max_distance=1e6, max_points_per_voxel=p.max_points_per_voxel)
            voxel_map.add_points(np.array(pts))
            hit = (voxel_map, voxel)
            self._maps[model] = hit
        return hit

    def _aligner(self) -> Any:
        if self._registration is None:
            from kiss_icp.registration import Registration

            p: KissIcpParams = self.params  # type: ignore[assignment]
            self._registration = Registration(
                max_num_iterations=p.max_iterations, convergence_criterion=p.convergence_criterion, max_num_threads=1
            )
        return self._registration

    def refine(self, *, frame: Frame, hypotheses: list[PoseHypothesis], models: Models) -> list[PoseHypothesis]:
        from kiss_icp.voxelization import voxel_down_sample

        p: KissIcpParams = self.params  # type: ignore[assignment]
        aligner = self._aligner()
        out: list[PoseHypothesis | None] = [None] * len(hypotheses)
        for group_index, idx in enumerate(group_by_region(hypotheses)):
            first = hypotheses[idx[0]]
            model = models[first.obj_id]
            scene, _, region = scene_region_points(frame, first, model, p, self.rng(frame, group_index))
            voxel_map, voxel = self._map(model)
            source = voxel_down_sample(scene, voxel * p.source_voxel_factor) if len(scene) else scene
            if len(source) < 3:
                for i in idx:
                    out[i] = unchanged_hypothesis(hypotheses[i], f"fewer than 3 scene points in the {region} region")
                continue
            poses = []
            for i in idx:
                obj_from_cam = aligner.align_points_to_map(
                    points=source,
                    voxel_map=voxel_map,
                    initial_guess=invert(hypotheses[i].cam_from_obj),
                    max_correspondance_distance=p.max_correspondence_factor * voxel,
                    kernel=p.kernel_factor * voxel,
                )
                pose = invert(np.asarray(obj_from_cam, dtype=np.float64))
                u, _, vt = np.linalg.svd(pose[:3, :3])
                pose[:3, :3] = u @ np.diag([1.0, 1.0, float(np.sign(np.linalg.det(u @ vt)))]) @ vt
                poses.append(pose)
            pose_arr = np.stack(poses)
            pts, nrm = self._samples.get(model)
            score = score_poses(frame, model, pts, nrm, pose_arr, self.score_params)
            score = with_iterations(score, np.full(len(idx), p.max_iterations), np.ones(len(idx), bool))
            for j, i in enumerate(idx):
                diag, _ = diagnostics_from(score, j, self.score_params, voxel_size_m=voxel, region=region)
                out[i] = hypotheses[i].with_pose(pose_arr[j], diagnostics=diag)
        return [h for h in out if h is not None]
