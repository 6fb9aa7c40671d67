"""Point-to-point ICP of Besl and McKay (1992), the closed-form refiner of paper 001 §IV-B.

Each iteration pairs points by nearest neighbour, drops pairs beyond ``max_correspondence_m`` and
solves the rigid transform in closed form (Kabsch / Umeyama by SVD,
:func:`posekit.registration.kabsch_batch`). ``pairing`` picks the direction:

* ``model_to_scene`` (paper 001 §IV-B, "closest points from the model to the point clouds"):
  every model sample facing the camera finds its nearest scene point of the detection region;
* ``scene_to_model`` (Besl–McKay's data-to-model step): every scene point finds its nearest
  camera-facing model sample, looked up in a grid of each cell's nearest samples built once per
  model (:class:`~posekit.registration.ClosestSampleGrid`; ``lookup_cell_m: 0`` for exact k-d tree
  queries). Samples the camera does not see (occluded, outside the region) then pull nothing, so
  a partial view is not dragged.

Fits are scored by the projective e of paper 000 eq. (3) like every ICP refiner; notes in
``docs/methods/000.md`` and ``docs/methods/001.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from pydantic import Field

from posekit.lazy import lazy_module
from posekit.registration import (
    ClosestSampleGrid,
    ModelSampleCache,
    ProjectiveIcpSettings,
    RegionSettings,
    diagnostics_from,
    group_by_region,
    kabsch_batch,
    nearest_facing,
    scene_region_points,
    score_poses,
    unchanged_hypothesis,
    with_iterations,
)
from posekit.stages import Models, Refiner, StageParams
from posekit.types import Frame, PoseHypothesis

spatial = lazy_module("scipy.spatial")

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
    pairing: Literal["model_to_scene", "scene_to_model"] = Field(
        "model_to_scene", description="closest points from each model sample (§IV-B) or from each scene point"
    )
    lookup_cell_m: float = Field(
        0.002, ge=0.0, le=0.05, description="scene_to_model: cell of the closest-sample lookup grid, m (0 = k-d tree)"
    )


class PointToPointICP(Refiner):
    """Besl–McKay point-to-point ICP with the closed-form SVD step (paper 001 §IV-B).

    Diagnostics: ``fit_error`` / ``inlier_ratio`` = the projective e and inlier ratio of paper 000
    eq. (3) at the result (the yardstick shared with the other ICP refiners); ``iterations``;
    ``converged`` (the MSE change fell below ``tolerance`` and the inlier guard passed);
    ``extra``: ``rmse_m``, ``fitness`` (paired fraction of the camera-facing samples, or of the scene points
    with ``scene_to_model``), ``region``.
    """

    Params = PointToPointParams
    requires = frozenset({"depth", "mesh"})

    def __init__(self, params: StageParams | dict[str, Any] | None = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._samples = ModelSampleCache(self.seed, self.params.n_model_points)
        self.score_params = ProjectiveIcpSettings()
        self._lookups: dict[int, tuple[np.ndarray, Callable[[np.ndarray], np.ndarray]]] = {}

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
        from_model = p.pairing == "model_to_scene"
        tree = spatial.cKDTree(scene) if from_model else None
        lookup = None if from_model else self._lookup(pts)
        b = len(poses)
        poses = poses.copy()
        iters = np.zeros(b, int)
        conv = np.zeros(b, bool)
        prev = np.full(b, np.inf)
        rmse = np.full(b, np.inf)
        fitness = np.zeros(b)
        active = np.arange(b)
        src = np.broadcast_to(pts, (b, *pts.shape))
        dst = np.broadcast_to(scene, (b, *scene.shape))
        for _ in range(p.max_iterations):
            if len(active) == 0:
                break
            rot, trans = poses[active, :3, :3], poses[active, :3, 3]
            a = len(active)
            if from_model:
                _, visible, dist, pair, nn = closest_pairs(tree, pts, nrm, rot, trans, p.max_correspondence_m,
                                                           p.cull_back_faces)  # fmt: skip
                pairs, candidates = (src[:a], scene[nn]), visible.sum(axis=1)
            else:
                dist, pair, nn = closest_model_points(lookup, pts, nrm, scene, rot, trans, p.max_correspondence_m,
                                                      p.cull_back_faces)  # fmt: skip
                pairs, candidates = (pts[nn], dst[:a]), len(scene)
            poses[active, :3, :3], poses[active, :3, 3] = kabsch_batch(*pairs, pair.astype(np.float64))
            count = pair.sum(axis=1)
            mse = np.where(count > 0, np.where(pair, dist**2, 0.0).sum(axis=1) / np.maximum(count, 1), np.inf)
            rmse[active] = np.sqrt(mse)
            fitness[active] = count / np.maximum(candidates, 1)
            iters[active] += 1
            done = (np.abs(prev[active] - mse) < p.tolerance) | (count < 3)
            conv[active[done & (count >= 3)]] = True
            prev[active] = mse
            active = active[~done]
        return poses, iters, conv, rmse, fitness

    def _lookup(self, pts: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """Candidate samples (..., k) of object-frame points (..., 3), -1 = none: the model's lookup grid
        (:class:`~posekit.registration.ClosestSampleGrid`) or its k-d tree, built once per sample array."""
        p: PointToPointParams = self.params  # type: ignore[assignment]
        hit = self._lookups.get(id(pts))
        if hit is None or hit[0] is not pts:
            if p.lookup_cell_m > 0:
                lookup = ClosestSampleGrid(pts, p.lookup_cell_m, p.max_correspondence_m, _CANDIDATES).candidates
            else:
                tree, k = spatial.cKDTree(pts), _CANDIDATES if p.cull_back_faces else 1

                def lookup(local: np.ndarray) -> np.ndarray:
                    _, idx = tree.query(local, k=k, distance_upper_bound=p.max_correspondence_m)
                    idx = idx.reshape(*local.shape[:-1], k)
                    return np.where(idx < len(pts), idx, -1)

            hit = self._lookups[id(pts)] = (pts, lookup)
        return hit[1]


#: candidate samples per scene point (the nearest facing the camera among them is its partner)
_CANDIDATES = 4


def closest_model_points(
    lookup: Callable[[np.ndarray], np.ndarray],
    pts: np.ndarray,
    nrm: np.ndarray,
    scene: np.ndarray,
    rot: np.ndarray,
    trans: np.ndarray,
    max_distance: float,
    cull: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Besl–McKay's closest-point step: each scene (data) point's nearest model sample, for A poses.

    Args:
        lookup: candidate samples (..., k) of object-frame points (..., 3), -1 = none.
        pts: (N, 3) model samples and nrm: (N, 3) their normals, object frame.
        scene: (M, 3) scene points, camera frame, metres.
        rot: (A, 3, 3) and trans: (A, 3) current ``cam_from_obj``.
        max_distance: pairs farther apart are dropped, metres.
        cull: pair only with samples facing the camera, so a thin part's back face is never a partner.

    Returns:
        dist: (A, M) metres (inf = no pair); pair: (A, M) bool; nn: (A, M) sample index (0 where no pair).
    """
    local = np.matmul(scene[None] - trans[:, None], rot)  # (A, M, 3): Rᵀ (s - t), object frame
    facing = None
    if cull:  # n · (p - eye) < 0 with the camera centre eye = -Rᵀ t in the object frame
        eye = np.einsum("aji,aj->ai", rot, -trans)
        facing = np.einsum("ni,ni->n", nrm, pts)[:, None] < nrm @ eye.T  # (N, A)
        facing = np.ascontiguousarray(facing.T)
    dist, nn = nearest_facing(local, lookup(local), pts, facing, max_distance)
    return dist, np.isfinite(dist), nn


def closest_pairs(
    tree: spatial.cKDTree,
    pts: np.ndarray,
    nrm: np.ndarray,
    rot: np.ndarray,
    trans: np.ndarray,
    max_distance: float,
    cull: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The closest-point step from the model (paper 001 §IV-B): each sample's nearest scene point, for A poses.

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
