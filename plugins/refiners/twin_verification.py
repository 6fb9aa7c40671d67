"""Twin verification: a pose or one of its geometric twins, chosen by the colour image.

A carton turned 180° or a can turned about its axis fits the depth as well as the true pose, so
any depth-only refiner may return the twin: ADD-S passes, ADD, MSSD and MSPD fail, and a robot
reads the label or places the box upside down. After any refiner, this stage

1. renders the estimate's twins (:mod:`posekit.registration.twins`) and keeps those that fit the
   frame's depth as well as the estimate (within ``geometry_margin``; a can's key in view can rule
   its twins out), scoring each by how its rendered print correlates with the image
   (:mod:`posekit.registration.appearance`);
2. takes the best-correlated twin of each group more than ``far_deg`` apart (up to
   ``max_rivals``) and aligns each with the print by a pattern search: steps along the model's
   axes (and turns about its axis of revolution) that improve the correlation without losing
   depth fit. Depth leaves such slides free: a can whose end is hidden slides along its axis;
3. keeps the aligned twin the image prefers where the twins look different, and compares it
   with the others.

When no colour can decide (a model without colours, no RGB image, or a rival that differs from
the kept pose in under 30 pixels or by less than ``appearance_margin`` of correlation there), the
pose is flagged: its diagnostics carry ``ambiguous: true`` and ``twin`` (the rival pose and its
scores), and the stage diagnoses "ambiguous twin", counted in the report. A robot can look
again, or grasp in a way both twins allow.
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from pydantic import Field

from posekit.datasets.albedo import has_colors
from posekit.geometry.se3 import axis_angle_to_matrix, rotation_angle_deg
from posekit.registration.appearance import ObjectView, TwinScores, object_view, score_poses
from posekit.registration.twins import ShapeTwins, shape_twins, twin_poses, undeclared_twins
from posekit.stages import Models, Refiner, StageParams
from posekit.types import Frame, ObjectModel, PoseHypothesis

__all__ = ["TwinVerification"]

#: Pattern-search schedule: (slide along the model's axes m, turn about its axis of revolution deg).
_STEPS = ((0.008, 8.0), (0.004, 4.0), (0.002, 2.0))
#: A move must raise the correlation by this much.
_MIN_GAIN = 0.002
#: Windows at least this many pixels across are searched at half resolution (the final steps at full).
_HALVE_ABOVE_PX = 60
#: Two twins that differ in colour in fewer pixels than this look alike.
_MIN_DIFFERING_PX = 30


def _moves(twins: ShapeTwins, slide_m: float, turn_deg: float) -> np.ndarray:
    """(n, 4, 4) object-frame moves: ±``slide_m`` along each model axis, ±``turn_deg`` about the axis of
    revolution (through the twins' centre) when there is one."""
    out = []
    for k in range(3):
        for sign in (1.0, -1.0):
            m = np.eye(4)
            m[k, 3] = sign * slide_m
            out.append(m)
    if twins.axis is not None:
        for sign in (1.0, -1.0):
            m = np.eye(4)
            m[:3, :3] = axis_angle_to_matrix(twins.axis * np.radians(sign * turn_deg))
            m[:3, 3] = twins.centre - m[:3, :3] @ twins.centre
            out.append(m)
    return np.asarray(out)


def _candidates(cam_from_obj: np.ndarray, twins: ShapeTwins, slide_m: float) -> np.ndarray:
    """(B, 4, 4) the estimate (first) and its twins; about an axis of revolution each turn also slid
    ±``slide_m`` along the axis (a can whose end is hidden is placed along its axis by the print)."""
    poses = twin_poses(cam_from_obj, twins)
    if twins.axis is None or slide_m <= 0:
        return poses
    shifts = np.tile(np.eye(4), (2, 1, 1))
    shifts[0, :3, 3], shifts[1, :3, 3] = slide_m * twins.axis, -slide_m * twins.axis
    return np.concatenate([poses, (poses[:, None] @ shifts[None]).reshape(-1, 4, 4)])


def _groups(order: list[int], poses: np.ndarray, twins: ShapeTwins, far_deg: float, limit: int) -> list[int]:
    """The candidates to align and compare, from ``order`` (best-correlated first).

    Twins of a box: the best ``limit``, each more than ``far_deg`` from those already taken. Twins
    about an axis of revolution: in each end-for-end class (the axis kept or flipped) its best turn
    and its best turn more than ``far_deg`` away; the classes must both be tried, as the estimate's
    slide along the axis (shared by every twin) can make the right class correlate worst before it
    is aligned.
    """
    classes: list[list[int]] = [order]
    if twins.axis is not None:
        axis_cam = poses[:, :3, :3] @ twins.axis  # (B, 3)
        kept = axis_cam @ axis_cam[0] > 0
        classes = [[b for b in order if kept[b]], [b for b in order if not kept[b]]]
        limit = 2
    taken: list[int] = []
    for members in classes:
        mine: list[int] = []
        for b in members:
            if all(rotation_angle_deg(poses[b, :3, :3], poses[t, :3, :3]) > far_deg for t in mine):
                mine.append(b)
            if len(mine) == limit:
                break
        taken += mine
    return taken


def _knock_out(scores: TwinScores, candidates: list[int]) -> int:
    """The candidate the image prefers: the best-correlated first, then each other one challenges it
    on the pixels where the two look different, the winner going on."""
    order = sorted(candidates, key=lambda b: -np.nan_to_num(scores.appearance[b], nan=-np.inf))
    best = order[0]
    for challenger in order[1:]:
        if scores.preference(challenger, best)[0] > 0:
            best = challenger
    return best


class TwinVerification(Refiner):
    """Chooses between a pose and its geometric twins by the rendered model colours (retail boxes, cans).

    Diagnostics: ``extra["twin_check"]`` = twins tried, whether it switched, the kept pose's geometry
    and appearance scores and its margin over the closest rival; ``extra["ambiguous"]`` and, when
    ambiguous, ``extra["twin"]``.
    """

    class Params(StageParams):
        max_outliers: float = Field(
            0.03, gt=0, le=0.5, description="share of a twin's surface that may differ (a can's key: ~1.4 %)"
        )
        roll_steps: int = Field(12, ge=4, le=360, description="turns tried about an axis of revolution (every 30°)")
        axis_slide_m: float = Field(
            0.012, ge=0, le=0.2, description="each turn about an axis is also tried slid ± this along it, m"
        )
        align: bool = Field(True, description="align each rival with the print (slides and turns) before comparing")
        max_rivals: int = Field(
            4, ge=1, le=24, description="twins of a box aligned and compared (the best-correlated; a box has 4)"
        )
        depth_delta_m: float = Field(0.01, gt=0, description="depth agreement of an explained pixel, m")
        geometry_margin: float = Field(
            0.03, ge=0, le=1, description="twins explaining this much less of the object's pixels are ruled out"
        )
        depth_margin_m: float = Field(
            0.0003,
            ge=0,
            description="twins whose depth, where their renders differ, fits this much better on average win, m",
        )
        appearance_margin: float = Field(
            0.1, ge=0, le=2, description="twins whose correlations differ less where they look different are alike"
        )
        far_deg: float = Field(
            45.0, gt=0, le=180, description="twins farther apart than this in rotation are rivals, deg"
        )

    requires = frozenset({"depth", "mesh"})

    def __init__(self, params: StageParams | Mapping[str, Any] | None = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._twin_cache: weakref.WeakKeyDictionary[ObjectModel, ShapeTwins] = weakref.WeakKeyDictionary()

    def warm_up(self, models: Models) -> None:
        """Every model's twins (a KD-tree query per candidate rotation)."""
        for model in models.values():
            self._twins(model)

    def _twins(self, model: ObjectModel) -> ShapeTwins:
        """The model's twins less those its declared symmetries already make equivalent (a noodle
        cup's turns about its axis, when models_info says the cup is symmetric: BOP scores them alike)."""
        cached = self._twin_cache.get(model)
        if cached is not None:
            return cached
        twins = shape_twins(model, max_outliers=self.params.max_outliers, roll_steps=self.params.roll_steps)
        twins = undeclared_twins(twins, model)
        self._twin_cache[model] = twins
        return twins

    def refine(self, *, frame: Frame, hypotheses: list[PoseHypothesis], models: Models) -> list[PoseHypothesis]:
        return [self._verify(frame, h, models[h.obj_id]) for h in hypotheses]

    def _score(self, view: ObjectView, model: ObjectModel, poses: np.ndarray) -> TwinScores:
        return score_poses(view, model, poses, delta_m=self.params.depth_delta_m)

    def _verify(self, frame: Frame, hyp: PoseHypothesis, model: ObjectModel) -> PoseHypothesis:
        p = self.params
        twins = self._twins(model)
        if len(twins) == 0:
            return self._annotate(hyp, hyp.cam_from_obj, {"twins": 0}, ambiguous=False)
        region = None if hyp.detection is None else hyp.detection.mask
        poses = _candidates(hyp.cam_from_obj, twins, p.axis_slide_m)
        view = object_view(frame, model, poses[0], region)
        coarse = view.halved() if min(view.depth.shape) >= _HALVE_ABOVE_PX else view  # for the search only
        scores = self._score(coarse, model, poses)
        fits = scores.geometry >= scores.geometry[0] - p.geometry_margin  # as good as the estimate in depth
        info: dict[str, Any] = {"twins": len(twins)}
        if scores.colours is None or not np.isfinite(scores.appearance[fits]).any():
            full = scores if coarse is view else self._score(view, model, poses)
            return self._undecided(frame, hyp, model, poses, full, fits, info)
        order = [int(b) for b in np.argsort(-np.nan_to_num(scores.appearance, nan=-np.inf)) if fits[b]]
        groups = _groups(order, poses, twins, p.far_deg, p.max_rivals)
        if p.align:
            aligned = np.stack([self._align(view, coarse, model, twins, poses[b]) for b in groups])
        else:
            aligned = poses[groups]
        final = self._score(view, model, aligned)
        ok = [k for k in range(len(groups)) if np.isfinite(final.appearance[k])] or [0]
        best = _knock_out(final, ok)
        # twins the print cannot tell from the winner (too few differing pixels, or too small a margin)
        prefs = {k: final.preference(best, k) for k in ok if k != best}
        alike = [k for k, (pref, n) in prefs.items() if n < _MIN_DIFFERING_PX or pref < p.appearance_margin]
        # the depth compares the exact twins of the estimate, before alignment moved them: they share
        # its fit but where their renders differ (a key, a flap)
        exact = self._score(view, model, poses[groups])
        for k in alike:
            if exact.depth_preference(k, best)[0] > 0:
                best = k
        info.update(
            switched=bool(rotation_angle_deg(aligned[best, :3, :3], poses[0, :3, :3]) > p.far_deg),
            geometry=round(float(final.geometry[best]), 4),
            appearance=round(float(final.appearance[best]), 4),
        )
        rivals = [k for k in ok if k != best]
        if not rivals:
            return self._annotate(hyp, aligned[best], info, ambiguous=False)
        prefs = {k: final.preference(best, k) for k in rivals}
        unsettled = [k for k in rivals if not self._settled(exact, best, k, prefs[k])]
        info["margin"] = round(float(min(pref for pref, _ in prefs.values())), 4)
        if not unsettled:
            return self._annotate(hyp, aligned[best], info, ambiguous=False)
        rival = min(unsettled, key=lambda k: prefs[k][0])
        twin = self._twin_record(aligned[rival], aligned[best], final.geometry[rival])
        why = "colours alike" if prefs[rival][1] >= _MIN_DIFFERING_PX else "print unseen"
        self.diagnose("ambiguous twin", obj_id=hyp.obj_id, why=why, angle_deg=twin["angle_deg"])
        return self._annotate(hyp, aligned[best], {**info, "why": why}, ambiguous=True, twin=twin)

    def _settled(self, exact: TwinScores, best: int, rival: int, colour: tuple[float, int]) -> bool:
        """Whether the print (``colour``: preference and differing pixels) or the depth where their
        renders differ (``exact``: the scores of the unaligned twins) tells ``best`` from ``rival``."""
        pref, n_px = colour
        if n_px >= _MIN_DIFFERING_PX and pref >= self.params.appearance_margin:
            return True
        return exact.depth_preference(best, rival)[0] >= self.params.depth_margin_m

    def _undecided(
        self,
        frame: Frame,
        hyp: PoseHypothesis,
        model: ObjectModel,
        poses: np.ndarray,
        scores: TwinScores,
        fits: np.ndarray,
        info: dict[str, Any],
    ) -> PoseHypothesis:
        """No colour to decide by: the depth decides where the twins' renders differ (a key); the pose
        is flagged when a far twin is not settled so."""
        rotations = poses[:, :3, :3]
        angle = np.asarray(rotation_angle_deg(rotations, np.broadcast_to(rotations[0], rotations.shape)))
        candidates = [int(b) for b in np.flatnonzero(fits)]
        best = 0
        for k in candidates[1:]:  # the depth where two renders differ decides (a key, a flap)
            if scores.depth_preference(k, best)[0] >= self.params.depth_margin_m:
                best = k
        info.update(
            switched=bool(angle[best] > self.params.far_deg),
            geometry=round(float(scores.geometry[best]), 4),
            appearance=None,
        )
        far = np.asarray(rotation_angle_deg(rotations, np.broadcast_to(rotations[best], rotations.shape)))
        rivals = [k for k in candidates if far[k] > self.params.far_deg]
        unsettled = [k for k in rivals if scores.depth_preference(best, k)[0] < self.params.depth_margin_m]
        if not unsettled:
            return self._annotate(hyp, poses[best], info, ambiguous=False)
        rival = max(unsettled, key=lambda k: scores.geometry[k])
        why = "no colours" if not has_colors(model) else ("no RGB image" if frame.rgb is None else "print unseen")
        twin = self._twin_record(poses[rival], poses[best], scores.geometry[rival])
        self.diagnose("ambiguous twin", obj_id=hyp.obj_id, why=why, angle_deg=twin["angle_deg"])
        return self._annotate(hyp, poses[best], {**info, "why": why}, ambiguous=True, twin=twin)

    def _align(
        self, view: ObjectView, coarse: ObjectView, model: ObjectModel, twins: ShapeTwins, pose: np.ndarray
    ) -> np.ndarray:
        """``pose`` moved by a pattern search (:data:`_STEPS`; the coarser steps in the ``coarse``
        view) to where the print correlates best, each move keeping the depth fit within a third of
        ``geometry_margin``."""
        for step, (slide_m, turn_deg) in enumerate(_STEPS):
            moves = _moves(twins, slide_m, turn_deg)
            where = view if step == len(_STEPS) - 1 else coarse
            for _ in range(3):  # at most 3 moves per step size
                cands = np.concatenate([pose[None], pose @ moves])
                got = self._score(where, model, cands)
                if not np.isfinite(got.appearance[0]):
                    break
                ok = got.geometry >= got.geometry[0] - self.params.geometry_margin / 3
                gain = np.where(ok, np.nan_to_num(got.appearance, nan=-np.inf), -np.inf) - got.appearance[0]
                k = int(np.argmax(gain))
                if gain[k] <= _MIN_GAIN:
                    break
                pose = cands[k]
        return pose

    @staticmethod
    def _twin_record(rival: np.ndarray, kept: np.ndarray, geometry: float) -> dict[str, Any]:
        return {
            "cam_from_obj": np.round(rival, 6).tolist(),
            "geometry": round(float(geometry), 4),
            "angle_deg": round(float(rotation_angle_deg(rival[:3, :3], kept[:3, :3])), 1),
        }

    @staticmethod
    def _annotate(
        hyp: PoseHypothesis, pose: np.ndarray, info: dict[str, Any], *, ambiguous: bool, twin: dict | None = None
    ) -> PoseHypothesis:
        extra = {**hyp.diagnostics.extra, "twin_check": info, "ambiguous": ambiguous}
        if twin is not None:
            extra["twin"] = twin
        return hyp.with_pose(np.asarray(pose), diagnostics=replace(hyp.diagnostics, extra=extra))
