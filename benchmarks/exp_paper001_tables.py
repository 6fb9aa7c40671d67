"""Paper 001, Tables I–II, the ICP convergence curve and the timings, on fresh ``tools-table`` frames.

Run ``.venv/bin/python benchmarks/exp_paper001_tables.py`` (``--quick`` for a smaller set). It
synthesises ``tools-table`` frames with a seed no training run used (the scenario's desk, tiles
and carpet and its clutter: other backgrounds and occluders than the RotationCNN's training
crops), and writes ``benchmarks/results/paper001_tables.{md,json}`` and ``paper001_icp.png``:

* **Table I**: the mean rotation error (°, symmetry-aware) of the RotationCNN alone
  (``models/tools-table/rotation``) per tool, on the GT boxes of every instance at least 30 %
  visible, beside the paper's 25.6 / 30.6 / 58.4° (best system 18.9°).
* **Pipelines**: BOP AR and ADD-S recall of the paper-001 pipelines (and paper 000's on the same
  frames) through ``posekit.harness.run_bench``, with the per-stage medians.
* **ICP convergence**: the GT rotation turned by 5–90° about a random axis (the GT position kept),
  refined by point-to-point, projective and Open3D ICP; converged when within 5° and 10 mm of the truth.
* **Timings**: the RotationCNN per crop (ONNX Runtime, one crop per run), beside the paper's 35 ms
  (GTX 1080Ti); SSD and ICP from the pipelines' stage times (paper: 40 ms and 0.5 s).
* **Table II** (``--ablation``; ``--ablation-only`` adds it to the stored tables): RotationCNNs
  trained on the data variants of ``posekit train rotation --data-variant`` (renders on grey;
  + random backgrounds; + augmentation) and with the pre-training stand-in (``--pretrain`` on the
  object library's other shapes, then ``--init``), each with the reduced recipe
  ``--ablation-crops`` × ``--ablation-epochs``, scored on ``tool_yellow`` as the paper does;
  ``--report-only`` rewrites the tables from the JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from posekit.datasets.bop import BopDataset
from posekit.datasets.synth import generate
from posekit.metrics.pose_errors import re_deg
from posekit.metrics.symmetry import symmetry_transforms
from posekit.runner import load_pipeline

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
MODEL = ROOT / "models" / "tools-table" / "rotation"
#: Paper 001's figures: Table I (per tool), Table II (tool_yellow), §VI-B timings (GTX 1080Ti).
PAPER_TABLE1 = {"tool_yellow": 25.6, "tool_green": 30.6, "tool_black": 58.4}
PAPER_TABLE2 = {
    "Webcam + Random + 3D MFP": 18.9,
    "Webcam + Random + 3D MFP (No augmentation)": 20.8,
    "Webcam + Random + 3D MFP (Not pretrained)": 54.5,
    "Webcam": 26.9,
    "Random": 71.5,
}
PAPER_TIMES = {"ssd_ms": 40.0, "cnn_ms": 35.0, "icp_ms": 500.0}
PIPELINES_GT = ["paper001_ssd_rotcnn_icp_gt", "paper001_ssd_rotcnn_flips_icp_gt", "paper001_rotcnn_fibonacci_icp_gt",
                "paper000_fibonacci_icp_gt"]  # fmt: skip
PIPELINES_SSD = ["paper001_ssd_rotcnn_icp", "paper001_ssd_rotcnn_flips_icp", "paper001_rotcnn_fibonacci_icp"]
ICP_ANGLES_DEG = (5, 10, 20, 30, 45, 60, 90)
ICP_REFINERS = {
    "point_to_point (model to scene, §IV-B)": ("refiners.point_to_point_icp", {}),
    "point_to_point (scene to model)": ("refiners.point_to_point_icp", {"pairing": "scene_to_model"}),
    "projective": ("refiners.projective_icp", {}),
    "open3d": ("refiners.open3d_icp", {}),
}
MIN_VISIBLE = 0.3
#: an ICP run converged when it ends this close to the truth (symmetry-aware rotation, position)
CONVERGED_DEG, CONVERGED_M = 5.0, 0.01
COMMAND = ".venv/bin/python benchmarks/exp_paper001_tables.py"


def instances(dataset: BopDataset) -> list[tuple]:
    """(frame, GT instance) of every instance at least :data:`MIN_VISIBLE` visible."""
    return [(f, g) for f in dataset for g in f.gt if (g.visib_fract or 0.0) >= MIN_VISIBLE]


def cnn_errors(model_dir: Path, items: list[tuple], models: dict) -> dict[str, list[float]]:
    """Per tool, the symmetry-aware rotation error (°) of the RotationCNN on each GT box."""
    from posekit.learn.rotation import RotationSession, box_crop, camera_rotation

    session = RotationSession(model_dir, threads=1)
    class_of = {o: k for k, o in enumerate(session.info.class_obj_ids)}
    names = dict(zip(session.info.class_obj_ids, session.info.class_names, strict=True))
    syms = {o: symmetry_transforms(models[o]) for o in class_of if o in models}
    out: dict[str, list[float]] = {}
    for frame, g in items:
        if g.obj_id not in class_of:
            continue
        crop, R_ray = box_crop(frame.rgb, frame.intrinsics.K, g.bbox_visib_xyxy, size_px=session.size_px,
                               margin=session.margin)  # fmt: skip
        R = camera_rotation(session.predict(crop[None], np.array([class_of[g.obj_id]]))[0], R_ray)
        err = float(re_deg(R, g.cam_from_obj[:3, :3], syms[g.obj_id]))
        out.setdefault(names[g.obj_id], []).append(err)
        rolled = g.cam_from_obj[:3, :3] @ _ROLLS  # the truth turned about the tool's long (x) axis
        out.setdefault(f"{names[g.obj_id]} (mod roll)", []).append(float(np.min(re_deg(R, rolled))))
    return out


def _x_rolls(n: int = 72) -> np.ndarray:
    angles = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    c, s = np.cos(angles), np.sin(angles)
    out = np.zeros((n, 3, 3))
    out[:, 0, 0], out[:, 1, 1], out[:, 1, 2], out[:, 2, 1], out[:, 2, 2] = 1.0, c, -s, s, c
    return out


_ROLLS = _x_rolls()


def cnn_times_ms(model_dir: Path, items: list[tuple], repeats: int = 50) -> dict[str, float]:
    """Median ms per crop: the crop warp, and one ONNX Runtime run (batch 1, 1 and 2 threads)."""
    from posekit.learn.rotation import RotationSession, box_crop

    frame, g = items[0]
    out = {}
    for threads in (1, 2):
        session = RotationSession(model_dir, threads=threads)
        crop, _ = box_crop(frame.rgb, frame.intrinsics.K, g.bbox_visib_xyxy, size_px=session.size_px,
                           margin=session.margin)  # fmt: skip
        session.predict(crop[None], np.array([0]))
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            session.predict(crop[None], np.array([0]))
            times.append(1e3 * (time.perf_counter() - t0))
        out[f"cnn_ms_{threads}_threads"] = statistics.median(times)
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        box_crop(frame.rgb, frame.intrinsics.K, g.bbox_visib_xyxy, size_px=session.size_px, margin=session.margin)
        t.append(1e3 * (time.perf_counter() - t0))
    out["crop_ms"] = statistics.median(t)
    return out


def detector_times_ms(dataset: BopDataset, models: dict, frames: int = 20) -> dict[str, float]:
    """Median ms per 640×480 frame of the SSD (``models/tools-table/ssd``) and, as the reference, the YOLO-style
    nano detector (``models/retail-fallen/detector``), both through ONNX Runtime with 2 threads."""
    from posekit.registry import get_registry

    registry = get_registry()
    out = {}
    chosen = list(dataset)[:frames]
    ssd, yolo = "models/tools-table/ssd", "models/retail-fallen/detector"
    for key, name, params in (("ssd_ms", "detectors.ssd_onnx", {"model_path": ssd}),
                              ("ssd_flip_ms", "detectors.ssd_onnx", {"model_path": ssd, "flip_test": True}),
                              ("yolo_ms", "detectors.yolo_onnx", {"model_path": yolo})):  # fmt: skip
        det = registry.build(name, {**params, "threads": 2})
        det.detect(frame=chosen[0], models=models)
        times = []
        for frame in chosen:
            t0 = time.perf_counter()
            det.detect(frame=frame, models=models)
            times.append(1e3 * (time.perf_counter() - t0))
        out[key] = statistics.median(times)
    return out


def icp_curve(items: list[tuple], models: dict, seed: int, per_angle: int) -> dict[str, dict[str, float]]:
    """Fraction converged (:data:`CONVERGED_DEG`, :data:`CONVERGED_M`) per refiner and initial rotation error,
    from the GT pose turned about the object's centre."""
    from posekit.geometry.se3 import axis_angle_to_matrix
    from posekit.registry import get_registry
    from posekit.types import Detection, PoseHypothesis

    rng = np.random.default_rng(seed)
    registry = get_registry()
    refiners = {k: registry.build(name, params) for k, (name, params) in ICP_REFINERS.items()}
    picks = [items[i] for i in rng.choice(len(items), size=min(per_angle, len(items)), replace=False)]
    syms = {o: symmetry_transforms(m) for o, m in models.items()}
    out: dict[str, dict[str, float]] = {k: {} for k in refiners}
    times: dict[str, list[float]] = {k: [] for k in refiners}
    for angle in ICP_ANGLES_DEG:
        hits = {k: 0 for k in refiners}
        for frame, g in picks:
            axis = rng.normal(size=3)
            turn = axis_angle_to_matrix(np.radians(angle) * axis / np.linalg.norm(axis))
            model = models[g.obj_id]
            start = g.cam_from_obj.copy()
            centre = start[:3, :3] @ model.center + start[:3, 3]
            start[:3, :3] = turn @ start[:3, :3]
            start[:3, 3] = centre - start[:3, :3] @ model.center  # turned about the object's centre
            det = Detection(obj_id=g.obj_id, score=1.0, bbox_xyxy=g.bbox_visib_xyxy, mask=g.mask_visib)
            hyp = PoseHypothesis(obj_id=g.obj_id, cam_from_obj=start, score=1.0, detection=det)
            for k, refiner in refiners.items():
                t0 = time.perf_counter()
                (res,) = refiner.refine(frame=frame, hypotheses=[hyp], models={g.obj_id: model})
                times[k].append(1e3 * (time.perf_counter() - t0))
                T = res.cam_from_obj
                re = float(re_deg(T[:3, :3], g.cam_from_obj[:3, :3], syms[g.obj_id]))
                te = float(np.linalg.norm(T[:3, 3] - g.cam_from_obj[:3, 3]))
                hits[k] += re < CONVERGED_DEG and te < CONVERGED_M
        for k in refiners:
            out[k][str(angle)] = hits[k] / len(picks)
    return {"converged": out, "ms_median": {k: statistics.median(v) for k, v in times.items()}}


