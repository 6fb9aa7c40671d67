"""Paper 003 on fresh ``tableware`` frames: per-object errors, below-threshold ratios, the border case, pipelines.

Run ``.venv/bin/python benchmarks/exp_paper003.py`` (``--quick`` for a smaller set). It synthesises
``tableware`` frames (0.3–1.2 m, the L515's noise and dropouts, table clutter and food residue)
with a seed no training run used and writes ``benchmarks/results/paper003.{md,json}`` and
``paper003_errors.png``:

* **Per object** (the paper's Tables 2–3 layout): the grid transformer
  (``models/tableware/grid-transformer``) on the GT mask of every instance at least 30 % visible:
  median rotation error (geodesic, symmetry-aware), translation error, 3-D box-corner
  reprojection error, the below-threshold ratios, the category accuracy, and the success of
  ``graspers.rim``'s top grasp on the real object (the harness's grasp check) with plates taken by
  the edge pinch (the default) and by ``plate_grasp: suction``;
* **Border and distance**: the same errors split by how close the object's box comes to the image
  border (the paper's failure case, §4) and by camera distance;
* **Pipelines**: AR, ADD-S recall, the pose-parameter ratios and the rim-grasp success of the
  paper-003 pipelines through ``posekit.harness.run_bench``.

The text of paper 003 given here lacks Tables 2 and 3 (their captions remain): the only figures
it states are the 84 % grasp success of the demonstration and the preprocessing time (0.8 s per
object at 16 × 16, more than 4 s at 32 × 32; ``benchmarks/bench_grid.py`` measures posekit's).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from posekit.datasets.bop import BopDataset
from posekit.datasets.synth import generate
from posekit.metrics.pose_errors import box_corner_reprojection_error_px, re_deg
from posekit.metrics.symmetry import symmetry_transforms
from posekit.runner import load_pipeline
from posekit.types import Detection

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
MODEL = ROOT / "models" / "tableware" / "grid-transformer"
PIPELINES = ["paper003_grid_transformer_gt", "paper003_grid_transformer", "paper003_grid_fibonacci_icp_gt",
             "paper003_grid_fibonacci_icp"]  # fmt: skip
MIN_VISIBLE = 0.3
BORDER_PX = 40  # boxes closer than this to the image edge count as "near the border"
PAPER = {"grasp_success": 0.84, "preprocess_s_16": 0.8, "preprocess_s_32": 4.0}


def instance_errors(dataset: BopDataset) -> list[dict]:
    """One record per GT instance ≥ MIN_VISIBLE visible: the estimator's errors on its GT mask."""
    from posekit.datasets.models import sample_points
    from posekit.datasets.synth import Synthesizer
    from posekit.geometry.frames import gravity_in_camera
    from posekit.metrics.grasp import check_grasp
    from posekit.plugins.estimators.grid_transformer import GridTransformerEstimator
    from posekit.plugins.graspers.rim import RimGrasper

    est = GridTransformerEstimator({"model_path": str(MODEL), "threads": 1})
    graspers = {mode: RimGrasper({"plate_grasp": mode}) for mode in ("edge", "suction")}
    models = dataset.models()
    surface = {o: sample_points(m, 20000, np.random.default_rng(o)) for o, m in models.items()}
    names = {o: m.name for o, m in Synthesizer("tableware").models.items()}  # the BOP files keep only obj ids
    syms = {o: symmetry_transforms(m) for o, m in models.items()}
    rows = []
    for frame in dataset:
        h, w = frame.shape
        for g in frame.gt:
            if (g.visib_fract or 0.0) < MIN_VISIBLE or g.mask_visib is None:
                continue
            det = Detection(obj_id=None, label="object", score=1.0, bbox_xyxy=g.bbox_visib_xyxy, mask=g.mask_visib)
            out = est.estimate(frame=frame, detections=[det], models={})
            x0, y0, x1, y1 = g.bbox_visib_xyxy
            row = {"obj_id": g.obj_id, "name": names.get(g.obj_id, models[g.obj_id].name),
                   "depth_m": float(g.cam_from_obj[2, 3]), "border_px": float(min(x0, y0, w - x1, h - y1)),
                   "posed": bool(out)}  # fmt: skip
            if out:
                P, G, m, S = out[0].cam_from_obj, g.cam_from_obj, models[g.obj_id], syms[g.obj_id]
                K = frame.intrinsics.K
                box = box_corner_reprojection_error_px(P[:3, :3], P[:3, 3], G[:3, :3], G[:3, 3], K, m.bbox_min,
                                                       m.bbox_size, S)  # fmt: skip
                row.update(
                    re_deg=float(re_deg(P[:3, :3], G[:3, :3], S)),
                    te_mm=float(1e3 * np.linalg.norm(P[:3, 3] - G[:3, 3])),
                    box_px=float(box),
                    category_ok=out[0].obj_id == g.obj_id,
                )
                gravity = gravity_in_camera(frame, (0.0, 1.0, 0.0))
                for mode, grasper in graspers.items():  # the top-ranked grasp, checked on the real object
                    plans = grasper.plan(frame=frame, poses=out[:1], models=models)
                    pts, normals = surface[g.obj_id]
                    row[f"grasp_{mode}"] = (
                        bool(plans)
                        and check_grasp(
                            plans[0], models[g.obj_id], G, gravity, points_obj=pts, normals_obj=normals
                        ).success
                    )
            rows.append(row)
    return rows


