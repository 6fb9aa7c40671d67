"""``posekit bench``: several pipelines on the same frames, evaluated side by side.

Writes ``metrics.json``, the report and, per pipeline, ``NAME/predictions.jsonl`` (appended and
fsynced frame by frame, so ``resume=True`` runs only the frames not yet done), the effective
config and the BOP results CSV. The layout: docs/methods/report.md.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posekit.errors import ConfigError
from posekit.harness.evaluate import evaluate_pipeline, load_eval_images, write_metrics_json
from posekit.harness.executors import make_executor
from posekit.harness.observers import ProgressObserver, StatusLine
from posekit.harness.run import bop_dataset_name, bop_method_name, write_jsonl_record
from posekit.metrics.grasp import ParallelGripper
from posekit.registry import Registry, get_registry
from posekit.runner import Pipeline, load_pipeline
from posekit.stages import Grasper

__all__ = ["BenchResult", "read_records", "run_bench"]


@dataclass
class BenchResult:
    metrics: dict[str, Any]
    out_dir: Path
    reports: list[Path] = field(default_factory=list)


def read_records(path: Path, *, repair: bool = False) -> list[dict[str, Any]]:
    """The complete JSON lines of a predictions file; ``repair`` truncates a torn last line."""
    if not path.exists():
        return []
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if repair and end < len(data):
        with open(path, "r+b") as handle:
            handle.truncate(end)
            handle.flush()
            os.fsync(handle.fileno())
    records = []
    for line in data[:end].splitlines():
        if line.strip():
            records.append(json.loads(line))
    return records


def _records_to_results(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Latest record per frame (a resumed run may have re-run a frame torn by a crash)."""
    latest: dict[tuple[int, int], dict[str, Any]] = {}
    for rec in records:
        latest[(rec["scene_id"], rec["im_id"])] = rec
    return [latest[k] for k in sorted(latest)]


def _csv_rows_from_records(records: list[dict[str, Any]]) -> list[dict[str, Any]]:

    rows = []
    for rec in records:
        for pose in rec.get("poses", []):
            rows.append(
                {
                    "scene_id": rec["scene_id"],
                    "im_id": rec["im_id"],
                    "obj_id": pose["obj_id"],
                    "score": pose["score"],
                    "cam_from_obj": np.asarray(pose["cam_from_obj"]),
                    "time": rec["seconds"],
                }
            )
    return rows


def pipeline_gripper(pipe: Pipeline) -> ParallelGripper | None:
    """The parallel gripper a pipeline plans for: its grasper's ``max_width_m`` (None: the default).

    The grasp outcome is then checked with the opening the planner was allowed to use.
    """
    widths = [
        float(stage.params.max_width_m)
        for stage in pipe.nodes.values()
        if isinstance(stage, Grasper) and hasattr(stage.params, "max_width_m")
    ]
    return ParallelGripper(max_width_m=max(widths)) if widths else None


def _load_pipelines(pipelines: Sequence[str | Path | Pipeline], registry: Registry) -> list[Pipeline]:
    """The validated pipelines; two with one name are a :class:`ConfigError`."""
    pipes = [p if isinstance(p, Pipeline) else load_pipeline(p, registry=registry) for p in pipelines]
    names = [p.name for p in pipes]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ConfigError(f"two pipelines share the name {dupes[0]!r}; names must be unique", field="name")
    return pipes


@dataclass
class _BenchSetup:
    """What every pipeline of one bench shares: the dataset, its models and frames, and how to run."""

    dataset: Any
    models: Any
    keys: list[Any]
    out: Path
    dataset_name: str
    split_name: str
    registry: Registry
    executor: str = "local"
    workers: int = 1
    resume: bool = False
    frame_timeout_s: float | None = None
    ray_address: str | None = None
    progress: bool = False


def _run_pipeline(setup: _BenchSetup, pipe: Pipeline, label: str) -> list[dict[str, Any]]:
    """Run one pipeline on the frames not done yet (all unless resuming); returns its records, by frame."""
    from posekit.datasets.bop import results_csv_name, write_results_csv

    pdir = setup.out / pipe.name
    pdir.mkdir(parents=True, exist_ok=True)
    (pdir / "effective_config.json").write_text(json.dumps(pipe.effective_config(), indent=2) + "\n")
    pred_path = pdir / "predictions.jsonl"
    done: set[tuple[int, int]] = set()
    if setup.resume:
        done = {(r["scene_id"], r["im_id"]) for r in read_records(pred_path, repair=True)}
    elif pred_path.exists():
        pred_path.unlink()
    todo = [k for k in setup.keys if (k.scene_id, k.im_id) not in done]
    timeout = setup.frame_timeout_s if setup.frame_timeout_s is not None else pipe.spec.config.frame_timeout_s
    runner = make_executor(
        setup.executor, pipe, setup.models, workers=setup.workers, timeout_s=timeout, ray_address=setup.ray_address,
    )  # fmt: skip
    observer = ProgressObserver(len(todo), label, enabled=setup.progress)
    setup.registry.pm.register(observer)
    try:
        with observer, open(pred_path, "a", encoding="utf-8") as handle:
            for result in runner.run(todo, lambda key: setup.dataset.frame(key)):
                write_jsonl_record(handle, result.to_record())
    finally:
        setup.registry.pm.unregister(observer)
    records = _records_to_results(read_records(pred_path))
    wanted = {(k.scene_id, k.im_id) for k in setup.keys}
    records = [r for r in records if (r["scene_id"], r["im_id"]) in wanted]
    csv_name = results_csv_name(bop_method_name(pipe.name), setup.dataset_name, setup.split_name)
    write_results_csv(pdir / csv_name, _csv_rows_from_records(records))
    return records


