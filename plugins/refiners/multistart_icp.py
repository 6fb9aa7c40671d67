"""Fibonacci / randomised multi-start around any ICP refiner (paper 000, §III-B, eq. 3–5).

The ICP runs once from the detector's pose; when e of eq. (3) exceeds Δe it runs again from N
orientations at the same position (random, or the spherical Fibonacci set of eq. 4–5 with a roll
about each direction) and keeps the lowest e among the starts that pass the inlier guard. With the
projective base the starts are pruned coarse to fine; other bases are scored by the same projective
e. Design notes (start counts, guards, pruning): ``docs/methods/000.md``.
"""

from __future__ import annotations

import functools
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from posekit.errors import ConfigError, InputError
from posekit.geometry.planes import point_directions
from posekit.geometry.se3 import random_rotations
from posekit.geometry.sphere import fibonacci_sphere, rotations_from_directions
from posekit.geometry.surface import surface_principal_axes
from posekit.registration import (
    IcpBatchResult,
    ModelSampleCache,
    ProjectiveIcpSettings,
    ProjectiveRefiner,
    ScenePyramid,
    detection_mask,
    explained_fraction,
    level_mask,
    projective_icp_batch,
    score_poses,
    unchanged_hypothesis,
    window_scene,
)
from posekit.stages import Models, Refiner, StageParams
from posekit.types import Frame, ObjectModel, PoseDiagnostics, PoseHypothesis

__all__ = [
    "MultiStartICP",
    "MultiStartParams",
    "centroid_start_poses",
    "fibonacci_rotations",
    "select_start",
    "start_poses",
]


#: 180° turns about the object's x, y and z axes (``starts: flips``), applied on the right of the seed.
_FLIPS = np.stack([np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])])


class MultiStartParams(StageParams):
    """Parameters of the multi-start (paper 000 §III-B and §IV-B)."""

    base: str = Field(
        "refiners.projective_icp",
        description="registry name of the refiner run from every start; paper 000: refiners.projective_icp",
    )
    base_params: dict[str, Any] = Field(default_factory=dict, description="params of the base refiner")
    starts: Literal["fibonacci", "random", "flips"] = Field(
        "fibonacci",
        description="starts: Fibonacci lattice of eq. (4)–(5), random, or flips (the seed turned 180° about each "
        "model axis)",
    )
    n: int = Field(24, ge=1, le=1000, description="number of directions N; paper 000 §IV-B: 24")
    roll_samples: int = Field(
        4,
        ge=1,
        le=36,
        description="rolls about each direction for objects without a continuous symmetry axis (n × rolls starts)",
    )
    axis: Literal["x", "y", "z"] = Field(
        "z", description="object axis pointed along each direction when the model has no continuous symmetry axis"
    )
    delta_e: float = Field(
        1e-6, ge=0, description="the starts run when the single-start e of eq. (3) exceeds Δe; paper 000 §IV-B: 1e-6"
    )
    keep: int = Field(4, ge=1, le=1000, description="starts refined at the finest level (projective base)")
    keep_coarse: int = Field(
        16,
        ge=1,
        le=1000,
        description="starts kept after the coarsest level for the middle one (projective base, 3+ levels)",
    )
    coarse_prune_after: int = Field(
        5,
        ge=0,
        le=1000,
        description="after this many coarsest-level iterations only coarse_prune_keep starts go on; 0 = off",
    )
    coarse_prune_keep: int = Field(
        32, ge=1, le=1000, description="starts that finish the coarsest level (coarse_prune_after)"
    )
    min_inlier_fraction: float | None = Field(
        None,
        ge=0,
        le=1,
        description="inlier guard on the choice; None = the projective ICP's min_inlier_fraction (0.3)",
    )
    relative_inlier_fraction: float = Field(
        0.9,
        ge=0,
        le=1,
        description="a candidate also needs an inlier ratio ≥ this × the best one's; 0 = paper 000's plain lowest e",
    )
    relative_explained: float = Field(
        0.0,
        ge=0,
        le=1,
        description="a candidate also explains ≥ this × the best one's share of the object pixels (two-sided); 0 = off",
    )
    explained_delta_m: float = Field(
        0.01, gt=0, description="a model sample explains a scene pixel within this depth difference, m"
    )
    explained_level: int = Field(1, ge=0, le=5, description="pyramid level the explained share is counted on")
    start_position: Literal["hypothesis", "mask_centroid"] = Field(
        "hypothesis",
        description="where the starts put the model centre: the hypothesis's (paper 000), or behind the detection "
        "mask's 3-D centroid",
    )
    centroid_push: float = Field(
        0.5, ge=0, le=2, description="mask_centroid: the centre lies this × the half depth extent behind the centroid"
    )
    include_initial: bool = Field(True, description="the single-start result competes with the starts")
    lattice: Literal["fixed", "mask_axis", "mask_long_axis"] = Field(
        "fixed",
        description="start set as generated (paper 000), turned to lay a long model's axis along the mask's "
        "(mask_axis), or pointing it",
    )
    speculative: bool = Field(
        True, description="run the single start in the same batch as the starts (projective base; the same results)"
    )

    @field_validator("base")
    @classmethod
    def _base_is_refiner(cls, value: str) -> str:
        if not value.startswith("refiners.") or value == "refiners.multistart_icp":
            raise ValueError(f"expected a refiner name 'refiners.NAME' other than multistart_icp, got {value!r}")
        return value


