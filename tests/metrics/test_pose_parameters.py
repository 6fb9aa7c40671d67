"""Paper 003's pose-parameter summary: one estimate per target, ratios over all targets."""

from __future__ import annotations

import pytest

from posekit.metrics.pose_parameters import pose_parameter_summary


def _est(im: int, gt: int | None, score: float, re: float, te_mm: float, box: float) -> dict:
    return {"scene_id": 0, "im_id": im, "obj_id": 1, "gt_index": gt, "score": score, "re_deg": re,
            "te_m": te_mm / 1e3, "box_px": box}  # fmt: skip


def test_the_best_scored_estimate_of_each_target_counts_and_missing_targets_fail() -> None:
    records = [
        _est(0, 0, 0.9, 3.0, 8.0, 4.0),
        _est(0, 0, 0.5, 50.0, 90.0, 60.0),  # a worse duplicate of the same target: ignored
        _est(1, 0, 0.7, 12.0, 15.0, 12.0),
        _est(2, None, 0.8, 1.0, 1.0, 1.0),  # no GT of its object in the image: not a target's estimate
        {**_est(3, 0, 0.8, 1.0, 1.0, 1.0), "gt_valid": False},  # a GT too little visible to be a target
    ]
    s = pose_parameter_summary(records, n_targets=4)  # two targets have no estimate at all
    assert s["matched"] == 2 and s["n_targets"] == 4
    assert s["re_deg_median"] == pytest.approx(7.5) and s["te_mm_median"] == pytest.approx(11.5)
    assert s["box_px_median"] == pytest.approx(8.0)
    assert s["below"]["re_deg"] == {"5": 0.25, "10": 0.25, "20": 0.5}
    assert s["below"]["te_mm"] == {"10": 0.25, "20": 0.5, "50": 0.5}
    assert s["below"]["box_px"] == {"5": 0.25, "10": 0.25, "20": 0.5}


def test_no_estimates_and_no_targets() -> None:
    s = pose_parameter_summary([], n_targets=3)
    assert s["re_deg_median"] is None and s["below"]["re_deg"]["10"] == 0.0
    assert pose_parameter_summary([], n_targets=0)["below"]["te_mm"]["20"] is None
