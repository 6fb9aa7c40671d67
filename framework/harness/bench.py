"""``posekit bench``: several pipelines on the same frames, evaluated side by side.

Writes ``metrics.json``, the report and, per pipeline, ``NAME/predictions.jsonl`` (appended and
fsynced frame by frame, so ``resume=True`` runs only the frames not yet done), the effective
config with its hash (``config.sha256``: a changed pipeline is not resumed) and the BOP results
CSV. The layout: docs/methods/report.md; what bad input does: docs/reliability.md.
"""

from __future__ import annotations

import hashlib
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
from posekit.harness.observers import ProgressObserver, StatusLine, stderr_console
from posekit.harness.run import bop_dataset_name, bop_method_name, unlink_symlink, write_jsonl_record
from posekit.metrics.grasp import ParallelGripper
from posekit.registry import Registry, get_registry
from posekit.runner import Pipeline, load_pipeline
from posekit.stages import Grasper
from posekit.worker import is_infrastructure_error, parse_memory

__all__ = ["BenchResult", "read_records", "run_bench"]


@dataclass
class BenchResult:
    metrics: dict[str, Any]
    out_dir: Path
    reports: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_matrix(value: Any, shape: tuple[int, ...]) -> bool:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return arr.shape == shape and bool(np.isfinite(arr).all())


#: What evaluation reads of each entry of a record's lists: key -> the shape of a number array (() a number).
_ENTRY_FIELDS = {
    "poses": {"obj_id": None, "score": (), "cam_from_obj": (4, 4)},
    "detections": {"score": (), "bbox_xyxy": (4,)},
    "grasps": {"obj_id": None, "score": (), "width": (), "cam_from_gripper": (4, 4), "approach": (3,),
               "pre_grasp_cam_from_gripper": (4, 4)},
}  # fmt: skip


def _entry_ok(entry: Any, fields: dict[str, tuple[int, ...] | None]) -> bool:
    if not isinstance(entry, dict):
        return False
    return all(
        _is_int(entry.get(k)) if shape is None else _is_matrix(entry.get(k), shape) for k, shape in fields.items()
    )


def _parse_record(line: bytes) -> dict[str, Any] | None:
    """One predictions line as a record, or None when it is not a record evaluation can read."""
    try:
        rec = json.loads(line)
    except (ValueError, RecursionError):
        return None
    if not isinstance(rec, dict) or not (_is_int(rec.get("scene_id")) and _is_int(rec.get("im_id"))):
        return None
    if not isinstance(rec.get("errors", {}), dict) or not isinstance(rec.get("node_seconds", {}), dict):
        return None
    for key, fields in _ENTRY_FIELDS.items():
        entries = rec.get(key, [])
        if not isinstance(entries, list) or not all(_entry_ok(e, fields) for e in entries):
            return None
    return rec


def read_records(path: Path, *, repair: bool = False, bad_lines: list[int] | None = None) -> list[dict[str, Any]]:
    """The complete JSON lines of a predictions file; ``repair`` truncates a torn last line.

    A complete line that is not a record is skipped (its frame counts as not done) and its
    1-based number appended to ``bad_lines``.
    """
    if not path.exists() or path.is_symlink():
        return []
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if repair and end < len(data):
        with open(path, "r+b") as handle:
            handle.truncate(end)
            handle.flush()
            os.fsync(handle.fileno())
    records = []
    for number, line in enumerate(data[:end].split(b"\n"), 1):
        if not line.strip():
            continue
        rec = _parse_record(line)
        if rec is None:
            if bad_lines is not None:
                bad_lines.append(number)
            continue
        records.append(rec)
    return records


def config_hash(pipe: Pipeline) -> str:
    """SHA-256 of what decides a pipeline's results: its effective config without the file path and prose."""
    return _hash_effective(pipe.effective_config())


