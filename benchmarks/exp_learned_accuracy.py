"""Accuracy of the shipped learned models on rendered test scenes, against the issue's targets.

Run ``.venv/bin/python benchmarks/exp_learned_accuracy.py`` (defaults: ``--scenes 10 --frames 8
--seed 700000``; a few minutes on one core, most of it rendering). Writes
``benchmarks/results/learned_accuracy.{md,json}`` (and ``learned_accuracy_kpt_cdf.png``) and prints
the tables.

The test scenes are full frames of the scenario rendered by ``posekit.datasets.synth.generate``
with seeds the training never saw (the training draws cut-and-paste images, and validates on
scenes of seed 900 000 + its seed; this uses ``--seed``, 700 000 by default). The ground truth is
:func:`posekit.learn.validate.scenario_valset`'s: the visible boxes of the trained classes' instances
at least 10 % visible, and the models' annotated keypoints projected with the GT pose.

* **Detector** (``models/retail-fallen/detector``) on ``retail-fallen`` frames (Carmine 1.09,
  640×480): mAP@0.5 over the classes and the AP@0.5 of each noodle-cup variant
  (:func:`posekit.metrics.detection.evaluate_detections`, all-point interpolation) from the
  detections above ``--ap-conf`` (0.001, as AP is computed by convention), and the precision and
  recall of the detections above ``--conf`` (0.25, a working threshold). Targets: mAP@0.5 ≥ 0.90,
  each class ≥ 0.85.
* **Keypoints** (``models/brake-plates/keypoints``) on ``brake-plates`` frames rendered at
  1280×720 (the D435 preset's own size): each GT plate is matched to the detection of its class
  above ``--conf`` with the highest box IoU (≥ 0.5); the error of a keypoint is the distance (px)
  between the predicted and the GT projected keypoint (pixel centres at integers in both). Reported:
  the recall of the plates (matched / GT), the median, mean and 90th percentile over all keypoints
  of the matched plates, and the median of each keypoint. Target: median ≤ 1.5 px at 1280×720
  (figures on frames of another width are also given scaled to a 1280 px width). Both after the
  first pass alone and after the second (``models/brake-plates/keypoints-crop`` on full-resolution
  crops around the first pass's boxes, ``--rotations`` quarter-turn views each, as the
  ``paper002_yolo_pnp_*`` pipelines run it); the verdict is the second's.

Options: ``--model-detector`` / ``--model-keypoints`` / ``--model-crop`` (a model folder:
``model.onnx`` + ``model.json``), ``--first-pass-only``, ``--skip-detector`` /
``--skip-keypoints``, ``--threads`` (ONNX Runtime intra-op threads), ``--data DIR`` (keep the
rendered scenes there and reuse them; default: a temporary folder), ``--results DIR``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from _paper000_common import jsonable

from posekit.datasets.objects import get_object
from posekit.datasets.synth import generate
from posekit.errors import PosekitError
from posekit.geometry.plate import fit_keypoints_to_edges, plate_template
from posekit.learn.crops import refine_keypoints
from posekit.learn.runtime import Decoded, YoloSession, load_yolo
from posekit.learn.validate import ValSet, scenario_valset
from posekit.metrics.detection import DetectionImage, box_iou, evaluate_detections

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
DETECTOR_SCENARIO, KEYPOINT_SCENARIO = "retail-fallen", "brake-plates"
DETECTOR_MODEL = ROOT / "models" / DETECTOR_SCENARIO / "detector"
KEYPOINT_MODEL = ROOT / "models" / KEYPOINT_SCENARIO / "keypoints"
CROP_MODEL = ROOT / "models" / KEYPOINT_SCENARIO / "keypoints-crop"
#: the image size (W, H) the keypoint target is stated at
KEYPOINT_SIZE = (1280, 720)
#: the issue's targets
TARGETS = {"map50_min": 0.90, "class_ap50_min": 0.85, "kpt_median_px_max": 1.5}
MATCH_IOU = 0.5


def progress_bar() -> Any:
    """A rich progress bar on stderr, live only when stderr is a terminal."""
    from rich import progress as rp
    from rich.console import Console

    return rp.Progress(
        rp.TextColumn("{task.description}"), rp.BarColumn(), rp.MofNCompleteColumn(), rp.TimeElapsedColumn(),
        console=Console(stderr=True), disable=not sys.stderr.isatty(),
    )  # fmt: skip


def load_model(path: Path, kind: str, threads: int | None) -> YoloSession:
    """The ONNX model in folder ``path``, checked to be a ``kind`` model; exits with a message naming the path."""
    if not path.is_dir() or not (path / "model.onnx").is_file():
        scenario = DETECTOR_SCENARIO if kind == "detector" else KEYPOINT_SCENARIO
        sys.exit(
            f"{kind} model not found: {path} (expected a folder with model.onnx and model.json; train one with "
            f"`posekit train {kind} --scenario {scenario} --out {path}` or pass --model-{kind})"
        )
    try:
        model = load_yolo(path, threads=threads)
    except PosekitError as err:
        sys.exit(f"cannot load the {kind} model {path}: {err}")
    if model.info is not None and model.info.kind != kind:
        sys.exit(f"{path}: model.json says kind {model.info.kind!r}, expected a {kind} model")
    if kind == "keypoints" and not model.num_keypoints:
        sys.exit(f"{path}: not a keypoint model (no keypoints in its output)")
    return model


def rendered_models(root: Path) -> dict[int, Any]:
    """The library objects the frames in ``root`` were rendered from (synth_info.json maps obj_id -> name):
    the models the training used, with their names and keypoint annotations."""
    rendered = json.loads((root / "synth_info.json").read_text())["models"]
    return {int(o): get_object(name, int(o)) for o, name in rendered.items()}


def render_test_set(
    scenario: str,
    root: Path,
    model: YoloSession,
    args: argparse.Namespace,
    size: tuple[int, int] | None,
    bar: Any,
) -> ValSet:
    """The rendered test frames of ``scenario`` in ``root`` (rendered once at ``size`` (W, H), None: the
    preset's), with the GT of the model's classes; exits when the model's classes are not the scenario's objects."""
    task = bar.add_task(f"rendering {scenario}", total=args.scenes * args.frames)
    if not (root / "synth_info.json").is_file():
        width, height = size or (None, None)
        generate(scenario, root, scenes=args.scenes, frames=args.frames, seed=args.seed, width=width, height=height,
                 progress=lambda done, total: bar.update(task, completed=done, total=total))  # fmt: skip
    bar.remove_task(task)
    models = rendered_models(root)
    wrong = [
        f"{o} ({name})"
        for o, name in zip(model.class_obj_ids, model.class_names, strict=True)
        if o not in models or models[o].name != name
    ]
    if wrong:
        found = ", ".join(f"{o} ({m.name})" for o, m in sorted(models.items()))
        sys.exit(f"{model.path}: classes {', '.join(wrong)} are not objects of {scenario} (it has {found})")
    return scenario_valset(scenario, root, class_obj_ids=model.class_obj_ids, models=models,
                           scenes=args.scenes, frames=args.frames, seed=args.seed)  # fmt: skip


def predict_all(model: YoloSession, val: ValSet, conf: float, bar: Any, what: str) -> tuple[list[Decoded], float]:
    """The detections of every image above ``conf`` (NMS IoU 0.7), and the median inference time (s)."""
    task = bar.add_task(what, total=len(val))
    preds, seconds = [], []
    for rgb in val.images:
        t0 = time.perf_counter()
        preds.append(model.predict(rgb, conf_threshold=conf, iou_threshold=0.7))
        seconds.append(time.perf_counter() - t0)
        bar.advance(task)
    bar.remove_task(task)
    return preds, float(np.median(seconds)) if seconds else float("nan")


def detection_images(model: YoloSession, val: ValSet, preds: Sequence[Decoded], conf: float) -> list[DetectionImage]:
    """Per image, the detections above ``conf`` as obj_ids next to the GT boxes."""
    ids = np.asarray(model.class_obj_ids, dtype=np.int64)
    out = []
    for k, det in enumerate(preds):
        keep = det.scores >= conf
        out.append(DetectionImage(det.boxes_xyxy[keep], det.scores[keep], ids[det.classes[keep]].tolist(),
                                  val.boxes[k], val.labels[k].tolist(), image_id=k))  # fmt: skip
    return out


def box_scores(model: YoloSession, val: ValSet, preds: Sequence[Decoded], conf: float) -> dict[str, Any]:
    """mAP@0.5 and per-class AP@0.5 (all detections given), precision and recall above ``conf``."""
    res = evaluate_detections(detection_images(model, val, preds, 0.0), iou_thresholds=(MATCH_IOU,))
    working = evaluate_detections(detection_images(model, val, preds, conf), iou_thresholds=(MATCH_IOU,))
    n_gt = {int(o): int(sum((labels == o).sum() for labels in val.labels)) for o in model.class_obj_ids}
    classes = [
        {"obj_id": int(o), "name": name, "gt": n_gt[int(o)], "ap50": res.ap_per_class[MATCH_IOU].get(int(o))}
        for o, name in zip(model.class_obj_ids, model.class_names, strict=True)
    ]
    return {
        "map50": res.mean_ap[MATCH_IOU],
        "classes": classes,
        "working_conf": conf,
        "precision": working.precision[MATCH_IOU],
        "recall": working.recall[MATCH_IOU],
        "tp": working.tp[MATCH_IOU],
        "fp": working.fp[MATCH_IOU],
        "fn": working.fn[MATCH_IOU],
        "reasons": working.reasons | {k: v for k, v in res.reasons.items() if k.startswith("mean_ap")},
    }


def run_detector(args: argparse.Namespace, data: Path, bar: Any) -> dict[str, Any]:
    """The detector's scores on the retail-fallen test frames, with pass/fail against the targets."""
    model = load_model(args.model_detector, "detector", args.threads)
    val = render_test_set(DETECTOR_SCENARIO, data / _folder(DETECTOR_SCENARIO, args), model, args, None, bar)
    preds, seconds = predict_all(model, val, args.ap_conf, bar, "detector inference")
    out = {"model": str(args.model_detector), "test_set": val.source, "images": len(val),
           "image_size": _image_size(val), "median_inference_ms": 1e3 * seconds}  # fmt: skip
    out |= box_scores(model, val, preds, args.conf)
    aps = [c["ap50"] for c in out["classes"]]
    out["pass_map50"] = out["map50"] is not None and out["map50"] >= TARGETS["map50_min"]
    out["pass_class_ap50"] = all(a is not None and a >= TARGETS["class_ap50_min"] for a in aps)
    out["pass"] = out["pass_map50"] and out["pass_class_ap50"]
    return out


def keypoint_errors(
    model: YoloSession, val: ValSet, preds: Sequence[Decoded], conf: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per GT instance, whether it is matched and its keypoint errors.

    Each GT box is matched to the detection of its class above ``conf`` with the highest box IoU
    (at least :data:`MATCH_IOU`); a detection may serve several GT boxes.

    Returns:
        matched: (G,) bool over all images' GT instances; errors: (G, K) px, NaN where unmatched
        or where the GT keypoint is undefined (behind the camera).
    """
    ids = np.asarray(model.class_obj_ids, dtype=np.int64)
    k = model.num_keypoints
    matched, errors = [], []
    for i, det in enumerate(preds):
        gt_boxes, gt_labels, gt_kp = val.boxes[i], val.labels[i], val.keypoints[i]
        if not len(gt_boxes):
            continue
        if gt_kp is None:
            raise PosekitError(f"{val.source}, image {i}: no GT keypoints (the models have no keypoint annotations)")
        sure = det.scores >= conf
        iou = box_iou(gt_boxes, det.boxes_xyxy[sure])  # (G, D)
        iou = np.where(gt_labels[:, None] == ids[det.classes[sure]][None, :], iou, -1.0)
        best = iou.argmax(axis=1) if iou.shape[1] else np.zeros(len(gt_boxes), np.int64)
        ok = iou[np.arange(len(gt_boxes)), best] >= MATCH_IOU if iou.shape[1] else np.zeros(len(gt_boxes), bool)
        err = np.full((len(gt_boxes), k), np.nan)
        if ok.any():
            pred_kp = det.keypoints[sure][best[ok]][..., :2]  # (M, K, 2)
            err[ok] = np.linalg.norm(pred_kp - gt_kp[ok], axis=-1)
        matched.append(ok)
        errors.append(err)
    if not matched:
        return np.zeros(0, bool), np.zeros((0, k))
    return np.concatenate(matched), np.concatenate(errors)


def _stats(errors_px: np.ndarray) -> dict[str, float | None]:
    """Median, mean and 90th percentile of the finite ``errors_px: (N,)``; None when there are none."""
    e = errors_px[np.isfinite(errors_px)]
    if not len(e):
        return {"median": None, "mean": None, "p90": None, "n": 0}
    return {"median": float(np.median(e)), "mean": float(e.mean()), "p90": float(np.percentile(e, 90)), "n": len(e)}


def keypoint_scores(model: YoloSession, matched: np.ndarray, errors_px: np.ndarray, width: int) -> dict[str, Any]:
    """Recall, error statistics (native px and scaled to :data:`KEYPOINT_SIZE`'s width) and per-keypoint medians."""
    names = list(model.info.keypoint_names) if model.info else [f"kp{j}" for j in range(model.num_keypoints)]
    scale = KEYPOINT_SIZE[0] / width
    rows = errors_px[matched]
    per_kp = [_stats(rows[:, j])["median"] for j in range(rows.shape[1])]
    out: dict[str, Any] = {
        "gt_instances": len(matched),
        "matched": int(matched.sum()),
        "recall": float(matched.mean()) if len(matched) else None,
        "error_px": _stats(rows.ravel()),
        "per_keypoint_median_px": dict(zip(names, per_kp, strict=True)),
        "scale_to_1280x720": scale,
    }
    if scale != 1.0:
        out["error_px_at_1280x720"] = _stats(rows.ravel() * scale)
    median_ref = (out.get("error_px_at_1280x720") or out["error_px"])["median"]
    out["pass"] = median_ref is not None and median_ref <= TARGETS["kpt_median_px_max"]
    return out


def refine_all(
    crop: YoloSession, val: ValSet, preds: Sequence[Decoded], conf: float, rotations: int, bar: Any
) -> tuple[list[Decoded], float]:
    """``preds`` with the second pass's keypoints on the detections above ``conf`` (where a crop
    detection qualifies), and the median time of the second pass per image (s)."""
    out, times = [], []
    task = bar.add_task("second pass (crops)", total=len(preds))
    for rgb, det in zip(val.images, preds, strict=True):
        sure = det.scores >= conf
        t0 = time.perf_counter()
        kps, ok = refine_keypoints(crop, rgb, det.boxes_xyxy[sure], rotations=rotations)
        times.append(time.perf_counter() - t0)
        assert det.keypoints is not None
        merged = det.keypoints.copy()
        merged[np.flatnonzero(sure)[ok]] = kps[ok]
        out.append(replace(det, keypoints=merged))
        bar.advance(task)
    bar.remove_task(task)
    return out, float(np.median(times)) if times else 0.0


def edge_fit_all(
    model: YoloSession, val: ValSet, preds: Sequence[Decoded], conf: float, models: dict[int, Any], bar: Any
) -> tuple[list[Decoded], float]:
    """``preds`` with the detections above ``conf`` moved onto their outline's image edges
    (:func:`posekit.geometry.plate.fit_keypoints_to_edges`, the defaults of ``detectors.onnx_keypoints``'s
    ``edge_refine``), and the median time of the fit per image (s)."""
    templates = {o: plate_template(m) for o, m in models.items()}
    ids = np.asarray(model.class_obj_ids, dtype=np.int64)
    out, times = [], []
    task = bar.add_task("edge fit", total=len(preds))
    for rgb, det in zip(val.images, preds, strict=True):
        assert det.keypoints is not None
        merged = det.keypoints.copy()
        t0 = time.perf_counter()
        grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
        for i in np.flatnonzero(det.scores >= conf):
            kps, _ = fit_keypoints_to_edges(
                grey, merged[i, :, :2].astype(np.float64), templates[int(ids[det.classes[i]])]
            )
            merged[i, :, :2] = kps
        times.append(time.perf_counter() - t0)
        out.append(replace(det, keypoints=merged))
        bar.advance(task)
    bar.remove_task(task)
    return out, float(np.median(times)) if times else 0.0


def run_keypoints(args: argparse.Namespace, data: Path, bar: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The keypoint models' errors on the brake-plates test frames, after the first pass and after the
    second (crop) pass; also the finite errors (px at 1280 width) of each."""
    model = load_model(args.model_keypoints, "keypoints", args.threads)
    val = render_test_set(KEYPOINT_SCENARIO, data / _folder(KEYPOINT_SCENARIO, args), model, args, KEYPOINT_SIZE, bar)
    preds, seconds = predict_all(model, val, min(args.ap_conf, args.conf), bar, "keypoint inference")
    size = _image_size(val)
    width = size[0] if size else KEYPOINT_SIZE[0]
    out = {"model": str(args.model_keypoints), "test_set": val.source, "images": len(val), "image_size": size,
           "median_inference_ms": 1e3 * seconds, "conf": args.conf}  # fmt: skip
    passes = {"first pass": preds}
    if args.model_crop is not None:
        crop = load_model(args.model_crop, "keypoints", args.threads)
        if crop.info is None or crop.info.crop_fill is None:
            sys.exit(f"{args.model_crop}: not a crop keypoint model (posekit train keypoints --crop)")
        passes["two passes"], crop_seconds = refine_all(crop, val, preds, args.conf, args.rotations, bar)
        out["rotations"] = args.rotations
        out["model_crop"], out["median_crop_ms"] = str(args.model_crop), 1e3 * crop_seconds
    if args.edges:
        root = data / _folder(KEYPOINT_SCENARIO, args)
        last = passes[list(passes)[-1]]
        passes["+ edge fit"], edge_seconds = edge_fit_all(model, val, last, args.conf, rendered_models(root), bar)
        out["median_edge_ms"] = 1e3 * edge_seconds
    errors_px: dict[str, np.ndarray] = {}
    out["passes"] = {}
    for name, found in passes.items():
        matched, errors = keypoint_errors(model, val, found, args.conf)
        out["passes"][name] = keypoint_scores(model, matched, errors, width)
        flat = errors[matched].ravel() * out["passes"][name]["scale_to_1280x720"]
        errors_px[name] = flat[np.isfinite(flat)]
    out |= out["passes"][list(passes)[-1]]  # the verdict is the pipelines' (the last pass)
    out["box_map50"] = box_scores(model, val, preds, args.conf)["map50"]
    return out, errors_px


def _folder(scenario: str, args: argparse.Namespace) -> str:
    """Folder name of a test set: the rendering arguments, so that a reused folder holds the same frames."""
    return f"{scenario}_seed{args.seed}_{args.scenes}x{args.frames}"


def _image_size(val: ValSet) -> list[int] | None:
    """(W, H) of the test images, None without images."""
    return [int(val.images[0].shape[1]), int(val.images[0].shape[0])] if len(val) else None


def plot_cdf(errors_px: dict[str, np.ndarray], path: Path) -> Path | None:
    """The empirical CDF of each pass's ``errors_px: (N,)`` with the target marked, as PNG (None without errors)."""
    if not any(len(e) for e in errors_px.values()):
        return None
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, errors in errors_px.items():
        e = np.sort(errors)
        ax.step(e, np.arange(1, len(e) + 1) / max(1, len(e)), where="post", label=f"{name} ({len(e)} keypoints)")
    ax.axvline(TARGETS["kpt_median_px_max"], color="tab:red", ls="--", label="target median 1.5 px")
    ax.axhline(0.5, color="grey", lw=0.5)
    ax.set(xlabel="keypoint error (px at 1280×720)", ylabel="fraction of keypoints", ylim=(0, 1))
    ax.set(xlim=(0, 20.0), title=f"{KEYPOINT_SCENARIO}: keypoint errors")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _num(x: float | None, fmt: str = ".3f") -> str:
    return "–" if x is None else format(x, fmt)


def _verdict(ok: bool) -> str:
    return "**pass**" if ok else "**FAIL**"


def markdown_detector(det: dict[str, Any]) -> list[str]:
    lines = [
        "## Detector", "",
        f"`{det['model']}` on {det['test_set']}, {det['images']} images of {_size(det['image_size'])}; "
        f"median inference {det['median_inference_ms']:.1f} ms per image.", "",
        "| class | obj_id | GT boxes | AP@0.5 | target | |", "|---|---|---|---|---|---|",
    ]  # fmt: skip
    for c in det["classes"]:
        ok = c["ap50"] is not None and c["ap50"] >= TARGETS["class_ap50_min"]
        lines.append(f"| {c['name']} | {c['obj_id']} | {c['gt']} | {_num(c['ap50'])} | "
                     f"≥ {TARGETS['class_ap50_min']:.2f} | {_verdict(ok)} |")  # fmt: skip
    lines += [
        f"| **all (mAP@0.5)** | | {sum(c['gt'] for c in det['classes'])} | {_num(det['map50'])} | "
        f"≥ {TARGETS['map50_min']:.2f} | {_verdict(det['pass_map50'])} |", "",
        f"At score ≥ {det['working_conf']:g}: precision {_num(det['precision'])}, recall {_num(det['recall'])} "
        f"({det['tp']} TP, {det['fp']} FP, {det['fn']} FN at IoU ≥ {MATCH_IOU}).", "",
    ]  # fmt: skip
    return lines


def markdown_keypoints(kp: dict[str, Any]) -> list[str]:
    passes = kp["passes"]
    second = ""
    if "model_crop" in kp:
        second = (f" Second pass: `{kp['model_crop']}`, {kp['rotations']} rotation(s) per crop, median "
                  f"{kp['median_crop_ms']:.1f} ms per image.")  # fmt: skip
    if "median_edge_ms" in kp:
        second += f" Edge fit: median {kp['median_edge_ms']:.1f} ms per image."
    lines = [
        "## Keypoints", "",
        f"First pass: `{kp['model']}` on {kp['test_set']}, {kp['images']} images of {_size(kp['image_size'])}; "
        f"median inference {kp['median_inference_ms']:.1f} ms per image; box mAP@0.5 {_num(kp['box_map50'])}.{second}",
        "",
        f"Plates matched (a detection of score ≥ {kp['conf']:g} with box IoU ≥ {MATCH_IOU}): "
        f"{kp['matched']} / {kp['gt_instances']} (recall {_num(kp['recall'])}).", "",
        "| keypoint error (px at 1280×720) | median | mean | 90th pct. | keypoints |", "|---|---|---|---|---|",
    ]  # fmt: skip
    for name, p in passes.items():
        e = p.get("error_px_at_1280x720") or p["error_px"]
        lines.append(f"| {name} | {_num(e['median'], '.2f')} | {_num(e['mean'], '.2f')} | {_num(e['p90'], '.2f')} | "
                     f"{e['n']} |")  # fmt: skip
    median = (kp.get("error_px_at_1280x720") or kp["error_px"])["median"]
    lines += [
        "", f"Target: median ≤ {TARGETS['kpt_median_px_max']} px at 1280×720 ({list(passes)[-1]}): "
        f"{_num(median, '.2f')} px, {_verdict(kp['pass'])}.", "",
        "| keypoint | " + " | ".join(f"median, {n} (px)" for n in passes) + " |",
        "|---|" + "---|" * len(passes),
    ]  # fmt: skip
    names = list(next(iter(passes.values()))["per_keypoint_median_px"])
    for name in names:
        cells = " | ".join(_num(p["per_keypoint_median_px"][name], ".2f") for p in passes.values())
        lines.append(f"| {name} | {cells} |")
    return [*lines, ""]


def _size(size: Sequence[int] | None) -> str:
    return "–" if size is None else f"{size[0]}×{size[1]}"


def markdown(result: dict[str, Any]) -> str:
    lines = ["# Accuracy of the learned models on rendered test scenes", "", f"`{result['command']}`", ""]
    verdicts = []
    if "detector" in result:
        lines += markdown_detector(result["detector"])
        verdicts.append(f"detector {_verdict(result['detector']['pass'])}")
    if "keypoints" in result:
        lines += markdown_keypoints(result["keypoints"])
        verdicts.append(f"keypoints {_verdict(result['keypoints']['pass'])}")
    lines += [f"Overall: {', '.join(verdicts) or 'nothing measured'} ({result['seconds_total']:.0f} s)."]
    return "\n".join(lines) + "\n"


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model-detector", type=Path, default=DETECTOR_MODEL, help="detector model folder")
    parser.add_argument("--model-keypoints", type=Path, default=KEYPOINT_MODEL, help="keypoint model folder")
    parser.add_argument("--model-crop", type=Path, default=CROP_MODEL,
                        help="second-pass crop keypoint model folder (default: the shipped one)")  # fmt: skip
    parser.add_argument("--first-pass-only", action="store_true", help="do not run the second (crop) pass")
    parser.add_argument("--rotations", type=int, default=4, choices=(1, 2, 4),
                        help="quarter-turn views per crop, second pass (default 4, as the pipelines)")  # fmt: skip
    parser.add_argument("--edges", action="store_true",
                        help="last pass: the outline-to-edges fit (onnx_keypoints edge_refine)")  # fmt: skip
    parser.add_argument("--scenes", type=int, default=10, help="rendered scenes per scenario (default 10)")
    parser.add_argument("--frames", type=int, default=8, help="frames per scene (default 8)")
    parser.add_argument("--seed", type=int, default=700_000, help="seed of the test scenes (default 700000)")
    parser.add_argument("--skip-detector", action="store_true", help="do not measure the detector")
    parser.add_argument("--skip-keypoints", action="store_true", help="do not measure the keypoint model")
    parser.add_argument("--threads", type=int, default=None, help="ONNX Runtime intra-op threads (default: its own)")
    parser.add_argument("--ap-conf", type=float, default=0.001, help="score threshold of the detections for AP")
    parser.add_argument("--conf", type=float, default=0.25, help="working score threshold (P/R, keypoints)")
    parser.add_argument("--data", type=Path, default=None, help="keep and reuse the rendered scenes here")
    parser.add_argument("--results", type=Path, default=RESULTS, help="output folder (default benchmarks/results)")
    args = parser.parse_args(argv)
    if args.scenes < 1 or args.frames < 1:
        parser.error(f"--scenes and --frames must be ≥ 1, got {args.scenes} and {args.frames}")
    if args.skip_detector and args.skip_keypoints:
        parser.error("--skip-detector and --skip-keypoints together leave nothing to measure")
    if args.first_pass_only:
        args.model_crop = None
    return args


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    t0 = time.perf_counter()
    command = "python benchmarks/exp_learned_accuracy.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    result: dict[str, Any] = {"command": command.strip(), "targets": TARGETS, "seed": args.seed,
                              "scenes": args.scenes, "frames": args.frames}  # fmt: skip
    errors_px: dict[str, np.ndarray] = {}
    with tempfile.TemporaryDirectory(prefix="learned_accuracy_") as tmp, progress_bar() as bar:
        data = args.data or Path(tmp)
        if not args.skip_detector:
            result["detector"] = run_detector(args, data, bar)
        if not args.skip_keypoints:
            result["keypoints"], errors_px = run_keypoints(args, data, bar)
    result["seconds_total"] = time.perf_counter() - t0
    args.results.mkdir(parents=True, exist_ok=True)
    if "keypoints" in result:
        png = plot_cdf(errors_px, args.results / "learned_accuracy_kpt_cdf.png")
        result["keypoints"]["cdf_png"] = None if png is None else png.name
    text = markdown(result)
    (args.results / "learned_accuracy.md").write_text(text)
    payload = json.dumps(jsonable(result), indent=1, ensure_ascii=False, allow_nan=False)
    (args.results / "learned_accuracy.json").write_text(payload + "\n")
    print(text)
    print(f"wrote {args.results / 'learned_accuracy.md'} and learned_accuracy.json")


if __name__ == "__main__":
    main()
