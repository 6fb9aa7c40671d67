"""BOP19 results CSV files: ``scene_id,im_id,obj_id,score,R,t,time`` with R row-major, t in mm, time in s."""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from posekit.datasets.bop.layout import _MM, _floats
from posekit.datasets.models import _numbers
from posekit.errors import DatasetError, InputError
from posekit.types import check_rigid

RESULTS_HEADER = "scene_id,im_id,obj_id,score,R,t,time"


def results_csv_name(method: str, dataset: str, split: str = "test") -> str:
    """BOP results file name ``METHOD_DATASET-SPLIT.csv``; METHOD may not contain ``_``."""
    if not method:
        raise InputError("results_csv_name: method name is empty")
    if "_" in method:
        raise InputError(
            f"results_csv_name: method {method!r} contains '_', which BOP uses to split METHOD_DATASET; "
            f"use '-' instead (e.g. {method.replace('_', '-')!r})"
        )
    for label, value in (("method", method), ("dataset", dataset), ("split", split)):
        if not value or any(c in value for c in "/\\,"):
            raise InputError(f"results_csv_name: bad {label} {value!r}")
    return f"{method}_{dataset}-{split}.csv"


def write_results_csv(path: str | os.PathLike[str], rows: Iterable[Mapping[str, Any]]) -> Path:
    """Write pose estimates as a BOP19 results CSV.

    Args:
        path: output file.
        rows: dicts with scene_id, im_id, obj_id, score, cam_from_obj ((4, 4) metres) and
            optionally time (seconds, the same for every row of one image; -1 when unknown).

    Raises:
        InputError: a missing field, a non-rigid pose, or different times within one image.
    """
    lines = [RESULTS_HEADER]
    times: dict[tuple[int, int], float] = {}
    for i, row in enumerate(rows):
        try:
            scene_id, im_id, obj_id = int(row["scene_id"]), int(row["im_id"]), int(row["obj_id"])
            score = float(row["score"])
            seconds = float(row.get("time", -1.0))
            cam_from_obj = row["cam_from_obj"]
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(
                f"results row {i}: expected scene_id, im_id, obj_id, score, cam_from_obj: {err!r}"
            ) from err
        if not (math.isfinite(score) and math.isfinite(seconds)):
            raise InputError(f"results row {i}: score and time must be finite, got {score}, {seconds}")
        mat = check_rigid(f"results row {i}.cam_from_obj", cam_from_obj)
        prev = times.setdefault((scene_id, im_id), seconds)
        if abs(prev - seconds) > 1e-3:
            raise InputError(
                f"results row {i}: time {seconds} s differs from {prev} s of another row of scene {scene_id} "
                f"image {im_id}; BOP needs one time per image"
            )
        rot = " ".join(repr(v) for v in _floats(mat[:3, :3]))
        trans = " ".join(repr(v) for v in _floats(mat[:3, 3] * _MM))
        lines.append(f"{scene_id},{im_id},{obj_id},{score!r},{rot},{trans},{seconds!r}")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return out


def _decode(path: Path) -> str:
    """The file's text (UTF-8, an optional BOM dropped); DatasetError naming the line of a bad byte."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise DatasetError(f"cannot read: {err}", path=str(path)) from err
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = data[: err.start].count(b"\n") + 1
        column = err.start - data.rfind(b"\n", 0, err.start)
        raise DatasetError(
            f"not UTF-8 text: byte {data[err.start]:#04x} at column {column}", path=str(path), field=f"line {line}"
        ) from err


def _ascii_int(text: str) -> int:
    """An integer of ASCII digits (int() also takes Unicode digits and underscores)."""
    body = text.strip()
    digits = body[1:] if body[:1] in ("+", "-") else body
    if not (digits.isascii() and digits.isdigit()):
        raise ValueError(f"invalid integer {text!r:.40}")
    return int(body)


def _ascii_float(text: str) -> float:
    if not text.isascii() or "_" in text:
        raise ValueError(f"invalid number {text!r:.40}")
    return float(text)


def _parse_row(fields: list[str], *, path: Path, where: str) -> dict[str, Any]:
    """One results row as a dict (pose in metres), or DatasetError naming ``where``."""
    if len(fields) != 7:
        raise DatasetError(f"expected 7 comma-separated fields, got {len(fields)}", path=str(path), field=where)
    try:
        scene_id, im_id, obj_id = (_ascii_int(v) for v in fields[:3])
        score, seconds = _ascii_float(fields[3]), _ascii_float(fields[6])
        rot = [_ascii_float(v) for v in fields[4].split()]
        trans = [_ascii_float(v) for v in fields[5].split()]
    except ValueError as err:
        raise DatasetError(f"bad number: {err}", path=str(path), field=where) from err
    if not math.isfinite(score):
        raise DatasetError(f"expected a finite score, got {fields[3]!r}", path=str(path), field=f"{where}.score")
    mat = np.eye(4)
    mat[:3, :3] = _numbers(rot, 9, path=path, field=f"{where}.R").reshape(3, 3)
    mat[:3, 3] = _numbers(trans, 3, path=path, field=f"{where}.t") / _MM
    try:
        check_rigid("R", mat)
    except InputError as err:
        raise DatasetError(str(err).split(": ", 1)[-1], path=str(path), field=f"{where}.R") from err
    return {
        "scene_id": scene_id,
        "im_id": im_id,
        "obj_id": obj_id,
        "score": score,
        "cam_from_obj": mat,
        "time": seconds,
    }


def read_results_csv(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read a BOP19 results CSV.

    Returns:
        dicts with scene_id, im_id, obj_id, score, cam_from_obj ((4, 4) metres, the rotation as
        written — not re-orthonormalised), line (its line number in the file) and time (seconds,
        as written: BOP's -1 means unknown, and a nan or inf is kept, so callers treat a negative
        or non-finite time as unknown).

    Raises:
        DatasetError: missing or non-UTF-8 file, a malformed line, a non-finite score or a
            rotation that is not one (the file and line named).
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError("results file not found", path=str(path))
    reader = csv.reader(io.StringIO(_decode(path), newline=""))
    out = []
    while True:
        try:
            fields = next(reader)
        except StopIteration:
            break
        except csv.Error as err:
            raise DatasetError(f"malformed CSV: {err}", path=str(path), field=f"line {reader.line_num}") from err
        line_no = reader.line_num
        if not fields or (len(fields) == 1 and not fields[0].strip()):
            continue
        if line_no == 1 and ",".join(fields).strip() == RESULTS_HEADER:
            continue
        out.append({**_parse_row(fields, path=path, where=f"line {line_no}"), "line": line_no})
    return out