def summarise(rows: list[dict]) -> dict:
    """Medians, below-threshold ratios (over all rows: no pose = above) and category accuracy."""
    n = len(rows)
    posed = [r for r in rows if r["posed"]]

    def med(key: str) -> float | None:
        return float(np.median([r[key] for r in posed])) if posed else None

    def below(key: str, t: float) -> float | None:
        return sum(1 for r in posed if r[key] < t) / n if n else None

    return {
        "n": n,
        "posed": len(posed),
        "re_deg_median": med("re_deg"),
        "te_mm_median": med("te_mm"),
        "box_px_median": med("box_px"),
        "re_below_10": below("re_deg", 10.0),
        "te_below_10": below("te_mm", 10.0),
        "te_below_20": below("te_mm", 20.0),
        "box_below_10": below("box_px", 10.0),
        "category_accuracy": sum(1 for r in posed if r["category_ok"]) / n if n else None,
        "grasp_edge": sum(1 for r in posed if r["grasp_edge"]) / n if n else None,
        "grasp_suction": sum(1 for r in posed if r["grasp_suction"]) / n if n else None,
    }


def run_pipelines(dataset_dir: Path, out_dir: Path) -> dict:
    from posekit.harness.bench import run_bench

    pipes = [load_pipeline(ROOT / "pipelines" / f"{n}.yaml") for n in PIPELINES]
    result = run_bench(pipes, dataset_root=dataset_dir, out_dir=out_dir, workers=2, progress=True, reports=False)
    keep = ("AR", "add_s_recall", "grasp_success_rate", "pose_parameters", "time_ms", "frames", "errors")
    entries = result.metrics["pipelines"]
    return {n: {k: entries[n].get(k) for k in keep} for n in PIPELINES if n in entries}


def _f(v: float | None, fmt: str = "{:.1f}") -> str:
    return "–" if v is None else fmt.format(v)


def _summary_row(label: str, s: dict) -> str:
    return (f"| {label} | {s['n']} | {_f(s['re_deg_median'])} | {_f(s['te_mm_median'])} | {_f(s['box_px_median'])} | "
            f"{_f(s['re_below_10'], '{:.2f}')} | {_f(s['te_below_10'], '{:.2f}')} | {_f(s['te_below_20'], '{:.2f}')} | "
            f"{_f(s['box_below_10'], '{:.2f}')} | {_f(s['category_accuracy'], '{:.2f}')} | "
            f"{_f(s['grasp_edge'], '{:.2f}')} | {_f(s['grasp_suction'], '{:.2f}')} |")  # fmt: skip


