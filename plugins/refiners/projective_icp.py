"""Multi-scale pyramidal projective point-to-plane ICP (paper 000, §II-B, used in §III-B).

Sampled model points are aligned to the depth image on a three-level pyramid, coarse to fine.
Every sample, moved into the camera by the current pose, is paired with the depth pixel it
projects to (projective data association); pairs within δd = 0.05 m and δθ = 45° (§IV-B) form the
inlier set Ω. Each Gauss-Newton step minimises the point-to-plane energy of eq. (1),
``E(T) = Σ_{u ∈ Ω} ((T p_u − q_u) · m_u)²``, by Cholesky on the 6×6 normal equations, and the fit
is reported as e(T) = √E / |Ω| of eq. (3) with the inlier ratio. The kernel is
:func:`posekit.registration.projective_icp_batch`; design notes in ``docs/methods/000.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from posekit.registration import (
    ModelSampleCache,
    ProjectiveIcpSettings,
    ScenePyramid,
    detection_mask,
    diagnostics_from,
    group_hypotheses,
    projective_icp_batch,
    unchanged_hypothesis,
    window_scene,
)
from posekit.registration.visibility import prepare_occlusion_scene
from posekit.stages import Models, Refiner, StageParams
from posekit.types import Frame, ObjectModel, PoseHypothesis

__all__ = ["ProjectiveICP", "ProjectiveIcpParams"]


class ProjectiveIcpParams(StageParams, ProjectiveIcpSettings):
    """Parameters of the projective ICP (defaults from paper 000 where it gives them)."""


class ProjectiveICP(Refiner):
    """Multi-scale pyramidal projective point-to-plane ICP (paper 000, §II-B and §III-B, eq. 1 and 3).

    Refines every hypothesis from its pose; hypotheses of one object are refined in one batch.
    Diagnostics (of the returned pose, self-occlusion test included): ``fit_error`` = e(T) of
    eq. (3), ``inlier_ratio`` = inliers / visible samples within the grazing limit,
    ``iterations`` (all levels), ``converged`` (the finest level met the step threshold and the
    inlier guard passed); ``extra`` has ``e``, ``inliers``, ``visible_points``, ``guard_passed``.
    A hypothesis whose window is empty (behind the camera or outside the image) is returned
    unchanged with ``converged = False`` and ``extra["reason"]``.
    """

    Params = ProjectiveIcpParams
    requires = frozenset({"depth", "mesh"})

    def __init__(self, params: StageParams | dict[str, Any] | None = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._samples = ModelSampleCache(self.seed, self.params.n_model_points, face_normals=self.params.face_normals)

    def model_samples(self, model: ObjectModel) -> tuple[np.ndarray, np.ndarray]:
        """The cached (n_model_points, 3) samples and normals of ``model``."""
        return self._samples.get(model)

    def warm_up(self, models: Models) -> None:
        """Every model's samples, and its occlusion scene when the ray-cast z-test is on."""
        for model in models.values():
            self.model_samples(model)
            if self.params.zbuffer and not self.params.zbuffer_render:
                prepare_occlusion_scene(model)

    def scene_for(
        self, frame: Frame, model: ObjectModel, poses: np.ndarray, hypothesis: PoseHypothesis | None = None
    ) -> ScenePyramid | None:
        """The scene pyramid on the window covering ``poses`` (B, 4, 4), or None when it is empty.

        ``hypothesis``'s detection mask, when it has one, gives the silhouette of the free-space
        pull (``silhouette_weight``) and, with ``use_detection_mask``, masks the depth.
        """
        det_mask = None if hypothesis is None else detection_mask(hypothesis, True)
        return window_scene(frame, model, poses, self.params, det_mask)

    def refine(self, *, frame: Frame, hypotheses: list[PoseHypothesis], models: Models) -> list[PoseHypothesis]:
        p = self.params
        out: list[PoseHypothesis | None] = [None] * len(hypotheses)
        by_mask = p.use_detection_mask or p.silhouette_weight > 0
        for (obj_id, _), idx in group_hypotheses(hypotheses, by_mask=by_mask).items():
            model = models[obj_id]
            poses = np.stack([hypotheses[i].cam_from_obj for i in idx])
            scene = self.scene_for(frame, model, poses, hypotheses[idx[0]])
            if scene is None:
                for i in idx:
                    out[i] = unchanged_hypothesis(
                        hypotheses[i], "the model's window is outside the image or behind the camera"
                    )
                continue
            pts, nrm = self.model_samples(model)
            res = projective_icp_batch(scene, None, None, pts, nrm, poses, p, model=model)
            for j, i in enumerate(idx):
                diag, _ = diagnostics_from(res, j, p, levels=p.levels)
                out[i] = hypotheses[i].with_pose(res.cam_from_obj[j], diagnostics=diag)
        return [h for h in out if h is not None]
