"""Batched pyramidal projective point-to-plane ICP (paper 000 §II-B, eq. 1 and 3).

The kernel refines B hypotheses at once on a :class:`~posekit.registration.pyramid.ScenePyramid`,
coarse to fine: per Gauss-Newton iteration, projective association, the point-to-plane normal
equations of eq. (1) (plus the free-space pull), a damped Cholesky solve and a capped step. Each
run's last level is scored with e(T) of eq. (3) and the inlier ratio at the returned poses.
Rationale and speed notes: ``docs/methods/000.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from posekit.errors import InputError
from posekit.registration.association import Association, LevelSamples, associate
from posekit.registration.pyramid import ScenePyramid, build_scene_pyramid, hypothesis_window, window_radius
from posekit.registration.scoring import MIN_INLIERS, IcpBatchResult, fit_metrics
from posekit.registration.steps import (
    JacobianBuffers,
    apply_increment,
    cap_step,
    point_to_plane_system,
    point_to_point_terms,
    solve_damped,
)
from posekit.registration.visibility import self_occlusion_visibility
from posekit.types import CameraIntrinsics, Frame, ObjectModel, PoseHypothesis

__all__ = [
    "ProjectiveIcpSettings",
    "ProjectiveRefiner",
    "level_point_count",
    "projective_icp_batch",
    "score_poses",
    "window_scene",
]


class ProjectiveIcpSettings(BaseModel):
    """Settings of the projective ICP kernel (defaults from paper 000 where it gives them); immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    levels: int = Field(3, ge=1, le=6, description="pyramid levels; paper 000 §II-B: 3 (as in [14])")
    iterations: tuple[int, ...] = Field(
        (15, 10, 8), description="Gauss-Newton iterations per level, coarsest first (one per level); not in paper 000"
    )
    delta_d_m: float = Field(
        0.05, gt=0, description="correspondence distance threshold δd, metres; paper 000 §IV-B: 0.05"
    )
    delta_theta_deg: float = Field(
        45.0, gt=0, le=180, description="correspondence normal-angle threshold δθ, degrees; paper 000 §IV-B: 45"
    )
    n_model_points: int = Field(3000, ge=10, le=1_000_000, description="model surface samples at the finest level")
    points_decimation: float = Field(
        4.0, ge=1.0, description="each coarser level uses 1/decimation of the samples of the next finer one"
    )
    min_level_points: int = Field(200, ge=10, le=1_000_000, description="floor on the model samples per level")
    convergence_threshold: float = Field(
        1e-4, gt=0, description="a hypothesis stops at a level when |ω| + |υ| of its step (rad + m) is below this"
    )
    stall_iterations: int = Field(
        0,
        ge=0,
        le=10_000,
        description="a hypothesis also stops at a level after this many iterations without improving e; 0 = off",
    )
    stall_tolerance: float = Field(1e-3, ge=0, description="relative improvement of e that resets the stall count")
    min_inlier_fraction: float = Field(
        0.3, ge=0, le=1, description="inlier guard on eq. (3): a fit with a lower inlier ratio is not converged"
    )
    max_grazing_deg: float | None = Field(
        75.0,
        gt=0,
        le=90,
        description="inlier ratio: count samples whose normal is within this angle of the viewing ray, °; None = 90",
    )
    zbuffer: bool = Field(True, description="self-occlusion test at each level but the coarsest and at the final poses")
    zbuffer_coarsest: bool = Field(
        False, description="also test self-occlusion at the coarsest level (culling applies anyway)"
    )
    zbuffer_tol_m: float = Field(
        0.01, gt=0, description="a sample is self-occluded when the model lies more than this in front of it, metres"
    )
    zbuffer_render: bool = Field(
        False,
        description="test self-occlusion by a depth render at half the level's resolution, not one ray per sample",
    )
    window_margin_m: float = Field(
        0.02, ge=0, description="scene window: the model's projected bounding sphere grown by this margin, metres"
    )
    use_detection_mask: bool = Field(
        False, description="ignore depth outside the hypothesis's detection mask (paper 000 uses boxes only)"
    )
    damping: float = Field(1e-6, ge=0, description="Levenberg damping, relative to the mean diagonal of JᵀJ")
    silhouette_weight: float = Field(
        1.0, ge=0, description="weight of the free-space pull at the coarser levels; 0 = paper 000's bare eq. (1)"
    )
    silhouette_finest: bool = Field(False, description="apply the free-space pull at the finest level too")
    max_step_rad: float | None = Field(
        0.3,
        gt=0,
        description="trust region: cap on the rotation of one step, rad; None = plain Gauss-Newton (paper 000)",
    )
    max_step_m: float | None = Field(
        0.03, gt=0, description="trust region: cap on the translation of one step, metres; None = off (paper 000)"
    )
    face_normals: bool = Field(
        True, description="sample normals from the triangles, not the (edge-averaged) vertex normals"
    )

    @model_validator(mode="after")
    def _iterations_per_level(self) -> ProjectiveIcpSettings:
        if len(self.iterations) != self.levels:
            raise ValueError(f"iterations: expected {self.levels} entries (one per level), got {len(self.iterations)}")
        if any(i < 0 for i in self.iterations):
            raise ValueError(f"iterations: expected non-negative counts, got {list(self.iterations)}")
        return self