def fibonacci_rotations(
    n: int,
    roll_samples: int = 1,
    *,
    axis: Any = "z",
    rng: int | np.random.Generator | None = 0,
) -> np.ndarray:
    """Start orientations of paper 000 eq. (4)–(5): the object axis along each of n Fibonacci directions.

    Args:
        n: directions N.
        roll_samples: rolls about each direction (evenly spaced, with one random offset per
            direction from ``rng``: the paper's uniform rotation around w).
        axis: object axis ("x", "y", "z" or a (3,) vector) that is pointed along the directions.
        rng: seed or Generator for the roll offsets; None for rolls starting at 0.

    Returns:
        (n * roll_samples, 3, 3) ``cam_from_obj`` rotations, direction-major.
    """
    return rotations_from_directions(fibonacci_sphere(n), roll_samples, axis=axis, rng=rng)


def start_poses(cam_from_obj: np.ndarray, rotations: np.ndarray, center_obj: np.ndarray) -> np.ndarray:
    """Poses with the given rotations that keep the model centre where ``cam_from_obj`` puts it.

    Args:
        cam_from_obj: (4, 4) the hypothesis.
        rotations: (S, 3, 3) start rotations.
        center_obj: (3,) the rotation centre in the object frame (the bounding-box centre).

    Returns:
        (S, 4, 4) with ``R_s c + t_s = R c + t``.
    """
    centre_cam = cam_from_obj[:3, :3] @ center_obj + cam_from_obj[:3, 3]
    out = np.zeros((len(rotations), 4, 4))
    out[:, :3, :3] = rotations
    out[:, :3, 3] = centre_cam - rotations @ center_obj
    out[:, 3, 3] = 1.0
    return out


def centroid_start_poses(
    rotations: np.ndarray, model: ObjectModel, frame: Frame, mask: np.ndarray, push: float = 0.5
) -> np.ndarray | None:
    """(S, 4, 4) poses with the given rotations whose model centre lies behind the mask's 3-D centroid.

    The visible surface's mean point lies in front of the centre: each start's centre is pushed
    from the centroid along its ray by ``push`` × its rotation's half depth extent. None when the
    mask has no depth.
    """
    assert frame.depth is not None
    rows, cols = np.nonzero(mask & (frame.depth > 0))
    if len(rows) == 0:
        return None
    k = frame.intrinsics
    z = frame.depth[rows, cols].astype(np.float64)
    centroid = np.array([float(((cols - k.cx) / k.fx * z).mean()), float(((rows - k.cy) / k.fy * z).mean()),
                         float(z.mean())])  # fmt: skip
    ray = centroid / np.linalg.norm(centroid)
    half_depth = 0.5 * np.abs(rotations[:, 2, :]) @ model.bbox_size  # (S,) half extents along the optical axis
    centres = centroid + push * half_depth[:, None] * ray
    out = np.zeros((len(rotations), 4, 4))
    out[:, :3, :3] = rotations
    out[:, :3, 3] = centres - rotations @ model.center
    out[:, 3, 3] = 1.0
    return out


