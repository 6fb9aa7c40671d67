"""Paper 002, Tables 3–7: per-axis pose errors, 2 mm slot placement and per-stage time of the
analytic pipeline and every PnP variant, on the same synthetic brake-plate frames.

Run ``.venv/bin/python benchmarks/exp_paper002_tables.py`` (``--repeats 10`` noisy frames per
Table-2 pose by default, ``--quick`` for 3). It synthesises ``brake-plates`` (the D435 preset at
1280×720, camera 750 mm above the line; frame ``k`` shows Table 2's pose ``k mod 4``: negative
slope, positive slope, flat, yawed), runs each pipeline on every frame, and writes
``benchmarks/results/paper002_tables.{md,json}``:

* **Tables 3–6**: for each pose and pipeline, the median and max over the repeats of the absolute
  per-axis errors Δx, Δy, Δz (mm) and Δr_x, Δr_y, Δr_z (°), in the base (world) frame of the
  scene (z up, the line's plane) with the roll-pitch-yaw angles of the paper's eq. 4
  (:func:`posekit.metrics.pose_errors.per_axis_errors`); a frame whose pipeline gave no pose counts
  as a miss;
* the **2 mm slot placement** success (:func:`posekit.metrics.grasp.check_placement`: every
  corner of the plate's box within the 1 mm of clearance per side plus a 1 mm lead-in of where
  the true pose puts it, along x, y and the seat);
* **Table 7**: the median per-stage time (ms) of each pipeline over all frames.

The pipelines are ``pipelines/paper002_*.yaml``: the analytic one with the template matcher, the
nine PnP ones with the training-free contour keypoints (the paper uses a YOLOv8-pose model; none
can be downloaded here), and, with ``--gt``, the ``_gt`` twins (the oracle detector: GT boxes,
r_z and GT keypoints with 0.5 px noise), which isolate the estimators; with ``--yolo``, the
``paper002_yolo_pnp_*`` pipelines: the paper's hybrid system with the shipped keypoint models
(``models/brake-plates/keypoints`` and its second pass, ``models/brake-plates/keypoints-crop``,
then the outline-to-edges fit, ``edge_refine``).
A last table picks, per pose, the best repeat of each family's eight variants, as the paper
reports its hybrid. ``--report-only`` rewrites the tables from the stored JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from posekit.datasets.bop import BopDataset
from posekit.datasets.synth import BRAKE_TABLE2, generate
from posekit.metrics.grasp import check_placement
from posekit.metrics.pose_errors import per_axis_errors
from posekit.runner import load_pipeline

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
POSES = list(BRAKE_TABLE2)  # negative_slope, positive_slope, flat_horizontal, yawed_horizontal
SOLVERS = ("epnp", "ippe", "iterative", "ap3p")
AXES = ("dx_mm", "dy_mm", "dz_mm", "drx_deg", "dry_deg", "drz_deg")

#: Paper 002's own figures (Tables 3–7) for the side-by-side: analytic errors "< 2 mm and < 1°" in
#: all four scenarios; the hybrid YOLO + PnP/RANSAC 2–7 mm and 1.2–3.4°; analytic image processing
#: 2 ms; YOLO 50 ms + PnP/RANSAC 200 ms.
PAPER = {
    "analytic": "< 2 mm, < 1° in all four poses; image processing 2 ms",
    "hybrid": "2–7 mm, 1.2–3.4°; YOLO 50 ms + PnP/RANSAC 200 ms",
}


def pipeline_names(with_gt: bool, with_yolo: bool = False) -> list[str]:
    names = ["paper002_analytic"]
    names += [f"paper002_pnp_{s}{r}" for s in SOLVERS for r in ("", "_ransac")] + ["paper002_pnp_sqpnp"]
    learned = [n.replace("_pnp_", "_yolo_pnp_") for n in names if "_pnp_" in n] if with_yolo else []
    if with_gt:
        names += [f"{n}_gt" for n in names]
    return names + learned


def run(repeats: int, seed: int, with_gt: bool, out_dir: Path, with_yolo: bool = False) -> dict:
    dataset_dir = out_dir / "brake-plates"
    t0 = time.perf_counter()
    generate("brake-plates", dataset_dir, scenes=1, frames=4 * repeats, seed=seed, objects=1)
    print(f"synthesised {4 * repeats} frames in {time.perf_counter() - t0:.1f} s", flush=True)
    dataset = BopDataset(dataset_dir)
    models = dataset.models()
    frames = list(dataset)
    names = pipeline_names(with_gt, with_yolo)
    pipes = {n: load_pipeline(ROOT / "pipelines" / f"{n}.yaml") for n in names}
    rows: dict[str, list[dict]] = {n: [] for n in names}
    for k, frame in enumerate(frames):
        pose_name = POSES[frame.frame_id.im_id % 4]
        gt = next(g for g in frame.gt if g.obj_id == 1)  # the Table-2 plate
        model = models[gt.obj_id]
        for name, pipe in pipes.items():
            result = pipe(frame, models)
            poses = [p for p in result.poses if p.obj_id == gt.obj_id]
            row: dict = {"pose": pose_name, "im_id": frame.frame_id.im_id}
            row["ms"] = {node: round(1e3 * s, 3) for node, s in result.node_seconds.items()}
            row["errors"] = dict(result.errors)
            if poses:
                est = max(poses, key=lambda p: p.score).cam_from_obj
                errs = per_axis_errors(est, gt.cam_from_obj, frame.base_from_cam)
                row.update({a: round(float(errs[a]), 4) for a in AXES})
                row["placed"] = bool(check_placement(est, gt.cam_from_obj, model).success)
            else:
                row["placed"] = False
            rows[name].append(row)
        print(f"frame {k + 1}/{len(frames)} ({pose_name}) done", flush=True)
    flags = (" --gt" if with_gt else "") + (" --yolo" if with_yolo else "")
    return {"repeats": repeats, "seed": seed, "flags": flags, "frames": len(frames), "rows": rows}


def summarise(raw: dict) -> dict:
    out: dict = {"errors": {}, "placement": {}, "time_ms": {}, "misses": {}}
    for name, rows in raw["rows"].items():
        out["errors"][name] = {}
        for pose in POSES:
            got = [r for r in rows if r["pose"] == pose and "dx_mm" in r]
            out["errors"][name][pose] = {
                a: {"median": statistics.median(r[a] for r in got), "max": max(r[a] for r in got)} if got else None
                for a in AXES
            }
        out["placement"][name] = sum(r["placed"] for r in rows) / len(rows)
        out["misses"][name] = sum("dx_mm" not in r for r in rows)
        nodes = sorted({n for r in rows for n in r["ms"]})
        out["time_ms"][name] = {n: statistics.median(r["ms"][n] for r in rows if n in r["ms"]) for n in nodes}
    return out


#: the pipeline families whose best repeat is reported as paper 002 reports its hybrid (Table 5)
FAMILIES = {
    "YOLO + PnP (paper002_yolo_pnp_*)": "paper002_yolo_pnp_",
    "contour keypoints + PnP (paper002_pnp_*)": "paper002_pnp_",
    "oracle keypoints + PnP (paper002_pnp_*_gt)": "paper002_pnp_",
}
PAPER_SOLVERS = [f"{s}{r}" for s in SOLVERS for r in ("", "_ransac")]  # the paper's eight variants


def best_of_family(raw: dict) -> dict:
    """Per family and pose, the paper's selection (§ 6: "the most representative and accurate result
    from these repeated runs was selected"): of its eight variants' rows, the one whose largest
    position error is least."""
    out: dict = {}
    for family, prefix in FAMILIES.items():
        suffix = "_gt" if "oracle" in family else ""
        names = [f"{prefix}{v}{suffix}" for v in PAPER_SOLVERS if f"{prefix}{v}{suffix}" in raw["rows"]]
        if not names:
            continue
        out[family] = {}
        for pose in POSES:
            got = [(n, r) for n in names for r in raw["rows"][n] if r["pose"] == pose and "dx_mm" in r]
            if got:
                name, row = min(got, key=lambda nr: max(nr[1][a] for a in AXES[:3]))
                out[family][pose] = {"pipeline": name, **{a: row[a] for a in AXES}}
    return out


def _fmt(cell: dict | None, key: str) -> str:
    return "–" if cell is None or cell[key] is None else f"{cell[key]['median']:.2f} / {cell[key]['max']:.2f}"


def markdown(raw: dict, summary: dict) -> str:
    lines = [
        "# Paper 002, Tables 3–7 on synthetic brake-plate frames",
        "",
        f"`benchmarks/exp_paper002_tables.py --repeats {raw['repeats']} --seed {raw['seed']}{raw.get('flags', '')}`: "
        f"{raw['frames']} frames (D435 1280×720, camera 750 mm above the line), errors in the scene's base "
        "frame, median / max over the repeats of each pose.",
        "",
        f"Paper: analytic {PAPER['analytic']}; hybrid {PAPER['hybrid']}.",
        "",
        "EPnP: OpenCV's EPnP is ill-conditioned on coplanar points such as the plate's keypoints and lands "
        "near 90° off in r_y on most views (the epnp rows). That is a property of the solver in OpenCV; "
        "IPPE, the iterative solver and SQPnP are the ones for a planar part. With the paper's five "
        "keypoints OpenCV's solvePnPRansac runs the plain solver for EPnP, IPPE and the iterative solver "
        "(their _ransac rows repeat the plain ones); `exp_paper002_ransac.py` gives RANSAC outliers to "
        "reject.",
        "",
    ]
    for pose in POSES:
        lines += [f"## {pose.replace('_', ' ')}", "", "| pipeline | " + " | ".join(AXES) + " |"]
        lines.append("|---" * (len(AXES) + 1) + "|")
        for name, per_pose in summary["errors"].items():
            lines.append(f"| {name} | " + " | ".join(_fmt(per_pose[pose], a) for a in AXES) + " |")
        lines.append("")
    lines += ["## 2 mm slot placement and misses", "", "| pipeline | placement success | frames without a pose |"]
    lines.append("|---|---|---|")
    for name, rate in summary["placement"].items():
        lines.append(f"| {name} | {rate:.0%} | {summary['misses'][name]} |")
    best = best_of_family(raw)
    if best:
        lines += ["", "## Selected as the paper selects (Table 5)", "",
                  "Paper 002 reports, per scenario, the most accurate of its eight YOLO + PnP variants' repeated "
                  "runs. Here: per pose, the row of a family's eight variants (four solvers, with and without "
                  "RANSAC) whose largest position error is least. Paper: hybrid 2–7 mm, 1.2–3.4°.", "",
                  "| family | pose | pipeline | " + " | ".join(AXES) + " |",
                  "|---" * (len(AXES) + 3) + "|"]  # fmt: skip
        for family, poses in best.items():
            for pose, row in poses.items():
                cells = " | ".join(f"{row[a]:.2f}" for a in AXES)
                lines.append(f"| {family} | {pose.replace('_', ' ')} | {row['pipeline']} | {cells} |")
    lines += ["", "## Table 7: median time per stage (ms)", "", "| pipeline | stages |", "|---|---|"]
    for name, stages in summary["time_ms"].items():
        lines.append(f"| {name} | " + ", ".join(f"{n} {ms:.2f}" for n, ms in stages.items()) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=10, help="noisy frames per Table-2 pose (default 10)")
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="3 repeats")
    parser.add_argument("--gt", action="store_true", help="also run the _gt twins (oracle keypoints and r_z)")
    parser.add_argument("--yolo", action="store_true", help="also run paper002_yolo_pnp_* (the shipped model)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--report-only", action="store_true", help="rewrite the tables from OUT's stored JSON")
    args = parser.parse_args()
    repeats = 3 if args.quick else args.repeats
    if args.report_only:
        raw = json.loads((args.out / "paper002_tables.json").read_text())
        raw.pop("summary", None)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            raw = run(repeats, args.seed, args.gt, Path(tmp), args.yolo)
    summary = summarise(raw)
    args.out.mkdir(parents=True, exist_ok=True)
    text = markdown(raw, summary)
    (args.out / "paper002_tables.md").write_text(text)
    compact = json.dumps({"summary": summary, **raw}, separators=(",", ":"))
    (args.out / "paper002_tables.json").write_text(compact + "\n")
    print(text)


if __name__ == "__main__":
    main()
