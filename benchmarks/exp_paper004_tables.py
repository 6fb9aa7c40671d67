"""Paper 004 (PAPE) Tables I–III rebuilt on ``chair-parts``: detections of PAPE and the classical peers, pose errors.

Run ``.venv/bin/python benchmarks/exp_paper004_tables.py`` (``--frames-per-config 1`` for a quick
look, ``--methods PAPE LINEMOD`` for a subset). It writes ``benchmarks/results/paper004_tables.{md,json}``.

* **Table I** (scene configurations): frames of ``chair-parts`` (seeds 40 400–40 402, never used
  for tuning) chosen so that each has the paper's 7 / 6 / 6 objects, of which 1 / 1 / 2 are
  occluded (less than 90 % visible). The paper's scenes also had 1 / 3 / 3 parts "planar" (flat
  on the table) and the others askew against each other; every ``chair-parts`` part rests on the
  floor, most of them flat, so the number lying flat on their largest face is reported, not chosen.
* **Table II** (DO / TP / FP): every method's detections, a detection being the estimate's
  rendered silhouette box; a true positive overlaps an unmatched instance of its object at IoU
  ≥ 0.9 (the paper's criterion, §IV-A) — and, beside it, at IoU ≥ 0.5 (PASCAL's).
* **Table III** (pose errors): the mean distance between the estimated and true object centres
  per part class, for PAPE before and after ICP, on the instances found at IoU ≥ 0.5; the
  symmetry-aware rotation error beside it.

The methods are posekit pipelines: PAPE (``paper004_pape``), PAPE + ICP (``paper004_pape_icp``)
and the peers users reach for (``baseline_linemod``, ``baseline_ppf_icp``,
``baseline_fpfh_ransac``). The paper's own peers were PCL's RANSAC [10] and OUR-CVFH [12] and
Teney's model [3]; their rows are printed beside ours for reference.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from rich.progress import Progress

from posekit.datasets.synth import Synthesizer
from posekit.geometry.render import render_instance_masks
from posekit.metrics.detection import box_iou
from posekit.metrics.pose_errors import re_deg
from posekit.metrics.symmetry import symmetry_transforms
from posekit.runner import load_pipeline

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
CONFIGS = [(7, 1, 1), (6, 3, 1), (6, 3, 2)]  # (objects, planar, occluded): Table I
METHODS = {
    "PAPE": "paper004_pape",
    "PAPE + ICP": "paper004_pape_icp",
    "LINEMOD": "baseline_linemod",
    "PPF + ICP": "baseline_ppf_icp",
    "FPFH + RANSAC": "baseline_fpfh_ransac",
}
PAPER_TABLE2 = {
    "[12] OUR-CVFH": {"DO": (8, 4, 4), "TP": (2, 2, 0), "FP": (6, 2, 4)},
    "[10] RANSAC (SHOT)": {"DO": (5, 2, 2), "TP": (2, 1, 0), "FP": (3, 1, 2)},
    "[3] Teney": {"DO": (7, 6, 6), "TP": (1, 1, 2), "FP": (6, 5, 4)},
    "PAPE (paper)": {"DO": (7, 6, 4), "TP": (7, 5, 4), "FP": (0, 1, 0)},
}
PAPER_TABLE3_M = {"leg": (0.0075, 0.0665), "bottom": (0.0253, 0.0650), "back": (0.0479, 0.0500)}
PART_CLASS = {
    "chair_leg": "leg",
    "chair_seat": "bottom",
    "chair_back": "back",
    "board_long": "board",
    "board_wide": "board",
}
FIRST_SEED = 40_400
PLANAR_DEG = 20.0
OCCLUDED_BELOW = 0.9


def _planar(model, cam_from_obj: np.ndarray, up_cam: np.ndarray) -> bool:
    """Whether the part lies flat: its thinnest box axis within PLANAR_DEG of the vertical."""
    thin = np.eye(3)[int(np.argmin(model.bbox_size))]
    return abs(float(up_cam @ (cam_from_obj[:3, :3] @ thin))) > math.cos(math.radians(PLANAR_DEG))


def table1_frames(per_config: int, max_tries: int = 300) -> list[dict]:
    """Frames matching each Table I configuration (image 0 of successive scenes of one seed per configuration)."""
    chosen: list[dict] = []
    for ci, (n, _planar_paper, occluded) in enumerate(CONFIGS):
        synth = Synthesizer("chair-parts", seed=FIRST_SEED + ci, objects=n)
        for scene_id in range(max_tries):
            frame = synth.render(scene_id, 0).frame
            up = np.asarray(frame.base_from_cam)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
            flat = sum(_planar(synth.models[g.obj_id], g.cam_from_obj, up) for g in frame.gt)
            hidden = sum((g.visib_fract or 0.0) < OCCLUDED_BELOW for g in frame.gt)
            if len(frame.gt) == n and hidden == occluded:
                chosen.append({"config": ci, "seed": FIRST_SEED + ci, "scene_id": scene_id, "frame": frame,
                               "models": synth.models, "planar": int(flat)})  # fmt: skip
                print(f"configuration {ci + 1}: scene {scene_id} of seed {FIRST_SEED + ci}", flush=True)
                if sum(c["config"] == ci for c in chosen) == per_config:
                    break
    return chosen


def _boxes(frame, models, poses: list[tuple[int, np.ndarray]]) -> np.ndarray:
    """(n, 4) xyxy boxes of the rendered silhouettes of (obj_id, cam_from_obj) estimates (zeros: off-image)."""
    if not poses:
        return np.zeros((0, 4))
    masks = render_instance_masks(frame.intrinsics, [(models[o], P) for o, P in poses])
    out = np.zeros((len(poses), 4))
    for i, m in enumerate(masks):
        rows, cols = np.nonzero(m)
        if len(rows):
            out[i] = (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    return out


def match(frame, models, est: list[tuple[int, np.ndarray, float]]) -> dict:
    """DO, TP and FP at IoU 0.9 and 0.5, and the pose errors of the IoU-0.5 matches."""
    gt_boxes = _boxes(frame, models, [(g.obj_id, g.cam_from_obj) for g in frame.gt])
    order = sorted(range(len(est)), key=lambda i: -est[i][2])
    boxes = _boxes(frame, models, [(est[i][0], est[i][1]) for i in order])
    iou = box_iou(boxes, gt_boxes) if len(boxes) and len(gt_boxes) else np.zeros((len(boxes), len(gt_boxes)))
    out: dict = {"DO": len(est)}
    for thr in (0.9, 0.5):
        used: set[int] = set()
        errors = []
        for k, i in enumerate(order):
            obj, P, _ = est[i]
            cands = [(j, float(iou[k, j])) for j, g in enumerate(frame.gt) if g.obj_id == obj and j not in used]
            j, best = max(cands, key=lambda c: c[1], default=(-1, 0.0))
            if best >= thr:
                used.add(j)
                g, model = frame.gt[j], models[obj]
                centre_est = P[:3, :3] @ model.center + P[:3, 3]
                centre_gt = g.cam_from_obj[:3, :3] @ model.center + g.cam_from_obj[:3, 3]
                errors.append(
                    {
                        "part": PART_CLASS.get(model.name, model.name),
                        "centre_m": float(np.linalg.norm(centre_est - centre_gt)),
                        "rot_deg": float(re_deg(P[:3, :3], g.cam_from_obj[:3, :3], symmetry_transforms(model))),
                    }
                )
        key = "" if thr == 0.9 else "_50"
        out[f"TP{key}"] = len(used)
        out[f"FP{key}"] = len(est) - len(used)
        if thr == 0.5:
            out["errors"] = errors
    return out


def run(methods: list[str], frames: list[dict]) -> dict:
    """Each method on each frame: counts, errors and the frame's wall time."""
    rows: dict[str, list[dict]] = {}
    with Progress() as bar:
        task = bar.add_task("methods × frames", total=len(methods) * len(frames))
        for name in methods:
            pipe = load_pipeline(ROOT / "pipelines" / f"{METHODS[name]}.yaml")
            rows[name] = []
            for item in frames:
                start = time.perf_counter()
                result = pipe(item["frame"], item["models"])
                seconds = time.perf_counter() - start
                est = [(p.obj_id, np.asarray(p.cam_from_obj), p.score) for p in result.poses]
                rec = match(item["frame"], item["models"], est) | {"config": item["config"], "seconds": seconds}
                rec["errors_node"] = dict(result.errors)
                rows[name].append(rec)
                bar.advance(task)
    return rows


