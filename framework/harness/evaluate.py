"""From prediction records (``predictions.jsonl``) or a BOP results CSV to ``metrics.json`` entries.

A pipeline's entry holds the BOP19 recalls (:mod:`posekit.metrics.recall`), pose-error medians,
detection counts, grasp and slot-placement rates (:mod:`posekit.metrics.grasp`), times and error
counts; a value that cannot be computed is ``null`` with a reason. The schema and the rules are
in docs/methods/report.md.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from posekit.geometry.frames import gravity_from_extrinsics
from posekit.metrics.detection import DetectionImage, evaluate_detections
from posekit.metrics.grasp import ParallelGripper, check_grasp, check_placement
from posekit.metrics.pose_parameters import pose_parameter_summary
from posekit.metrics.recall import EvalEstimate, EvalImage, EvalResult, evaluate_bop19
from posekit.types import FrameId, ObjectModel

__all__ = [
    "GraspOutcomes",
    "InstanceOutcome",
    "PipelineEvaluation",
    "UnreadImage",
    "evaluate_pipeline",
    "grasp_outcomes",
    "known_seconds",
    "load_eval_images",
    "strict_metrics",
    "timing_ms",
    "write_metrics_json",
]

#: EvalResult attribute -> metrics.json key.
_ENTRY_KEYS = {
    "ar": "AR",
    "ar_vsd": "AR_VSD",
    "ar_mssd": "AR_MSSD",
    "ar_mspd": "AR_MSPD",
    "adi_recall": "add_s_recall",
    "add_recall": "add_recall",
}

#: Paper 002's slot is 2 mm wider than the plate.
SLOT_CLEARANCE_M = 0.002


class UnreadImage(EvalImage):
    """The ground truth of a frame whose images could not be read: every target in it is a miss.

    Its camera and depth are placeholders (1×1), so it must never be paired with an estimate.
    """


def _unread_image(dataset: Any, key: FrameId) -> tuple[EvalImage, Any, Any] | None:
    """An :class:`UnreadImage` from the frame's GT alone (None: the GT itself is unreadable or hidden)."""
    from posekit.errors import DatasetError, InputError
    from posekit.types import CameraIntrinsics

    try:
        gts = dataset._frame_gt(key, (0, 0), load_masks=False)
    except (DatasetError, InputError, KeyError, TypeError, ValueError, AttributeError):
        return None
    if gts is None:
        return None
    camera = CameraIntrinsics(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=1, height=1)
    image = UnreadImage(key.scene_id, key.im_id, camera, tuple(gts), np.zeros((1, 1), np.float32))
    return image, tuple(gts), None


def load_eval_images(dataset: Any, keys: Sequence[FrameId]) -> dict[tuple[int, int], tuple[EvalImage, Any, Any]]:
    """(scene_id, im_id) -> (EvalImage with depth, GT instances, base_from_cam) of the frames with GT.

    A frame whose images cannot be read but whose GT can gets an :class:`UnreadImage`, so its
    targets stay in the denominators as misses instead of vanishing from them.
    """
    from posekit.errors import DatasetError, InputError

    out = {}
    for key in keys:
        try:
            frame = dataset.frame(key, load_masks=False)
        except (DatasetError, InputError):
            unread = _unread_image(dataset, key)  # the run recorded this frame's error
            if unread is not None:
                out[(key.scene_id, key.im_id)] = unread
            continue
        if frame.gt is None:
            continue
        out[(key.scene_id, key.im_id)] = (EvalImage.from_frame(frame), frame.gt, frame.base_from_cam)
    return out


def _median_ms(values: list[float]) -> float | None:
    return float(np.median(values)) * 1e3 if values else None


