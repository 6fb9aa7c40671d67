"""2-D detection metrics: box IoU, TP/FP/FN at IoU thresholds, average precision.

Boxes are ``xyxy`` in pixels (continuous coordinates, no "+1"). A detection matches a GT box of
its class at ``IoU >= threshold`` (defaults 0.5 and 0.9, paper 004), greedily by decreasing score;
AP uses all-point interpolation (bop_toolkit's ``score.calc_ap``) or COCO's 101 points
(``interpolation="coco101"``). Details: ``docs/methods/metrics.md``.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from posekit.errors import InputError
from posekit.types import Detection, GroundTruthInstance

__all__ = [
    "DetectionImage",
    "DetectionResult",
    "average_precision",
    "box_iou",
    "evaluate_detections",
    "match_detections",
]

Interpolation = Literal["all_point", "coco101"]


def _boxes(name: str, boxes: Any) -> np.ndarray:
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 4))
    if arr.ndim == 1 and arr.shape[0] == 4:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise InputError(f"{name}: expected boxes of shape (N, 4) xyxy, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: contains non-finite values")
    if np.any(arr[:, 2] < arr[:, 0]) or np.any(arr[:, 3] < arr[:, 1]):
        bad = int(np.flatnonzero((arr[:, 2] < arr[:, 0]) | (arr[:, 3] < arr[:, 1]))[0])
        raise InputError(f"{name}[{bad}]: expected x0 ≤ x1 and y0 ≤ y1, got {arr[bad].tolist()}")
    return arr


def box_iou(boxes_a: Any, boxes_b: Any) -> np.ndarray:
    """Pairwise intersection over union of axis-aligned boxes.

    Args:
        boxes_a: (N, 4) xyxy px.
        boxes_b: (M, 4) xyxy px.

    Returns:
        (N, M) IoU in [0, 1]; 0 where the union is empty (two degenerate boxes).
    """
    a = _boxes("boxes_a", boxes_a)
    b = _boxes("boxes_b", boxes_b)
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(hi - lo, 0.0, None).prod(axis=-1)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    return iou


def match_detections(
    det_boxes: Any,
    det_scores: Any,
    det_labels: Sequence[Hashable],
    gt_boxes: Any,
    gt_labels: Sequence[Hashable],
    iou_threshold: float,
) -> np.ndarray:
    """Greedy per-class matching of one image's detections to its GT boxes.

    Args:
        det_boxes: (N, 4) xyxy; det_scores: (N,); det_labels: N class labels (obj ids or names).
        gt_boxes: (M, 4) xyxy; gt_labels: M class labels.
        iou_threshold: a match needs ``IoU >= iou_threshold``.

    Returns:
        (N,) int: the GT index matched to each detection, -1 for a false positive.
    """
    db = _boxes("det_boxes", det_boxes)
    gb = _boxes("gt_boxes", gt_boxes)
    scores = np.asarray(det_scores, dtype=np.float64).reshape(-1)
    if len(scores) != len(db) or len(det_labels) != len(db) or len(gt_labels) != len(gb):
        raise InputError(
            f"match_detections: {len(db)} boxes, {len(scores)} scores and {len(det_labels)} labels "
            f"for detections; {len(gb)} boxes and {len(gt_labels)} labels for GT"
        )
    out = np.full(len(db), -1, dtype=np.int64)
    if len(db) == 0 or len(gb) == 0:
        return out
    # Labels may be ints or names: map them to integer codes, then compare codes vectorised.
    codes: dict[Hashable, int] = {}
    det_code = np.array([codes.setdefault(x, len(codes)) for x in det_labels])
    gt_code = np.array([codes.setdefault(x, len(codes)) for x in gt_labels])
    iou = np.where(det_code[:, None] == gt_code[None, :], box_iou(db, gb), -1.0)
    taken = np.zeros(len(gb), dtype=bool)
    for d in np.argsort(-scores, kind="stable"):  # detections in score order
        cand = np.where(taken, -1.0, iou[d])
        g = int(cand.argmax())  # highest IoU, first GT on ties
        if cand[g] >= iou_threshold and cand[g] >= 0:
            taken[g] = True
            out[d] = g
    return out


def average_precision(tp: Any, scores: Any, n_gt: int, interpolation: Interpolation = "all_point") -> float | None:
    """Average precision of a ranked list of detections of one class.

    Args:
        tp: (N,) bool, whether each detection is a true positive.
        scores: (N,) confidences; the list is ranked by decreasing score (stable on ties).
        n_gt: number of GT instances of the class.
        interpolation: "all_point" (VOC 2010+, bop_toolkit ``calc_ap``) or "coco101".

    Returns:
        AP in [0, 1], or None when ``n_gt == 0`` (undefined).
    """
    if n_gt <= 0:
        return None
    tp_arr = np.asarray(tp, dtype=bool).reshape(-1)
    sc = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(tp_arr) != len(sc):
        raise InputError(f"average_precision: {len(tp_arr)} flags for {len(sc)} scores")
    if len(tp_arr) == 0:
        return 0.0
    order = np.argsort(-sc, kind="stable")
    ctp = np.cumsum(tp_arr[order])
    cfp = np.cumsum(~tp_arr[order])
    rec = ctp / float(n_gt)
    pre = ctp / (ctp + cfp)
    mrec = np.concatenate(([0.0], rec, [1.0]))
    mpre = np.concatenate(([0.0], pre, [0.0]))
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]  # precision envelope from the right
    if interpolation == "all_point":
        i = np.flatnonzero(mrec[1:] != mrec[:-1]) + 1
        return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]))
    if interpolation == "coco101":
        rts = np.linspace(0.0, 1.0, 101)
        # Max precision at recall >= rt: mrec is sorted and ends at 1, mpre is non-increasing,
        # so it is the envelope at the first index with mrec >= rt.
        idx = np.searchsorted(mrec, rts, side="left")
        return float(mpre[idx].mean())
    raise InputError(f"average_precision: interpolation must be 'all_point' or 'coco101', got {interpolation!r}")


@dataclass(frozen=True, eq=False)
class DetectionImage:
    """Detections and GT boxes of one image.

    Attributes:
        det_boxes: (N, 4) xyxy px; det_scores: (N,); det_labels: N labels (obj_id or name).
        gt_boxes: (M, 4) xyxy px; gt_labels: M labels.
        image_id: free-form id, for reports.
    """

    det_boxes: np.ndarray
    det_scores: np.ndarray
    det_labels: Sequence[Hashable]
    gt_boxes: np.ndarray
    gt_labels: Sequence[Hashable]
    image_id: Any = None

    @classmethod
    def from_objects(
        cls,
        detections: Sequence[Detection],
        gts: Sequence[GroundTruthInstance],
        image_id: Any = None,
    ) -> DetectionImage:
        """From posekit :class:`Detection` objects and GT instances with ``bbox_visib_xyxy``.

        A detection's label is its ``obj_id`` when set, else its ``label``. GT instances without a
        visible box are skipped (they cannot be matched by box).
        """
        boxes = [g.bbox_visib_xyxy for g in gts if g.bbox_visib_xyxy is not None]
        return cls(
            det_boxes=np.array([d.bbox_xyxy for d in detections]).reshape(-1, 4),
            det_scores=np.array([d.score for d in detections], dtype=np.float64),
            det_labels=[d.obj_id if d.obj_id is not None else d.label for d in detections],
            gt_boxes=np.array(boxes).reshape(-1, 4),
            gt_labels=[g.obj_id for g in gts if g.bbox_visib_xyxy is not None],
            image_id=image_id,
        )


@dataclass
class DetectionResult:
    """Detection scores at each IoU threshold (keys are the thresholds).

    Attributes:
        tp, fp, fn: counts over all images and classes.
        precision, recall: ``tp / (tp + fp)`` and ``tp / (tp + fn)``, None when undefined.
        ap_per_class: label -> AP (None for a class without GT).
        mean_ap: mean of the defined per-class APs, None if there is none.
        interpolation: the AP interpolation used.
        reasons: ``"<metric>@<thr>"`` -> why a value is None.
    """

    tp: dict[float, int] = field(default_factory=dict)
    fp: dict[float, int] = field(default_factory=dict)
    fn: dict[float, int] = field(default_factory=dict)
    precision: dict[float, float | None] = field(default_factory=dict)
    recall: dict[float, float | None] = field(default_factory=dict)
    ap_per_class: dict[float, dict[Hashable, float | None]] = field(default_factory=dict)
    mean_ap: dict[float, float | None] = field(default_factory=dict)
    interpolation: str = "all_point"
    reasons: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (thresholds and labels as strings)."""
        return {
            f"{thr:g}": {
                "tp": self.tp[thr],
                "fp": self.fp[thr],
                "fn": self.fn[thr],
                "precision": self.precision[thr],
                "recall": self.recall[thr],
                "mean_ap": self.mean_ap[thr],
                "ap_per_class": {str(k): v for k, v in self.ap_per_class[thr].items()},
            }
            for thr in self.tp
        } | {"interpolation": self.interpolation, "reasons": self.reasons}


