"""Inputs and result of the BOP19 evaluation (:func:`posekit.metrics.recall.evaluate_bop19`).

Images with their GT, estimates (one row of a BOP results CSV, in metres), targets
(``test_targets_bop19.json`` entries) and the scores, with the converters that accept either
these dataclasses or plain mappings and raise :class:`InputError` naming the bad entry.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posekit.errors import InputError
from posekit.types import (
    CameraIntrinsics,
    Frame,
    FrameId,
    GroundTruthInstance,
    PoseHypothesis,
    check_rigid,
)

__all__ = ["EvalEstimate", "EvalImage", "EvalResult", "EvalTarget"]


@dataclass(frozen=True, eq=False)
class EvalImage:
    """One test image: its ground truth, camera and measured depth.

    Attributes:
        scene_id, im_id: BOP ids.
        intrinsics: the camera (MSPD uses ``K`` and the width, VSD renders with it).
        gts: GT instances in BOP ``scene_gt`` order: :class:`posekit.types.GroundTruthInstance`
            or mappings with ``obj_id``, ``cam_from_obj`` ((4, 4), metres) and ``visib_fract``
            (None counts as fully visible).
        depth: (H, W) measured depth in metres (0 = missing), needed for VSD only.
    """

    scene_id: int
    im_id: int
    intrinsics: CameraIntrinsics
    gts: Sequence[Any]
    depth: np.ndarray | None = None

    @classmethod
    def from_frame(cls, frame: Frame) -> EvalImage:
        """From a :class:`posekit.types.Frame` with ground truth (``frame.gt``)."""
        if frame.gt is None:
            raise InputError(f"frame {frame.frame_id}: has no ground truth (frame.gt is None)")
        return cls(
            scene_id=frame.frame_id.scene_id,
            im_id=frame.frame_id.im_id,
            intrinsics=frame.intrinsics,
            gts=tuple(frame.gt),
            depth=frame.depth,
        )


@dataclass(frozen=True, eq=False)
class EvalEstimate:
    """One pose estimate, as one row of a BOP results CSV (in metres).

    Attributes:
        scene_id, im_id, obj_id: where and what.
        score: confidence (higher first).
        cam_from_obj: (4, 4) estimated pose, metres.
    """

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    cam_from_obj: np.ndarray

    @classmethod
    def from_hypothesis(cls, frame_id: FrameId, hypothesis: PoseHypothesis) -> EvalEstimate:
        """From a :class:`posekit.types.PoseHypothesis` of the frame ``frame_id``."""
        return cls(
            scene_id=frame_id.scene_id,
            im_id=frame_id.im_id,
            obj_id=hypothesis.obj_id,
            score=hypothesis.score,
            cam_from_obj=hypothesis.cam_from_obj,
        )


@dataclass(frozen=True)
class EvalTarget:
    """One entry of ``test_targets_bop19.json``."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