def run_pipelines(dataset_dir: Path, out_dir: Path, names: list[str]) -> dict:
    """AR, ADD-S recall and stage medians of each pipeline (``posekit.harness.run_bench``)."""
    from posekit.harness.bench import run_bench

    pipes = [load_pipeline(ROOT / "pipelines" / f"{n}.yaml") for n in names]
    result = run_bench(pipes, dataset_root=dataset_dir, out_dir=out_dir, workers=2, progress=True, reports=False)
    keep = ("AR", "AR_VSD", "AR_MSSD", "AR_MSPD", "add_s_recall", "grasp_success_rate", "time_ms", "frames", "errors",
            "per_object")  # fmt: skip
    entries = result.metrics["pipelines"]
    return {n: {k: entries[n].get(k) for k in keep} for n in names if n in entries}


ABLATION = {  # Table II's rows posekit can reproduce: (label, --data-variant, pre-trained)
    "full": ("renders + random backgrounds + augmentation", "full", False),
    "full_pretrained": ("renders + random backgrounds + augmentation, pre-trained on other shapes", "full", True),
    "no_augment": ("renders + random backgrounds (no augmentation)", "backgrounds", False),
    "renders": ("renders on plain grey", "renders", False),
}


def ablation(work: Path, items: list[tuple], models: dict, crops: int, epochs: int) -> dict:
    """Train the Table II variants with the reduced recipe and score each on tool_yellow."""
    from posekit.cli.train_rotation import run_rotation_training

    pre = work / "pretrain"
    t0 = time.perf_counter()
    run_rotation_training(out=pre, models=None, scenario="tools-table", epochs=epochs, seed=0, resume=False, batch=None,
                          crops=crops, workers=2, init=None, pretrain=True)  # fmt: skip
    rows = {"pretrain_minutes": (time.perf_counter() - t0) / 60}
    for key, (label, variant, pretrained) in ABLATION.items():
        t0 = time.perf_counter()
        out = work / key
        run_rotation_training(out=out, models=None, scenario="tools-table", epochs=epochs, seed=0, resume=False,
                              batch=None, crops=crops, workers=2, init=pre / "checkpoint.pt" if pretrained else None,
                              pretrain=False, variant=variant)  # fmt: skip
        errs = cnn_errors(out, items, models)["tool_yellow"]  # the dataset's models are unnamed: by class name
        rows[key] = {"label": label, "mean_deg": float(np.mean(errs)), "median_deg": float(np.median(errs)),
                     "n": len(errs), "minutes": (time.perf_counter() - t0) / 60}  # fmt: skip
        print(f"ablation {key}: {rows[key]['mean_deg']:.1f} deg mean on tool_yellow", flush=True)
    return {"crops": crops, "epochs": epochs, "rows": rows}