def _as_detection_image(k: int, img: Any) -> DetectionImage:
    if isinstance(img, DetectionImage):
        return img
    if isinstance(img, Mapping):
        try:
            return DetectionImage(**dict(img))
        except TypeError as exc:
            raise InputError(f"images[{k}]: {exc}") from exc
    raise InputError(f"images[{k}]: expected a DetectionImage or a mapping, got {type(img).__name__}")


def evaluate_detections(
    images: Iterable[DetectionImage | Mapping[str, Any]],
    iou_thresholds: Sequence[float] = (0.5, 0.9),
    interpolation: Interpolation = "all_point",
) -> DetectionResult:
    """TP/FP/FN, precision, recall and AP at each IoU threshold.

    Args:
        images: per-image detections and GT (:class:`DetectionImage` or mappings of its fields).
        iou_thresholds: IoU thresholds (a match needs IoU ≥ threshold).
        interpolation: AP interpolation, "all_point" (default) or "coco101".

    Returns:
        The scores per threshold.
    """
    imgs = [_as_detection_image(k, im) for k, im in enumerate(images)]
    res = DetectionResult(interpolation=interpolation)
    for thr in (float(t) for t in iou_thresholds):
        tp_flags: dict[Hashable, list[np.ndarray]] = {}
        score_lists: dict[Hashable, list[np.ndarray]] = {}
        n_gt: dict[Hashable, int] = {}
        tp = fp = fn = 0
        for img in imgs:
            m = match_detections(img.det_boxes, img.det_scores, img.det_labels, img.gt_boxes, img.gt_labels, thr)
            scores = np.asarray(img.det_scores, dtype=np.float64).reshape(-1)
            tp += int((m >= 0).sum())
            fp += int((m < 0).sum())
            fn += len(img.gt_labels) - int((m >= 0).sum())
            for lab in img.gt_labels:
                n_gt[lab] = n_gt.get(lab, 0) + 1
            labels = list(img.det_labels)
            for lab in set(labels):
                sel = np.array([x == lab for x in labels], dtype=bool)
                tp_flags.setdefault(lab, []).append(m[sel] >= 0)
                score_lists.setdefault(lab, []).append(scores[sel])
        res.tp[thr], res.fp[thr], res.fn[thr] = tp, fp, fn
        res.precision[thr] = tp / (tp + fp) if tp + fp else None
        res.recall[thr] = tp / (tp + fn) if tp + fn else None
        if tp + fp == 0:
            res.reasons[f"precision@{thr:g}"] = "no detections"
        if tp + fn == 0:
            res.reasons[f"recall@{thr:g}"] = "no ground-truth boxes"
        aps: dict[Hashable, float | None] = {}
        for lab in set(n_gt) | set(tp_flags):
            flags = np.concatenate(tp_flags.get(lab, [np.zeros(0, dtype=bool)]))
            sc = np.concatenate(score_lists.get(lab, [np.zeros(0)]))
            aps[lab] = average_precision(flags, sc, n_gt.get(lab, 0), interpolation)
        res.ap_per_class[thr] = aps
        defined = [v for v in aps.values() if v is not None]
        res.mean_ap[thr] = float(np.mean(defined)) if defined else None
        if not defined:
            res.reasons[f"mean_ap@{thr:g}"] = "no class has ground-truth boxes"
    return res