def known_seconds(value: Any) -> bool:
    """Whether a frame time was measured: None, a negative time (BOP's -1) or nan/inf is unknown."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value >= 0


def diagnostic_counts(records: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, int]]:
    """node -> reason -> how many times the node recorded leaving something out (``diagnostics``)."""
    out: dict[str, dict[str, int]] = {}
    for rec in records:
        diagnostics = rec.get("diagnostics")
        if not isinstance(diagnostics, Mapping):
            continue
        for node, notes in diagnostics.items():
            for note in notes if isinstance(notes, list) else ():
                reason = str(note.get("reason", "?")) if isinstance(note, Mapping) else "?"
                counts = out.setdefault(str(node), {})
                counts[reason] = counts.get(reason, 0) + 1
    return out


def timing_ms(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Median frame, per-object and per-node times (ms) of the records that ran.

    A record whose ``seconds`` is unknown (see :func:`known_seconds`) is left out of the frame and
    per-object medians rather than counted as 0 ms.
    """
    ran = [r for r in records if "dataset" not in r.get("errors", {})]
    timed = [r for r in ran if known_seconds(r.get("seconds"))]
    per_object = [r["seconds"] / len(r["poses"]) for r in timed if r.get("poses")]
    nodes: dict[str, list[float]] = {}
    for r in ran:
        for node, sec in r.get("node_seconds", {}).items():
            nodes.setdefault(node, []).append(sec)
    return {
        "frame_median": _median_ms([r["seconds"] for r in timed]),
        "object_median": _median_ms(per_object),
        "stages": {node: _median_ms(v) for node, v in nodes.items()},
    }


def strict_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``metrics`` that is strict JSON: numpy values as Python ones, non-finite floats as null.

    Each value nulled inside a pipeline entry gets a reason in that entry's ``reasons`` (dotted
    key, e.g. ``time_ms.frame_median``) unless one is there already.
    """
    nulled: list[tuple[tuple[str, ...], float]] = []

    def clean(value: Any, where: tuple[str, ...]) -> Any:
        if isinstance(value, np.ndarray):
            value = value.tolist()
        elif isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, float) and not math.isfinite(value):
            nulled.append((where, value))
            return None
        if isinstance(value, Mapping):
            return {k: clean(v, (*where, str(k))) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v, (*where, str(i))) for i, v in enumerate(value)]
        return value

    out = clean(metrics, ())
    for where, value in nulled:
        entry = out.get("pipelines", {}).get(where[1]) if len(where) > 2 and where[0] == "pipelines" else None
        if isinstance(entry, dict) and where[2] != "reasons":
            reasons = entry.setdefault("reasons", {})
            reasons.setdefault(".".join(where[2:]), f"the value was not a finite number ({value})")
    return out


def write_metrics_json(path: str | os.PathLike[str], metrics: Mapping[str, Any]) -> dict[str, Any]:
    """Write ``metrics`` as strict JSON (no NaN or Infinity, see :func:`strict_metrics`); returns what was written."""
    clean = strict_metrics(metrics)
    Path(path).write_text(json.dumps(clean, indent=2, allow_nan=False) + "\n")
    return clean


def _detection_scores(
    records: Sequence[Mapping[str, Any]], images: Mapping[tuple[int, int], tuple[EvalImage, Any, Any]]
) -> tuple[dict[str, Any] | None, dict[str, Any] | None, str | None]:
    det_images = []
    for r in records:
        key = (r["scene_id"], r["im_id"])
        if key not in images:
            continue
        dets = r.get("detections", [])
        gts = [g for _, g in _valid_gts(images[key][1]) if g.bbox_visib_xyxy is not None]
        det_images.append(
            DetectionImage(
                det_boxes=np.array([d["bbox_xyxy"] for d in dets], dtype=float).reshape(-1, 4),
                det_scores=np.array([d["score"] for d in dets], dtype=float),
                det_labels=[d["obj_id"] if d.get("obj_id") is not None else d.get("label") for d in dets],
                gt_boxes=np.array([g.bbox_visib_xyxy for g in gts], dtype=float).reshape(-1, 4),
                gt_labels=[g.obj_id for g in gts],
                image_id=key,
            )
        )
    if not det_images:
        return None, None, "no frame with ground-truth boxes was evaluated"
    res = evaluate_detections(det_images, iou_thresholds=(0.5, 0.9))
    return {"tp": res.tp[0.5], "fp": res.fp[0.5], "fn": res.fn[0.5]}, res.to_dict(), None


@dataclass(frozen=True)
class InstanceOutcome:
    """The grasp and slot-placement outcome of one valid GT instance, with the reason of a failure.

    ``key`` is (scene_id, im_id) and ``gt_index`` the instance's index in that frame's GT;
    ``grasp_ok`` is None when the pipeline plans no grasps at all (the grasp rate is then null).
    """

    key: tuple[int, int]
    gt_index: int
    obj_id: int
    grasp_ok: bool | None
    grasp_reason: str
    placement_ok: bool
    placement_reason: str

    @property
    def failed(self) -> bool:
        return self.grasp_ok is False or not self.placement_ok


@dataclass(frozen=True)
class GraspOutcomes:
    """Grasp and placement success rates over the valid GT instances, and each instance's outcome.

    ``reason`` says why ``grasp_rate`` is None; ``placement_rate`` is None only without instances.
    """

    grasp_rate: float | None
    placement_rate: float | None
    reason: str | None
    instances: list[InstanceOutcome] = field(default_factory=list)


@dataclass
class PipelineEvaluation(EvalResult):
    """A pipeline's :class:`EvalResult` with the grasp and placement outcome of each valid GT instance."""

    instances: list[InstanceOutcome] = field(default_factory=list)

    @classmethod
    def of(cls, result: EvalResult, instances: Sequence[InstanceOutcome]) -> PipelineEvaluation:
        """``result`` extended with ``instances``."""
        return cls(**{f.name: getattr(result, f.name) for f in fields(EvalResult)}, instances=list(instances))


