"""Paper 003's pose-parameter errors (§3.5): geodesic rotation, translation and 3-D box-corner reprojection.

A model-free method cannot be scored by ADD-like surface distances in the paper, so it reports
the rotation error (eq. 1), the translation error (eq. 2), the mean reprojection error of the
eight 3-D box corners (eq. 3) and the *below-threshold ratio*: the share of cases whose error
is below a threshold. posekit takes the errors symmetry-aware (a bowl turned about its axis is
the same pose) and counts the ratios over the BOP targets, a target without an estimate counting
as a failure; each target's estimate is its best-scored one (:func:`pose_parameter_summary`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["BOX_THRESHOLDS_PX", "RE_THRESHOLDS_DEG", "TE_THRESHOLDS_MM", "pose_parameter_summary"]

#: Thresholds of the below-threshold ratios: rotation (deg), translation (mm), box corners (px).
RE_THRESHOLDS_DEG = (5.0, 10.0, 20.0)
TE_THRESHOLDS_MM = (10.0, 20.0, 50.0)
BOX_THRESHOLDS_PX = (5.0, 10.0, 20.0)


def _best_per_target(per_estimate: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The highest-scored estimate matched to each GT instance (scene, image, object, GT index)."""
    best: dict[tuple[int, int, int, int], Mapping[str, Any]] = {}
    for e in per_estimate:
        if e.get("gt_index") is None or e.get("re_deg") is None or e.get("gt_valid") is False:
            continue  # no GT of its object, or one that is not a target (too little of it visible)
        key = (int(e["scene_id"]), int(e["im_id"]), int(e["obj_id"]), int(e["gt_index"]))
        if key not in best or e["score"] > best[key]["score"]:
            best[key] = e
    return list(best.values())


def _ratios(values: np.ndarray, thresholds: Sequence[float], n_targets: int) -> dict[str, float | None]:
    if n_targets <= 0:
        return {f"{t:g}": None for t in thresholds}
    return {f"{t:g}": float(np.count_nonzero(values < t) / n_targets) for t in thresholds}


def pose_parameter_summary(per_estimate: Sequence[Mapping[str, Any]], n_targets: int) -> dict[str, Any]:
    """Medians and below-threshold ratios of the per-estimate records of :func:`~posekit.metrics.recall.evaluate_bop19`.

    Returns:
        ``re_deg_median``, ``te_mm_median``, ``box_px_median`` (None without a matched estimate),
        ``below``: {``re_deg``, ``te_mm``, ``box_px``} → {threshold: share of the ``n_targets``},
        and ``matched``: the targets with an estimate.
    """
    best = _best_per_target(per_estimate)
    re = np.array([e["re_deg"] for e in best], dtype=float)
    te = np.array([1e3 * e["te_m"] for e in best], dtype=float)
    box = np.array([e["box_px"] for e in best if e.get("box_px") is not None], dtype=float)

    def median(values: np.ndarray) -> float | None:
        return float(np.median(values)) if len(values) else None

    return {
        "re_deg_median": median(re),
        "te_mm_median": median(te),
        "box_px_median": median(box),
        "below": {
            "re_deg": _ratios(re, RE_THRESHOLDS_DEG, n_targets),
            "te_mm": _ratios(te, TE_THRESHOLDS_MM, n_targets),
            "box_px": _ratios(box, BOX_THRESHOLDS_PX, n_targets),
        },
        "matched": len(best),
        "n_targets": int(n_targets),
    }