def _hash_effective(config: dict[str, Any]) -> str:
    kept = {k: v for k, v in config.items() if k not in ("source", "description", "paper", "frame_timeout_s")}
    text = json.dumps(kept, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


_HASH_FILE = "config.sha256"


def _stored_hash(pdir: Path) -> str | None:
    """The config hash the results in ``pdir`` were computed with (None: unknown)."""
    path = pdir / _HASH_FILE
    if path.is_file() and not path.is_symlink():
        return path.read_text(encoding="utf-8", errors="replace").strip()
    legacy = pdir / "effective_config.json"
    if legacy.is_file() and not legacy.is_symlink():
        try:
            return _hash_effective(json.loads(legacy.read_text(encoding="utf-8")))
        except (ValueError, AttributeError):
            return None
    return None


def _check_resumable(out: Path, pipes: Sequence[Pipeline], *, force: bool) -> set[str]:
    """Names of the pipelines whose results in ``out`` came from another config (restarted with ``force``).

    Raises:
        ConfigError: a pipeline changed since its results were written, and not ``force``.
    """
    changed = set()
    for pipe in pipes:
        pdir = out / pipe.name
        if not (pdir / "predictions.jsonl").is_file():
            continue
        stored, now = _stored_hash(pdir), config_hash(pipe)
        if stored is not None and stored != now:
            if not force:
                raise ConfigError(
                    f"{pipe.spec.file or pipe.name}: pipeline {pipe.name!r} changed since its results in {pdir} were "
                    f"written (config hash {stored[:12]}, now {now[:12]}); resuming would mix results of two "
                    "configs. Use --resume --force to restart this pipeline afresh, or another --out",
                    field="--resume",
                )
            changed.add(pipe.name)
    return changed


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
    memory_bytes: int | None = None
    recycle_every: int | None = None
    restart: set[str] = field(default_factory=set)  # pipelines resumed afresh (their config changed)
    warnings: list[str] = field(default_factory=list)


def _done_frames(setup: _BenchSetup, pipe: Pipeline, pred_path: Path) -> set[tuple[int, int]]:
    """The frames of a resumed pipeline already done: not those lost to a worker, nor unreadable lines."""
    bad: list[int] = []
    records = _records_to_results(read_records(pred_path, repair=True, bad_lines=bad))
    if bad:
        lines = ", ".join(map(str, bad[:10])) + (" ..." if len(bad) > 10 else "")
        setup.warnings.append(
            f"{pred_path}: line(s) {lines} are not prediction records: skipped (a frame without a readable "
            "record runs again)"
        )
    lost = {
        (r["scene_id"], r["im_id"])
        for r in records
        if any(is_infrastructure_error(m) for m in (r.get("errors") or {}).values())
    }
    if lost:
        setup.warnings.append(f"{pipe.name}: {len(lost)} frame(s) lost to a dead or timed-out worker: run again")
    return {(r["scene_id"], r["im_id"]) for r in records} - lost


def _prepare_pipeline_dir(setup: _BenchSetup, pipe: Pipeline, *, fresh: bool) -> Path:
    """``OUT/NAME`` with the effective config and its hash, as a real folder (a planted link is replaced).

    ``fresh`` deletes earlier predictions first, so they never sit beside another config's hash.
    """
    pdir = setup.out / pipe.name
    unlink_symlink(pdir)
    pdir.mkdir(parents=True, exist_ok=True)
    for name in ("effective_config.json", _HASH_FILE, "predictions.jsonl"):
        unlink_symlink(pdir / name)
    if fresh:
        (pdir / "predictions.jsonl").unlink(missing_ok=True)
    (pdir / "effective_config.json").write_text(json.dumps(pipe.effective_config(), indent=2) + "\n")
    (pdir / _HASH_FILE).write_text(config_hash(pipe) + "\n")
    return pdir


def _run_pipeline(setup: _BenchSetup, pipe: Pipeline, label: str) -> list[dict[str, Any]]:
    """Run one pipeline on the frames not done yet (all unless resuming); returns its records, by frame."""
    from posekit.datasets.bop import results_csv_name, write_results_csv

    resume = setup.resume and pipe.name not in setup.restart
    pdir = _prepare_pipeline_dir(setup, pipe, fresh=not resume)
    pred_path = pdir / "predictions.jsonl"
    done = _done_frames(setup, pipe, pred_path) if resume else set()
    todo = [k for k in setup.keys if (k.scene_id, k.im_id) not in done]
    timeout = setup.frame_timeout_s if setup.frame_timeout_s is not None else pipe.spec.config.frame_timeout_s
    runner = make_executor(
        setup.executor, pipe, setup.models, workers=setup.workers, timeout_s=timeout, ray_address=setup.ray_address,
        memory_bytes=setup.memory_bytes, recycle_every=setup.recycle_every,
    )  # fmt: skip
    cluster = getattr(runner, "cluster", None)
    if cluster and setup.progress:
        stderr_console().print(f"[dim]{pipe.name}: {cluster}[/]", highlight=False)
    observer = ProgressObserver(len(todo), label, enabled=setup.progress)
    setup.registry.pm.register(observer)
    try:
        with observer, open(pred_path, "a", encoding="utf-8") as handle:
            for result in runner.run(todo, setup.dataset.frame):  # picklable: the workers read the frames
                write_jsonl_record(handle, result.to_record())
    finally:
        setup.registry.pm.unregister(observer)
    records = _records_to_results(read_records(pred_path))
    wanted = {(k.scene_id, k.im_id) for k in setup.keys}
    records = [r for r in records if (r["scene_id"], r["im_id"]) in wanted]
    csv_name = results_csv_name(bop_method_name(pipe.name), setup.dataset_name, setup.split_name)
    unlink_symlink(pdir / csv_name)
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
        unlink_symlink(setup.out / "metrics.json")
        metrics = write_metrics_json(setup.out / "metrics.json", metrics)
        bench = BenchResult(metrics=metrics, out_dir=setup.out, warnings=setup.warnings)
        if reports:
            status.update("writing the report")
            bench.reports = _write_reports(
                setup.out, metrics, evaluations, all_records, setup.dataset, setup.models,
                status=lambda text: status.update(f"writing the report: {text}"),
            )  # fmt: skip
    return bench


def _refuse_in_a_starting_child() -> None:
    """A clear error for a bench started by a worker process that is re-importing its parent's script.

    Worker processes are spawned, and a spawned child runs the top level of the parent's script again
    while the parent waits to hand it the pipeline: a script that calls :func:`run_bench` at its top
    level would start a second bench there, and the parent would wait for ever.
    """
    import multiprocessing

    if getattr(multiprocessing.current_process(), "_inheriting", False):  # set while a spawned child re-imports
        raise RuntimeError(
            "posekit.harness.run_bench was called while a worker process was starting: the worker re-runs the top "
            'level of your script; call run_bench under `if __name__ == "__main__":`'
        )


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
    force: bool = False,
    frame_timeout_s: float | None = None,
    ray_address: str | None = None,
    limit: int | None = None,
    worker_memory: str | int | None = None,
    recycle_every: int | None = None,
    registry: Registry | None = None,
    progress: bool = False,
    reports: bool = True,
    evaluate: bool = True,
    base_from_cam: np.ndarray | None = None,
) -> BenchResult:
    """Run, evaluate and report (see the module docstring); ``evaluate=False`` only runs.

    ``resume`` keeps the frames done in ``out_dir`` (not those lost to a dead or timed-out worker)
    and refuses a pipeline whose config changed since, unless ``force``, which restarts it.
    ``worker_memory`` ("2G") caps each worker's memory; ``recycle_every`` replaces a worker after
    that many frames. ``base_from_cam`` (4, 4), when given, replaces every frame's extrinsics (see
    :class:`posekit.datasets.bop.BopDataset`)."""
    from posekit.datasets.bop import BopDataset

    _refuse_in_a_starting_child()
    registry = registry or get_registry()
    memory_bytes = parse_memory(worker_memory)
    if recycle_every is not None and (isinstance(recycle_every, bool) or recycle_every < 1):
        raise ConfigError(f"expected a positive number of frames, got {recycle_every!r}", field="--recycle-every")
    pipes = _load_pipelines(pipelines, registry)
    restart = _check_resumable(Path(out_dir), pipes, force=force) if resume else set()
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
        progress=progress, memory_bytes=memory_bytes, recycle_every=recycle_every, restart=restart,
    )  # fmt: skip
    all_records: dict[str, list[dict[str, Any]]] = {}
    for i, pipe in enumerate(pipes, 1):
        label = f"{pipe.name} ({i}/{len(pipes)})" if len(pipes) > 1 else pipe.name
        all_records[pipe.name] = _run_pipeline(setup, pipe, label)
    if not evaluate:
        return BenchResult(metrics={}, out_dir=out, warnings=setup.warnings)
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
