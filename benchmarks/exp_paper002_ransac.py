"""Paper 002's PnP solvers with and without RANSAC under keypoint outliers, with 5 and 9 keypoints.

    .venv/bin/python benchmarks/exp_paper002_ransac.py [--repeats 10] [--seed 2] [--quick]

Paper 002 (§ 5.3.5) wraps each PnP solver in RANSAC. With its five brake-plate keypoints and no
outliers RANSAC has nothing to do, and OpenCV's ``solvePnPRansac`` does not even run it: when the
points are no more than the solver's minimal set (5 for EPnP, IPPE and the iterative solver; AP3P
draws 4) it calls the plain solver once. So the Tables 3–6 rows of the RANSAC variants repeat
their plain twins (``exp_paper002_tables.py``). This experiment gives RANSAC work:

* the ``brake-plates`` frames of ``exp_paper002_tables.py`` (D435 1280×720, the four Table-2
  poses), with the oracle detector's keypoints (0.5 px noise, as the ``_gt`` pipelines);
* outliers at 0, 10, 20 and 30 % of the frames: one keypoint moved 10–60 px in a random direction
  (an occluded or misdetected corner; ``detectors.ground_truth``'s ``keypoint_outlier_rate``);
* the paper's 5 keypoints (4 corners and the reference point), and 9: the same plus the notch's
  two inner corners and the two hole centres, all on the top face;
* every solver, plain and inside RANSAC (OpenCV's defaults: 8 px, 100 iterations, 0.99).

Reported per cell: the median position error of the plate's centre (mm) and rotation error (°),
the 2 mm slot placement rate (:func:`posekit.metrics.grasp.check_placement`), and on how many
frames the RANSAC variant's pose differs from the plain one's (0: RANSAC never changed a pose).
Writes ``benchmarks/results/paper002_ransac.{md,json}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import tempfile
from pathlib import Path

import numpy as np

from posekit.datasets.bop import BopDataset
from posekit.datasets.objects.brake import BRAKE_PLATE_THICKNESS
from posekit.datasets.synth import generate
from posekit.geometry.se3 import rotation_angle_deg
from posekit.metrics.grasp import check_placement
from posekit.registry import get_registry
from posekit.types import ObjectModel

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
SOLVERS = ("epnp", "ippe", "iterative", "ap3p", "sqpnp")
RATES = (0.0, 0.1, 0.2, 0.3)

#: Top-face points beyond the paper's five (metres, plate frame): the notch's inner corners and the
#: hole centres of ``posekit.datasets.objects.brake``.
EXTRA_KEYPOINTS = {
    "notch_left": (0.044, -0.022),
    "notch_right": (0.056, -0.022),
    "hole_large": (-0.042, 0.002),
    "hole_small": (0.038, 0.006),
}


def nine_keypoint_model(model: ObjectModel) -> ObjectModel:
    """The brake plate with the four extra top-face keypoints after its own five."""
    top = BRAKE_PLATE_THICKNESS / 2
    extra = np.array([[x, y, top] for x, y in EXTRA_KEYPOINTS.values()])
    ann = dict(model.annotations)
    ann["keypoints"] = np.vstack([np.asarray(ann["keypoints"], dtype=float).reshape(-1, 3), extra])
    ann["keypoint_names"] = [*ann.get("keypoint_names", []), *EXTRA_KEYPOINTS]
    return dataclasses.replace(model, annotations=ann)


def _errors(est: np.ndarray, gt: np.ndarray, model: ObjectModel) -> tuple[float, float, bool]:
    centre_est = est[:3, :3] @ model.center + est[:3, 3]
    centre_gt = gt[:3, :3] @ model.center + gt[:3, 3]
    te_mm = 1e3 * float(np.linalg.norm(centre_est - centre_gt))
    re_deg = float(rotation_angle_deg(est[:3, :3], gt[:3, :3]))
    return te_mm, re_deg, bool(check_placement(est, gt, model).success)


def run(repeats: int, seed: int, out_dir: Path) -> dict:
    dataset_dir = out_dir / "brake-plates"
    generate("brake-plates", dataset_dir, scenes=1, frames=4 * repeats, seed=seed, objects=1)
    dataset = BopDataset(dataset_dir)
    frames = list(dataset)
    base = dataset.models()
    model_sets = {5: base, 9: {k: nine_keypoint_model(m) for k, m in base.items()}}
    registry = get_registry()
    estimators = {
        (s, r): registry.build("estimators.pnp", {"solver": s, "ransac": r})
        for s in SOLVERS
        for r in (False, True)
        if not (s == "sqpnp" and r)
    }
    cells: dict[str, list[dict]] = {}
    for n_kp, models in model_sets.items():
        for rate in RATES:
            detector = registry.build(
                "detectors.ground_truth", {"keypoint_noise_px": 0.5, "keypoint_outlier_rate": rate}
            )
            for frame in frames:
                gt = next(g for g in frame.gt if g.obj_id == 1)
                dets = [d for d in detector.detect(frame=frame, models=models) if d.obj_id == 1]
                clean = frame.without_gt()
                for (solver, ransac), est in estimators.items():
                    hyps = est.estimate(frame=clean, detections=dets, models=models)
                    row: dict = {"im_id": frame.frame_id.im_id}
                    if hyps:
                        pose = hyps[0].cam_from_obj
                        row["pose"] = pose.tolist()
                        row["te_mm"], row["re_deg"], row["placed"] = _errors(pose, gt.cam_from_obj, models[1])
                    cells.setdefault(f"{n_kp}|{rate}|{solver}|{ransac}", []).append(row)
        print(f"{n_kp} keypoints done", flush=True)
    return {"repeats": repeats, "seed": seed, "frames": len(frames), "cells": cells}


def _summary(rows: list[dict]) -> dict:
    got = [r for r in rows if "te_mm" in r]
    return {
        "te_mm": statistics.median(r["te_mm"] for r in got) if got else None,
        "re_deg": statistics.median(r["re_deg"] for r in got) if got else None,
        "placed": sum(r.get("placed", False) for r in rows) / len(rows),
        "misses": len(rows) - len(got),
    }


def _changed(plain: list[dict], ransac: list[dict]) -> int:
    """Frames whose RANSAC pose differs from the plain one (or exists where the other does not)."""
    count = 0
    for a, b in zip(plain, ransac, strict=True):
        if ("pose" in a) != ("pose" in b) or ("pose" in a and not np.allclose(a["pose"], b["pose"], atol=1e-9)):
            count += 1
    return count


def markdown(raw: dict) -> str:
    cells = raw["cells"]
    lines = [
        "# Paper 002: PnP with and without RANSAC under keypoint outliers",
        "",
        f"`benchmarks/exp_paper002_ransac.py --repeats {raw['repeats']} --seed {raw['seed']}`: {raw['frames']} "
        "brake-plate frames (D435 1280×720, the four Table-2 poses), oracle keypoints with 0.5 px noise; in the "
        "given share of frames one keypoint moved 10–60 px. Each cell: median centre error mm / median rotation "
        "error ° / 2 mm slot placement; for the RANSAC rows also the frames on which RANSAC changed the pose.",
        "",
        "EPnP on these coplanar keypoints: OpenCV's EPnP needs non-planar control points to be well "
        "posed, and on the plate's coplanar top-face points it lands near 90° off in r_y (the Tables 3–6 "
        "rows). That is a property of the solver in OpenCV, not of posekit's wrapper; IPPE, the iterative "
        "solver and SQPnP are the ones for a planar target.",
        "",
    ]
    for n_kp in (5, 9):
        lines += [f"## {n_kp} keypoints", "", "| solver | " + " | ".join(f"{r:.0%} outliers" for r in RATES) + " |"]
        lines.append("|---" * (len(RATES) + 1) + "|")
        for solver in SOLVERS:
            for ransac in (False, True):
                key = f"{n_kp}|{{rate}}|{solver}|{ransac}"
                if key.format(rate=RATES[0]) not in cells:
                    continue
                out = []
                for rate in RATES:
                    rows = cells[key.format(rate=rate)]
                    s = _summary(rows)
                    cell = "–" if s["te_mm"] is None else f"{s['te_mm']:.1f} / {s['re_deg']:.2f} / {s['placed']:.0%}"
                    if ransac:
                        plain = cells[f"{n_kp}|{rate}|{solver}|False"]
                        cell += f" · {_changed(plain, rows)}/{len(rows)} changed"
                    out.append(cell)
                lines.append(f"| {solver}{' + RANSAC' if ransac else ''} | " + " | ".join(out) + " |")
        lines.append("")
    lines += _where_ransac_helps(cells)
    return "\n".join(lines) + "\n"


def _where_ransac_helps(cells: dict[str, list[dict]]) -> list[str]:
    """One line per solver and keypoint count: RANSAC against plain at the highest outlier rate."""
    worst = RATES[-1]
    lines = [f"## Where RANSAC helps (at {worst:.0%} outliers)", ""]
    for n_kp in (5, 9):
        for solver in SOLVERS:
            key = f"{n_kp}|{worst}|{solver}"
            if f"{key}|True" not in cells:
                continue
            plain, ransac = _summary(cells[f"{key}|False"]), _summary(cells[f"{key}|True"])
            changed = sum(
                _changed(cells[f"{n_kp}|{r}|{solver}|False"], cells[f"{n_kp}|{r}|{solver}|True"]) for r in RATES
            )
            if changed == 0:
                verdict = "RANSAC never changed a pose (OpenCV ran the plain solver)"
            elif plain["re_deg"] is None or ransac["re_deg"] is None:
                verdict = "no poses to compare"
            else:
                verdict = (f"rotation {plain['re_deg']:.2f}° → {ransac['re_deg']:.2f}°, centre "
                           f"{plain['te_mm']:.1f} → {ransac['te_mm']:.1f} mm, placement {plain['placed']:.0%} → "
                           f"{ransac['placed']:.0%}")  # fmt: skip
            lines.append(f"- {n_kp} keypoints, {solver}: {verdict}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=10, help="frames per Table-2 pose (default 10)")
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="3 repeats")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    repeats = 3 if args.quick else args.repeats
    with tempfile.TemporaryDirectory() as tmp:
        raw = run(repeats, args.seed, Path(tmp))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "paper002_ransac.json").write_text(json.dumps(raw) + "\n")
    text = markdown(raw)
    (args.out / "paper002_ransac.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
