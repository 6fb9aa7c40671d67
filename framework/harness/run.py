"""``posekit run``: one pipeline over one dataset, streamed to disk frame by frame.

Writes ``predictions.jsonl`` (one record per frame, flushed as it finishes), the BOP results CSV
``METHOD_DATASET-SPLIT.csv`` (METHOD without underscores, as the BOP toolkit splits the name on
``_``) and ``effective_config.json``. A frame that cannot be read is recorded with a ``dataset``
error and the run goes on.
"""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posekit.errors import DatasetError, InputError
from posekit.harness.observers import ProgressObserver, StageTimer
from posekit.registry import Registry, get_registry
from posekit.runner import FrameResult, Pipeline, load_pipeline
from posekit.types import Frame, FrameId

__all__ = ["RunSummary", "bop_dataset_name", "bop_method_name", "run_pipeline_on_dataset", "unlink_symlink"]


@dataclass
class RunSummary:
    pipeline: str
    frames: int = 0
    frames_with_errors: int = 0
    node_median_ms: dict[str, float] = field(default_factory=dict)
    node_errors: dict[str, int] = field(default_factory=dict)
    predictions_path: Path | None = None
    csv_path: Path | None = None


def bop_method_name(pipeline_name: str) -> str:
    """The METHOD part of a BOP results file name: no underscores."""
    return pipeline_name.replace("_", "-")


def bop_dataset_name(dataset_root: Path) -> str:
    """The DATASET part of a BOP results file name (letters and digits only, as in 'lmo')."""
    name = re.sub(r"[^A-Za-z0-9]", "", Path(dataset_root).resolve().name)
    return name or "dataset"


def unlink_symlink(path: Path) -> None:
    """Remove a symbolic link at ``path`` (dangling or not), so what is written there stays inside the output folder."""
    if path.is_symlink():
        path.unlink()


def write_jsonl_record(handle: Any, record: dict[str, Any]) -> None:
    """Append one JSON line, flushed and fsynced, so a crash never leaves half a record."""
    handle.write(json.dumps(record, separators=(",", ":")) + "\n")
    handle.flush()
    os.fsync(handle.fileno())


def _frame_error_record(pipeline: str, key: FrameId, err: Exception) -> dict[str, Any]:
    return {
        "scene_id": key.scene_id,
        "im_id": key.im_id,
        "pipeline": pipeline,
        "detections": [],
        "poses": [],
        "grasps": [],
        "node_seconds": {},
        "seconds": 0.0,
        "errors": {"dataset": str(err)},
    }


def csv_rows(result: FrameResult) -> Iterator[dict[str, Any]]:
    """BOP results rows of one frame (time = the frame's wall time, the same for all rows)."""
    for pose in result.poses:
        yield {
            "scene_id": result.frame_id.scene_id,
            "im_id": result.frame_id.im_id,
            "obj_id": pose.obj_id,
            "score": pose.score,
            "cam_from_obj": pose.cam_from_obj,
            "time": result.seconds,
        }


def _frame_keys(dataset: Any, root: str | Path, *, targets_only: bool, limit: int | None) -> list[FrameId]:
    """The frames to run: all, or those the BOP19 targets name, then the first ``limit``."""
    keys = list(dataset.keys())
    if targets_only:
        targets = dataset.targets()
        if targets is None:
            raise DatasetError("no test_targets_bop19.json", path=str(root))
        wanted = {(t["scene_id"], t["im_id"]) for t in targets}
        keys = [k for k in keys if (k.scene_id, k.im_id) in wanted]
    if limit is not None:
        keys = keys[: max(0, limit)]
    return keys


