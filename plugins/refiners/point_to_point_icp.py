"""Point-to-point ICP of Besl and McKay (1992), the classic baseline (paper 001 §III-B reuses it).

Each iteration pairs every model sample facing the camera with its nearest scene point of the
detection region (``cKDTree``), drops pairs beyond ``max_correspondence_m`` and solves the rigid
transform in closed form (Kabsch / Umeyama by SVD, :func:`posekit.registration.kabsch_batch`).
Fits are scored by the projective e of paper 000 eq. (3) like every ICP refiner; notes in
``docs/methods/000.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field
from scipy.spatial import cKDTree

from posekit.registration import (
    ModelSampleCache,
    ProjectiveIcpSettings,
    RegionSettings,
    diagnostics_from,
    group_by_region,
    kabsch_batch,
    scene_region_points,
    score_poses,
    unchanged_hypothesis,
    with_iterations,
)
from posekit.stages import Models, Refiner, StageParams
from posekit.types import Frame, PoseHypothesis

__all__ = ["PointToPointICP", "PointToPointParams"]


class PointToPointParams(StageParams, RegionSettings):
    """Besl–McKay ICP parameters."""

    max_iterations: int = Field(
        50, ge=1, le=100_000, description="iteration cap (Besl–McKay stop on the MSE change: tolerance)"
    )
    tolerance: float = Field(1e-10, gt=0, description="stop when the mean squared pair distance changes by less, m²")
    max_correspondence_m: float = Field(
        0.03, gt=0, description="pairs farther apart are dropped, metres (Besl–McKay use all pairs)"
    )
    cull_back_faces: bool = Field(True, description="pair only the model samples facing the camera")


class PointToPointICP(Refiner):
    """Besl–McKay point-to-point ICP with the closed-form SVD step (baseline; reused by paper 001 §III-B).

    Diagnostics: ``fit_error`` / ``inlier_ratio`` = the projective e and inlier ratio of paper 000
    eq. (3) at the result (the yardstick shared with the other ICP refiners); ``iterations``;
    ``converged`` (the MSE change fell below ``tolerance`` and the inlier guard passed);
    ``extra``: ``rmse_m`` and ``fitness`` (paired fraction of the visible samples), ``region``.
    """

    Params = PointToPointParams
    requires = frozenset({"depth", "mesh"})

    def __init__(self, params: StageParams | dict[str, Any] | None = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._samples = ModelSampleCache(self.seed, self.params.n_model_points)
        self.score_params = ProjectiveIcpSettings()

    def refine(self, *, frame: Frame, hypotheses: list[PoseHypothesis], models: Models) -> list[PoseHypothesis]:
        p: PointToPointParams = self.params  # type: ignore[assignment]
        out: list[PoseHypothesis | None] = [None] * len(hypotheses)
        for group_index, idx in enumerate(group_by_region(hypotheses)):
            first = hypotheses[idx[0]]
            model = models[first.obj_id]
            scene, _, region = scene_region_points(frame, first, model, p, self.rng(frame, group_index))
            if len(scene) < 3:
                for i in idx:
                    out[i] = unchanged_hypothesis(hypotheses[i], f"fewer than 3 scene points in the {region} region")
                continue
            poses = np.stack([hypotheses[i].cam_from_obj for i in idx])
            pts, nrm = self._samples.get(model)
            poses, iters, conv, rmse, fitness = self._icp(scene, pts, nrm, poses)
            score = score_poses(frame, model, pts, nrm, poses, self.score_params)
            score = with_iterations(score, iters, conv)
            for j, i in enumerate(idx):
                diag, _ = diagnostics_from(
                    score, j, self.score_params, rmse_m=float(rmse[j]), fitness=float(fitness[j]), region=region
                )
                out[i] = hypotheses[i].with_pose(poses[j], diagnostics=diag)
        return [h for h in out if h is not None]

    def _icp(
        self, scene: np.ndarray, pts: np.ndarray, nrm: np.ndarray, poses: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        p: PointToPointParams = self.params  # type: ignore[assignment]
        tree = cKDTree(scene)
        b = len(poses)
        poses = poses.copy()
        iters = np.zeros(b, int)
        conv = np.zeros(b, bool)
        prev = np.full(b, np.inf)
        rmse = np.full(b, np.inf)
        fitness = np.zeros(b)
        active = np.arange(b)
        for _ in range(p.max_iterations):
            if len(active) == 0:
                break
            rot, trans = poses[active, :3, :3], poses[active, :3, 3]
            P, visible, dist, pair, nn = closest_pairs(
                tree, pts, nrm, rot, trans, p.max_correspondence_m, p.cull_back_faces
            )
            target = scene[np.where(pair, nn, 0)]
            dR, dt = kabsch_batch(P, target, pair.astype(np.float64))
            poses[active, :3, :3] = np.matmul(dR, rot)
            poses[active, :3, 3] = np.einsum("bij,bj->bi", dR, trans) + dt
            count = pair.sum(axis=1)
            mse = np.where(count > 0, np.where(pair, dist**2, 0.0).sum(axis=1) / np.maximum(count, 1), np.inf)
            rmse[active] = np.sqrt(mse)
            fitness[active] = count / np.maximum(visible.sum(axis=1), 1)
            iters[active] += 1
            done = (np.abs(prev[active] - mse) < p.tolerance) | (count < 3)
            conv[active[done & (count >= 3)]] = True
            prev[active] = mse
            active = active[~done]
        return poses, iters, conv, rmse, fitness


def closest_pairs(
    tree: cKDTree,
    pts: np.ndarray,
    nrm: np.ndarray,
    rot: np.ndarray,
    trans: np.ndarray,
    max_distance: float,
    cull: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Besl–McKay's closest-point step for A poses of N model samples.

    Args:
        tree: the scene points' tree.
        pts: (N, 3) and nrm: (N, 3) model samples, object frame.
        rot: (A, 3, 3) and trans: (A, 3) current ``cam_from_obj``.
        max_distance: pairs farther apart are dropped, metres.
        cull: pair only the samples facing the camera.

    Returns:
        P: (A, N, 3) camera-frame samples; visible: (A, N) bool; dist: (A, N) metres (inf = no
        pair); pair: (A, N) bool; nn: (A, N) int index of the scene point (0 where no pair).
    """
    n = len(pts)
    rot_t = np.swapaxes(rot, 1, 2)
    P = np.matmul(pts[None], rot_t) + trans[:, None]
    visible = np.ones((len(rot), n), bool)
    if cull:
        visible = np.einsum("bni,bni->bn", np.matmul(nrm[None], rot_t), P) < 0
    dist = np.full((len(rot), n), np.inf)
    nn = np.zeros((len(rot), n), dtype=np.int64)
    dist[visible], nn[visible] = tree.query(P[visible], k=1, distance_upper_bound=max_distance)
    pair = visible & np.isfinite(dist)
    nn[~pair] = 0
    return P, visible, dist, pair, nn