@dataclass
class EvalResult:
    """BOP19 scores. Recalls are in [0, 1]; ``None`` means not computable (see ``reasons``).

    Attributes:
        ar, ar_vsd, ar_mssd, ar_mspd: average recalls.
        add_recall, adi_recall, ad_recall: recall at 0.1 × diameter (``adi`` is ADD-S).
        recalls: per error type, the recall at each threshold: ``"vsd"`` is a list of one list per τ
            (over θ), the others a list over thresholds.
        thresholds: the thresholds used, by error type (``"vsd_taus"`` for τ).
        tp_counts, fp_counts: per error type and threshold (as ``recalls``), the evaluated
            estimates that were matched (true positives) and those that were not (``n_estimates_used
            - tp``: wrong, duplicate or of an invalid GT). BOP's localisation recall ignores the
            latter; they are reported for diagnosis.
        per_object: by obj_id, the same scores for that object alone.
        n_targets: valid GT instances (the recall denominator); n_gt: all GT instances of target
            images; n_estimates: estimates given; n_estimates_used: those evaluated (top-n of
            targets).
        per_estimate: for each evaluated estimate, its errors against the GT instance of the same
            object with the smallest MSSD: keys scene_id, im_id, obj_id, score, gt_index, mssd_m,
            mspd_px, add_m, adi_m, re_deg (symmetry-aware), te_m, box_px (paper 003 eq. 3, symmetry-aware),
            gt_valid (whether that GT instance is a target) and vsd (list over τ, when computed).
            When every GT is a diameter or more away, the one with the nearest centre is used and
            its real errors are reported (matching used ∞); ``gt_index`` is None when the image
            has no GT of that object.
        reasons: metric name -> why it is None.
    """

    ar: float | None = None
    ar_vsd: float | None = None
    ar_mssd: float | None = None
    ar_mspd: float | None = None
    add_recall: float | None = None
    adi_recall: float | None = None
    ad_recall: float | None = None
    recalls: dict[str, Any] = field(default_factory=dict)
    thresholds: dict[str, list[float]] = field(default_factory=dict)
    tp_counts: dict[str, Any] = field(default_factory=dict)
    fp_counts: dict[str, Any] = field(default_factory=dict)
    per_object: dict[int, dict[str, Any]] = field(default_factory=dict)
    n_targets: int = 0
    n_gt: int = 0
    n_estimates: int = 0
    n_estimates_used: int = 0
    per_estimate: list[dict[str, Any]] = field(default_factory=list)
    reasons: dict[str, str] = field(default_factory=dict)

    @property
    def adds_recall(self) -> float | None:
        """ADD-S recall (the same as ``adi_recall``)."""
        return self.adi_recall

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary (without ``per_estimate``)."""
        return {
            "ar": self.ar,
            "ar_vsd": self.ar_vsd,
            "ar_mssd": self.ar_mssd,
            "ar_mspd": self.ar_mspd,
            "add_recall": self.add_recall,
            "adi_recall": self.adi_recall,
            "ad_recall": self.ad_recall,
            "recalls": self.recalls,
            "thresholds": self.thresholds,
            "tp_counts": self.tp_counts,
            "fp_counts": self.fp_counts,
            "per_object": {str(k): v for k, v in self.per_object.items()},
            "n_targets": self.n_targets,
            "n_gt": self.n_gt,
            "n_estimates": self.n_estimates,
            "n_estimates_used": self.n_estimates_used,
            "reasons": self.reasons,
        }


def _as_gt(where: str, gt: Any) -> tuple[int, np.ndarray, float]:
    if isinstance(gt, GroundTruthInstance):
        obj_id, pose, visib = gt.obj_id, gt.cam_from_obj, gt.visib_fract
    elif isinstance(gt, Mapping):
        try:
            obj_id, pose = gt["obj_id"], gt["cam_from_obj"]
        except KeyError as exc:
            raise InputError(f"{where}: missing key {exc.args[0]!r}") from exc
        visib = gt.get("visib_fract")
    else:
        raise InputError(f"{where}: expected a GroundTruthInstance or a mapping, got {type(gt).__name__}")
    pose = check_rigid(f"{where}.cam_from_obj", pose)
    visib_f = 1.0 if visib is None else float(visib)
    return int(obj_id), pose, visib_f


def _as_image(k: int, img: Any) -> EvalImage:
    if isinstance(img, EvalImage):
        return img
    if isinstance(img, Mapping):
        try:
            return EvalImage(**dict(img))
        except TypeError as exc:
            raise InputError(f"images[{k}]: {exc}") from exc
    raise InputError(f"images[{k}]: expected an EvalImage or a mapping, got {type(img).__name__}")


def _as_estimate(k: int, est: Any) -> tuple[int, int, int, float, np.ndarray]:
    if isinstance(est, EvalEstimate):
        vals = (est.scene_id, est.im_id, est.obj_id, est.score, est.cam_from_obj)
    elif isinstance(est, Mapping):
        try:
            vals = (est["scene_id"], est["im_id"], est["obj_id"], est["score"], est["cam_from_obj"])
        except KeyError as exc:
            raise InputError(f"estimates[{k}]: missing key {exc.args[0]!r}") from exc
    else:
        raise InputError(f"estimates[{k}]: expected an EvalEstimate or a mapping, got {type(est).__name__}")
    score = float(vals[3])
    if not np.isfinite(score):
        raise InputError(f"estimates[{k}].score: expected a finite number, got {vals[3]!r}")
    pose = check_rigid(f"estimates[{k}].cam_from_obj", vals[4])
    return int(vals[0]), int(vals[1]), int(vals[2]), score, pose


def _as_target(k: int, tgt: Any) -> EvalTarget:
    if isinstance(tgt, EvalTarget):
        return tgt
    if isinstance(tgt, Mapping):
        try:
            return EvalTarget(
                int(tgt["scene_id"]), int(tgt["im_id"]), int(tgt["obj_id"]), int(tgt.get("inst_count", 1))
            )
        except KeyError as exc:
            raise InputError(f"targets[{k}]: missing key {exc.args[0]!r}") from exc
    raise InputError(f"targets[{k}]: expected an EvalTarget or a mapping, got {type(tgt).__name__}")
