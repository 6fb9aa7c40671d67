"""``posekit eval``: a BOP results CSV against a dataset's ground truth -> ``metrics.json``."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

from posekit.harness.evaluate import evaluate_pipeline, known_seconds, load_eval_images, write_metrics_json
from posekit.harness.run import bop_dataset_name

__all__ = ["csv_warnings", "evaluate_csv"]

#: How many of the frames without results metrics.json lists by key.
_FIRST_MISSING = 20


def _csv_records(rows: list[dict[str, Any]], keys: list[Any]) -> tuple[list[dict[str, Any]], list[dict[str, int]], int]:
    """One prediction record per frame of ``keys`` from the CSV rows, the frames without rows, and
    the number of frames with a known time."""
    by_image: dict[tuple[int, int], list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        by_image[(row["scene_id"], row["im_id"])].append(row)
    records = []
    missing: list[dict[str, int]] = []
    n_timed = 0
    for key in keys:
        rows_k = by_image.get((key.scene_id, key.im_id), [])
        seconds = rows_k[0]["time"] if rows_k else None
        if not rows_k:
            missing.append({"scene_id": key.scene_id, "im_id": key.im_id})
        elif known_seconds(seconds):
            n_timed += 1
        records.append(
            {
                "scene_id": key.scene_id,
                "im_id": key.im_id,
                "poses": [
                    {"obj_id": r["obj_id"], "score": r["score"], "cam_from_obj": r["cam_from_obj"].tolist()}
                    for r in rows_k
                ],
                "seconds": seconds if known_seconds(seconds) else None,
                "node_seconds": {},
                "errors": {},
            }
        )
    return records, missing, n_timed


def _unknown_rows(
    rows: list[dict[str, Any]], dataset: Any, models: dict[int, Any]
) -> tuple[list[dict[str, Any]], dict[str, int], list[dict[str, Any]]]:
    """The rows naming a frame and an object of the dataset; the count of the others by what is
    unknown (scene, image, object), and the first few of them as {line, reason}."""
    from posekit.types import FrameId

    scenes = {k.scene_id for k in dataset.keys()}
    known: list[dict[str, Any]] = []
    counts = {"scene": 0, "image": 0, "object": 0}
    first: list[dict[str, Any]] = []
    for row in rows:
        if row["scene_id"] not in scenes:
            kind, reason = "scene", f"scene {row['scene_id']}"
        elif FrameId(row["scene_id"], row["im_id"]) not in dataset:
            kind, reason = "image", f"scene {row['scene_id']} image {row['im_id']}"
        elif row["obj_id"] not in models:
            kind, reason = "object", f"object {row['obj_id']}"
        else:
            known.append(row)
            continue
        counts[kind] += 1
        if len(first) < _FIRST_MISSING:
            first.append({"line": row.get("line"), "reason": reason})
    return known, counts, first


def _no_time_reason(n_with_rows: int) -> str:
    """Why the times are null when no frame of the CSV has a known time."""
    if n_with_rows == 0:
        return "the results CSV has no row for any evaluated frame"
    return (
        f"none of the {n_with_rows} images in the results CSV has a known time "
        "(the CSV gives time -1, unknown in BOP, or a non-finite time)"
    )


def evaluate_csv(
    results_csv: str | Path,
    *,
    dataset_root: str | Path,
    out_dir: str | Path,
    split: str = "test",
    split_type: str | None = None,
) -> dict[str, Any]:
    """Evaluate every image of the dataset split that the targets (or, without targets, the GT) name.

    A frame with no row in the CSV (not run, or no estimate) counts as a miss for AR and the
    recalls, as in BOP, and is left out of the times; so is the time of an image whose rows give
    time -1 (unknown) or a non-finite time. The pipeline entry records them: ``frames_without_results``
    (count), ``frames_without_results_first`` (the first few as {scene_id, im_id}) and
    ``frames_timed`` (frames the times cover). :func:`csv_warnings` words them for the CLI.
    """
    from posekit.datasets.bop import BopDataset, read_results_csv

    path = Path(results_csv)
    # the dataset (its targets included) is checked before the CSV
    dataset = BopDataset(dataset_root, split=split, split_type=split_type)
    models = dataset.models()
    rows, unknown, unknown_first = _unknown_rows(read_results_csv(path), dataset, models)
    method = path.stem.split("_")[0]
    targets = dataset.targets()
    keys = dataset.keys()
    if targets is not None:
        # BOP19 scores only the target images; the other test images need no results.
        targeted = {(t["scene_id"], t["im_id"]) for t in targets}
        keys = [k for k in keys if (k.scene_id, k.im_id) in targeted]
    records, missing, n_timed = _csv_records(rows, keys)
    images = load_eval_images(dataset, keys)
    entry, _ = evaluate_pipeline(records, images, models, targets=targets, with_detections=False)
    entry["time_ms"]["stages"] = {}
    entry["reasons"]["time_ms.stages"] = "a results CSV has only whole-image times"
    if n_timed == 0:
        why = _no_time_reason(len(keys) - len(missing))
        entry["reasons"]["time_ms.frame_median"] = entry["reasons"]["time_ms.object_median"] = why
    entry["frames_without_results"] = len(missing)
    entry["frames_without_results_first"] = missing[:_FIRST_MISSING]
    entry["frames_timed"] = n_timed
    entry["rows_unknown"] = unknown
    entry["rows_unknown_first"] = unknown_first
    metrics = {
        "dataset": bop_dataset_name(Path(dataset_root)),
        "split": split if split_type is None else f"{split}_{split_type}",
        "frames": len(keys),
        "pipelines": {method: entry},
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return write_metrics_json(out / "metrics.json", metrics)


def csv_warnings(metrics: dict[str, Any]) -> list[str]:
    """One line per caveat of an :func:`evaluate_csv` result: frames without rows, rows naming no
    frame or object of the dataset, images without a time."""
    lines = []
    for entry in metrics.get("pipelines", {}).values():
        frames = entry.get("frames", 0)
        missing = entry.get("frames_without_results", 0)
        if missing:
            first = ", ".join(
                f"scene {k['scene_id']} image {k['im_id']}" for k in entry["frames_without_results_first"][:3]
            )
            more = ", ..." if missing > 3 else ""
            lines.append(
                f"{missing} of {frames} frames have no results in the CSV ({first}{more}); "
                "they count as misses for AR, as in BOP, and are left out of the times"
            )
        lines.extend(_unknown_warning(entry))
        with_rows = frames - missing
        untimed = with_rows - entry.get("frames_timed", with_rows)
        if untimed and with_rows:
            lines.append(
                f"{untimed} of the {with_rows} frames with results have no known time (-1 or not finite); "
                f"the times cover the other {with_rows - untimed}"
            )
    return lines


def _unknown_warning(entry: dict[str, Any]) -> list[str]:
    """The line for the CSV rows that name no frame or object of the dataset (none when all are known)."""
    counts = entry.get("rows_unknown") or {}
    total = sum(counts.values())
    if not total:
        return []
    nonzero = [(kind, n) for kind, n in counts.items() if n]
    parts = [f"{n} {'with ' if i == 0 else ''}an unknown {kind}" for i, (kind, n) in enumerate(nonzero)]
    first = ", ".join(f"line {u['line']}: {u['reason']}" for u in entry.get("rows_unknown_first", [])[:3])
    more = ", ..." if total > 3 else ""
    return [
        f"{total} rows of the CSV name no frame or object of the dataset ({', '.join(parts)}; {first}{more}); "
        "they are left out of the evaluation"
    ]