@runtime_checkable
class ProjectiveRefiner(Protocol):
    """A refiner built on :func:`projective_icp_batch`: its scene pyramid and model samples, for callers of the kernel.

    ``refiners.multistart_icp`` runs the kernel itself, level by level, on such a base.
    """

    params: ProjectiveIcpSettings

    def model_samples(self, model: ObjectModel) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3) points and (M, 3) normals, object frame."""
        ...

    def scene_for(
        self, frame: Frame, model: ObjectModel, poses: np.ndarray, hypothesis: PoseHypothesis | None = None
    ) -> ScenePyramid | None:
        """The scene pyramid on the window covering ``poses`` (B, 4, 4), or None when it is empty."""
        ...


def level_point_count(params: ProjectiveIcpSettings, level: int, n_total: int) -> int:
    """Model samples used at ``level``: ``n_model_points / decimation**level``, floored, at most ``n_total``."""
    n = round(params.n_model_points / params.points_decimation**level)
    return int(min(n_total, max(n, params.min_level_points)))


@dataclass(frozen=True)
class _Thresholds:
    """δd² (m²), cos δθ and cos of the grazing limit (0 = culling only)."""

    dd2: float
    cos_max: float
    cos_graze: float

    @classmethod
    def of(cls, params: ProjectiveIcpSettings) -> _Thresholds:
        cos_graze = 0.0 if params.max_grazing_deg is None else float(np.cos(np.radians(params.max_grazing_deg)))
        return cls(params.delta_d_m**2, float(np.cos(np.radians(params.delta_theta_deg))), cos_graze)


@dataclass
class _Batch:
    """The state of a batch: (B, 4, 4) poses, (B,) iterations and (B,) converged, updated in place."""

    poses: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray


@dataclass
class _Level:
    """One level's run: its samples, the (B, N) self-occlusion mask, the pull flag, stall counters and buffers."""

    scene: ScenePyramid
    level: int
    samples: LevelSamples
    zvisible: np.ndarray | None
    pull: bool
    best_e: np.ndarray
    stall: np.ndarray
    buffers: JacobianBuffers


def _ztest(
    model: ObjectModel,
    poses: np.ndarray,
    samples: LevelSamples,
    z_intr: CameraIntrinsics,
    params: ProjectiveIcpSettings,
) -> np.ndarray:
    """(A, N) bool self-occlusion visibility of the samples at (A, 4, 4) ``poses``, as ``params`` choose."""
    return self_occlusion_visibility(model, poses, samples, z_intr, params.zbuffer_tol_m, render=params.zbuffer_render)


def _update_stall(run: _Level, active: np.ndarray, residual: np.ndarray, count: np.ndarray, tolerance: float) -> None:
    """Count the iterations without a relative improvement of e by ``tolerance``; ``residual`` (A, N) weighted."""
    e_now = np.sqrt(np.einsum("an,an->a", residual, residual)) / np.maximum(count, 1)
    better = e_now < run.best_e[active] * (1.0 - tolerance)
    run.stall[active] = np.where(better, 0, run.stall[active] + 1)
    run.best_e[active] = np.minimum(run.best_e[active], e_now)