def _estimates(records: Sequence[Mapping[str, Any]], images: Mapping[tuple[int, int], Any]) -> list[EvalEstimate]:
    """The poses of the records whose frame has ground truth and was read, as BOP19 estimates."""
    return [
        EvalEstimate(
            scene_id=r["scene_id"],
            im_id=r["im_id"],
            obj_id=p["obj_id"],
            score=p["score"],
            cam_from_obj=np.asarray(p["cam_from_obj"], dtype=float),
        )
        for r in records
        if (r["scene_id"], r["im_id"]) in images and not isinstance(images[(r["scene_id"], r["im_id"])][0], UnreadImage)
        for p in r.get("poses", [])
    ]


def _error_medians(result: EvalResult, reasons: dict[str, str]) -> dict[str, float | None]:
    """Median te (mm) and re (°) of the estimates matched to a GT instance; a reason when there are none."""
    errors_per_est = [e for e in result.per_estimate if e.get("gt_index") is not None]
    te = [e["te_m"] * 1e3 for e in errors_per_est if e.get("te_m") is not None]
    re = [e["re_deg"] for e in errors_per_est if e.get("re_deg") is not None]
    if not te:
        reasons["te_mm_median"] = reasons["re_deg_median"] = "no estimate of an object present in its image"
    return {
        "te_mm_median": float(np.median(te)) if te else None,
        "re_deg_median": float(np.median(re)) if re else None,
    }