#: A model is elongated (a tool, a bottle) when its largest principal variance is this × the next one.
_ELONGATED = 2.0


def elongated_axis(model: ObjectModel) -> np.ndarray | None:
    """(3,) the model's long principal axis (object frame) when it is elongated, else None."""
    axes, variances = surface_principal_axes(model.vertices, model.faces)
    return axes[0] if variances[0] >= _ELONGATED * variances[1] else None


def mask_axis_lattice(rotations: np.ndarray, model: ObjectModel, frame: Frame, mask: np.ndarray | None) -> np.ndarray:
    """``rotations`` (S, 3, 3) turned as a set so that the first lays the model's long axis along the
    3-D principal axis of the mask's points: the lattice's spread is the paper's, its orientation
    follows the data. Unchanged for a model that is not elongated, or without a mask with depth."""
    long_axis = elongated_axis(model)
    if mask is None or frame.depth is None or long_axis is None:
        return rotations
    rows, cols = np.nonzero(mask & (frame.depth > 0))
    if len(rows) < 50:
        return rotations
    k = frame.intrinsics
    z = frame.depth[rows, cols].astype(np.float64)
    pts = np.stack([(cols - k.cx) / k.fx * z, (rows - k.cy) / k.fy * z, z], axis=1)
    seen = point_directions(pts)[0]  # (3,) camera frame, sign arbitrary
    first = rotations[0] @ long_axis
    target = seen if float(seen @ first) >= 0 else -seen
    turn = rotations_from_directions(target[None], 1, axis=first)[0]  # the smallest turn: long axis -> target
    return turn @ rotations


def _passing(error: np.ndarray, inlier_ratio: np.ndarray, min_inlier_fraction: float, relative: float) -> np.ndarray:
    finite = np.isfinite(error)
    best_ratio = float(np.max(inlier_ratio[finite])) if np.any(finite) else 0.0
    return finite & (inlier_ratio >= max(min_inlier_fraction, relative * best_ratio))


def select_start(
    error: np.ndarray,
    inlier_ratio: np.ndarray,
    min_inlier_fraction: float,
    relative: float = 0.0,
    explained: np.ndarray | None = None,
    relative_explained: float = 0.0,
) -> tuple[int, bool]:
    """Index of the chosen candidate and whether it passed the guard.

    The lowest finite e among the candidates whose inlier ratio reaches both
    ``min_inlier_fraction`` and ``relative`` × the best candidate's ratio and, with ``explained``,
    whose explained share reaches ``relative_explained`` × the best such candidate's; when none
    qualifies, the highest inlier ratio (ties: lowest e, then lowest index).

    Args:
        error: (C,) e of eq. (3), inf when undefined.
        inlier_ratio: (C,) inliers / visible samples.
        min_inlier_fraction: absolute guard.
        relative: relative guard in [0, 1].
        explained: (C,) share of the object's scene pixels each candidate explains, or None.
        relative_explained: relative guard on it in [0, 1].
    """
    err = np.where(np.isfinite(error), error, np.inf)
    passed = _passing(err, inlier_ratio, min_inlier_fraction, relative)
    if explained is not None and relative_explained > 0 and np.any(passed):
        passed &= explained >= relative_explained * float(np.max(explained[passed]))
    idx = np.arange(len(err))
    if np.any(passed):
        order = np.lexsort((idx, err, ~passed))
        return int(order[0]), True
    order = np.lexsort((idx, err, -inlier_ratio))
    return int(order[0]), False