def _gauss_newton_step(
    run: _Level, batch: _Batch, active: np.ndarray, params: ProjectiveIcpSettings, th: _Thresholds
) -> np.ndarray:
    """One iteration for the ``active`` (A,) hypotheses; returns those still active afterwards."""
    poses = batch.poses
    rot, trans = poses[active, :3, :3], poses[active, :3, 3]
    zvis = None if run.zvisible is None else run.zvisible[active]
    assoc = associate(run.level, run.scene, rot, trans, run.samples, zvis, th.dd2, th.cos_max, pull=run.pull)
    count = assoc.inlier.sum(axis=1)
    H, g, residual = point_to_plane_system(assoc, run.buffers)
    if assoc.pull is not None and assoc.pull_diff is not None:
        H_p, g_p = point_to_point_terms(assoc.points, assoc.pull, assoc.pull_diff, params.silhouette_weight)
        H += H_p
        g += g_p
    ok = count >= MIN_INLIERS
    if params.stall_iterations:
        _update_stall(run, active, residual, count, params.stall_tolerance)
    xi = solve_damped(H, g, ok, params.damping)  # (A, 6) = (ω, υ)
    omega, upsilon, rot_n, tr_n = cap_step(xi, params.max_step_rad, params.max_step_m)
    apply_increment(poses, active, rot, trans, omega, upsilon)
    batch.iterations[active[ok]] += 1
    step = rot_n + tr_n
    done = (step < params.convergence_threshold) & ok
    if params.stall_iterations:
        done |= (run.stall[active] >= params.stall_iterations) & ok
    batch.converged[active[done]] = True
    return active[~done & ok]


def _final_visibility(
    model: ObjectModel | None,
    run: _Level,
    batch: _Batch,
    start_iterations: np.ndarray,
    z_intr: CameraIntrinsics,
    params: ProjectiveIcpSettings,
) -> np.ndarray | None:
    """The level's self-occlusion mask, re-tested at the final poses of the hypotheses that moved."""
    zvis = run.zvisible
    if zvis is not None:
        moved = np.flatnonzero(batch.iterations > start_iterations)
        if len(moved):
            assert model is not None
            zvis = zvis.copy()
            zvis[moved] = _ztest(model, batch.poses[moved], run.samples, z_intr, params)
    return zvis


def _run_level(
    scene: ScenePyramid,
    lvl: int,
    model_samples: tuple[np.ndarray, np.ndarray],
    batch: _Batch,
    params: ProjectiveIcpSettings,
    th: _Thresholds,
    model: ObjectModel | None,
    *,
    score: bool,
) -> Association | None:
    """Run level ``lvl`` on every hypothesis; with ``score``, the association at the final poses."""
    n_levels = scene.levels
    pts_m, nrm_m = model_samples
    n_pts = level_point_count(params, lvl, len(pts_m))
    samples = LevelSamples.of(pts_m[:n_pts], nrm_m[:n_pts])
    use_z = params.zbuffer and model is not None and (lvl < n_levels - 1 or params.zbuffer_coarsest)
    z_intr = scene.intrinsics[lvl].scaled(0.5)
    zvis_all = None
    if use_z:
        assert model is not None
        zvis_all = _ztest(model, batch.poses, samples, z_intr, params)
    start_iterations = batch.iterations.copy()
    n_iter = params.iterations[n_levels - 1 - lvl]
    pull = params.silhouette_weight > 0 and (lvl > 0 or params.silhouette_finest)
    size = len(batch.poses)
    best_e, stall = np.full(size, np.inf), np.zeros(size, dtype=np.int64)
    run = _Level(scene, lvl, samples, zvis_all, pull, best_e, stall, JacobianBuffers())
    active = np.arange(size)
    batch.converged[:] = False
    for _ in range(n_iter):
        if len(active) == 0:
            break
        active = _gauss_newton_step(run, batch, active, params, th)
    if not score:
        return None
    zvis = _final_visibility(model, run, batch, start_iterations, z_intr, params)
    poses = batch.poses
    return associate(
        lvl, scene, poses[:, :3, :3], poses[:, :3, 3], samples, zvis, th.dd2, th.cos_max, cos_graze=th.cos_graze
    )