def evaluate_pipeline(
    records: Sequence[Mapping[str, Any]],
    images: Mapping[tuple[int, int], tuple[EvalImage, Any, Any]],
    models: Mapping[int, ObjectModel],
    *,
    targets: Sequence[Mapping[str, Any]] | None = None,
    with_detections: bool = True,
    gripper: ParallelGripper | None = None,
) -> tuple[dict[str, Any], PipelineEvaluation]:
    """The ``metrics.json`` entry of one pipeline, and the full evaluation (scores and instance outcomes)."""
    reasons: dict[str, str] = {}
    keys = {(r["scene_id"], r["im_id"]) for r in records}
    eval_images = [images[k][0] for k in sorted(keys) if k in images]
    if targets is not None:
        targets = [t for t in targets if (t["scene_id"], t["im_id"]) in images and (t["scene_id"], t["im_id"]) in keys]
    result = evaluate_bop19(eval_images, _estimates(records, images), models, targets=targets)
    for metric, why in result.reasons.items():
        reasons[_ENTRY_KEYS.get(metric, metric)] = why
    medians = _error_medians(result, reasons)
    det = det_full = None
    if with_detections:
        det, det_full, why = _detection_scores(records, images)
        if why:
            reasons["det"] = why
    else:
        reasons["det"] = "the results CSV has no detections"
    grasps = grasp_outcomes(records, images, models, gripper=gripper)
    if grasps.reason:
        reasons["grasp_success_rate"] = grasps.reason
    if grasps.placement_rate is None:
        reasons["placement_success_rate"] = "no estimate of an object present in its image"
    entry = {
        "AR": result.ar,
        "AR_VSD": result.ar_vsd,
        "AR_MSSD": result.ar_mssd,
        "AR_MSPD": result.ar_mspd,
        "add_s_recall": result.adi_recall,
        "add_recall": result.add_recall,
        **medians,
        "det": det,
        "det_iou": det_full,
        "grasp_success_rate": grasps.grasp_rate,
        "placement_success_rate": grasps.placement_rate,
        "time_ms": timing_ms(records),
        "errors": sum(1 for r in records if r.get("errors")),
        "diagnostics": diagnostic_counts(records),
        "frames": len(records),
        "n_targets": result.n_targets,
        "n_estimates": result.n_estimates,
        "pose_parameters": pose_parameter_summary(result.per_estimate, result.n_targets),
        "per_object": {
            str(obj): {k: v for k, v in scores.items() if k in ("ar", "ar_vsd", "ar_mssd", "ar_mspd", "adi_recall")}
            for obj, scores in result.per_object.items()
        },
        "reasons": reasons,
    }
    return entry, PipelineEvaluation.of(result, grasps.instances)


def _valid_gts(gts: Any) -> list[tuple[int, Any]]:
    return [(i, g) for i, g in enumerate(gts) if g.visib_fract is None or g.visib_fract >= 0.1]


_NO_GRASPS = "the pipeline plans no grasps"


class _GraspChecker:
    """Judges the recorded grasps of one pipeline on the GT-posed meshes (caches each model's samples)."""

    def __init__(self, gripper: ParallelGripper, plans_grasps: bool) -> None:
        self.gripper = gripper
        self.plans_grasps = plans_grasps
        self.samples: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def outcome(
        self, rec: Mapping[str, Any], gt: Any, model: ObjectModel, centre: np.ndarray, gravity: np.ndarray
    ) -> tuple[bool | None, str]:
        """(success, reason) of the grasp the record plans for GT instance ``gt``; None: no grasps at all."""
        if not self.plans_grasps:
            return None, _NO_GRASPS
        grasps = [g for g in rec.get("grasps", []) if g["obj_id"] == gt.obj_id]
        if not grasps:
            return False, "no grasp planned for this object"
        return self.check(_best_grasp(grasps, centre), model, gt, gravity)

    def check(self, best: Mapping[str, Any], model: ObjectModel, gt: Any, gravity: np.ndarray) -> tuple[bool, str]:
        """(success, reason) of the grasp record ``best`` on GT instance ``gt``."""
        from posekit.datasets.models import sample_points
        from posekit.types import Grasp

        if gt.obj_id not in self.samples:
            self.samples[gt.obj_id] = sample_points(model, 20000, np.random.default_rng(gt.obj_id))
        pts, normals = self.samples[gt.obj_id]
        grasp = Grasp(
            obj_id=best["obj_id"],
            cam_from_gripper=np.asarray(best["cam_from_gripper"]),
            approach=np.asarray(best["approach"]),
            width=best["width"],
            score=best["score"],
            pre_grasp_cam_from_gripper=np.asarray(best["pre_grasp_cam_from_gripper"]),
            kind=best.get("kind", "parallel"),
        )
        outcome = check_grasp(
            grasp, model, gt.cam_from_obj, gravity, points_obj=pts, normals_obj=normals, gripper=self.gripper
        )
        return bool(outcome.success), outcome.reason