def _fmt(v: float | None, spec: str = ".3f") -> str:
    return "–" if v is None else format(v, spec)


def markdown(raw: dict) -> str:
    lines = ["# Paper 001 on posekit: Tables I–II, ICP convergence, timings", ""]
    lines += [f"Fresh `tools-table` frames: {raw['frames']} frames (seed {raw['seed']}), "
              f"{raw['instances']} instances at least {int(100 * MIN_VISIBLE)} % visible. "
              f"Regenerate: `{COMMAND}{raw.get('flags', '')}`.", ""]  # fmt: skip
    lines += [
        "## Table I: RotationCNN alone, mean rotation error per tool (GT boxes)",
        "",
        "| tool | posekit mean (°) | median (°) | < 30° | instances | paper (°) |",
        "|---|---|---|---|---|---|",
    ]
    for name, e in raw["table1"].items():
        lines.append(f"| {name} | {e['mean_deg']:.1f} | {e['median_deg']:.1f} | {100 * e['below_30']:.0f} % | "
                     f"{e['n']} | {PAPER_TABLE1.get(name, '–')} |")  # fmt: skip
    lines += ["", "Paper 001's best system (Table II, tool_yellow): 18.9°. \"(mod roll)\": the least error over "
              "turns of the truth about the tool's long axis (the handle, model x), i.e. the error left when "
              "the roll about the handle is not counted.", ""]  # fmt: skip
    if raw.get("pipelines"):
        lines += ["## Pipelines (BOP19 on the same frames)", "",
                  "| pipeline | AR | AR_VSD | AR_MSSD | AR_MSPD | ADD-S recall | grasp success | "
                  "detect / init / refine (ms per frame, median) |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for name, m in raw["pipelines"].items():
            stages = (m.get("time_ms") or {}).get("stages") or {}
            ms = " / ".join(_fmt(stages.get(k), ".1f") for k in ("detect", "init", "refine"))
            lines.append(f"| {name} | {_fmt(m['AR'])} | {_fmt(m['AR_VSD'])} | {_fmt(m['AR_MSSD'])} | "
                         f"{_fmt(m['AR_MSPD'])} | {_fmt(m['add_s_recall'])} | {_fmt(m.get('grasp_success_rate'))} | "
                         f"{ms} |")  # fmt: skip
        lines.append("")
    if raw.get("icp"):
        icp = raw["icp"]
        lines += [f"## ICP convergence (fraction ending within {CONVERGED_DEG:g}° and {1000 * CONVERGED_M:g} mm, from "
                  "the GT pose turned by the angle about the object's centre)", "",
                  "| refiner | " + " | ".join(f"{a}°" for a in ICP_ANGLES_DEG) + " | ms per object (median) |",
                  "|---|" + "---|" * (len(ICP_ANGLES_DEG) + 1)]  # fmt: skip
        for k, row in icp["converged"].items():
            cells = " | ".join(f"{row[str(a)]:.2f}" for a in ICP_ANGLES_DEG)
            lines.append(f"| {k} | {cells} | {icp['ms_median'][k]:.1f} |")
        lines += ["", "![ICP convergence](paper001_icp.png)", ""]
    if raw.get("times"):
        t = raw["times"]
        lines += ["## Timings (this CPU, ONNX Runtime) beside the paper's (GTX 1080Ti)", "",
                  "| step | posekit | paper |", "|---|---|---|",
                  f"| RotationCNN, one crop, 1 thread | {t['cnn_ms_1_threads']:.2f} ms | 35 ms |",
                  f"| RotationCNN, one crop, 2 threads | {t['cnn_ms_2_threads']:.2f} ms | |",
                  f"| the crop's perspective warp | {t['crop_ms']:.2f} ms | |",
                  f"| SSD, one 640×480 frame, 2 threads | {t['ssd_ms']:.1f} ms | 40 ms |",
                  f"| SSD with the test-time flip (the pipelines) | {t.get('ssd_flip_ms', float('nan')):.1f} ms | |",
                  f"| (reference: the YOLO-style nano detector, same frames) | {t['yolo_ms']:.1f} ms | |",
                  "| ICP per object | see the ICP table | 0.5 s |", ""]  # fmt: skip
    if raw.get("ablation"):
        a = raw["ablation"]
        lines += [f"## Table II: data ablation on tool_yellow (reduced recipe: {a['crops']} crops × {a['epochs']} "
                  "epochs)", "", "| training data | posekit mean (°) | median (°) | paper's nearest row (°) |",
                  "|---|---|---|---|"]  # fmt: skip
        nearest = {"full": "Webcam + Random + 3D MFP: 18.9", "full_pretrained": "(ImageNet pre-trained: 18.9)",
                   "no_augment": "No augmentation: 20.8", "renders": "3D: 66.1"}  # fmt: skip
        for key, row in a["rows"].items():
            if isinstance(row, dict):
                lines.append(f"| {row['label']} | {row['mean_deg']:.1f} | {row['median_deg']:.1f} | "
                             f"{nearest.get(key, '')} |")  # fmt: skip
        lines.append("")
    return "\n".join(lines)


def plot_icp(icp: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for k, row in icp["converged"].items():
        ax.plot(ICP_ANGLES_DEG, [row[str(a)] for a in ICP_ANGLES_DEG], marker="o", label=k)
    label = f"fraction within {CONVERGED_DEG:g}° and {1000 * CONVERGED_M:g} mm"
    ax.set(xlabel="initial rotation error (°)", ylabel=label, ylim=(0, 1.02))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=20, help="synthesised scenes (3 tools each)")
    ap.add_argument("--frames", type=int, default=2, help="frames per scene")
    ap.add_argument("--seed", type=int, default=9100, help="the test frames' seed (no training run uses it)")
    ap.add_argument("--quick", action="store_true", help="6 scenes × 2 frames, 10 ICP starts per angle")
    ap.add_argument("--icp-per-angle", type=int, default=30, help="instances per angle of the ICP curve")
    ap.add_argument("--no-pipelines", action="store_true", help="skip the pipelines (Table I, ICP and timings only)")
    ap.add_argument("--ablation", action="store_true", help="also train and score the Table II variants")
    ap.add_argument("--ablation-crops", type=int, default=8000, help="training crops of each Table II run")
    ap.add_argument("--ablation-epochs", type=int, default=16, help="epochs of each Table II run")
    ap.add_argument("--ablation-only", action="store_true",
                    help="train and score only the Table II variants, merged into the stored JSON")  # fmt: skip
    ap.add_argument("--report-only", action="store_true", help="rewrite the tables from the stored JSON")
    ap.add_argument(
        "--timings-only", action="store_true", help="re-time the CNN and the detectors into the stored JSON"
    )
    args = ap.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    json_path = RESULTS / "paper001_tables.json"
    if args.report_only:
        (RESULTS / "paper001_tables.md").write_text(markdown(json.loads(json_path.read_text())) + "\n")
        return
    scenes, icp_n = (6, 10) if args.quick else (args.scenes, args.icp_per_angle)
    flags = (" --quick" if args.quick else "") + (" --ablation" if args.ablation else "")
    with tempfile.TemporaryDirectory(prefix="posekit-paper001-") as tmp:
        work = Path(tmp)
        generate("tools-table", work / "tools", scenes=scenes, frames=args.frames, seed=args.seed)
        dataset = BopDataset(work / "tools")
        models = dataset.models()
        items = instances(dataset)
        if args.timings_only:  # on a quiet machine: re-time, keep the stored accuracy
            raw = json.loads(json_path.read_text())
            raw["times"] = {**cnn_times_ms(MODEL, items), **detector_times_ms(dataset, models)}
            json_path.write_text(json.dumps(raw, indent=2) + "\n")
            (RESULTS / "paper001_tables.md").write_text(markdown(raw) + "\n")
            return
        if args.ablation_only:
            raw = json.loads(json_path.read_text())
            raw["ablation"] = ablation(work, items, models, args.ablation_crops, args.ablation_epochs)
            json_path.write_text(json.dumps(raw, indent=2) + "\n")
            (RESULTS / "paper001_tables.md").write_text(markdown(raw) + "\n")
            return
        errors = cnn_errors(MODEL, items, models)
        raw: dict = {"seed": args.seed, "frames": scenes * args.frames, "instances": len(items), "flags": flags}
        raw["table1"] = {n: {"mean_deg": float(np.mean(e)), "median_deg": float(np.median(e)),
                             "below_30": float(np.mean(np.array(e) < 30.0)), "n": len(e)}
                         for n, e in sorted(errors.items())}  # fmt: skip
        raw["times"] = {**cnn_times_ms(MODEL, items), **detector_times_ms(dataset, models)}
        raw["icp"] = icp_curve(items, models, args.seed, icp_n)
        if not args.no_pipelines:
            names = PIPELINES_GT + [n for n in PIPELINES_SSD if (ROOT / "pipelines" / f"{n}.yaml").is_file()]
            raw["pipelines"] = run_pipelines(work / "tools", work / "bench", names)
        if args.ablation:
            raw["ablation"] = ablation(work, items, models, args.ablation_crops, args.ablation_epochs)
        elif json_path.is_file() and "ablation" in (stored := json.loads(json_path.read_text())):
            raw["ablation"] = stored["ablation"]  # Table II is only re-trained when asked: keep the stored one
    json_path.write_text(json.dumps(raw, indent=2) + "\n")
    plot_icp(raw["icp"], RESULTS / "paper001_icp.png")
    (RESULTS / "paper001_tables.md").write_text(markdown(raw) + "\n")
    print(markdown(raw))


if __name__ == "__main__":
    main()
