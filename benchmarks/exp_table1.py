"""Paper 000, Table I: ablation of the cut-and-paste training data of the noodle-cup detector.

Run ``.venv/bin/python benchmarks/exp_table1.py`` (five nano detectors trained on the CPU, each for
``--epochs × --images-per-epoch`` generated images, 3,000 by default; the training time of each is
written to the results). ``--rows 1,4`` trains and scores a subset. Writes ``benchmarks/results/table1.md``
and ``table1.json`` (``--results``) and prints the table; the runs go to ``--out``
(``benchmarks/results/table1_runs/row<N>/``: model.onnx, model.json, curve.png, checkpoint.pt, cutpaste.json).

**Rows.** Paper 000 §III-A builds its YOLO training set in four steps and Table I trains one detector
after each; here each row is a :class:`~posekit.learn.data.CutPasteConfig` of
:class:`~posekit.learn.data.DetectionSampler` for the three ``retail-fallen`` cups (Cup Noodle, Curry,
Seafood, which differ only in the label):

===  ===========================================  ===========  ==========  ===========  ======  =====================
row  training data                                backgrounds  transforms  distractors  blur    domain randomisation
===  ===========================================  ===========  ==========  ===========  ======  =====================
1    isolated objects (on a plain grey)           ✗            ✗           ✗            ✓       ✗
2    + random background                          ✓            ✗           ✗            ✓       ✗
3    + random transformations                     ✓            ✓           ✗            ✓       ✗
4    + random objects (distractors)               ✓            ✓           ✓            ✓       ✗
5    row 4 + posekit's domain randomisation       ✓            ✓           ✓            ✓       ✓
===  ===========================================  ===========  ==========  ===========  ======  =====================

Rows 1–4 are the paper's (its final blur on, posekit's domain randomisation off: the paper has none);
row 5 is posekit's default generator, the one the shipped ``retail-fallen`` detector is trained with.
Every row trains the same network (``nano``) with the same budget, seed and schedule.

**Resuming.** A row whose ``model.onnx`` exists is only scored (its model.json must record the same
budget); a killed training continues from its ``checkpoint.pt``.

**Scoring.** On rendered ``retail-fallen`` scenes (``--test-scenes × --test-frames`` frames, seed
700,000 + ``--seed``; training validates on other scenes, seed 900,000 + ``--seed``, and trains on
cut-and-paste images only). A GT instance counts when it is at least 10 % visible. At the detector's
default confidence 0.25:

* *successful detection rate*: the share of GT instances matched by a detection of their class at
  IoU ≥ 0.5 (greedy by score, :func:`posekit.metrics.detection.match_detections`);
* *false detection rate*: unmatched detections per image (another cup's label, IoU < 0.5, or a
  duplicate); the table also shows how many of them name another cup on a true cup's box.

mAP@0.5 and the per-cup AP rank all detections above 0.001 (:func:`~posekit.metrics.detection.evaluate_detections`).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from _paper000_common import jsonable

from posekit.learn.data import CutPasteConfig
from posekit.learn.runtime import load_yolo
from posekit.learn.train import (
    CHECKPOINT,
    ClassTable,
    TrainConfig,
    build_sampler,
    class_table,
    resolve_source,
    run_training,
)
from posekit.learn.validate import ValSet, scenario_valset
from posekit.metrics.detection import DetectionImage, box_iou, evaluate_detections, match_detections

RESULTS = Path(__file__).resolve().parent / "results"
SCENARIO = "retail-fallen"
CONF = 0.25  # the detectors' default confidence threshold (detectors.yolo_onnx, YoloSession.predict)
MAP_CONF = 0.001  # rank nearly every detection for the AP, as the trainer's validation does
IOU_MATCH = 0.5
TEST_SEED = 700_000  # + --seed: test scenes; the trainer validates on 900_000 + seed
VAL_SEED = 900_000


@dataclass(frozen=True)
class Variant:
    """One row: its generator switches and the paper's (successful detection rate, false detections per image)."""

    key: str
    label: str
    switches: dict[str, bool]
    paper: tuple[float, float] | None

    @property
    def folder(self) -> str:
        return f"row{self.key}"