def _scene_of(
    depth_pyramid: Sequence[np.ndarray] | ScenePyramid,
    normals_pyramid: Sequence[np.ndarray] | None,
    intrinsics_pyramid: Sequence[CameraIntrinsics] | None,
    points_pyramid: Sequence[np.ndarray] | None,
    params: ProjectiveIcpSettings,
) -> ScenePyramid:
    """The kernel's scene pyramid, checked against ``params.levels`` and the intrinsics."""
    if isinstance(depth_pyramid, ScenePyramid):
        scene = depth_pyramid
    else:
        if normals_pyramid is None or intrinsics_pyramid is None:
            raise InputError("projective_icp_batch: normals_pyramid and intrinsics_pyramid are required")
        scene = ScenePyramid.from_arrays(depth_pyramid, normals_pyramid, intrinsics_pyramid, points_pyramid)
    n_levels = scene.levels
    if n_levels != params.levels:
        raise InputError(f"projective_icp_batch: the pyramid has {n_levels} levels but params.levels = {params.levels}")
    for lvl in range(n_levels):
        if scene.depths[lvl].shape != (scene.intrinsics[lvl].height, scene.intrinsics[lvl].width):
            raise InputError(
                f"projective_icp_batch: level {lvl}: depth shape {scene.depths[lvl].shape} does not match the "
                f"intrinsics {scene.intrinsics[lvl].width}×{scene.intrinsics[lvl].height}"
            )
    return scene


