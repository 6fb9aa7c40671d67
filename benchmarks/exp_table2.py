"""Paper 000, Table II: the noodle cup in six views, single-start ICP ("Initial") against the multi-starts.

Run ``.venv/bin/python benchmarks/exp_table2.py`` (about 1–2 minutes; ``--quick``: 2 noise seeds).
Writes ``benchmarks/results/table2.json`` and ``table2.md`` and prints the table.

**Views** (paper 000 Fig. 7 shows the cup cropped in six views; the paper names them only).
Here each is a camera viewpoint of the ``cup_noodle`` model (97 mm across the top, 105 mm tall)
resting on a floor, with a wall 45 cm behind it, seen from 0.8 m by the Carmine 1.09 preset
(640×480, structured-light noise of the Kinect family, σ_z ≈ 0.9 mm at 0.8 m):

=============  ===========  =========  ================================================
view           cup          elevation  what the camera sees
=============  ===========  =========  ================================================
front          standing     10°        the label, nearly level with the cup
top            standing     80°        the lid, from above
side           lying        45°        a fallen cup, its axis across the image
side-top       standing     45°        the label and the lid
side-bottom    upside down  45°        the label and the bottom
bottom         upside down  80°        the bottom, from above
=============  ===========  =========  ================================================

**Pipeline.** The GT visible box and mask (oracle detection, as the ``_gt`` pipelines) →
``estimators.bbox_center`` (eq. 2; standing/fallen from the box's h/w) → one of:

* *Initial, bare*: ``refiners.projective_icp`` alone as the paper describes it, every posekit
  addition off (:data:`BARE_ICP`: trust region, free-space pull, self-occlusion test, grazing limit);
  this is the paper's "Initial" row;
* *Initial*: ``refiners.projective_icp`` alone, the settings of ``pipelines/paper000_single_icp.yaml``
  (posekit's enhanced single start);
* *Fibonacci N = 24*: ``refiners.multistart_icp`` with ``starts: fibonacci, n: 24`` (``paper000_fibonacci_icp``);
* *Randomized N = 24*: the same with ``starts: random`` (seeded by the noise seed);
* *Fibonacci, lowest e only* (ablation): Fibonacci choosing the start with the lowest e of eq. (3)
  as the paper does, without posekit's inlier guards (``min_inlier_fraction: 0``,
  ``relative_inlier_fraction: 0``).

**Classes** (fixed thresholds, :data:`_paper000_common.RULE`):

* ✓ convergence to the correct pose: ADD-S < 0.10·d and re < 15°, with re the angle between the
  estimated and GT cup axes (the error modulo the cup's rotational symmetry);
* ~ convergence to a local optimum: not ✓, but the fit passes the refiners' inlier guard
  (inliers / visible model samples ≥ 0.3) with an RMS point-to-plane residual e·√|Ω| ≤ 10 mm
  (e of eq. 3 at the final pose, δd = 5 cm / δθ = 45° association at full resolution): the
  surfaces are aligned, the pose is wrong (a backwards or upside-down cup);
* ✗ no convergence: the rest (the fit lost the object, or stayed misaligned).

Each view is repeated over ``--seeds`` noise seeds (same geometry, new sensor noise); a cell shows
the majority class (ties: the worse class) and the counts.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from _paper000_common import (
    PRESET,
    RULE,
    classify,
    fit_quality,
    jsonable,
    load_object,
    majority,
    oracle_detection,
    pose_errors,
    render_case,
    world_from_obj_resting,
)

from posekit.plugins.estimators.bbox_center import BBoxCenterEstimator
from posekit.plugins.refiners.multistart_icp import MultiStartICP
from posekit.plugins.refiners.projective_icp import ProjectiveICP
from posekit.stages import Refiner

RESULTS = Path(__file__).resolve().parent / "results"

#: view -> (cup attitude, camera elevation deg, camera azimuth deg); the cup's up axis points along +x when lying.
VIEWS: dict[str, tuple[str, float, float]] = {
    "front": ("standing", 10.0, 60.0),
    "top": ("standing", 80.0, 60.0),
    "side": ("lying", 45.0, 90.0),
    "side-top": ("standing", 45.0, 60.0),
    "side-bottom": ("upside_down", 45.0, 60.0),
    "bottom": ("upside_down", 80.0, 60.0),
}
DISTANCE_M = 0.8

#: paper 000 Table II
PAPER = {
    "Initial": ["~", "~", "✗", "~", "~", "✗"],
    "Ours": ["✓", "✓", "✓", "✓", "✓", "✓"],
}


#: The projective ICP as paper 000 describes it: every posekit addition switched off (trust region,
#: silhouette pull, self-occlusion test, grazing limit on the inlier ratio; the mask is off already).
BARE_ICP = {
    "max_step_rad": None,
    "max_step_m": None,
    "silhouette_weight": 0.0,
    "zbuffer": False,
    "max_grazing_deg": None,
    "use_detection_mask": False,
}


def methods(seed: int, extra: dict[str, Any]) -> dict[str, Refiner]:
    """The refiners compared, built as the paper-000 pipelines build them (``seed`` for the random starts)."""
    fib = {"base": "refiners.projective_icp", "starts": "fibonacci", "n": 24, **extra}
    return {
        "Initial, bare (paper 000's ICP)": ProjectiveICP(BARE_ICP),
        "Initial (single ICP)": ProjectiveICP(),
        "Fibonacci N=24": MultiStartICP(fib, seed=0),
        "Randomized N=24": MultiStartICP({**fib, "starts": "random"}, seed=seed),
        "Fibonacci N=24, lowest e only": MultiStartICP(
            {**fib, "relative_inlier_fraction": 0.0, "min_inlier_fraction": 0.0}, seed=0
        ),
    }


def run(seeds: int, extra: dict[str, Any]) -> dict[str, Any]:
    cup = load_object("cup_noodle")
    models = {cup.obj_id: cup}
    estimator = BBoxCenterEstimator()
    records: list[dict[str, Any]] = []
    for view, (attitude, elevation, azimuth) in VIEWS.items():
        world_from_obj = world_from_obj_resting(cup, attitude)
        for seed in range(seeds):
            case = render_case(
                cup,
                world_from_obj,
                elevation_deg=elevation,
                azimuth_deg=azimuth,
                distance_m=DISTANCE_M,
                noise_seed=seed,
            )
            det = oracle_detection(case)
            (hyp,) = estimator.estimate(frame=case.frame, detections=[det], models=models)
            init = pose_errors(cup, hyp.cam_from_obj, case.cam_from_obj_gt)
            gt_fit = fit_quality(case.frame, cup, case.cam_from_obj_gt)
            for name, stage in methods(seed, extra).items():
                t0 = time.perf_counter()
                (out,) = stage.refine(frame=case.frame, hypotheses=[hyp], models=models)
                seconds = time.perf_counter() - t0
                err = pose_errors(cup, out.cam_from_obj, case.cam_from_obj_gt)
                fit = fit_quality(case.frame, cup, out.cam_from_obj)
                records.append(
                    {
                        "view": view,
                        "seed": seed,
                        "method": name,
                        "class": classify(err, fit),
                        "errors": err.as_dict(),
                        "fit": fit,
                        "gt_fit": gt_fit,
                        "init_errors": init.as_dict(),
                        "standing_guess": hyp.diagnostics.extra.get("standing"),
                        "start_index": out.diagnostics.extra.get("start_index"),
                        "seconds": seconds,
                    }
                )
            print(
                f"  {view:12s} seed {seed}: " + "  ".join(f"{r['class']} {r['method']}" for r in records[-5:]),
                flush=True,
            )
    return {"records": records}


def summarise(records: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """method -> view -> {majority, counts, mean errors}."""
    out: dict[str, dict[str, Any]] = {}
    for rec in records:
        out.setdefault(rec["method"], {}).setdefault(rec["view"], []).append(rec)
    table: dict[str, dict[str, Any]] = {}
    for method, by_view in out.items():
        table[method] = {}
        for view, recs in by_view.items():
            labels = [r["class"] for r in recs]
            table[method][view] = {
                "majority": majority(labels),
                "counts": dict(Counter(labels)),
                "n": len(labels),
                "adds_mean": float(np.mean([r["errors"]["adds"] for r in recs])),
                "re_deg_median": float(np.median([r["errors"]["re_deg"] for r in recs])),
                "centroid_mm_median": float(np.median([r["errors"]["centroid_mm"] for r in recs])),
                "seconds_median": float(np.median([r["seconds"] for r in recs])),
            }
    return table


def cell(entry: dict[str, Any]) -> str:
    counts = entry["counts"]
    detail = " ".join(f"{counts[c]}{c}" for c in ("✓", "~", "✗") if c in counts)
    return f"{entry['majority']} ({detail})"


def markdown(table: dict[str, dict[str, Any]], seeds: int) -> str:
    views = list(VIEWS)
    lines = [
        f"### Table II — noodle cup, six views, {seeds} noise seeds each (majority class, counts)",
        "",
        "| method | " + " | ".join(views) + " |",
        "|---|" + "---|" * len(views),
    ]
    for name, row in PAPER.items():
        lines.append(f"| paper: {name} | " + " | ".join(row) + " |")
    for method, by_view in table.items():
        lines.append(f"| {method} | " + " | ".join(cell(by_view[v]) for v in views) + " |")
    lines += [
        "",
        "Median centroid error (mm) / median axis error re (°) / median time per call (ms):",
        "",
        "| method | " + " | ".join(views) + " |",
        "|---|" + "---|" * len(views),
    ]
    for method, by_view in table.items():
        cells = [
            f"{by_view[v]['centroid_mm_median']:.1f} / {by_view[v]['re_deg_median']:.0f} / "
            f"{by_view[v]['seconds_median'] * 1e3:.0f}"
            for v in views
        ]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Rule: ✓ ADD-S < {RULE['adds_correct']}·d and re < {RULE['re_correct_deg']:.0f}° (re = angle between the "
        f"cup axes); ~ not ✓ but inlier ratio ≥ {RULE['inlier_local']} and RMS point-to-plane residual "
        f"e·√|Ω| ≤ {RULE['rms_local_mm']:.0f} mm; ✗ otherwise. Camera: {PRESET.name}, {DISTANCE_M} m; "
        "oracle box + mask → estimators.bbox_center → refiner.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="noise seeds per view")
    parser.add_argument("--quick", action="store_true", help="2 noise seeds per view")
    parser.add_argument("--multistart-params", type=json.loads, default={}, help="JSON overrides of the multi-starts")
    parser.add_argument("--out", type=Path, default=RESULTS, help="output folder")
    args = parser.parse_args()
    seeds = 2 if args.quick else args.seeds
    t0 = time.perf_counter()
    result = run(seeds, args.multistart_params)
    table = summarise(result["records"])
    md = markdown(table, seeds)
    print("\n" + md)
    args.out.mkdir(parents=True, exist_ok=True)
    payload = {
        "experiment": "paper 000 Table II",
        "views": {k: {"attitude": a, "elevation_deg": e, "azimuth_deg": z} for k, (a, e, z) in VIEWS.items()},
        "distance_m": DISTANCE_M,
        "camera": PRESET.name,
        "seeds": seeds,
        "multistart_params": args.multistart_params,
        "rule": RULE,
        "paper": PAPER,
        "table": table,
        "records": result["records"],
        "seconds_total": time.perf_counter() - t0,
    }
    (args.out / "table2.json").write_text(json.dumps(jsonable(payload), indent=1, ensure_ascii=False) + "\n")
    (args.out / "table2.md").write_text(md)
    print(f"wrote {args.out / 'table2.json'} and table2.md ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
