"""JSON files in the BOP toolkit's layout: deterministic formatting, and checked reading of numbers."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from posekit.errors import DatasetError


def _sort_key(key: str) -> tuple[int, int | str]:
    return (0, int(key)) if key.lstrip("-").isdigit() else (1, key)


def format_bop_json(content: Any) -> str:
    """Serialise like ``bop_toolkit_lib.inout.save_json``: one top-level entry per line.

    Top-level dict keys are sorted numerically when they are integers; nested keys are sorted.
    The same content always gives the same text. NaN and inf are rejected.
    """
    if isinstance(content, Mapping):
        items = sorted(((str(k), v) for k, v in content.items()), key=lambda kv: _sort_key(kv[0]))
        body = ",\n".join(f"  {json.dumps(k)}: {json.dumps(v, sort_keys=True, allow_nan=False)}" for k, v in items)
        return "{\n" + body + ("\n" if items else "") + "}\n"
    if isinstance(content, list):
        body = ",\n".join(f"  {json.dumps(v, sort_keys=True, allow_nan=False)}" for v in content)
        return "[\n" + body + ("\n" if content else "") + "]\n"
    return json.dumps(content, sort_keys=True, allow_nan=False) + "\n"


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise DatasetError("file not found", path=str(path))
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as err:
        raise DatasetError(
            f"malformed JSON: {err.msg} at line {err.lineno} column {err.colno}", path=str(path)
        ) from err
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"cannot read: {err}", path=str(path)) from err
    except RecursionError as err:  # json nests arrays by recursion: '[' * 100000
        raise DatasetError("malformed JSON: nested too deeply", path=str(path)) from err
    except ValueError as err:  # e.g. an integer of more than 4300 digits
        raise DatasetError(f"malformed JSON: {err}", path=str(path)) from err


def _numbers(value: Any, n: int | None, *, path: Path, field: str) -> np.ndarray:
    """Parse a flat list of ``n`` finite numbers (any length when n is None) as float64."""
    if not isinstance(value, (list, tuple)) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    ):
        want = "a list of numbers" if n is None else f"{n} numbers"
        raise DatasetError(f"expected {want}, got {value!r:.80}", path=str(path), field=field)
    if n is not None and len(value) != n:
        raise DatasetError(f"expected {n} numbers, got {len(value)}", path=str(path), field=field)
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise DatasetError(f"expected finite numbers, got {value!r:.80}", path=str(path), field=field)
    return arr


def _number(value: Any, *, path: Path, field: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DatasetError(f"expected a finite number, got {value!r:.80}", path=str(path), field=field)
    if positive and value <= 0:
        raise DatasetError(f"expected a number > 0, got {value!r}", path=str(path), field=field)
    return float(value)
