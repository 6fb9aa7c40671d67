"""Paper 004's LINEMOD baseline on ``chair-parts`` frames: detection at IoU 0.5 / 0.9, false positives, poses, timings.

Run ``.venv/bin/python benchmarks/exp_paper004_linemod.py [--frames 5] [--seed 7]``. It renders
frame 0 of scenes 0..N-1 of ``Synthesizer("chair-parts", seed)`` (1.5–2.1 m, Kinect v1 noise,
clutter), trains ``detectors.linemod`` with the params of ``pipelines/baseline_linemod.yaml``
and reports, over the GT instances:

* **detection**: whether a detection of the right object overlaps the instance at IoU ≥ 0.5 and
  ≥ 0.9 (paper 004's criteria), and the false positives (detections matched one-to-one to no GT
  of their object at IoU ≥ 0.5, greedily by score);
* **poses**: the rotation error (geodesic, over the model's symmetries) and the error of the
  object centre of the matched detections' ``extra["cam_from_obj"]``, and of
  ``estimators.linemod`` searching each GT box (the ``_gt`` twin's pose), each before and after
  the pipeline's ``refiners.open3d_icp`` node;
* **time**: training per object and the detector's matching per frame (after training).

Results go to ``benchmarks/results/paper004_linemod.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from posekit.config import read_yaml
from posekit.datasets.synth.synthesizer import Synthesizer
from posekit.metrics.detection import box_iou, match_detections
from posekit.metrics.pose_errors import re_deg
from posekit.plugins.detectors.linemod import LinemodDetector
from posekit.plugins.estimators.linemod import LinemodEstimator
from posekit.plugins.refiners.open3d_icp import Open3dICP
from posekit.types import Detection, Frame, ObjectModel, PoseHypothesis

ROOT = Path(__file__).resolve().parents[1]


def _errors(model: ObjectModel, pose: np.ndarray, gt_pose: np.ndarray) -> tuple[float, float]:
    """(rotation error deg over the discrete symmetries, object-centre error m)."""
    syms = np.stack([np.eye(4), *model.symmetries_discrete])
    rot = float(re_deg(pose[:3, :3], gt_pose[:3, :3], syms))
    centre = np.linalg.norm(pose[:3, :3] @ model.center + pose[:3, 3] - gt_pose[:3, :3] @ model.center - gt_pose[:3, 3])
    return rot, float(centre)


def _summary(errors: list[tuple[float, float]]) -> dict[str, float | int | None]:
    """Median rotation (deg) and centre (cm) errors and the shares within 15° and 2 cm."""
    if not errors:
        return {"n": 0}
    r, c = np.asarray(errors, dtype=np.float64).T
    return {
        "n": len(r),
        "median_rot_deg": float(np.median(r)),
        "median_centre_cm": float(100 * np.median(c)),
        "rot_within_15deg": float(np.mean(r <= 15.0)),
        "centre_within_2cm": float(np.mean(c <= 0.02)),
    }


def _refined_errors(
    refiner: Open3dICP, frame: Frame, hyps: list[PoseHypothesis], gts: list[Any], models: dict[int, ObjectModel]
) -> list[tuple[float, float]]:
    """Errors of the refined hypotheses; ``gts[i]`` is the GT instance of ``hyps[i]``."""
    refined = refiner.refine(frame=frame, hypotheses=hyps, models=models)
    return [_errors(models[h.obj_id], h.cam_from_obj, g.cam_from_obj) for h, g in zip(refined, gts, strict=True)]


def _gt_box_errors(
    estimator: LinemodEstimator, refiner: Open3dICP, frame: Frame, models: dict[int, ObjectModel]
) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """(errors of the estimator's box search, errors after the refiner) on the GT boxes and masks (the _gt twin)."""
    gts = list(frame.gt or ())
    boxes = [Detection(obj_id=g.obj_id, score=1.0, bbox_xyxy=g.bbox_visib_xyxy, mask=g.mask_visib) for g in gts]
    bare = frame.without_gt()
    hyps = estimator.estimate(frame=bare, detections=boxes, models=models)
    matched = [gts[next(i for i, b in enumerate(boxes) if b is h.detection)] for h in hyps]
    raw = [_errors(models[h.obj_id], h.cam_from_obj, g.cam_from_obj) for h, g in zip(hyps, matched, strict=True)]
    return raw, _refined_errors(refiner, bare, hyps, matched, models)


def _run(
    detector: LinemodDetector,
    nodes: tuple[LinemodEstimator, Open3dICP] | None,
    syn: Synthesizer,
    frames: list[Frame],
) -> dict[str, Any]:
    """One detector configuration (with ``nodes``: the pipeline's estimator and refiner too) over the frames."""
    train = {}
    for model in syn.models.values():
        bank = detector.params.templates(model, frames[0].intrinsics)
        train[model.name] = {"templates": len(bank), "seconds": round(bank.train_seconds, 2)}
        print(f"trained {model.name}: {len(bank)} templates in {bank.train_seconds:.1f} s", flush=True)
    n_gt = hit50 = hit90 = fp = n_det = 0
    errs: dict[str, list[tuple[float, float]]] = {"det": [], "det_icp": [], "box": [], "box_icp": []}
    seconds = []
    for frame in frames:
        start = time.perf_counter()
        dets = detector.detect(frame=frame.without_gt(), models=syn.models)
        seconds.append(time.perf_counter() - start)
        gts = list(frame.gt or ())
        gt_boxes = np.stack([g.bbox_visib_xyxy for g in gts])
        n_gt += len(gts)
        n_det += len(dets)
        for g in gts:
            ious = [box_iou(d.bbox_xyxy[None], g.bbox_visib_xyxy[None])[0, 0] for d in dets if d.obj_id == g.obj_id]
            hit50 += int(bool(ious) and max(ious) >= 0.5)
            hit90 += int(bool(ious) and max(ious) >= 0.9)
        if dets:
            boxes = np.stack([d.bbox_xyxy for d in dets])
            matched = match_detections(
                boxes, [d.score for d in dets], [d.obj_id for d in dets], gt_boxes, [g.obj_id for g in gts], 0.5
            )
            fp += int(np.sum(matched < 0))
            hits = [(d, gts[m]) for d, m in zip(dets, matched, strict=True) if m >= 0]
            for d, g in hits:
                errs["det"].append(_errors(syn.models[d.obj_id], np.asarray(d.extra["cam_from_obj"]), g.cam_from_obj))
            if nodes is not None and hits:
                hyps = nodes[0].estimate(frame=frame.without_gt(), detections=[d for d, _ in hits], models=syn.models)
                errs["det_icp"] += _refined_errors(nodes[1], frame.without_gt(), hyps, [g for _, g in hits], syn.models)
        if nodes is not None:
            raw, refined = _gt_box_errors(nodes[0], nodes[1], frame, syn.models)
            errs["box"] += raw
            errs["box_icp"] += refined
        print(f"frame {frame.frame_id}: {len(dets)} detections in {seconds[-1]:.2f} s", flush=True)
    return {
        "detector_params": detector.describe(),
        "gt_instances": n_gt,
        "detected_iou50": hit50,
        "detected_iou90": hit90,
        "detections": n_det,
        "false_positives_iou50": fp,
        "detector_poses": _summary(errs["det"]),
        "detector_poses_after_icp": _summary(errs["det_icp"]) if nodes is not None else None,
        "gt_box_poses": {**_summary(errs["box"]), "boxes": n_gt} if nodes is not None else None,
        "gt_box_poses_after_icp": _summary(errs["box_icp"]) if nodes is not None else None,
        "train": train,
        "match_seconds_per_frame_median": float(np.median(seconds)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5, help="scenes (frame 0 of each)")
    ap.add_argument("--seed", type=int, default=7, help="synthesizer seed")
    ap.add_argument(
        "--variants",
        default="[{}]",
        help="JSON list of overrides of the detector's pipeline params, one run each (training shared)",
    )
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/paper004_linemod.json")
    args = ap.parse_args()
    nodes = read_yaml(ROOT / "pipelines/baseline_linemod.yaml")["nodes"]
    syn = Synthesizer("chair-parts", seed=args.seed)
    frames = [syn.render(i, 0).frame for i in range(args.frames)]
    stages = (LinemodEstimator(nodes["init"].get("params", {})), Open3dICP(nodes["refine"].get("params", {})))
    results = []
    for k, overrides in enumerate(json.loads(args.variants)):
        detector = LinemodDetector({**nodes["detect"].get("params", {}), **overrides})
        results.append(_run(detector, stages if k == 0 else None, syn, frames))
        results[-1].update({"frames": args.frames, "seed": args.seed, "detector_overrides": overrides})
        print(json.dumps(results[-1], indent=2), flush=True)
    result = results[0] if len(results) == 1 else {"variants": results}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