class MultiStartICP(Refiner):
    """Multi-start ICP of paper 000 §III-B: single start, then N Fibonacci (or random) starts if e > Δe.

    Diagnostics of each output: ``fit_error`` = e of the chosen pose, ``inlier_ratio``,
    ``iterations`` (of the chosen start), ``converged`` (the guard passed and the chosen ICP
    converged); ``extra``: ``e``, ``e_single`` (the single-start e), ``start_index`` (-1 = the
    input pose, else the index into the starts), ``n_starts`` (0 when the single start was good
    enough), ``starts`` (kind), ``base``, ``guard_passed``, ``kept`` (starts refined at the fine
    levels, projective base).
    """

    Params = MultiStartParams
    requires = frozenset({"depth", "mesh"})

    def __init__(self, params: StageParams | dict[str, Any] | None = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        from posekit.registry import get_registry

        p: MultiStartParams = self.params  # type: ignore[assignment]
        try:
            base_cls = get_registry().get(p.base).load()
        except ConfigError as err:
            raise ConfigError(err.message, node=type(self).__name__, field="params.base") from err
        if not issubclass(base_cls, Refiner):
            raise ConfigError(f"{p.base} is not a refiner", node=type(self).__name__, field="params.base")
        try:
            self.base = base_cls(dict(p.base_params), seed=seed)
        except ConfigError as err:
            raise ConfigError(err.message, node=type(self).__name__, field=f"params.base_params.{err.field}") from err
        self._projective = isinstance(self.base, ProjectiveRefiner) and isinstance(
            self.base.params, ProjectiveIcpSettings
        )
        if self._projective:
            self.icp_params: ProjectiveIcpSettings = self.base.params  # type: ignore[assignment]
        else:
            self.icp_params = ProjectiveIcpSettings()
        self.guard = self.icp_params.min_inlier_fraction if p.min_inlier_fraction is None else p.min_inlier_fraction
        self._samples = ModelSampleCache(self.seed, self.icp_params.n_model_points)

    def warm_up(self, models: Models) -> None:
        """The base refiner's warm-up, and every model's samples."""
        self.base.warm_up(models)
        for model in models.values():
            self._samples.get(model)

    # -- starts -------------------------------------------------------------------------------

    def start_rotations(
        self, model: ObjectModel, frame: Frame, index: int, seed_rotation: np.ndarray | None = None
    ) -> np.ndarray:
        """(S, 3, 3) start rotations for hypothesis ``index`` of ``frame``, whose rotation is ``seed_rotation`` (3, 3).

        Fibonacci starts depend only on the seed (the roll offsets); random starts on the seed,
        the frame id and the hypothesis index (``self.rng(frame, index)``); flips on the hypothesis:
        its rotation turned 180° about the model's x, y and z axes (the look-alike poses of a flat or
        elongated part that a learned rotation confuses, posekit's addition for paper 001's RotationCNN).
        """
        p: MultiStartParams = self.params  # type: ignore[assignment]
        if p.starts == "flips":
            if seed_rotation is None:
                raise InputError("starts: flips turns the hypothesis' rotation: give seed_rotation")
            return np.asarray(seed_rotation) @ _FLIPS
        symmetric_axis = model.symmetries_continuous[0]["axis"] if model.symmetries_continuous else None
        if p.starts == "random":
            count = p.n if symmetric_axis is not None else p.n * p.roll_samples
            return random_rotations(count, self.rng(frame, index))
        if symmetric_axis is not None:  # the roll about the symmetry axis changes nothing
            return fibonacci_rotations(p.n, 1, axis=symmetric_axis, rng=None)
        return fibonacci_rotations(p.n, p.roll_samples, axis=p.axis, rng=np.random.default_rng(self.seed))

    def _starts(self, frame: Frame, hyp: PoseHypothesis, model: ObjectModel, index: int) -> np.ndarray:
        """(S, 4, 4) start poses of hypothesis ``index``."""
        p: MultiStartParams = self.params  # type: ignore[assignment]
        rotations = self.start_rotations(model, frame, index, hyp.cam_from_obj[:3, :3])
        if p.lattice != "fixed" and p.starts != "flips":
            long_axis = elongated_axis(model)
            pointing = p.lattice == "mask_long_axis" and p.starts == "fibonacci" and not model.symmetries_continuous
            if long_axis is not None and pointing:  # each direction's rolls turn about the long axis
                rng = np.random.default_rng(self.seed)
                rotations = fibonacci_rotations(p.n, p.roll_samples, axis=long_axis, rng=rng)
            rotations = mask_axis_lattice(rotations, model, frame, detection_mask(hyp, True))
        return self.place_starts(frame, hyp, model, rotations)

    def scene_for(
        self, frame: Frame, model: ObjectModel, hyp: PoseHypothesis, starts: np.ndarray
    ) -> ScenePyramid | None:
        """The scene pyramid (the projective machinery's window and levels) over the hypothesis and
        ``starts`` (S, 4, 4): placed at the mask's centroid, the starts can be far from the hypothesis.
        None when the window is empty. Any base's candidates are scored on it (the explained share)."""
        poses = np.concatenate([np.asarray(hyp.cam_from_obj)[None], starts])
        return window_scene(frame, model, poses, self.icp_params, detection_mask(hyp, True))

    def place_starts(self, frame: Frame, hyp: PoseHypothesis, model: ObjectModel, rotations: np.ndarray) -> np.ndarray:
        """(S, 4, 4) poses of ``rotations`` (S, 3, 3) at the hypothesis's position, or the mask centroid's
        (``start_position``)."""
        p: MultiStartParams = self.params  # type: ignore[assignment]
        mask = detection_mask(hyp, True)
        if p.start_position == "mask_centroid" and mask is not None and frame.depth is not None:
            placed = centroid_start_poses(rotations, model, frame, mask, p.centroid_push)
            if placed is not None:
                return placed
        return start_poses(hyp.cam_from_obj, rotations, model.center)

    # -- refine -------------------------------------------------------------------------------

    def refine(self, *, frame: Frame, hypotheses: list[PoseHypothesis], models: Models) -> list[PoseHypothesis]:
        out = []
        for index, hyp in enumerate(hypotheses):
            model = models[hyp.obj_id]
            if self._projective:
                out.append(self._refine_projective(frame, hyp, model, index))
            else:
                out.append(self._refine_generic(frame, hyp, model, index, models))
        return out

    def _finish(
        self,
        hyp: PoseHypothesis,
        pose: np.ndarray,
        error: float,
        ratio: float,
        iterations: int,
        converged: bool,
        guard: bool,
        **extra: Any,
    ) -> PoseHypothesis:
        p: MultiStartParams = self.params  # type: ignore[assignment]
        finite = bool(np.isfinite(error))
        info: dict[str, Any] = {
            "e": float(error) if finite else None,
            "starts": p.starts,
            "base": p.base,
            "guard_passed": bool(guard),
        }
        info.update(extra)
        diag = PoseDiagnostics(
            fit_error=float(error) if finite else None,
            inlier_ratio=float(ratio),
            iterations=int(iterations),
            converged=bool(converged and guard),
            extra=info,
        )
        return hyp.with_pose(pose, diagnostics=diag)

    def _refine_projective(self, frame: Frame, hyp: PoseHypothesis, model: ObjectModel, index: int) -> PoseHypothesis:
        p: MultiStartParams = self.params  # type: ignore[assignment]
        icp = self.icp_params
        base: ProjectiveRefiner = self.base  # type: ignore[assignment]
        pts, nrm = base.model_samples(model)
        init = np.asarray(hyp.cam_from_obj)[None]
        starts = self._starts(frame, hyp, model, index)
        scene = self.scene_for(frame, model, hyp, starts)
        if scene is None:
            return unchanged_hypothesis(hyp, "the model's window is outside the image or behind the camera")
        run = functools.partial(projective_icp_batch, scene, None, None, pts, nrm, params=icp, model=model)
        if p.speculative:  # the single start rides along with the starts; its result is the same
            res, idx, iters_all = self._coarse_to_fine(run, np.concatenate([init, starts]), protect_first=True)
            single, single_iters = res.take(np.array([0])), int(iters_all[0])
            fine, fine_iters, keep = res.take(np.arange(1, len(idx))), iters_all[1:], idx[1:] - 1
        else:
            single = run(init)
            single_iters = int(single.iterations[0])
        e0, r0 = float(single.error[0]), float(single.inlier_ratio[0])
        if np.isfinite(e0) and e0 <= p.delta_e and r0 >= self.guard:
            return self._finish(
                hyp, single.cam_from_obj[0], e0, r0, single_iters, bool(single.converged[0]), True,
                e_single=e0, start_index=-1, n_starts=0,
            )  # fmt: skip
        if not p.speculative:
            fine, keep, fine_iters = self._coarse_to_fine(run, starts, protect_first=False)
        errors, ratios = fine.error, fine.inlier_ratio
        poses, iters, conv = fine.cam_from_obj, fine_iters, fine.converged
        labels = keep.astype(int)
        if p.include_initial:
            errors = np.concatenate([single.error, errors])
            ratios = np.concatenate([single.inlier_ratio, ratios])
            poses = np.concatenate([single.cam_from_obj, poses])
            iters = np.concatenate([[single_iters], iters])
            conv = np.concatenate([single.converged, conv])
            labels = np.concatenate([[-1], labels])
        explained = self._explained(scene, model, poses, hyp)
        best, guard = select_start(
            errors, ratios, self.guard, p.relative_inlier_fraction, explained, p.relative_explained
        )
        return self._finish(
            hyp, poses[best], float(errors[best]), float(ratios[best]), int(iters[best]), bool(conv[best]), guard,
            e_single=e0 if np.isfinite(e0) else None, start_index=int(labels[best]), n_starts=len(starts),
            kept=len(keep), explained=None if explained is None else float(explained[best]),
        )  # fmt: skip

    def _explained(
        self, scene: ScenePyramid, model: ObjectModel, poses: np.ndarray, hyp: PoseHypothesis
    ) -> np.ndarray | None:
        """(C,) share of the object's scene pixels each candidate pose explains, or None when off."""
        p: MultiStartParams = self.params  # type: ignore[assignment]
        if p.relative_explained <= 0:
            return None
        level = min(p.explained_level, scene.levels - 1)
        mask = detection_mask(hyp, True)
        region = None
        if mask is not None:
            k = scene.intrinsics[level]
            region = level_mask(mask, scene.origin, (k.height, k.width), level)
        return explained_fraction(scene, level, model, poses, delta_m=p.explained_delta_m, region=region)

    def level_schedule(self) -> list[tuple[int, ProjectiveIcpSettings, int | None]]:
        """The coarse-to-fine steps of the projective base: (level, kernel params, survivors kept after it).

        Every level runs once on the survivors of the previous step, coarsest first; with
        ``coarse_prune_after`` the coarsest level is split in two steps (its first iterations on
        every start, the rest on the best ``coarse_prune_keep``). The last step keeps all (None).
        """
        p: MultiStartParams = self.params  # type: ignore[assignment]
        icp = self.icp_params
        levels = list(range(icp.levels - 1, -1, -1))
        steps: list[tuple[int, ProjectiveIcpSettings, int | None]] = []
        for k, lvl in enumerate(levels):
            n_keep = None if k == len(levels) - 1 else (p.keep_coarse if k == 0 and len(levels) > 2 else p.keep)
            n_iter = icp.iterations[icp.levels - 1 - lvl]
            if k == 0 and 0 < p.coarse_prune_after < n_iter:
                first, rest = list(icp.iterations), list(icp.iterations)
                first[icp.levels - 1 - lvl] = p.coarse_prune_after
                rest[icp.levels - 1 - lvl] = n_iter - p.coarse_prune_after
                steps.append((lvl, icp.model_copy(update={"iterations": tuple(first)}), p.coarse_prune_keep))
                steps.append((lvl, icp.model_copy(update={"iterations": tuple(rest)}), n_keep))
            else:
                steps.append((lvl, icp, n_keep))
        return steps

    def _coarse_to_fine(
        self, run: Any, poses: np.ndarray, *, protect_first: bool
    ) -> tuple[IcpBatchResult, np.ndarray, np.ndarray]:
        """Run ``poses`` through :meth:`level_schedule`, pruning after each step to its survivors
        (``protect_first``: pose 0, the single start, always goes on).

        Returns the finest level's result for the survivors, their indices into ``poses`` and
        their iterations summed over the levels.
        """
        idx = np.arange(len(poses))
        iters = np.zeros(len(poses), dtype=np.int64)
        current = poses
        for lvl, params, n_keep in self.level_schedule():
            res = run(current, params=params, run_levels=[lvl])
            iters = iters + res.iterations
            if n_keep is None:
                return res, idx, iters
            if protect_first:
                chosen = np.concatenate([[0], self.survivors(res.take(np.arange(1, len(idx))), n_keep) + 1])
            else:
                chosen = self.survivors(res, n_keep)
            idx, iters, current = idx[chosen], iters[chosen], res.cam_from_obj[chosen]
        raise AssertionError("no level to run")

    def survivors(self, result: IcpBatchResult, keep: int) -> np.ndarray:
        """Indices of the ``keep`` results that go on to the next step (guards passed first, then lowest e)."""
        p: MultiStartParams = self.params  # type: ignore[assignment]
        return _best(result, self.guard, p.relative_inlier_fraction, keep)

    def _refine_generic(
        self, frame: Frame, hyp: PoseHypothesis, model: ObjectModel, index: int, models: Models
    ) -> PoseHypothesis:
        p: MultiStartParams = self.params  # type: ignore[assignment]
        pts, nrm = self._samples.get(model)
        mask = detection_mask(hyp, self.icp_params.use_detection_mask)
        single = self.base.refine(frame=frame, hypotheses=[hyp], models=models)
        if not single:
            raise InputError(f"{p.base} returned no result for hypothesis {index}")
        s_score = score_poses(frame, model, pts, nrm, single[0].cam_from_obj[None], self.icp_params, mask=mask)
        e0, r0 = float(s_score.error[0]), float(s_score.inlier_ratio[0])
        s_iters = single[0].diagnostics.iterations or 0
        s_conv = single[0].diagnostics.converged
        if np.isfinite(e0) and e0 <= p.delta_e and r0 >= self.guard:
            return self._finish(
                hyp, single[0].cam_from_obj, e0, r0, s_iters, s_conv is not False, True,
                e_single=e0, start_index=-1, n_starts=0,
            )  # fmt: skip
        starts = self._starts(frame, hyp, model, index)
        start_hyps = [hyp.with_pose(s) for s in starts]
        refined = self.base.refine(frame=frame, hypotheses=start_hyps, models=models)
        if len(refined) != len(start_hyps):
            raise InputError(f"{p.base} returned {len(refined)} results for {len(start_hyps)} starts")
        poses = np.stack([h.cam_from_obj for h in refined])
        scores = score_poses(frame, model, pts, nrm, poses, self.icp_params, mask=mask)
        errors, ratios = scores.error, scores.inlier_ratio
        iters = np.array([h.diagnostics.iterations or 0 for h in refined])
        conv = np.array([h.diagnostics.converged is not False for h in refined])
        labels = np.arange(len(starts))
        if p.include_initial:
            errors = np.concatenate([s_score.error, errors])
            ratios = np.concatenate([s_score.inlier_ratio, ratios])
            poses = np.concatenate([single[0].cam_from_obj[None], poses])
            iters = np.concatenate([[s_iters], iters])
            conv = np.concatenate([[s_conv is not False], conv])
            labels = np.concatenate([[-1], labels])
        explained = None
        if p.relative_explained > 0:
            scene = self.scene_for(frame, model, hyp, poses)
            explained = None if scene is None else self._explained(scene, model, poses, hyp)
        best, guard = select_start(
            errors, ratios, self.guard, p.relative_inlier_fraction, explained, p.relative_explained
        )
        return self._finish(
            hyp, poses[best], float(errors[best]), float(ratios[best]), int(iters[best]), bool(conv[best]), guard,
            e_single=e0 if np.isfinite(e0) else None, start_index=int(labels[best]), n_starts=len(starts),
            explained=None if explained is None else float(explained[best]),
        )  # fmt: skip


def _best(result: IcpBatchResult, guard: float, relative: float, keep: int) -> np.ndarray:
    """Indices of the ``keep`` best results: guards passed first, then lowest e, then index."""
    err = np.where(np.isfinite(result.error), result.error, np.inf)
    passed = _passing(err, result.inlier_ratio, guard, relative)
    order = np.lexsort((np.arange(len(err)), err, ~passed))
    return np.sort(order[:keep])