def _checked_inputs(
    model_points: np.ndarray, model_normals: np.ndarray, cam_from_obj_init: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, 3) float64 model points and normals, and a (B, 4, 4) float64 copy of the poses."""
    pts_m = np.asarray(model_points, dtype=np.float64)
    nrm_m = np.asarray(model_normals, dtype=np.float64)
    if pts_m.ndim != 2 or pts_m.shape[1] != 3 or nrm_m.shape != pts_m.shape or len(pts_m) == 0:
        raise InputError(
            f"projective_icp_batch: expected model_points and model_normals of one (M, 3) shape, got "
            f"{pts_m.shape} and {nrm_m.shape}"
        )
    poses = np.array(cam_from_obj_init, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise InputError(f"cam_from_obj_init: expected shape (B, 4, 4), got {poses.shape}")
    return pts_m, nrm_m, poses


def projective_icp_batch(
    depth_pyramid: Sequence[np.ndarray] | ScenePyramid,
    normals_pyramid: Sequence[np.ndarray] | None,
    intrinsics_pyramid: Sequence[CameraIntrinsics] | None,
    model_points: np.ndarray,
    model_normals: np.ndarray,
    cam_from_obj_init: np.ndarray,
    params: ProjectiveIcpSettings,
    *,
    points_pyramid: Sequence[np.ndarray] | None = None,
    model: ObjectModel | None = None,
    run_levels: Sequence[int] | None = None,
) -> IcpBatchResult:
    """Pyramidal projective point-to-plane ICP of B hypotheses at once (paper 000 §II-B, eq. 1 and 3).

    Args:
        depth_pyramid: per level (H_l, W_l) float32 depth, finest first (as
            :func:`posekit.geometry.camera.depth_pyramid` orders them), or a :class:`ScenePyramid`
            (then the other pyramids are taken from it and may be None).
        normals_pyramid: per level (H_l, W_l, 3) scene normals facing the camera, zeros = unknown.
        intrinsics_pyramid: per level intrinsics.
        model_points: (M, 3) model surface samples, object frame, metres (in random order: level l
            uses the first ``n_model_points / points_decimation**l`` of them).
        model_normals: (M, 3) their unit normals.
        cam_from_obj_init: (B, 4, 4) starting poses.
        params: :class:`ProjectiveIcpSettings`; ``len(params.iterations)`` must equal the levels.
        points_pyramid: per level (H_l, W_l, 3) camera-frame point maps; from the depth when None.
        model: the model, for the self-occlusion test (``params.zbuffer``); None = culling only.
        run_levels: which levels to run, in order (default all, coarse to fine).

    Returns:
        :class:`IcpBatchResult`; error and inlier ratio at the returned poses on the last level run.
    """
    scene = _scene_of(depth_pyramid, normals_pyramid, intrinsics_pyramid, points_pyramid, params)
    n_levels = scene.levels
    pts_m, nrm_m, poses = _checked_inputs(model_points, model_normals, cam_from_obj_init)
    levels = list(range(n_levels - 1, -1, -1)) if run_levels is None else [int(x) for x in run_levels]
    if not levels or any(not 0 <= lvl < n_levels for lvl in levels):
        raise InputError(f"run_levels: expected level indices in [0, {n_levels - 1}], got {levels}")
    batch = _Batch(poses, np.zeros(len(poses), dtype=np.int64), np.zeros(len(poses), dtype=bool))
    th = _Thresholds.of(params)
    if len(poses) == 0:
        empty = np.zeros(0)
        return IcpBatchResult(
            poses, empty, empty, batch.iterations, batch.converged, empty.astype(int), empty.astype(int)
        )
    final: Association | None = None
    for pos, lvl in enumerate(levels):
        final = _run_level(scene, lvl, (pts_m, nrm_m), batch, params, th, model, score=pos == len(levels) - 1)
    assert final is not None
    error, ratio, count, vis = fit_metrics(final)
    return IcpBatchResult(poses, error, ratio, batch.iterations, batch.converged, count, vis)


def window_scene(
    frame: Frame,
    model: ObjectModel,
    poses: np.ndarray,
    params: ProjectiveIcpSettings,
    detection_mask: np.ndarray | None = None,
) -> ScenePyramid | None:
    """The scene pyramid on the window covering ``poses`` (B, 4, 4) of ``model``, or None when it is empty.

    ``detection_mask`` (H, W) bool, a detection's, gives the silhouette of the free-space pull
    (``silhouette_weight``) and, with ``use_detection_mask``, masks the depth.
    """
    p = params
    centre, radius = window_radius(model, p.window_margin_m)
    win = hypothesis_window(frame.intrinsics, poses, centre, radius, align=2 ** (p.levels - 1))
    if win is None:
        return None
    assert frame.depth is not None
    return build_scene_pyramid(
        frame.depth, frame.intrinsics, p.levels, window=win,
        mask=detection_mask if p.use_detection_mask else None,
        silhouette=detection_mask if p.silhouette_weight > 0 else None, silhouette_finest=p.silhouette_finest,
    )  # fmt: skip


def score_poses(
    frame: Frame,
    model: ObjectModel,
    model_points: np.ndarray,
    model_normals: np.ndarray,
    cam_from_obj: np.ndarray,
    params: ProjectiveIcpSettings | None = None,
    *,
    mask: np.ndarray | None = None,
) -> IcpBatchResult:
    """e(T) of eq. (3) and the inlier ratio of poses by the projective association, without moving them.

    The common yardstick of every ICP refiner, so that fits of different methods compare. It runs
    on the full-resolution window only.

    Args:
        frame: the frame (with depth).
        model: the model.
        model_points: (M, 3); model_normals: (M, 3), object frame.
        cam_from_obj: (B, 4, 4) poses.
        params: δd, δθ and the self-occlusion test (defaults of :class:`ProjectiveIcpSettings`).
        mask: optional (H, W) bool scene mask.
    """
    p = params or ProjectiveIcpSettings()
    one = p.model_copy(update={"levels": 1, "iterations": (0,), "points_decimation": 1.0, "zbuffer_coarsest": True})
    poses = np.asarray(cam_from_obj, dtype=np.float64).reshape(-1, 4, 4)
    centre, radius = window_radius(model, p.window_margin_m)
    win = hypothesis_window(frame.intrinsics, poses, centre, radius)
    if win is None:
        b = len(poses)
        return IcpBatchResult(
            poses.copy(), np.full(b, np.inf), np.zeros(b), np.zeros(b, int), np.zeros(b, bool), np.zeros(b, int),
            np.zeros(b, int),
        )  # fmt: skip
    assert frame.depth is not None
    scene = build_scene_pyramid(frame.depth, frame.intrinsics, 1, window=win, mask=mask)
    n = min(len(model_points), p.n_model_points)
    return projective_icp_batch(
        scene, None, None, model_points[:n], model_normals[:n], poses, one, model=model if p.zbuffer else None
    )