def _best_grasp(grasps: Sequence[Mapping[str, Any]], centre: np.ndarray) -> Mapping[str, Any]:
    """The best-scoring grasp among those within 2 cm of the one nearest ``centre`` (3,)."""
    nearest = min(np.linalg.norm(np.asarray(g["cam_from_gripper"])[:3, 3] - centre) for g in grasps)
    close = [g for g in grasps if np.linalg.norm(np.asarray(g["cam_from_gripper"])[:3, 3] - centre) <= nearest + 0.02]
    return max(close, key=lambda g: g["score"])


def _placement(rec: Mapping[str, Any], gt: Any, model: ObjectModel, centre: np.ndarray) -> tuple[bool, str]:
    """(success, reason): the estimated pose of ``gt``'s object nearest its centre (3,), checked in the slot."""
    poses = [p for p in rec.get("poses", []) if p["obj_id"] == gt.obj_id]
    if not poses:
        return False, "no pose estimated for this object"
    est = min(poses, key=lambda p: np.linalg.norm(np.asarray(p["cam_from_obj"])[:3, 3] - centre))
    placed = check_placement(np.asarray(est["cam_from_obj"]), gt.cam_from_obj, model, SLOT_CLEARANCE_M)
    return bool(placed.success), placed.reason


def _instance_outcome(
    rec: Mapping[str, Any],
    key: tuple[int, int],
    index: int,
    gt: Any,
    model: ObjectModel | None,
    gravity: np.ndarray,
    checker: _GraspChecker,
) -> InstanceOutcome:
    """The outcome of valid GT instance ``index`` of frame ``key`` (gravity (3,) in the camera frame)."""
    if model is None:
        why = f"no model for obj_id {gt.obj_id}"
        g_ok, g_why = (False, why) if checker.plans_grasps else (None, _NO_GRASPS)
        return InstanceOutcome(key, index, gt.obj_id, g_ok, g_why, False, why)
    centre = gt.cam_from_obj[:3, :3] @ model.center + gt.cam_from_obj[:3, 3]
    p_ok, p_why = _placement(rec, gt, model, centre)
    g_ok, g_why = checker.outcome(rec, gt, model, centre, gravity)
    return InstanceOutcome(key, index, gt.obj_id, g_ok, g_why, p_ok, p_why)


def grasp_outcomes(
    records: Sequence[Mapping[str, Any]],
    images: Mapping[tuple[int, int], tuple[EvalImage, Any, Any]],
    models: Mapping[int, ObjectModel],
    *,
    gripper: ParallelGripper | None = None,
) -> GraspOutcomes:
    """Grasp and slot-placement outcomes of the valid GT instances, and their rates (a miss is a failure).

    Each instance takes the best-scoring grasp of its object near its centre, checked on the
    GT-posed mesh, and the estimated pose nearest its centre, checked in the 2 mm slot.
    """
    plans_grasps = any(rec.get("grasps") for rec in records if (rec["scene_id"], rec["im_id"]) in images)
    checker = _GraspChecker(gripper or ParallelGripper(), plans_grasps)
    instances = []
    for rec in records:
        key = (rec["scene_id"], rec["im_id"])
        if key not in images:
            continue
        _, gts, base_from_cam = images[key]
        gravity = gravity_from_extrinsics(base_from_cam)
        for index, gt in _valid_gts(gts):
            instances.append(_instance_outcome(rec, key, index, gt, models.get(gt.obj_id), gravity, checker))
    n_valid = len(instances)
    if n_valid == 0:
        return GraspOutcomes(None, None, "no valid ground-truth instance was evaluated", instances)
    placement = sum(o.placement_ok for o in instances) / n_valid
    if not plans_grasps:
        return GraspOutcomes(None, placement, _NO_GRASPS, instances)
    return GraspOutcomes(sum(o.grasp_ok is True for o in instances) / n_valid, placement, None, instances)