_HEAD = ["| | n | re median (°) | te median (mm) | box median (px) | re < 10° | te < 10 mm | te < 20 mm | "
         "box < 10 px | category | rim grasp (plates: edge pinch) | rim grasp (plates: suction) |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip


def markdown(raw: dict) -> str:
    lines = ["# Paper 003 on fresh `tableware` frames", "",
             f"{raw['frames']} frames (seed {raw['seed']}), {raw['instances']} instances at least "
             f"{MIN_VISIBLE:.0%} visible; the grid transformer on each GT mask. Errors are symmetry-aware; the "
             "ratios count an instance without a pose (too little depth: red and black ware under the L515) "
             "as above the threshold.", "",
             "The paper's Tables 2–3 are missing from the text given here; it states an 84 % grasp success "
             "(demonstration, 10 tableware types) and 0.8 s preprocessing per object.", "",
             "## Per object", "", *_HEAD]  # fmt: skip
    lines += [_summary_row(name, s) for name, s in raw["per_object"].items()]
    lines += [_summary_row("**all**", raw["all"]), "", "## Near the image border and by distance", "", *_HEAD]
    lines += [_summary_row(label, s) for label, s in raw["splits"].items()]
    lines += ["", "![errors](paper003_errors.png)", "", "## Pipelines (the same frames)", "",
              "| pipeline | AR | ADD-S | re < 10° | te < 10 mm | box < 10 px | grasp success (paper 0.84) "
              "| ms / frame |",
              "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, e in (raw.get("pipelines") or {}).items():
        below = (e.get("pose_parameters") or {}).get("below") or {}
        ms = (e.get("time_ms") or {}).get("frame_median")
        lines.append(f"| {name} | {_f(e.get('AR'), '{:.3f}')} | {_f(e.get('add_s_recall'), '{:.3f}')} | "
                     f"{_f((below.get('re_deg') or {}).get('10'), '{:.2f}')} | "
                     f"{_f((below.get('te_mm') or {}).get('10'), '{:.2f}')} | "
                     f"{_f((below.get('box_px') or {}).get('10'), '{:.2f}')} | "
                     f"{_f(e.get('grasp_success_rate'), '{:.2f}')} | {_f(ms, '{:.0f}')} |")  # fmt: skip
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    posed = [r for r in rows if r["posed"]]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for ax, key, unit, lim in (
        (axes[0], "re_deg", "rotation error, deg", 45),
        (axes[1], "te_mm", "translation error, mm", 50),
    ):
        v = np.sort([r[key] for r in posed])
        ax.plot(v, np.arange(1, len(v) + 1) / len(rows))
        ax.set(xlabel=unit, ylabel="share of instances below", xlim=(0, lim), ylim=(0, 1))
        ax.grid(alpha=0.3)
    axes[2].scatter([r["border_px"] for r in posed], [r["te_mm"] for r in posed], s=8)
    axes[2].set(xlabel="box distance to the image border, px", ylabel="translation error, mm", yscale="log")
    axes[2].axvline(BORDER_PX, color="grey", ls="--")
    axes[2].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=20, help="synthesised scenes")
    ap.add_argument("--frames", type=int, default=2, help="frames per scene")
    ap.add_argument("--seed", type=int, default=9300, help="the frames' seed (no training run uses it)")
    ap.add_argument("--quick", action="store_true", help="5 scenes")
    ap.add_argument("--no-pipelines", action="store_true", help="skip the pipelines")
    args = ap.parse_args()
    scenes = 5 if args.quick else args.scenes
    RESULTS.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="posekit-paper003-") as tmp:
        work = Path(tmp)
        generate("tableware", work / "t", scenes=scenes, frames=args.frames, seed=args.seed)
        dataset = BopDataset(work / "t")
        rows = instance_errors(dataset)
        names = sorted({r["name"] for r in rows})
        raw: dict = {"seed": args.seed, "frames": scenes * args.frames, "instances": len(rows),
                     "per_object": {n: summarise([r for r in rows if r["name"] == n]) for n in names},
                     "all": summarise(rows)}  # fmt: skip
        raw["splits"] = {
            f"box within {BORDER_PX} px of the border": summarise([r for r in rows if r["border_px"] < BORDER_PX]),
            "box farther in": summarise([r for r in rows if r["border_px"] >= BORDER_PX]),
            **{f"{lo:.1f}–{hi:.1f} m": summarise([r for r in rows if lo <= r["depth_m"] < hi])
               for lo, hi in ((0.2, 0.6), (0.6, 0.9), (0.9, 1.5))},
        }  # fmt: skip
        if not args.no_pipelines:
            raw["pipelines"] = run_pipelines(work / "t", work / "bench")
    plot(rows, RESULTS / "paper003_errors.png")
    (RESULTS / "paper003.json").write_text(json.dumps(raw, indent=2) + "\n")
    (RESULTS / "paper003.md").write_text(markdown(raw) + "\n")
    print(markdown(raw))


if __name__ == "__main__":
    main()