def _switches(steps: int, domain_randomisation: bool) -> dict[str, bool]:
    """The CutPasteConfig switches after ``steps`` of the paper's steps 2–4 (backgrounds, transforms, distractors)."""
    on = ("backgrounds", "transforms", "distractors")
    return {name: i < steps for i, name in enumerate(on)} | {
        "final_blur": True,
        "domain_randomisation": domain_randomisation,
    }


VARIANTS = (
    Variant("1", "isolated objects", _switches(0, False), (0.090, 1.6)),
    Variant("2", "+ random background", _switches(1, False), (0.63, 0.030)),
    Variant("3", "+ random transformations", _switches(2, False), (0.84, 0.0)),
    Variant("4", "+ random objects", _switches(3, False), (0.94, 0.0)),
    Variant("5", "row 4 + posekit domain randomisation", _switches(3, True), None),
)


def _progress(enabled: bool) -> Any:
    """A rich progress bar on stderr (silent when disabled)."""
    from rich import progress as rp
    from rich.console import Console

    return rp.Progress(
        rp.TextColumn("{task.description}"), rp.BarColumn(), rp.MofNCompleteColumn(), rp.TimeElapsedColumn(),
        console=Console(stderr=True), disable=not enabled,
    )  # fmt: skip


def render_set(
    root: Path, *, scenes: int, frames: int, seed: int, source: Any, table: ClassTable, show: bool, what: str
) -> ValSet:
    """Rendered scenario frames with their GT boxes (``root/<size and seed>``, reused when already there)."""
    folder = root / f"{what}_{scenes}x{frames}_seed{seed}"
    with _progress(show) as bar:
        task = bar.add_task(f"rendering the {what} scenes", total=scenes * frames)
        return scenario_valset(SCENARIO, folder, class_obj_ids=table.obj_ids, models=source.models, scenes=scenes,
                               frames=frames, seed=seed,
                               progress=lambda done, total: bar.update(task, completed=done, total=total))  # fmt: skip


def _check_earlier_run(out: Path, config: TrainConfig, cut_paste: CutPasteConfig) -> None:
    """A finished or killed run in ``out`` is reused only when it has this generator and (finished) this budget.

    The checkpoint checks the budget of a killed run itself, but not the generator settings.
    """
    diff = []
    saved = out / "cutpaste.json"
    if saved.is_file() and json.loads(saved.read_text()) != json.loads(cut_paste.model_dump_json()):
        diff.append("the generator settings (cutpaste.json) differ")
    if (out / "model.json").is_file():
        done = json.loads((out / "model.json").read_text()).get("training", {}).get("config", {})
        now = config.to_dict()
        keys = ("kind", "size", "epochs", "images_per_epoch", "batch", "imgsz", "seed")
        diff += [f"{k}: {done.get(k)!r} there, {now[k]!r} now" for k in keys if done.get(k) != now[k]]
    if diff:
        raise SystemExit(f"{out}: a model of another run is there ({'; '.join(diff)}): choose another --out")


def train_variant(
    variant: Variant, config: TrainConfig, source: Any, table: ClassTable, val: ValSet, out_root: Path, *,
    show: bool, command: str,
) -> Path:  # fmt: skip
    """Train the row's detector into ``out_root/row<N>`` unless its model.onnx exists; resume a killed run."""
    out = out_root / variant.folder
    cut_paste = source.config(CutPasteConfig(**variant.switches))
    _check_earlier_run(out, config, cut_paste)
    if (out / "model.onnx").is_file():
        print(f"row {variant.key}: {out / 'model.onnx'} exists, not retrained", flush=True)
        return out
    out.mkdir(parents=True, exist_ok=True)
    (out / "cutpaste.json").write_text(cut_paste.model_dump_json(indent=1) + "\n")
    # build_sampler takes the generator settings from source.config(): hand it this row's.
    row_source = SimpleNamespace(models=source.models, intrinsics=source.intrinsics, config=lambda base=None: cut_paste)
    print(f"row {variant.key} ({variant.label}): rendering the object shots", flush=True)
    sampler = build_sampler(row_source, table, seed=config.seed, imgsz=config.imgsz)
    resume = (out / CHECKPOINT).is_file()
    if resume:
        print(f"row {variant.key}: resuming from {out / CHECKPOINT}", flush=True)
    run_training(config, source=source, out_dir=out, scenario=SCENARIO, resume=resume, progress=show,
                 command=f"{command}  # row {variant.key}", sampler=sampler, val=val)  # fmt: skip
    return out


