"""Shared helpers of the report: number formats, object names, and figures on the Agg canvas."""

from __future__ import annotations

import io
import json
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from posekit.types import ObjectModel

NULL = "–"
_MAX_ERRORS_LISTED = 20  # errors and failures listed per pipeline
_DPI = 100
_JPEG_QUALITY = 85  # overlays: photographic panels


def _palette(n: int) -> list[tuple[float, float, float]]:
    """``n`` colours from matplotlib's colour-blind-friendly "tab10" (cycled)."""
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [tuple(cmap(i % 10)[:3]) for i in range(n)]  # type: ignore[misc]


def _new_figure(width_in: float, height_in: float) -> Any:
    """A Figure on the Agg canvas (no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_png(fig: Any) -> bytes:
    """PNG bytes of a figure."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    return buf.getvalue()


def figure_jpeg(fig: Any, quality: int = _JPEG_QUALITY) -> bytes:
    """JPEG bytes of a figure: for photographic panels (RGB overlays), ~5-10x smaller than PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, format="jpeg", dpi=_DPI, pil_kwargs={"quality": quality, "optimize": True})
    return buf.getvalue()


def _plain(text: str) -> str:
    """Text for matplotlib, with ``$`` escaped so that names are never read as mathtext."""
    return str(text).replace("$", r"\$")


def _fmt_recall(v: Any) -> str:
    return f"{float(v):.3f}"


def _fmt_ms(v: Any) -> str:
    v = float(v)
    if v >= 100:
        return f"{v:.0f}"
    if v >= 10:
        return f"{v:.1f}"
    if v >= 1:
        return f"{v:.2f}"
    return f"{v:.3f}"


def _fmt_1(v: Any) -> str:
    return f"{float(v):.1f}"


def _fmt_2(v: Any) -> str:
    return f"{float(v):.2f}"


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)


def _one_line(text: Any, limit: int = 300) -> str:
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 1] + "…"


_DEFAULT_NAME = re.compile(r"obj_\d+")  # the BOP file stem, which says nothing about the object


def object_names(models: Mapping[int, ObjectModel], dataset: Any = None) -> dict[int, str]:
    """obj_id -> a readable name of each model.

    In order: the ``name`` of the model's ``posekit`` annotations (models_info.json), the model's
    own name unless it is the BOP file stem ``obj_%06d``, the names the synthetic generator wrote
    into ``synth_info.json`` at the dataset root; else the file stem.
    """
    synth: dict[int, str] = {}
    root = getattr(dataset, "root", None)
    if root is not None:
        try:
            raw = json.loads((Path(root) / "synth_info.json").read_text(encoding="utf-8"))["models"]
            synth = {int(k): str(v) for k, v in raw.items() if str(v).strip()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            pass  # not a synthetic dataset (or no names in it): the names stay as they are
    out = {}
    for obj_id, model in models.items():
        annotated = (getattr(model, "annotations", None) or {}).get("name")
        if isinstance(annotated, str) and annotated.strip():
            out[obj_id] = annotated.strip()
        elif model.name and not _DEFAULT_NAME.fullmatch(model.name):
            out[obj_id] = model.name
        else:
            out[obj_id] = synth.get(obj_id, model.name or f"obj_{obj_id:06d}")
    return out


def object_label(obj_id: Any, names: Mapping[int, str]) -> str:
    """ "cup_noodle (1)": the object's name with its id; "obj 1" when no name is known."""
    try:
        key = int(obj_id)
    except (TypeError, ValueError):
        return f"obj {obj_id}"
    name = names.get(key)
    if not name or _DEFAULT_NAME.fullmatch(name):
        return f"obj {key}"
    return f"{name} ({key})"