def _run_frame(
    dataset: Any,
    key: FrameId,
    name: str,
    run_frame: Callable[[Frame], FrameResult],
    handle: Any,
    summary: RunSummary,
    observer: ProgressObserver,
) -> list[dict[str, Any]]:
    """Run one frame, append its record and count it; returns its BOP results rows."""
    summary.frames += 1
    try:
        frame = dataset.frame(key)
    except (DatasetError, InputError) as err:
        summary.frames_with_errors += 1
        write_jsonl_record(handle, _frame_error_record(name, key, err))
        observer.posekit_frame_finished(pipeline=name, frame_id=key, result=None)
        return []
    result = run_frame(frame)
    summary.frames_with_errors += bool(result.errors)
    write_jsonl_record(handle, result.to_record())
    return list(csv_rows(result))


def run_pipeline_on_dataset(
    pipeline: str | Path | Pipeline,
    *,
    dataset_root: str | Path,
    out_dir: str | Path,
    split: str = "test",
    split_type: str | None = None,
    models_dir: str | Path | None = None,
    frame_timeout_s: float | None = None,
    limit: int | None = None,
    targets_only: bool = False,
    registry: Registry | None = None,
    progress: bool = False,
    base_from_cam: np.ndarray | None = None,
) -> RunSummary:
    """Run ``pipeline`` over a BOP dataset split and write the results (see module doc).

    ``base_from_cam`` (4, 4), when given, replaces every frame's extrinsics (a calibrated fixed
    camera): poses then also carry ``base_from_obj`` and grasps ``base_from_gripper``."""
    from posekit.datasets.bop import BopDataset, results_csv_name, write_results_csv
    from posekit.datasets.models import load_models
    from posekit.worker import IsolatedPipeline

    registry = registry or get_registry()
    pipe = pipeline if isinstance(pipeline, Pipeline) else load_pipeline(pipeline, registry=registry)
    dataset = BopDataset(dataset_root, split=split, split_type=split_type, base_from_cam=base_from_cam)
    models = load_models(models_dir) if models_dir is not None else dataset.models()
    keys = _frame_keys(dataset, dataset_root, targets_only=targets_only, limit=limit)

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name in ("effective_config.json", "predictions.jsonl"):
        unlink_symlink(out / name)
    (out / "effective_config.json").write_text(json.dumps(pipe.effective_config(), indent=2) + "\n")
    split_name = split if split_type is None else f"{split}_{split_type}"
    try:
        csv_name = results_csv_name(bop_method_name(pipe.name), bop_dataset_name(Path(dataset_root)), split_name)
    except InputError as err:
        raise InputError(f"{pipe.spec.file}: name: {err}") from err

    timer = StageTimer()
    registry.pm.register(timer)
    isolated = None
    timeout = frame_timeout_s if frame_timeout_s is not None else pipe.spec.config.frame_timeout_s
    if timeout is not None:
        isolated = IsolatedPipeline.from_pipeline(pipe, models, timeout_s=timeout)
    summary = RunSummary(pipeline=pipe.name, predictions_path=out / "predictions.jsonl", csv_path=out / csv_name)
    rows: list[dict[str, Any]] = []
    observer = ProgressObserver(len(keys), pipe.name, enabled=progress)
    registry.pm.register(observer)
    interrupted = False
    try:
        with observer, open(summary.predictions_path, "w", encoding="utf-8") as handle:
            run_frame = isolated if isolated is not None else (lambda frame: pipe(frame, models))
            for key in keys:
                rows.extend(_run_frame(dataset, key, pipe.name, run_frame, handle, summary, observer))
    except KeyboardInterrupt:
        interrupted = True  # Ctrl-C: the finished frames' records are on disk; write their CSV below
    finally:
        registry.pm.unregister(observer)
        registry.pm.unregister(timer)
        if isolated is not None:
            isolated.close()
    unlink_symlink(summary.csv_path)
    write_results_csv(summary.csv_path, rows)
    summary.node_median_ms = timer.median_ms(pipe.name)
    summary.node_errors = timer.error_counts(pipe.name)
    if interrupted:
        done = len(summary.predictions_path.read_text(encoding="utf-8").splitlines())
        print(
            f"interrupted: kept {done} of {len(keys)} frames in {summary.predictions_path} and {summary.csv_path}",
            file=sys.stderr,
        )
        raise KeyboardInterrupt
    return summary
