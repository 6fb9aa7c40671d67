"""From prediction records (``predictions.jsonl``) or a BOP results CSV to ``metrics.json`` entries.

One pipeline's entry has the schema the checks read::

    {"AR", "AR_VSD", "AR_MSSD", "AR_MSPD", "add_s_recall", "add_recall", "te_mm_median",
     "re_deg_median", "det": {"tp", "fp", "fn"}, "grasp_success_rate",
     "time_ms": {"frame_median", "object_median", "stages": {NODE: median}}, "errors": int}

plus ``reasons`` (metric -> why it is null), ``det_iou`` (TP/FP/FN/AP at IoU 0.5 and 0.9),
``per_object`` and counts. A value that cannot be computed is ``null`` with a reason, never 0.
The times cover only the frames that ran with a known time. ``metrics.json`` is strict JSON
(:func:`write_metrics_json`): never NaN or Infinity.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from posekit.geometry.frames import gravity_from_extrinsics
from posekit.metrics.detection import DetectionImage, evaluate_detections
from posekit.metrics.grasp import ParallelGripper, check_grasp, check_placement
from posekit.metrics.recall import EvalEstimate, EvalImage, EvalResult, evaluate_bop19
from posekit.types import FrameId, ObjectModel

__all__ = [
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


def load_eval_images(dataset: Any, keys: Sequence[FrameId]) -> dict[tuple[int, int], tuple[EvalImage, Any, Any]]:
    """(scene_id, im_id) -> (EvalImage with depth, GT instances, base_from_cam) for the readable frames."""
    from posekit.errors import DatasetError, InputError

    out = {}
    for key in keys:
        try:
            frame = dataset.frame(key, load_masks=False)
        except (DatasetError, InputError):
            continue  # the run recorded this frame's error
        if frame.gt is None:
            continue
        out[(key.scene_id, key.im_id)] = (EvalImage.from_frame(frame), frame.gt, frame.base_from_cam)
    return out


def _median_ms(values: list[float]) -> float | None:
    return float(np.median(values)) * 1e3 if values else None


def known_seconds(value: Any) -> bool:
    """Whether a frame time was measured: None, a negative time (BOP's -1) or nan/inf is unknown."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value >= 0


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


def evaluate_pipeline(
    records: Sequence[Mapping[str, Any]],
    images: Mapping[tuple[int, int], tuple[EvalImage, Any, Any]],
    models: Mapping[int, ObjectModel],
    *,
    targets: Sequence[Mapping[str, Any]] | None = None,
    with_detections: bool = True,
    gripper: ParallelGripper | None = None,
) -> tuple[dict[str, Any], EvalResult]:
    """The ``metrics.json`` entry of one pipeline, and the full :class:`EvalResult`."""
    reasons: dict[str, str] = {}
    keys = {(r["scene_id"], r["im_id"]) for r in records}
    eval_images = [images[k][0] for k in sorted(keys) if k in images]
    estimates = [
        EvalEstimate(
            scene_id=r["scene_id"],
            im_id=r["im_id"],
            obj_id=p["obj_id"],
            score=p["score"],
            cam_from_obj=np.asarray(p["cam_from_obj"], dtype=float),
        )
        for r in records
        if (r["scene_id"], r["im_id"]) in images
        for p in r.get("poses", [])
    ]
    if targets is not None:
        targets = [t for t in targets if (t["scene_id"], t["im_id"]) in images and (t["scene_id"], t["im_id"]) in keys]
    result = evaluate_bop19(eval_images, estimates, models, targets=targets)
    for metric, why in result.reasons.items():
        reasons[_ENTRY_KEYS.get(metric, metric)] = why
    errors_per_est = [e for e in result.per_estimate if e.get("gt_index") is not None]
    te = [e["te_m"] * 1e3 for e in errors_per_est if e.get("te_m") is not None]
    re = [e["re_deg"] for e in errors_per_est if e.get("re_deg") is not None]
    if not te:
        reasons["te_mm_median"] = reasons["re_deg_median"] = "no estimate of an object present in its image"
    det = det_full = None
    if with_detections:
        det, det_full, why = _detection_scores(records, images)
        if why:
            reasons["det"] = why
    else:
        reasons["det"] = "the results CSV has no detections"
    grasp_rate, placement_rate, grasp_why = grasp_outcomes(records, images, models, gripper=gripper)
    if grasp_why:
        reasons["grasp_success_rate"] = grasp_why
    if placement_rate is None:
        reasons["placement_success_rate"] = "no estimate of an object present in its image"
    entry = {
        "AR": result.ar,
        "AR_VSD": result.ar_vsd,
        "AR_MSSD": result.ar_mssd,
        "AR_MSPD": result.ar_mspd,
        "add_s_recall": result.adi_recall,
        "add_recall": result.add_recall,
        "te_mm_median": float(np.median(te)) if te else None,
        "re_deg_median": float(np.median(re)) if re else None,
        "det": det,
        "det_iou": det_full,
        "grasp_success_rate": grasp_rate,
        "placement_success_rate": placement_rate,
        "time_ms": timing_ms(records),
        "errors": sum(1 for r in records if r.get("errors")),
        "frames": len(records),
        "n_targets": result.n_targets,
        "n_estimates": result.n_estimates,
        "per_object": {
            str(obj): {k: v for k, v in scores.items() if k in ("ar", "ar_vsd", "ar_mssd", "ar_mspd", "adi_recall")}
            for obj, scores in result.per_object.items()
        },
        "reasons": reasons,
    }
    return entry, result


def _valid_gts(gts: Any) -> list[tuple[int, Any]]:
    return [(i, g) for i, g in enumerate(gts) if g.visib_fract is None or g.visib_fract >= 0.1]


def grasp_outcomes(
    records: Sequence[Mapping[str, Any]],
    images: Mapping[tuple[int, int], tuple[EvalImage, Any, Any]],
    models: Mapping[int, ObjectModel],
    *,
    gripper: ParallelGripper | None = None,
) -> tuple[float | None, float | None, str | None]:
    """Grasp and slot-placement success rates over the valid GT instances (a miss is a failure).

    Each valid GT instance takes the best-scoring grasp (and pose) of its object whose position is
    nearest its centre; the grasp is checked on the GT-posed mesh (:mod:`posekit.metrics.grasp`)
    and the pose by the 2 mm slot. Returns (grasp rate, placement rate, reason the grasp rate is None).
    """
    from posekit.datasets.models import sample_points
    from posekit.types import Grasp

    gripper = gripper or ParallelGripper()
    samples: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    n_valid = grasp_ok = place_ok = 0
    any_grasp = False
    for rec in records:
        key = (rec["scene_id"], rec["im_id"])
        if key not in images:
            continue
        _, gts, base_from_cam = images[key]
        any_grasp |= bool(rec.get("grasps"))
        gravity = gravity_from_extrinsics(base_from_cam)
        for _, gt in _valid_gts(gts):
            n_valid += 1
            model = models.get(gt.obj_id)
            if model is None:
                continue
            centre = gt.cam_from_obj[:3, :3] @ model.center + gt.cam_from_obj[:3, 3]
            poses = [p for p in rec.get("poses", []) if p["obj_id"] == gt.obj_id]
            if poses:
                est = min(poses, key=lambda p: np.linalg.norm(np.asarray(p["cam_from_obj"])[:3, 3] - centre))
                place_ok += check_placement(
                    np.asarray(est["cam_from_obj"]), gt.cam_from_obj, model, SLOT_CLEARANCE_M
                ).success
            grasps = [g for g in rec.get("grasps", []) if g["obj_id"] == gt.obj_id]
            if not grasps:
                continue
            nearest = min(np.linalg.norm(np.asarray(g["cam_from_gripper"])[:3, 3] - centre) for g in grasps)
            close = [
                g for g in grasps if np.linalg.norm(np.asarray(g["cam_from_gripper"])[:3, 3] - centre) <= nearest + 0.02
            ]
            best = max(close, key=lambda g: g["score"])
            if gt.obj_id not in samples:
                samples[gt.obj_id] = sample_points(model, 20000, np.random.default_rng(gt.obj_id))
            pts, normals = samples[gt.obj_id]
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
                grasp, model, gt.cam_from_obj, gravity, points_obj=pts, normals_obj=normals, gripper=gripper
            )
            grasp_ok += outcome.success
    if n_valid == 0:
        return None, None, "no valid ground-truth instance was evaluated"
    placement = place_ok / n_valid
    if not any_grasp:
        return None, placement, "the pipeline plans no grasps"
    return grasp_ok / n_valid, placement, None