def _evaluate_and_report(
    setup: _BenchSetup, pipes: Sequence[Pipeline], all_records: dict[str, list[dict[str, Any]]], *, reports: bool
) -> BenchResult:
    """Evaluate every pipeline, write metrics.json and (``reports``) the report, with a status line."""
    # evaluation and the report take a while without a progress bar: say what is running
    with StatusLine(enabled=setup.progress) as status:
        status.update("reading the ground truth")
        images = load_eval_images(setup.dataset, setup.keys)
        targets = setup.dataset.targets()
        metrics: dict[str, Any] = {
            "dataset": setup.dataset_name, "split": setup.split_name, "frames": len(setup.keys), "pipelines": {},
        }  # fmt: skip
        evaluations = {}
        for i, pipe in enumerate(pipes, 1):
            status.update(f"evaluating {pipe.name} ({i}/{len(pipes)})")
            entry, result = evaluate_pipeline(
                all_records[pipe.name], images, setup.models, targets=targets, gripper=pipeline_gripper(pipe)
            )
            metrics["pipelines"][pipe.name] = entry
            evaluations[pipe.name] = result
        metrics = write_metrics_json(setup.out / "metrics.json", metrics)
        bench = BenchResult(metrics=metrics, out_dir=setup.out)
        if reports:
            status.update("writing the report")
            bench.reports = _write_reports(
                setup.out, metrics, evaluations, all_records, setup.dataset, setup.models,
                status=lambda text: status.update(f"writing the report: {text}"),
            )  # fmt: skip
    return bench


def run_bench(
    pipelines: Sequence[str | Path | Pipeline],
    *,
    dataset_root: str | Path,
    out_dir: str | Path,
    split: str = "test",
    split_type: str | None = None,
    workers: int = 1,
    executor: str = "local",
    resume: bool = False,
    frame_timeout_s: float | None = None,
    ray_address: str | None = None,
    limit: int | None = None,
    registry: Registry | None = None,
    progress: bool = False,
    reports: bool = True,
    evaluate: bool = True,
    base_from_cam: np.ndarray | None = None,
) -> BenchResult:
    """Run, evaluate and report (see the module docstring); ``evaluate=False`` only runs.

    ``base_from_cam`` (4, 4), when given, replaces every frame's extrinsics (see
    :class:`posekit.datasets.bop.BopDataset`)."""
    from posekit.datasets.bop import BopDataset

    registry = registry or get_registry()
    pipes = _load_pipelines(pipelines, registry)
    dataset = BopDataset(dataset_root, split=split, split_type=split_type, base_from_cam=base_from_cam)
    keys = list(dataset.keys())
    if limit is not None:
        keys = keys[: max(0, limit)]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    setup = _BenchSetup(
        dataset=dataset, models=dataset.models(), keys=keys, out=out,
        dataset_name=bop_dataset_name(Path(dataset_root)),
        split_name=split if split_type is None else f"{split}_{split_type}", registry=registry,
        executor=executor, workers=workers, resume=resume, frame_timeout_s=frame_timeout_s, ray_address=ray_address,
        progress=progress,
    )  # fmt: skip
    all_records: dict[str, list[dict[str, Any]]] = {}
    for i, pipe in enumerate(pipes, 1):
        label = f"{pipe.name} ({i}/{len(pipes)})" if len(pipes) > 1 else pipe.name
        all_records[pipe.name] = _run_pipeline(setup, pipe, label)
    if not evaluate:
        return BenchResult(metrics={}, out_dir=out)
    return _evaluate_and_report(setup, pipes, all_records, reports=reports)


def _write_reports(
    out: Path,
    metrics: dict[str, Any],
    evaluations: dict[str, Any],
    records: Any,
    dataset: Any,
    models: Any,
    **kwargs: Any,
) -> list[Path]:
    from posekit.harness.report import write_reports

    return write_reports(
        out, metrics=metrics, evaluations=evaluations, records=records, dataset=dataset, models=models, **kwargs
    )