def _false_kinds(det_boxes: np.ndarray, det_labels: np.ndarray, gt_boxes: np.ndarray, gt_labels: np.ndarray) -> dict:
    """Counts of unmatched detections ``(F, 4)`` by kind: a duplicate of a matched GT box of its class,
    another cup's label on a GT box (IoU ≥ 0.5 with a GT of another class), or neither (background or
    a box off by more than the IoU threshold)."""
    if len(det_boxes) == 0 or len(gt_boxes) == 0:
        return {"duplicate": 0, "confused": 0, "other": len(det_boxes)}
    near = box_iou(det_boxes, gt_boxes) >= IOU_MATCH
    same = det_labels[:, None] == gt_labels[None, :]
    duplicate = (near & same).any(axis=1)
    confused = (near & ~same).any(axis=1) & ~duplicate
    return {"duplicate": int(duplicate.sum()), "confused": int(confused.sum()),
            "other": int((~duplicate & ~confused).sum())}  # fmt: skip


def evaluate_variant(model_dir: Path, test: ValSet, names: dict[int, str], *, threads: int | None, show: bool) -> dict:
    """Successful and false detection rates at :data:`CONF`, mAP@0.5 and per-cup AP on the test frames."""
    session = load_yolo(model_dir, threads=threads)
    ids = np.asarray(session.class_obj_ids, dtype=np.int64)
    ranked: list[DetectionImage] = []
    gt_per_class = dict.fromkeys(names, 0)
    hit_per_class = dict.fromkeys(names, 0)
    false = {"duplicate": 0, "confused": 0, "other": 0}
    seconds = 0.0
    with _progress(show) as bar:
        for k in bar.track(range(len(test)), description=f"scoring {model_dir.name}"):
            rgb, gt_boxes, gt_labels = test.images[k], test.boxes[k], test.labels[k]
            wide = session.predict(rgb, conf_threshold=MAP_CONF)
            ranked.append(DetectionImage(wide.boxes_xyxy, wide.scores, ids[wide.classes].tolist(), gt_boxes,
                                         gt_labels.tolist(), image_id=k))  # fmt: skip
            t0 = time.perf_counter()
            det = session.predict(rgb, conf_threshold=CONF)
            seconds += time.perf_counter() - t0
            labels = ids[det.classes]
            match = match_detections(det.boxes_xyxy, det.scores, labels.tolist(), gt_boxes, gt_labels.tolist(),
                                     IOU_MATCH)  # fmt: skip
            hit = np.zeros(len(gt_labels), dtype=bool)
            hit[match[match >= 0]] = True
            for obj_id in names:
                gt_per_class[obj_id] += int((gt_labels == obj_id).sum())
                hit_per_class[obj_id] += int(hit[gt_labels == obj_id].sum())
            miss = match < 0
            for kind, n in _false_kinds(det.boxes_xyxy[miss], labels[miss], gt_boxes, gt_labels).items():
                false[kind] += n
    n_gt, n_images = sum(gt_per_class.values()), len(test)
    ap = evaluate_detections(ranked, iou_thresholds=(IOU_MATCH,))
    return {
        "images": n_images,
        "gt_instances": n_gt,
        "detected": sum(hit_per_class.values()),
        "successful_rate": sum(hit_per_class.values()) / n_gt if n_gt else None,
        "false_per_image": sum(false.values()) / n_images if n_images else None,
        "false_detections": false,
        "successful_rate_per_class": {
            names[o]: hit_per_class[o] / gt_per_class[o] if gt_per_class[o] else None for o in names
        },
        "map50": ap.mean_ap[IOU_MATCH],
        "ap50": {names[o]: ap.ap_per_class[IOU_MATCH].get(o) for o in names},
        "predict_ms": 1e3 * seconds / max(1, n_images),
    }


def training_record(model_dir: Path) -> dict[str, Any]:
    """Training time, epochs and the last validation mAP@0.5, from the run's model.json."""
    doc = json.loads((model_dir / "model.json").read_text())
    training = doc.get("training", {})
    history = training.get("history") or [{}]
    return {
        "train_seconds": training.get("train_seconds"),
        "epochs": len(training.get("history") or []),
        "images_per_s": training.get("images_per_s"),
        "val_map50": history[-1].get("val_map50"),
    }


