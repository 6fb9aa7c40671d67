"""Writes a sampler's images as a detection dataset that YOLO and COCO tools read.

Layout of ``OUT``::

    images/{train,val}/NNNNNN.jpg      JPEG, quality 95
    labels/{train,val}/NNNNNN.txt      YOLO: cls cx cy w h [kx ky v]*K, normalised to [0, 1]
    annotations/{train,val}.json       COCO: boxes xywh px, areas, keypoints, categories = obj_ids
    dataset.yaml                       ultralytics: path, train, val, names (and kpt_shape)
    classes.json                       class index → obj_id and name, keypoint names
    generator.json                     seed, image size, counts and the generator's settings

Training image i is ``sampler.sample(i)``, validation image i is ``sampler.sample(VAL_INDEX_OFFSET + i)``,
so the splits never share an image and neither depends on the other's size, nor on the number
of worker processes: the same sampler settings and seed give byte-identical files.
"""

from __future__ import annotations

import json
import multiprocessing
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from posekit.errors import ConfigError
from posekit.learn.data.sampler import DetectionSample, DetectionSampler

__all__ = ["JPEG_QUALITY", "VAL_INDEX_OFFSET", "write_detection_dataset"]

#: Quality of the written JPEG files (fixed, so that the bytes are reproducible).
JPEG_QUALITY = 95
#: Validation image i is sample ``VAL_INDEX_OFFSET + i``.
VAL_INDEX_OFFSET = 1_000_000_000
_SPLITS = ("train", "val")
_OWNED = ("images", "labels", "annotations", "dataset.yaml", "classes.json", "generator.json")
_MARKER = "generator.json"
_CHUNK = 8  # images per worker task

_WORKER_SAMPLER: DetectionSampler | None = None


def _prepare(out: Path) -> None:
    """Create ``out``; clear a previous dataset of this writer there; refuse to mix with other files."""
    if out.exists() and not out.is_dir():
        raise ConfigError("exists and is not a folder", file=str(out), field="out")
    if out.is_dir() and any(out.iterdir()):
        if not (out / _MARKER).is_file():
            raise ConfigError(
                "the folder is not empty and holds no posekit detection dataset; choose an empty folder",
                file=str(out),
                field="out",
            )
        for name in _OWNED:
            path = out / name
            if path.is_dir():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()
    for kind in ("images", "labels"):
        for split in _SPLITS:
            (out / kind / split).mkdir(parents=True, exist_ok=True)
    (out / "annotations").mkdir(parents=True, exist_ok=True)


def _yolo_lines(sample: DetectionSample, size: tuple[int, int]) -> str:
    """YOLO label text: ``cls cx cy w h`` (+ ``kx ky v`` per keypoint, 0 0 0 outside), normalised."""
    w, h = size
    lines = []
    for m in range(len(sample.classes)):
        x0, y0, x1, y1 = np.clip(sample.boxes_xyxy[m] / [w, h, w, h], 0.0, 1.0)
        parts = [str(int(sample.classes[m])), *(f"{v:.6f}" for v in ((x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0))]
        if sample.keypoints is not None:
            for x, y, v in sample.keypoints[m]:
                kx, ky = (min(max(x / w, 0.0), 1.0), min(max(y / h, 0.0), 1.0)) if v > 0 else (0.0, 0.0)
                parts += [f"{kx:.6f}", f"{ky:.6f}", str(int(v))]
        lines.append(" ".join(parts))
    return "".join(line + "\n" for line in lines)


def _coco_records(sample: DetectionSample, class_ids: Sequence[int]) -> list[dict[str, Any]]:
    """COCO annotations of one image (without ids): bbox xywh px, area, category = obj_id, keypoints."""
    out = []
    for m in range(len(sample.classes)):
        x0, y0, x1, y1 = (float(v) for v in sample.boxes_xyxy[m])
        rec: dict[str, Any] = {
            "category_id": int(class_ids[int(sample.classes[m])]),
            "bbox": [round(x0, 3), round(y0, 3), round(x1 - x0, 3), round(y1 - y0, 3)],
            "area": float(sample.areas[m]),
            "iscrowd": 0,
        }
        if sample.keypoints is not None:
            flat: list[float | int] = []
            for x, y, v in sample.keypoints[m]:
                flat += [round(float(x), 3), round(float(y), 3), int(v)] if v > 0 else [0, 0, 0]
            rec["keypoints"] = flat
            rec["num_keypoints"] = int(np.count_nonzero(sample.keypoints[m][:, 2] > 0))
        out.append(rec)
    return out


def _write_items(
    sampler: DetectionSampler, out: Path, items: Sequence[tuple[str, int]]
) -> list[tuple[str, int, list[dict[str, Any]]]]:
    """Sample, encode and write the images and YOLO labels of ``items`` ((split, position) pairs)."""
    done = []
    for split, pos in items:
        sample = sampler.sample(pos if split == "train" else VAL_INDEX_OFFSET + pos)
        bgr = cv2.cvtColor(sample.image, cv2.COLOR_RGB2BGR)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise RuntimeError(f"JPEG encoding failed for {split} image {pos}")
        (out / "images" / split / f"{pos:06d}.jpg").write_bytes(buf.tobytes())
        label = _yolo_lines(sample, sampler.image_size)
        (out / "labels" / split / f"{pos:06d}.txt").write_text(label, encoding="utf-8")
        done.append((split, pos, _coco_records(sample, sampler.class_ids)))
    return done


def _init_worker(sampler: DetectionSampler) -> None:
    global _WORKER_SAMPLER
    cv2.setNumThreads(1)  # one process per core already
    _WORKER_SAMPLER = sampler


def _worker_items(out: str, items: Sequence[tuple[str, int]]) -> list[tuple[str, int, list[dict[str, Any]]]]:
    assert _WORKER_SAMPLER is not None
    return _write_items(_WORKER_SAMPLER, Path(out), items)


def _run(
    sampler: DetectionSampler,
    out: Path,
    items: list[tuple[str, int]],
    workers: int,
    progress: Callable[[int, int], None] | None,
) -> list[tuple[str, int, list[dict[str, Any]]]]:
    """Every item, in this process or in ``workers`` spawned processes (the sampler is sent once to each)."""
    chunks = [items[i : i + _CHUNK] for i in range(0, len(items), _CHUNK)]
    results: list[tuple[str, int, list[dict[str, Any]]]] = []
    if workers <= 1 or len(chunks) <= 1:
        for chunk in chunks:
            results += _write_items(sampler, out, chunk)
            if progress is not None:
                progress(len(results), len(items))
        return results
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn, not fork: Open3D's worker threads do not survive a fork
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(sampler,)) as pool:
        futures = [pool.submit(_worker_items, str(out), chunk) for chunk in chunks]
        for future in as_completed(futures):
            results += future.result()
            if progress is not None:
                progress(len(results), len(items))
    return results