def summarise(rows: dict[str, list[dict]]) -> dict:
    """Per method and configuration: DO / TP / FP sums; Table III means per part; median seconds."""
    out: dict = {}
    for name, recs in rows.items():
        s: dict = {"median_s": float(np.median([r["seconds"] for r in recs])) if recs else None}
        for key in ("DO", "TP", "FP", "TP_50", "FP_50"):
            s[key] = [sum(r[key] for r in recs if r["config"] == c) for c in range(len(CONFIGS))]
        parts: dict[str, list[dict]] = {}
        for r in recs:
            for e in r["errors"]:
                parts.setdefault(e["part"], []).append(e)
        s["parts"] = {
            p: {"n": len(v), "centre_m": float(np.mean([e["centre_m"] for e in v])),
                "rot_deg_median": float(np.median([e["rot_deg"] for e in v]))}
            for p, v in sorted(parts.items())
        }  # fmt: skip
        out[name] = s
    return out


def markdown(summary: dict, frames: list[dict]) -> str:
    per = [sum(f["config"] == c for f in frames) for c in range(len(CONFIGS))]
    lines = ["# Paper 004 (PAPE) Tables I-III on chair-parts", ""]
    lines += ["## Table I: scene configurations (frames per configuration: " + ", ".join(map(str, per)) + ")", ""]
    lines += ["| | 1 | 2 | 3 |", "|---|---|---|---|"]
    for i, label in enumerate(("objects", "planar (paper)", "occluded")):
        lines.append(f"| {label} | " + " | ".join(str(c[i]) for c in CONFIGS) + " |")
    flat = [sorted(f["planar"] for f in frames if f["config"] == c) for c in range(len(CONFIGS))]
    lines.append("| planar (here, per frame) | " + " | ".join(",".join(map(str, v)) for v in flat) + " |")
    lines += ["", "## Table II: detected objects (DO), true (TP) and false positives (FP), summed over the frames", ""]
    lines += [
        "| method | DO | TP (IoU 0.9) | FP (IoU 0.9) | TP (IoU 0.5) | FP (IoU 0.5) | s / frame |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, s in summary.items():
        f = "/".join
        lines.append(
            f"| {name} | {f(map(str, s['DO']))} | {f(map(str, s['TP']))} | {f(map(str, s['FP']))} | "
            f"{f(map(str, s['TP_50']))} | {f(map(str, s['FP_50']))} | {s['median_s']:.2f} |"
        )
    for name, s in PAPER_TABLE2.items():
        lines.append(
            f"| {name} (one scene each) | "
            + " | ".join("/".join(map(str, s[k])) for k in ("DO", "TP", "FP"))
            + " | | | |"
        )
    lines += ["", "## Table III: mean centre error per part (m) on the IoU-0.5 matches; median rotation error", ""]
    lines += ["| method | part | n | centre error (m) | rotation (deg) | paper (m) |", "|---|---|---|---|---|---|"]
    for name in ("PAPE", "PAPE + ICP"):
        for part, p in summary.get(name, {}).get("parts", {}).items():
            ref = PAPER_TABLE3_M.get(part)
            paper = f"{ref[0]:.3f}-{ref[1]:.3f}" if ref else ""
            lines.append(f"| {name} | {part} | {p['n']} | {p['centre_m']:.4f} | {p['rot_deg_median']:.1f} | {paper} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames-per-config", type=int, default=3)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--out", type=Path, default=RESULTS / "paper004_tables")
    args = parser.parse_args()
    frames = table1_frames(args.frames_per_config)
    rows = run(args.methods, frames)
    summary = summarise(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    seeds = [{k: f[k] for k in ("config", "seed", "scene_id", "planar")} for f in frames]
    args.out.with_suffix(".json").write_text(json.dumps({"frames": seeds, "summary": summary, "rows": rows}, indent=1))
    text = markdown(summary, frames)
    args.out.with_suffix(".md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