def _fmt(value: float | None, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def table_rows(rows: list[dict[str, Any]], names: list[str]) -> tuple[list[str], list[list[str]]]:
    """Header and cells of the result table (shared by the printed and the markdown table)."""
    header = ["row", "training data", "bg", "tf", "distr", "DR", "paper success", "paper false/img", "success",
              "false/img (confused)", "mAP@0.5", *[f"AP {n}" for n in names], "train min"]  # fmt: skip
    cells = []
    for r in rows:
        s, res, paper = r["switches"], r["result"], r["paper"]
        marks = ["✓" if s[k] else "✗" for k in ("backgrounds", "transforms", "distractors", "domain_randomisation")]
        secs = r["training"]["train_seconds"]
        false = res["false_detections"]["confused"]
        cells.append([
            r["row"], r["label"], *marks,
            _fmt(paper[0], 3) if paper else "–", _fmt(paper[1], 3) if paper else "–",
            _fmt(res["successful_rate"]), f"{_fmt(res['false_per_image'])} ({false / max(1, res['images']):.2f})",
            _fmt(res["map50"]), *[_fmt(res["ap50"][n]) for n in names], _fmt(None if secs is None else secs / 60, 1),
        ])  # fmt: skip
    return header, cells


def print_table(header: list[str], cells: list[list[str]], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for name in header:
        table.add_column(name, overflow="fold")
    for row in cells:
        table.add_row(*row)
    Console(width=max(120, 12 * len(header))).print(table)


def markdown(header: list[str], cells: list[list[str]], meta: dict[str, Any]) -> str:
    budget = meta["budget"]
    lines = [
        "### Table I — ablation of the detector training data (paper 000 §IV-A)",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *["| " + " | ".join(row) + " |" for row in cells],
        "",
        "bg: random backgrounds (else plain grey); tf: random transformations; distr: random distractor objects; "
        "DR: posekit's domain randomisation (lighting, sensor noise, JPEG, motion and defocus blur, occluder "
        "patches). The final blur is on in every row. *success*: share of the GT cups (≥ 10 % visible) matched "
        f"by a detection of their class at IoU ≥ {IOU_MATCH} with confidence > {CONF}; *false/img*: unmatched "
        "detections per image, in brackets those naming another cup on a true cup's box; mAP@0.5 and AP over "
        f"all detections above {MAP_CONF}.",
        "",
        f"Command: `{meta['command']}`",
        "",
        f"Budget per row: nano detector, epochs × images per epoch = {budget['epochs']} × "
        f"{budget['images_per_epoch']}, batch {budget['batch']}, input {budget['imgsz']} px, seed {budget['seed']}, "
        f"torch threads: {budget['threads'] or 'default'}. "
        f"Test set: {meta['test']}. Validation during training: {meta['val']}.",
        "",
        "Training time per row (minutes): "
        + ", ".join(f"row {r[0]} {r[-1]}" for r in cells)
        + f". Whole run: {meta['seconds_total'] / 60:.1f} min.",
        "",
        "Why the numbers differ from the paper's: the paper scores 33 real photographs of one targeted "
        "cup, with one target per picture, while posekit scores rendered retail-fallen frames (cups on a "
        "shelf and fallen on the floor, among clutter, seen by the Carmine 1.09 model) with several cups of "
        "three look-alike variants per image, so a wrong variant counts as a false detection and a miss. "
        "The test frames come from posekit's renderer, as the training shots do, so they lack the paper's gap "
        "between renders and a real camera, which is what the later steps of the generator address. The "
        "training budget here is small and equal for "
        "every row (the paper does not give its own), so the later rows, whose data is more varied, may not "
        "have converged; and posekit pastes 1–3 targets per image where the paper pastes one. The rates are "
        f"counts over {meta['gt_instances']} GT instances in {meta['images']} images, so a difference of a "
        "few hundredths is within the noise.",
    ]
    return "\n".join(lines) + "\n"


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=6, help="training epochs per row")
    parser.add_argument("--images-per-epoch", type=int, default=500, help="generated training images per epoch")
    parser.add_argument("--imgsz", type=int, default=320, help="square network input, px (a multiple of 32)")
    parser.add_argument("--batch", type=int, default=16, help="images per optimiser step")
    parser.add_argument("--seed", type=int, default=0, help="seed of the weights, the data and the scenes")
    parser.add_argument("--threads", type=int, default=None, help="torch and ONNX Runtime threads (default: theirs)")
    parser.add_argument("--workers", type=int, default=1, help="data-generating processes (0: in the trainer)")
    parser.add_argument("--rows", default=",".join(v.key for v in VARIANTS), help="rows to run, e.g. 1,4,5")
    parser.add_argument("--test-scenes", type=int, default=4, help="rendered test scenes")
    parser.add_argument("--test-frames", type=int, default=6, help="frames per test scene")
    parser.add_argument("--val-scenes", type=int, default=1, help="rendered validation scenes (during training)")
    parser.add_argument("--val-frames", type=int, default=4, help="frames per validation scene")
    parser.add_argument("--out", type=Path, default=RESULTS / "table1_runs", help="folder of the runs and scenes")
    parser.add_argument("--results", type=Path, default=RESULTS, help="folder of table1.md and table1.json")
    args = parser.parse_args()
    known = {v.key for v in VARIANTS}
    args.rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    if not args.rows or any(r not in known for r in args.rows):
        parser.error(f"--rows: expected some of {', '.join(sorted(known))}, got {args.rows}")
    return args


def main() -> None:
    args = parse_args()
    t0 = time.perf_counter()
    show = sys.stderr.isatty()
    command = shlex.join(["python", *sys.argv])
    config = TrainConfig(kind="detector", size="nano", epochs=args.epochs, images_per_epoch=args.images_per_epoch,
                         batch=args.batch, imgsz=args.imgsz, seed=args.seed, threads=args.threads,
                         workers=args.workers)  # fmt: skip
    source = resolve_source(None, SCENARIO)
    table = class_table(source.models, "detector")
    names = dict(zip(table.obj_ids, table.names, strict=True))
    val = render_set(args.out, scenes=args.val_scenes, frames=args.val_frames, seed=VAL_SEED + args.seed,
                     source=source, table=table, show=show, what="val")  # fmt: skip
    test = render_set(args.out, scenes=args.test_scenes, frames=args.test_frames, seed=TEST_SEED + args.seed,
                      source=source, table=table, show=show, what="test")  # fmt: skip
    rows = []
    for variant in (v for v in VARIANTS if v.key in args.rows):
        model_dir = train_variant(variant, config, source, table, val, args.out, show=show, command=command)
        result = evaluate_variant(model_dir, test, names, threads=args.threads, show=show)
        rows.append(
            {"row": variant.key, "label": variant.label, "switches": variant.switches, "paper": variant.paper,
             "model_dir": str(model_dir), "training": training_record(model_dir), "result": result}
        )  # fmt: skip
        print(f"row {variant.key}: success {_fmt(result['successful_rate'])}, "
              f"false/img {_fmt(result['false_per_image'])}, mAP@0.5 {_fmt(result['map50'])}", flush=True)  # fmt: skip
    meta = {
        "command": command,
        "budget": {k: getattr(config, k) for k in ("epochs", "images_per_epoch", "batch", "imgsz", "seed", "threads")},
        "test": f"{test.source}, {sum(len(b) for b in test.boxes)} GT instances",
        "val": val.source,
        "images": len(test),
        "gt_instances": sum(len(b) for b in test.boxes),
        "seconds_total": time.perf_counter() - t0,
    }
    header, cells = table_rows(rows, list(names.values()))
    print_table(header, cells, "paper 000 Table I — training data ablation")
    args.results.mkdir(parents=True, exist_ok=True)
    payload = {"experiment": "paper 000 Table I", "scenario": SCENARIO, "conf_threshold": CONF,
               "iou_threshold": IOU_MATCH, **meta, "train_config": config.to_dict(), "rows": rows}  # fmt: skip
    (args.results / "table1.json").write_text(json.dumps(jsonable(payload), indent=1, ensure_ascii=False) + "\n")
    (args.results / "table1.md").write_text(markdown(header, cells, meta))
    print(f"wrote {args.results / 'table1.json'} and table1.md ({meta['seconds_total'] / 60:.1f} min)")


if __name__ == "__main__":
    main()