def _coco(sampler: DetectionSampler, split: str, n: int, records: dict[int, list[dict[str, Any]]]) -> dict[str, Any]:
    """The COCO JSON of one split."""
    w, h = sampler.image_size
    images = [{"id": pos + 1, "file_name": f"{pos:06d}.jpg", "width": w, "height": h} for pos in range(n)]
    annotations = []
    for pos in range(n):
        for rec in records.get(pos, []):
            annotations.append({"id": len(annotations) + 1, "image_id": pos + 1, **rec})
    categories = []
    for obj_id, name in zip(sampler.class_ids, sampler.names, strict=True):
        cat: dict[str, Any] = {"id": obj_id, "name": name, "supercategory": "object"}
        if sampler.keypoint_names:
            cat["keypoints"] = list(sampler.keypoint_names)
            cat["skeleton"] = []
        categories.append(cat)
    info = {"description": f"posekit cut-and-paste detection data (paper 000 §III-A), {split}", "seed": sampler.seed}
    return {"info": info, "images": images, "annotations": annotations, "categories": categories}


def _dataset_yaml(sampler: DetectionSampler, out: Path) -> str:
    """ultralytics dataset YAML (names are JSON strings, which YAML reads as they are)."""
    lines = [
        f"# posekit synth-detection: cut-and-paste training data (paper 000 §III-A), seed {sampler.seed}",
        f"path: {json.dumps(str(out.resolve()))}",
        "train: images/train",
        "val: images/val",
        f"nc: {len(sampler.class_ids)}",
        "names:",
        *(f"  {i}: {json.dumps(name)}" for i, name in enumerate(sampler.names)),
    ]
    if sampler.n_keypoints:
        lines.append(f"kpt_shape: [{sampler.n_keypoints}, 3]")
    return "\n".join(lines) + "\n"


def _metadata(sampler: DetectionSampler, out: Path, n_train: int, n_val: int) -> None:
    """dataset.yaml, classes.json and generator.json."""
    (out / "dataset.yaml").write_text(_dataset_yaml(sampler, out), encoding="utf-8")
    classes = {
        "classes": [
            {"index": i, "obj_id": c, "name": n}
            for i, (c, n) in enumerate(zip(sampler.class_ids, sampler.names, strict=True))
        ],
        "keypoint_names": sampler.keypoint_names,
        "image_size": list(sampler.image_size),
    }
    (out / "classes.json").write_text(json.dumps(classes, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    generator = {
        "generator": "posekit.learn.data (cut-and-paste, paper 000 §III-A)",
        "seed": sampler.seed,
        "image_size": list(sampler.image_size),
        "n_train": n_train,
        "n_val": n_val,
        "val_index_offset": VAL_INDEX_OFFSET,
        "config": sampler.config.model_dump(mode="json"),
    }
    (out / _MARKER).write_text(json.dumps(generator, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")


def write_detection_dataset(
    sampler: DetectionSampler,
    out: str | Path,
    n_train: int,
    n_val: int,
    *,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Write ``n_train`` training and ``n_val`` validation images of ``sampler`` under ``out``.

    Args:
        sampler: the generator.
        out: output folder: empty, new, or a previous output of this function (replaced).
        n_train, n_val: numbers of images (≥ 0, not both 0).
        workers: processes; the files do not depend on it.
        progress: called as ``progress(done, total)`` after each batch of images.

    Returns:
        ``out`` as a Path.

    Raises:
        ConfigError: bad counts, or ``out`` holds other files.
    """
    for label, value, least in (("n_train", n_train, 0), ("n_val", n_val, 0), ("workers", workers, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise ConfigError(f"expected an integer >= {least}, got {value!r}", field=label)
    if n_train + n_val == 0:
        raise ConfigError("nothing to write: n_train and n_val are both 0", field="n_train")
    out = Path(out)
    _prepare(out)
    items = [("train", i) for i in range(n_train)] + [("val", i) for i in range(n_val)]
    results = _run(sampler, out, items, int(workers), progress)
    by_split: dict[str, dict[int, list[dict[str, Any]]]] = {s: {} for s in _SPLITS}
    for split, pos, recs in results:
        by_split[split][pos] = recs
    for split, n in (("train", n_train), ("val", n_val)):
        coco = _coco(sampler, split, n, by_split[split])
        text = json.dumps(coco, ensure_ascii=False, separators=(",", ":"))
        (out / "annotations" / f"{split}.json").write_text(text + "\n", encoding="utf-8")
    _metadata(sampler, out, n_train, n_val)
    return out
