"""Benchmark reports a person can read: ``report.md``, a self-contained ``report.html`` and ``plots/``.

:func:`write_reports` is what ``posekit bench`` calls once every pipeline has been evaluated.
It writes, into ``out_dir``::

    report.md      summary, per-stage and per-object tables, errors; links the images in plots/
    report.html    the same, with every figure embedded as a base64 data URI (no external
                   resources, no JavaScript, inline CSS): it can be mailed or archived as one file
    plots/*.png    error CDFs (te, re, ADD-S), AR against latency with the Pareto front,
                   AR per object, time per stage
    plots/*.jpg    overlays of estimated and GT contours and grasps on the images (sample frames
                   and each pipeline's worst estimates), JPEG because they are photographic

A value that cannot be computed is never shown as 0: the cell reads "–" and a numbered note
under the table gives the reason recorded in ``metrics.json`` (or the reason found here).

The plot functions are small and pure: they take plain data and return a
:class:`matplotlib.figure.Figure` drawn on the Agg canvas (pyplot and its global state are not
used, so the caller's backend is untouched).
"""

from __future__ import annotations

import base64
import html
import io
import itertools
import json
import math
import re
import textwrap
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posekit.types import CameraIntrinsics, Frame, FrameId, ObjectModel

__all__ = [
    "Overlay",
    "Panel",
    "Table",
    "accuracy_latency_figure",
    "crop_box",
    "depth_visualisation",
    "draw_overlay",
    "error_cdf_figure",
    "error_series",
    "figure_jpeg",
    "figure_png",
    "grasp_points_cam",
    "null_reason",
    "overlay_figure",
    "pareto_front",
    "per_object_figure",
    "per_object_table",
    "stage_table",
    "stage_time_figure",
    "summary_table",
    "write_reports",
]

NULL = "–"
#: Overlay colours (RGB, Okabe–Ito: distinguishable with every common colour-vision deficiency).
GT_COLOR = (86, 180, 233)  # sky blue
EST_COLOR = (240, 228, 66)  # yellow
GRASP_COLOR = (204, 121, 167)  # reddish purple
_LINESTYLES = ("-", "--", "-.", ":")
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
_MAX_ERRORS_LISTED = 20  # per pipeline
_DPI = 100
_JPEG_QUALITY = 85  # overlays: photographic panels
_MIN_DRAW_PX = 480  # overlays of smaller images are drawn on an enlarged copy


# --------------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------------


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
            pass  # not a synthetic dataset, or an older one: the names stay as they are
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


# --------------------------------------------------------------------------------------------
# Tables with reasons for null values
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Cell:
    """One table cell: its text, or None with the reason why the value is missing."""

    text: str | None
    reason: str | None = None
    value: float | None = None  # for highlighting the best value of a column
    align: str = "left"


@dataclass
class Table:
    """A table whose null cells carry reasons, rendered to Markdown and HTML with numbered notes."""

    key: str
    headers: list[str]
    rows: list[list[Cell]]
    better: list[str | None] = field(default_factory=list)  # per column: "high", "low" or None

    def notes(self) -> list[str]:
        """The distinct reasons of the null cells, in order of first appearance."""
        out: list[str] = []
        for row in self.rows:
            for cell in row:
                if cell.text is None:
                    reason = cell.reason or "not computed (no reason was recorded)"
                    if reason not in out:
                        out.append(reason)
        return out

    def best(self) -> dict[int, float]:
        """Column index -> best value, for columns with a direction and two or more values."""
        out = {}
        for j, direction in enumerate(self.better):
            vals = [r[j].value for r in self.rows if j < len(r) and r[j].value is not None]
            if direction and len(vals) >= 2 and len(set(vals)) > 1:
                out[j] = max(vals) if direction == "high" else min(vals)
        return out


def _note_of(table: Table, notes: list[str], cell: Cell) -> int:
    return notes.index(cell.reason or "not computed (no reason was recorded)") + 1


def table_markdown(table: Table) -> str:
    """GitHub Markdown for a table, with "– [n]" in null cells and the numbered reasons below."""
    notes = table.notes()
    best = table.best()

    def esc(s: str) -> str:
        return s.replace("&", "&amp;").replace("<", "&lt;").replace("|", "\\|").replace("\n", " ")

    if not table.rows:
        return "(no rows)"
    aligns = [c.align for c in table.rows[0]]
    lines = ["| " + " | ".join(esc(h) for h in table.headers) + " |"]
    lines.append("|" + "|".join("---:" if a == "right" else "---" for a in aligns) + "|")
    for row in table.rows:
        cells = []
        for j, cell in enumerate(row):
            if cell.text is None:
                cells.append(f"{NULL} [{_note_of(table, notes, cell)}]")
            elif j in best and cell.value == best[j]:
                cells.append(f"**{esc(cell.text)}**")
            else:
                cells.append(esc(cell.text))
        lines.append("| " + " | ".join(cells) + " |")
    if notes:
        lines.append("")
        lines.extend(f"[{i}] {esc(_one_line(n, 1000))}  " for i, n in enumerate(notes, 1))
    return "\n".join(lines)


def table_html(table: Table) -> str:
    """An HTML table; null cells show "–" with a link to their numbered reason below the table."""
    notes = table.notes()
    best = table.best()
    esc = html.escape
    if not table.rows:
        return "<p>(no rows)</p>"
    out = [f'<div class="scroll"><table id="{esc(table.key)}">', "<thead><tr>"]
    out.extend(f"<th>{esc(h).replace('-', '&#8209;')}</th>" for h in table.headers)  # no break at hyphens
    out.append("</tr></thead><tbody>")
    for row in table.rows:
        out.append("<tr>")
        for j, cell in enumerate(row):
            cls = "num" if cell.align == "right" else ""
            if cell.text is None:
                n = _note_of(table, notes, cell)
                reason = esc(_one_line(cell.reason or "", 1000), quote=True)
                out.append(
                    f'<td class="null {cls}" title="{reason}">{NULL}'
                    f'<sup><a href="#{esc(table.key)}-note-{n}">{n}</a></sup></td>'
                )
            elif j in best and cell.value == best[j]:
                out.append(f'<td class="{cls} best">{esc(cell.text)}</td>')
            else:
                out.append(f'<td class="{cls}">{esc(cell.text)}</td>')
        out.append("</tr>")
    out.append("</tbody></table></div>")
    if notes:
        out.append('<ol class="notes">')
        out.extend(f'<li id="{esc(table.key)}-note-{i}">{esc(_one_line(n, 1000))}</li>' for i, n in enumerate(notes, 1))
        out.append("</ol>")
    return "\n".join(out)


_NOT_EVALUATED = "_not_in_metrics"  # marks an entry made here for a pipeline metrics.json lacks

# Where evaluate.py and EvalResult record the reason for a null metric (their keys differ).
_REASON_KEYS: dict[str, tuple[str, ...]] = {
    "AR": ("AR", "ar"),
    "AR_VSD": ("AR_VSD", "ar_vsd"),
    "AR_MSSD": ("AR_MSSD", "ar_mssd"),
    "AR_MSPD": ("AR_MSPD", "ar_mspd"),
    "add_s_recall": ("add_s_recall", "adi_recall"),
    "add_recall": ("add_recall",),
    "te_mm_median": ("te_mm_median",),
    "re_deg_median": ("re_deg_median",),
    "det": ("det",),
    "grasp_success_rate": ("grasp_success_rate",),
    "placement_success_rate": ("placement_success_rate",),
    "ar": ("ar", "AR"),
    "ar_vsd": ("ar_vsd", "AR_VSD"),
    "ar_mssd": ("ar_mssd", "AR_MSSD"),
    "ar_mspd": ("ar_mspd", "AR_MSPD"),
    "adi_recall": ("adi_recall", "add_s_recall"),
}


def null_reason(entry: Mapping[str, Any], metric: str, default: str | None = None) -> str:
    """Why ``metric`` of a pipeline's metrics.json entry is null."""
    if entry.get(_NOT_EVALUATED):
        return "the pipeline has records but no entry in metrics.json (it was not evaluated)"
    reasons = entry.get("reasons") or {}
    for key in _REASON_KEYS.get(metric, (metric,)):
        if reasons.get(key):
            return str(reasons[key])
    if metric not in entry and default is None:
        return f"{metric!r} is not in metrics.json"
    return default or "not computed (no reason was recorded)"


def _metric_cell(entry: Mapping[str, Any], metric: str, fmt: Callable[[Any], str], default: str | None = None) -> Cell:
    value = entry.get(metric)
    if _is_number(value):
        return Cell(fmt(value), value=float(value), align="right")
    return Cell(None, null_reason(entry, metric, default), align="right")


def _time_cell(entry: Mapping[str, Any], key: str) -> Cell:
    times = entry.get("time_ms") or {}
    value = times.get(key)
    if _is_number(value):
        return Cell(_fmt_ms(value), value=float(value), align="right")
    default = {
        "frame_median": "no frame ran (every frame failed before the pipeline started)",
        "object_median": "no frame produced a pose, so there is no time per object",
    }[key]
    return Cell(None, null_reason(entry, f"time_ms.{key}", default), align="right")


def _det_cell(entry: Mapping[str, Any]) -> Cell:
    det = entry.get("det")
    if isinstance(det, Mapping) and all(_is_number(det.get(k)) for k in ("tp", "fp", "fn")):
        return Cell(f"{int(det['tp'])} / {int(det['fp'])} / {int(det['fn'])}", align="right")
    return Cell(None, null_reason(entry, "det"), align="right")


def _errors_cell(entry: Mapping[str, Any]) -> Cell:
    n = entry.get("errors")
    if not _is_number(n):
        return Cell(None, null_reason(entry, "errors", "the error count is not in metrics.json"), align="right")
    frames = entry.get("frames")
    text = f"{int(n)} of {int(frames)}" if _is_number(frames) else str(int(n))
    return Cell(text, value=float(n), align="right")


SUMMARY_HEADERS = [
    "Pipeline",
    "AR",
    "AR_VSD",
    "AR_MSSD",
    "AR_MSPD",
    "ADD-S",
    "ADD",
    "te median (mm)",
    "re median (°)",
    "Det TP / FP / FN",
    "Grasp success",
    "Placement success",
    "ms / frame",
    "ms / object",
    "Frames with errors",
]


def summary_table(pipelines: Mapping[str, Mapping[str, Any]]) -> Table:
    """One row per pipeline: accuracy, detection, grasp, speed and error count."""
    rows = []
    for name, entry in pipelines.items():
        rows.append(
            [
                Cell(name),
                _metric_cell(entry, "AR", _fmt_recall),
                _metric_cell(entry, "AR_VSD", _fmt_recall),
                _metric_cell(entry, "AR_MSSD", _fmt_recall),
                _metric_cell(entry, "AR_MSPD", _fmt_recall),
                _metric_cell(entry, "add_s_recall", _fmt_recall),
                _metric_cell(entry, "add_recall", _fmt_recall),
                _metric_cell(entry, "te_mm_median", _fmt_1),
                _metric_cell(entry, "re_deg_median", _fmt_2),
                _det_cell(entry),
                _metric_cell(entry, "grasp_success_rate", _fmt_recall),
                _metric_cell(entry, "placement_success_rate", _fmt_recall),
                _time_cell(entry, "frame_median"),
                _time_cell(entry, "object_median"),
                _errors_cell(entry),
            ]
        )
    better: list[str | None] = [None, *["high"] * 6, "low", "low", None, "high", "high", "low", "low", None]
    headers = list(SUMMARY_HEADERS)
    # an older metrics.json has no such count: the column appears only when some entry has it
    if any("frames_without_results" in e for e in pipelines.values()):
        headers.append("Frames without results")
        better.append(None)
        for row, entry in zip(rows, pipelines.values(), strict=True):
            row.append(_count_cell(entry, "frames_without_results"))
    return Table("summary", headers, rows, better)


def _count_cell(entry: Mapping[str, Any], key: str) -> Cell:
    n = entry.get(key)
    if not _is_number(n):
        return Cell(None, null_reason(entry, key, f"{key!r} is not in this pipeline's metrics"), align="right")
    frames = entry.get("frames")
    text = f"{int(n)} of {int(frames)}" if _is_number(frames) else str(int(n))
    return Cell(text, value=float(n), align="right")


def stage_names(pipelines: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Every node name, in the order the pipelines list them."""
    names: list[str] = []
    for entry in pipelines.values():
        for node in ((entry.get("time_ms") or {}).get("stages") or {}).keys():
            if node not in names:
                names.append(node)
    return names


def stage_table(pipelines: Mapping[str, Mapping[str, Any]]) -> Table:
    """Median ms per node (columns) for each pipeline (rows)."""
    nodes = stage_names(pipelines)
    rows = []
    for name, entry in pipelines.items():
        stages = (entry.get("time_ms") or {}).get("stages") or {}
        row = [Cell(name)]
        for node in nodes:
            if node not in stages:
                row.append(Cell("", align="right"))  # the pipeline has no such node
            elif _is_number(stages[node]):
                row.append(Cell(_fmt_ms(stages[node]), value=float(stages[node]), align="right"))
            else:
                row.append(Cell(None, "the node never finished on any frame", align="right"))
        row.append(_time_cell(entry, "frame_median"))
        rows.append(row)
    return Table("stages", ["Pipeline", *nodes, "whole frame"], rows, [None, *["low"] * len(nodes), "low"])


def per_object_table(
    pipelines: Mapping[str, Mapping[str, Any]],
    models: Mapping[int, ObjectModel],
    evaluations: Mapping[str, Any],
    names: Mapping[int, str] | None = None,
) -> Table:
    """One row per (object, pipeline): number of targets, AR and its parts, ADD-S recall.

    ``names``: obj_id -> readable name (see :func:`object_names`; default: the models' names)."""
    names = dict(names) if names is not None else {o: m.name for o, m in models.items()}
    obj_ids = sorted({int(k) for e in pipelines.values() for k in (e.get("per_object") or {})})
    rows = []
    for obj in obj_ids:
        label = object_label(obj, names)
        for name, entry in pipelines.items():
            scores = (entry.get("per_object") or {}).get(str(obj))
            ev = evaluations.get(name)
            n_t = None
            if ev is not None and obj in getattr(ev, "per_object", {}):
                n_t = ev.per_object[obj].get("n_targets")
            row = [Cell(label), Cell(name), Cell(str(n_t) if n_t is not None else "", align="right")]
            for key in ("ar", "ar_vsd", "ar_mssd", "ar_mspd", "adi_recall"):
                value = None if scores is None else scores.get(key)
                if _is_number(value):
                    row.append(Cell(_fmt_recall(value), value=float(value), align="right"))
                elif scores is None:
                    row.append(Cell(None, "the object is not a target of this pipeline's frames", align="right"))
                else:
                    row.append(Cell(None, null_reason(entry, key), align="right"))
            rows.append(row)
    headers = ["Object", "Pipeline", "Targets", "AR", "AR_VSD", "AR_MSSD", "AR_MSPD", "ADD-S"]
    return Table("per-object", headers, rows)


@dataclass(frozen=True)
class ErrorRow:
    pipeline: str
    frame: str
    node: str
    message: str


def collect_errors(records: Mapping[str, Sequence[Mapping[str, Any]]]) -> tuple[list[ErrorRow], dict[str, int]]:
    """The first errors of each pipeline (frame, node, message) and each pipeline's total count."""
    rows: list[ErrorRow] = []
    totals: dict[str, int] = {}
    for name, recs in records.items():
        n = 0
        for rec in recs:
            errors = rec.get("errors") or {}
            for node, message in errors.items():
                n += 1
                if n <= _MAX_ERRORS_LISTED:
                    frame = str(FrameId(int(rec.get("scene_id", 0)), int(rec.get("im_id", 0))))
                    rows.append(ErrorRow(name, frame, str(node), _one_line(message)))
        totals[name] = n
    return rows, totals


@dataclass(frozen=True)
class InstanceOutcome:
    """The grasp and slot-placement outcome of one valid GT instance in one pipeline's frame.

    ``grasp_ok`` is None when the pipeline plans no grasps at all (the grasp rate is then null).
    """

    pipeline: str
    key: tuple[int, int]
    gt_index: int
    obj_id: int
    grasp_ok: bool | None
    grasp_reason: str
    placement_ok: bool
    placement_reason: str

    @property
    def failed(self) -> bool:
        return self.grasp_ok is False or not self.placement_ok


def instance_outcomes(
    pipeline: str,
    records: Sequence[Mapping[str, Any]],
    frame: Callable[[tuple[int, int]], Any],
    models: Mapping[int, ObjectModel],
    *,
    gripper: Any = None,
) -> list[InstanceOutcome]:
    """Each valid GT instance's grasp and placement outcome, with the reason of a failure.

    The same choice and checks as :func:`posekit.harness.evaluate.grasp_outcomes` (the best-scoring
    grasp of the object nearest the instance's centre, checked on the GT-posed mesh; the nearest
    estimate in the 2 mm slot; a missing pose or grasp counts as a failure), so the successes here
    give the rates of metrics.json.

    Args:
        pipeline: its name (copied into each outcome).
        records: its predictions.jsonl records.
        frame: (scene_id, im_id) -> :class:`~posekit.types.Frame` with ``gt``, or a str when the
            frame cannot be read (skipped, as the evaluation skips it).
        models: obj_id -> model.
        gripper: the :class:`~posekit.metrics.grasp.ParallelGripper` the pipeline planned for.
    """
    from posekit.datasets.models import sample_points
    from posekit.geometry.frames import gravity_from_extrinsics
    from posekit.harness.evaluate import SLOT_CLEARANCE_M
    from posekit.metrics.grasp import ParallelGripper, check_grasp, check_placement
    from posekit.types import Grasp

    gripper = gripper or ParallelGripper()
    plans_grasps = any(r.get("grasps") for r in records)
    samples: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    out = []
    for rec in records:
        key = (int(rec["scene_id"]), int(rec["im_id"]))
        fr = frame(key)
        if isinstance(fr, str) or fr.gt is None:
            continue
        gravity = gravity_from_extrinsics(fr.base_from_cam)
        for index, gt in enumerate(fr.gt):
            if gt.visib_fract is not None and gt.visib_fract < 0.1:
                continue  # not a valid instance: the rates do not count it either
            model = models.get(gt.obj_id)
            g_ok: bool | None = None if not plans_grasps else False
            g_why = "the pipeline plans no grasps" if not plans_grasps else ""
            if model is None:
                why = f"no model for obj_id {gt.obj_id}"
                out.append(InstanceOutcome(pipeline, key, index, gt.obj_id, g_ok, g_why or why, False, why))
                continue
            centre = gt.cam_from_obj[:3, :3] @ model.center + gt.cam_from_obj[:3, 3]
            poses = [p for p in rec.get("poses", []) if p["obj_id"] == gt.obj_id]
            if poses:
                est = min(poses, key=lambda p: np.linalg.norm(np.asarray(p["cam_from_obj"])[:3, 3] - centre))
                placed = check_placement(np.asarray(est["cam_from_obj"]), gt.cam_from_obj, model, SLOT_CLEARANCE_M)
                p_ok, p_why = placed.success, placed.reason
            else:
                p_ok, p_why = False, "no pose estimated for this object"
            grasps = [g for g in rec.get("grasps", []) if g["obj_id"] == gt.obj_id]
            if plans_grasps and not grasps:
                g_why = "no grasp planned for this object"
            elif grasps:
                dist = [np.linalg.norm(np.asarray(g["cam_from_gripper"])[:3, 3] - centre) for g in grasps]
                close = [g for g, d in zip(grasps, dist, strict=True) if d <= min(dist) + 0.02]
                best = max(close, key=lambda g: g["score"])
                if gt.obj_id not in samples:
                    samples[gt.obj_id] = sample_points(model, 20000, np.random.default_rng(gt.obj_id))
                pts, normals = samples[gt.obj_id]
                grasp = Grasp(
                    obj_id=best["obj_id"],
                    cam_from_gripper=np.asarray(best["cam_from_gripper"]),
                    approach=np.asarray(best["approach"]),
                    width=best["width"],
                    score=best["score"],
                    pre_grasp_cam_from_gripper=np.asarray(best["pre_grasp_cam_from_gripper"]),
                    kind=best.get("kind", "parallel"),
                )
                outcome = check_grasp(
                    grasp, model, gt.cam_from_obj, gravity, points_obj=pts, normals_obj=normals, gripper=gripper
                )
                g_ok, g_why = outcome.success, outcome.reason
            out.append(InstanceOutcome(pipeline, key, index, gt.obj_id, g_ok, g_why, p_ok, p_why))
    return out


def _rate_check(entry: Mapping[str, Any], outcomes: Sequence[InstanceOutcome]) -> str | None:
    """A remark when the recomputed outcomes disagree with the rates in metrics.json."""
    if not outcomes:
        return None
    n = len(outcomes)
    mine = {
        "grasp_success_rate": (
            sum(o.grasp_ok is True for o in outcomes) / n if any(o.grasp_ok is not None for o in outcomes) else None
        ),
        "placement_success_rate": sum(o.placement_ok for o in outcomes) / n,
    }
    off = [
        f"{key} {entry.get(key)} in metrics.json, {value:.3f} here"
        for key, value in mine.items()
        if value is not None and _is_number(entry.get(key)) and abs(float(entry[key]) - value) > 1e-9
    ]
    if not off:
        return None
    return "the failures listed were recomputed for this report and disagree with the metrics: " + "; ".join(off)


def _outcome_text(ok: bool | None, reason: str) -> str:
    if ok is None:
        return f"n/a ({reason})" if reason else "n/a"
    return "✓ ok" if ok else f"✗ {reason}"


#: Columns of the failure table.
FAILURE_HEADERS = ["Pipeline", "Frame", "Object", "Grasp", "Placement"]


def failure_rows(
    outcomes: Mapping[str, Sequence[InstanceOutcome]], names: Mapping[int, str]
) -> tuple[list[list[str]], dict[str, str]]:
    """The failure table (the first :data:`_MAX_ERRORS_LISTED` failed instances of each pipeline)
    and each pipeline's one-line tally."""
    rows: list[list[str]] = []
    tally: dict[str, str] = {}
    for name, outs in outcomes.items():
        if not outs:
            continue
        n = len(outs)
        g_fail = sum(o.grasp_ok is False for o in outs)
        p_fail = sum(not o.placement_ok for o in outs)
        grasp_part = f"grasp failed on {g_fail} of {n}" if any(o.grasp_ok is not None for o in outs) else "no grasps"
        tally[name] = f"{grasp_part}, placement failed on {p_fail} of {n} instance(s)"
        for o in [o for o in outs if o.failed][:_MAX_ERRORS_LISTED]:
            rows.append(
                [
                    name,
                    str(FrameId(*o.key)),
                    object_label(o.obj_id, names),
                    _outcome_text(o.grasp_ok, o.grasp_reason),
                    _outcome_text(o.placement_ok, o.placement_reason),
                ]
            )
    return rows, tally


def symmetric_add_note(
    pipelines: Mapping[str, Mapping[str, Any]], models: Mapping[int, ObjectModel], names: Mapping[int, str]
) -> str | None:
    """Why ADD is low (or 0) here, when some evaluated object is symmetric; None otherwise."""
    evaluated = {int(k) for e in pipelines.values() for k in (e.get("per_object") or {})} or set(models)
    sym = [o for o in sorted(evaluated) if o in models and models[o].is_symmetric]
    if not sym:
        return None
    which = ", ".join(object_label(o, names) for o in sym)
    scope = "Every object here is symmetric" if len(sym) == len(evaluated) else f"Symmetric objects here: {which}"
    if len(sym) == len(evaluated):
        scope += f" ({which})"
    return (
        f"ADD is not symmetry-aware. {scope}. ADD compares each model point with the same point at the true "
        "pose, so a pose that is right up to the object's symmetry (a cup turned about its axis) counts as "
        "wrong, and ADD reads low or 0 however good the estimates are. Read ADD-S for symmetric objects (it "
        "takes the closest model point), and AR, MSSD and MSPD, which honour the symmetries."
    )


# --------------------------------------------------------------------------------------------
# Data for the plots
# --------------------------------------------------------------------------------------------


def error_series(evaluation: Any, quantity: str, models: Mapping[int, ObjectModel]) -> tuple[np.ndarray, int]:
    """Errors of the estimates matched to a GT instance, and the number of targets.

    Args:
        evaluation: an :class:`~posekit.metrics.recall.EvalResult`.
        quantity: ``"te_mm"``, ``"re_deg"`` or ``"adds_diam"`` (ADD-S / diameter).
        models: for the diameters.

    Returns:
        (errors (N,), denominator): the denominator is the number of targets (so missed targets
        count as failures), at least N.
    """
    vals = []
    for est in getattr(evaluation, "per_estimate", None) or []:
        if est.get("gt_index") is None:
            continue
        if quantity == "te_mm" and est.get("te_m") is not None:
            vals.append(est["te_m"] * 1e3)
        elif quantity == "re_deg" and est.get("re_deg") is not None:
            vals.append(est["re_deg"])
        elif quantity == "adds_diam" and est.get("adi_m") is not None and est.get("obj_id") in models:
            vals.append(est["adi_m"] / models[est["obj_id"]].diameter)
    arr = np.asarray([v for v in vals if np.isfinite(v)], dtype=float)
    return arr, max(len(arr), int(getattr(evaluation, "n_targets", 0) or 0))


def pareto_front(points: Mapping[str, tuple[float, float]]) -> list[str]:
    """Names of the points no other point beats: lower-or-equal latency and higher-or-equal AR.

    Args:
        points: name -> (latency, accuracy).

    Returns:
        The non-dominated names, by increasing latency.
    """
    front = []
    for name, (lat, acc) in points.items():
        dominated = any(
            (lat2 <= lat and acc2 >= acc) and (lat2 < lat or acc2 > acc)
            for other, (lat2, acc2) in points.items()
            if other != name
        )
        if not dominated:
            front.append(name)
    return sorted(front, key=lambda n: (points[n][0], -points[n][1]))


# --------------------------------------------------------------------------------------------
# Plots (pure: data in, Figure out)
# --------------------------------------------------------------------------------------------


#: A CDF uses a log x axis when the pipelines' errors span more than this ratio (p95 / median).
_CDF_LOG_SPAN = 10.0


def cdf_uses_log(series: Mapping[str, tuple[np.ndarray, int]]) -> bool:
    """Whether the errors span so many decades that a linear axis would squash the small ones.

    True when the largest per-pipeline 95th percentile exceeds :data:`_CDF_LOG_SPAN` × the
    smallest per-pipeline median (for example 0.3° for one pipeline against 96° for another).
    """
    vals = [np.asarray(v, dtype=float) for v, _ in series.values() if len(v)]
    meds = [float(np.median(v)) for v in vals]
    meds = [m for m in meds if m > 0]
    if not meds:
        return False
    top = max(float(np.percentile(v, 95)) for v in vals)
    return top > _CDF_LOG_SPAN * min(meds)


def error_cdf_figure(
    series: Mapping[str, tuple[np.ndarray, int]],
    *,
    title: str,
    xlabel: str,
    colors: Mapping[str, Any],
    threshold: float | None = None,
    threshold_label: str | None = None,
) -> Any:
    """Cumulative distribution of an error, one curve per pipeline.

    The x axis is logarithmic when the errors span decades (:func:`cdf_uses_log`), so that 0.3°
    and 1.8° stay apart next to 96°; otherwise linear from 0 to 1.1 × the largest per-pipeline
    95th percentile.

    Args:
        series: pipeline -> (errors (N,), denominator). y is the fraction of the denominator with
            an error at most x, so a curve ends below 1 when targets were missed.
        title, xlabel: texts (the x label names the unit).
        colors: pipeline -> colour.
        threshold: an optional vertical reference line (for example ADD-S at 0.1 × diameter).
    """
    from matplotlib.ticker import FuncFormatter

    fig = _new_figure(7.0, 4.2)
    ax = fig.add_subplot()
    log = cdf_uses_log(series)
    vals_all = [np.asarray(v, dtype=float) for v, _ in series.values() if len(v)]
    p95 = [float(np.percentile(v, 95)) for v in vals_all]
    if log:
        every = np.concatenate(vals_all)
        positive = every[every > 0]
        top = max(float(every.max()), threshold or 0.0) * 1.3
        # errors of exactly 0 (or far below the rest) are drawn at the left edge
        xmin = max(float(positive.min()) / 1.5, top * 1e-5)
        xmax = top
    else:
        xmin = 0.0
        xmax = max(p95) * 1.1 if p95 else 1.0
        if threshold is not None:
            xmax = max(xmax, threshold * 1.5)
        if not xmax > 0:
            xmax = 1.0
    for i, (name, (vals, denom)) in enumerate(series.items()):
        if not len(vals) or denom <= 0:
            continue
        xs = np.maximum(np.sort(np.asarray(vals, dtype=float)), xmin)
        ys = np.arange(1, len(xs) + 1) / denom
        xs = np.concatenate([[xmin], xs, [max(xmax, xs[-1]) * 1.05]])
        ys = np.concatenate([[0.0], ys, [ys[-1]]])
        ax.step(
            xs,
            ys,
            where="post",
            color=colors[name],
            linestyle=_LINESTYLES[i % len(_LINESTYLES)],
            linewidth=2,
            label=_plain(f"{name} (n={len(vals)}, median {np.median(vals):.3g})"),
        )
    if threshold is not None:
        ax.axvline(threshold, color="0.4", linewidth=1, linestyle=":", label=threshold_label)
    if log:
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
        few_decades = math.log10(xmax / xmin) < 2.5  # label 2 and 5 only where they do not crowd
        ax.xaxis.set_minor_formatter(
            FuncFormatter(lambda v, _pos: f"{v:g}" if few_decades and f"{v:g}"[0] in "25" else "")
        )
        ax.tick_params(axis="x", which="minor", labelsize=7)
        ax.grid(True, which="minor", alpha=0.12)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel(xlabel + (", log scale" if log else ""))
    ax.set_ylabel("fraction of targets with error ≤ x")
    ax.set_title(title)
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(loc="best" if log else "lower right", fontsize=8)
    return fig


#: Label offsets tried around a point (points; x right, y up), nearest first.
_LABEL_OFFSETS = ((8, 8), (8, -8), (-8, 8), (-8, -8), (11, 0), (-11, 0), (0, 11), (0, -11))
_MARKER_RADIUS_PT = 7.0  # kept clear around each point: the marker (s=70) and most of its Pareto ring


def place_labels(ax: Any, xy: Sequence[tuple[float, float]], labels: Sequence[str], *, fontsize: float = 8) -> list:
    """Annotate each point with its label where it overlaps no other label, no marker and stays
    inside the axes; returns the annotations.

    A greedy search: the offsets of :data:`_LABEL_OFFSETS` at 1×, 2.2× and 3.5× their length
    (a leader line joins a label set further away); when nothing is free, the place with the
    least overlap. The figure's layout must be final (drawn once, engine frozen) before calling.
    """
    from matplotlib.text import Text

    fig = ax.figure
    renderer = fig.canvas.get_renderer()
    to_px = fig.dpi / 72.0
    axes_box = ax.get_window_extent(renderer)
    centres = ax.transData.transform(np.asarray(xy, dtype=float).reshape(-1, 2))  # (N, 2) px
    r = _MARKER_RADIUS_PT * to_px
    obstacles = np.column_stack([centres - r, centres + r])  # (N, 4) x0, y0, x1, y1
    placed: list[np.ndarray] = []
    out = []

    def overlap(box: np.ndarray, others: np.ndarray) -> float:
        if not len(others):
            return 0.0
        w = np.clip(np.minimum(box[2], others[:, 2]) - np.maximum(box[0], others[:, 0]), 0, None)
        h = np.clip(np.minimum(box[3], others[:, 3]) - np.maximum(box[1], others[:, 1]), 0, None)
        return float((w * h).sum())

    # the highest points first: their labels have the most room above
    for i in sorted(range(len(labels)), key=lambda k: -centres[k, 1]):
        best = None
        for scale in (1.0, 2.2, 3.5):
            for dx, dy in _LABEL_OFFSETS:
                dx_s, dy_s = dx * scale, dy * scale
                ann = ax.annotate(
                    _plain(labels[i]),
                    xy[i],
                    xytext=(dx_s, dy_s),
                    textcoords="offset points",
                    fontsize=fontsize,
                    ha="left" if dx > 0 else "right" if dx < 0 else "center",
                    va="bottom" if dy > 0 else "top" if dy < 0 else "center",
                    arrowprops={"arrowstyle": "-", "color": "0.45", "linewidth": 0.7} if scale > 1 else None,
                    bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none", "alpha": 0.8},
                    zorder=4,
                )
                ann.update_positions(renderer)
                ext = Text.get_window_extent(ann, renderer)  # the text alone, without its leader line
                box = np.array([ext.x0 - 2, ext.y0 - 1, ext.x1 + 2, ext.y1 + 1])
                outside = (
                    max(axes_box.x0 - box[0], 0) + max(box[2] - axes_box.x1, 0)
                    + max(axes_box.y0 - box[1], 0) + max(box[3] - axes_box.y1, 0)
                )  # fmt: skip
                others = np.array(placed).reshape(-1, 4)
                cost = overlap(box, obstacles) + overlap(box, others) + 1e3 * outside
                if best is None or cost < best[0]:
                    if best is not None:
                        best[1].remove()
                    best = (cost, ann, box)
                else:
                    ann.remove()
                if cost == 0:
                    break
            if best is not None and best[0] == 0:
                break
        assert best is not None
        placed.append(best[2])
        out.append(best[1])
    return out


def accuracy_latency_figure(points: Mapping[str, tuple[float, float]], *, colors: Mapping[str, Any]) -> Any:
    """AR against median time per object (log x), with the Pareto front (faster and more accurate).

    Each point is labelled with its pipeline's name, placed so that no two labels overlap
    (:func:`place_labels`); the legend sits outside the axes.

    Args:
        points: pipeline -> (ms per object, AR).
        colors: pipeline -> colour.
    """
    from matplotlib.ticker import FuncFormatter

    fig = _new_figure(8.6, 4.6)
    ax = fig.add_subplot()
    front = pareto_front(points)
    for i, (name, (lat, acc)) in enumerate(points.items()):
        ax.scatter(
            [lat],
            [acc],
            s=70,
            color=colors[name],
            marker=_MARKERS[i % len(_MARKERS)],
            edgecolors="black",
            linewidths=1.5 if name in front else 0.5,
            zorder=3,
            label=_plain(name),
        )
    if front:
        fx = [points[n][0] for n in front]
        fy = [points[n][1] for n in front]
        ax.scatter(
            fx, fy, s=260, facecolors="none", edgecolors="black", linewidths=1.2, zorder=2, label="on the Pareto front"
        )
    if len(front) > 1:
        ax.plot(
            fx, fy, color="black", linewidth=1.2, linestyle="--", zorder=2, label="Pareto front", drawstyle="steps-post"
        )
    lats = [p[0] for p in points.values()]
    ax.set_xscale("log")
    plain = FuncFormatter(lambda v, _pos: f"{v:g}")
    ax.xaxis.set_major_formatter(plain)
    ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _pos: f"{v:g}" if f"{v:g}"[0] in "25" else ""))
    if lats:
        lo, hi = min(lats), max(lats)
        ax.set_xlim(lo / 2.0, hi * 2.5)
    ax.set_ylim(-0.02, 1.08)
    ax.set_xlabel("median time per object (ms, log scale)")
    ax.set_ylabel("AR (BOP average recall)")
    ax.set_title("Accuracy against latency (up-left is better)")
    ax.grid(True, which="both", alpha=0.3)
    fig.legend(loc="outside right upper", fontsize=8)
    # fix the layout before placing the labels, so that the pixels they were placed by stay true
    fig.canvas.draw()
    fig.set_layout_engine("none")
    place_labels(ax, list(points.values()), list(points))
    return fig


def per_object_figure(
    per_object: Mapping[str, Mapping[int, float | None]],
    *,
    object_labels: Mapping[int, str],
    colors: Mapping[str, Any],
) -> Any:
    """Grouped bars: AR of each object, one bar per pipeline; a missing value is marked "–".

    Args:
        per_object: pipeline -> obj_id -> AR (None when not computable).
        object_labels: obj_id -> axis label.
        colors: pipeline -> colour.
    """
    objs = sorted({o for d in per_object.values() for o in d})
    n_p = max(1, len(per_object))
    fig = _new_figure(max(6.5, 2.5 + 0.45 * len(objs) * n_p), 4.2)
    ax = fig.add_subplot()
    width = 0.8 / n_p
    x = np.arange(len(objs))
    hatches = ("", "//", "..", "xx", "\\\\", "oo")
    for i, (name, scores) in enumerate(per_object.items()):
        offs = x - 0.4 + width * (i + 0.5)
        vals = [scores.get(o) for o in objs]
        heights = [v if v is not None else 0.0 for v in vals]
        hatch = hatches[i % len(hatches)]
        ax.bar(offs, heights, width * 0.95, color=colors[name], label=_plain(name), hatch=hatch, edgecolor="white")
        for xo, v in zip(offs, vals, strict=True):
            ax.text(xo, (v or 0.0) + 0.01, NULL if v is None else f"{v:.2f}", ha="center", va="bottom", fontsize=7)
    ticks = [_plain(object_labels.get(o, str(o))) for o in objs]
    ax.set_xticks(x, ticks)
    ax.set_ylim(0, 1.1)
    ax.set_xlabel("object")
    ax.set_ylabel("AR (BOP average recall)")
    ax.set_title("AR per object")
    ax.grid(True, axis="y", alpha=0.3)
    fig.legend(loc="outside right upper", fontsize=8, title="pipeline", title_fontsize=8)
    many = len(objs) > 4
    if not many and len(objs) > 1:  # slant the labels when side by side they run into each other
        fig.canvas.draw()
        boxes = [t.get_window_extent() for t in ax.get_xticklabels()]
        many = any(a.x1 + 4 > b.x0 for a, b in itertools.pairwise(boxes))
    if many:
        ax.set_xticks(x, ticks, rotation=25, ha="right", rotation_mode="anchor")
    return fig


def stage_time_figure(
    stages: Mapping[str, Mapping[str, float | None]], *, frame_ms: Mapping[str, float | None] | None = None
) -> Any:
    """Stacked horizontal bars: the median ms of each node, one bar per pipeline.

    Args:
        stages: pipeline -> node -> median ms (None when the node never finished).
        frame_ms: pipeline -> median ms of the whole frame, drawn as a tick for comparison.
    """
    names = list(stages)
    nodes: list[str] = []
    for d in stages.values():
        nodes.extend(n for n in d if n not in nodes)
    colors = dict(zip(nodes, _palette(len(nodes)), strict=True))
    hatches = ("", "//", "..", "xx")
    fig = _new_figure(9.0, max(2.4, 1.2 + 0.55 * len(names)))
    ax = fig.add_subplot()
    y = np.arange(len(names))
    left = np.zeros(len(names))
    for k, node in enumerate(nodes):
        widths = np.array([stages[n].get(node) or 0.0 for n in names], dtype=float)
        ax.barh(
            y,
            widths,
            left=left,
            color=colors[node],
            label=_plain(node),
            hatch=hatches[(k // 10) % len(hatches)],
            edgecolor="white",
            height=0.6,
        )
        left += widths
    total_max = float(left.max()) if len(left) else 0.0
    if frame_ms:
        fx = [frame_ms.get(n) for n in names]
        pts = [(v, yy) for v, yy in zip(fx, y, strict=True) if v is not None]
        if pts:
            ax.scatter(
                [p[0] for p in pts],
                [p[1] for p in pts],
                marker="|",
                s=400,
                color="black",
                zorder=3,
                label="whole frame (median)",
            )
            total_max = max(total_max, max(p[0] for p in pts))
    for k, (yy, total) in enumerate(zip(y, left, strict=True)):
        tick = (frame_ms or {}).get(names[k])
        label = f"  {_fmt_ms(total)} ms" + (f" (frame {_fmt_ms(tick)} ms)" if tick is not None else "")
        ax.text(max(total, tick or 0.0), yy, label, va="center", fontsize=8)
    ax.set_yticks(y, [_plain(n) for n in names])
    ax.invert_yaxis()
    ax.set_xlim(0, max(total_max, 1e-6) * 1.4)
    ax.set_xlabel("median time (ms)")
    ax.set_title("Time per stage (median per frame, stacked)")
    ax.grid(True, axis="x", alpha=0.3)
    fig.legend(loc="outside right upper", fontsize=8, title="node", title_fontsize=8)
    return fig


# --------------------------------------------------------------------------------------------
# Overlays
# --------------------------------------------------------------------------------------------


def depth_visualisation(depth: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 grey image of a depth map (near = bright, missing = black)."""
    depth = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    out = np.zeros(depth.shape, dtype=np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth[valid], [1, 99])
        if hi - lo < 1e-3:  # a flat background fills the percentiles: use the full range
            lo, hi = float(depth[valid].min()), float(depth[valid].max())
        span = max(hi - lo, 1e-3)
        grey = 255 - np.clip((depth - lo) / span, 0, 1) * 195
        out[valid] = grey[valid].astype(np.uint8)
    return np.repeat(out[:, :, None], 3, axis=2)


def _silhouettes(
    intr: CameraIntrinsics, instances: Sequence[tuple[ObjectModel, np.ndarray]]
) -> list[np.ndarray | None]:
    """Unoccluded silhouettes (H, W) bool of each (model, cam_from_obj), rendered by posekit.

    None for an instance that cannot be rendered (a pose that is not rigid, a broken mesh).
    """
    from posekit.geometry.render import render_instance_masks

    out: list[np.ndarray | None] = []
    for model, pose in instances:
        try:
            out.append(render_instance_masks(intr, [(model, pose)])[0])
        except Exception:
            out.append(None)
    return out


def _draw_contour(image: np.ndarray, mask: np.ndarray, color: tuple[int, int, int], thickness: int) -> None:
    import cv2

    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if contours:
        cv2.drawContours(image, contours, -1, (0, 0, 0), thickness + 2, lineType=cv2.LINE_AA)
        cv2.drawContours(image, contours, -1, color, thickness, lineType=cv2.LINE_AA)


def grasp_points_cam(grasp: Mapping[str, Any]) -> dict[str, np.ndarray] | None:
    """Camera-frame points to draw a grasp: ``tip`` (the grasp point), ``from`` (arrow start),
    ``fingers`` ((2, 2, 3): each finger as a segment) and ``palm`` ((2, 3)).

    The gripper frame has +z along the approach and +x along the closing direction. The arrow
    starts at the pre-grasp position when it differs from the grasp, else 6 cm back.
    """
    try:
        cam_from_gripper = np.asarray(grasp["cam_from_gripper"], dtype=float).reshape(4, 4)
    except (KeyError, TypeError, ValueError):
        return None
    if not np.all(np.isfinite(cam_from_gripper)):
        return None
    rot, tip = cam_from_gripper[:3, :3], cam_from_gripper[:3, 3]
    x_axis, z_axis = rot[:, 0], rot[:, 2]
    approach = np.asarray(grasp.get("approach", z_axis), dtype=float).reshape(-1)
    if approach.shape != (3,) or not np.all(np.isfinite(approach)) or np.linalg.norm(approach) < 1e-9:
        approach = z_axis
    approach = approach / np.linalg.norm(approach)
    start = tip - 0.06 * approach
    pre = grasp.get("pre_grasp_cam_from_gripper")
    if pre is not None:
        pre_arr = np.asarray(pre, dtype=float).reshape(4, 4)
        if np.all(np.isfinite(pre_arr)) and np.linalg.norm(pre_arr[:3, 3] - tip) > 1e-3:
            start = pre_arr[:3, 3]
    width = float(grasp.get("width") or 0.0)
    half = 0.5 * width * x_axis
    finger_len = max(0.015, 0.3 * width)
    fingers = np.stack(
        [np.stack([tip + s * half, tip + s * half - finger_len * z_axis]) for s in (-1.0, 1.0)]
    )  # (2, 2, 3)
    palm = np.stack([tip - half - finger_len * z_axis, tip + half - finger_len * z_axis])
    return {"tip": tip, "from": start, "fingers": fingers, "palm": palm, "width": np.array(width)}


def _draw_grasp(
    image: np.ndarray, grasp: Mapping[str, Any], intr: CameraIntrinsics, thickness: int
) -> list[tuple[int, int]]:
    """Draw a grasp (see :func:`grasp_points_cam`); returns the pixels it used (for cropping).

    An approach seen end-on (the arrow shorter than a few pixels) is drawn as a circled cross
    (pointing away from the camera) or a circled dot (towards it).
    """
    import cv2

    from posekit.geometry.camera import project

    pts = grasp_points_cam(grasp)
    if pts is None:
        return []
    used: list[tuple[int, int]] = []

    def px(p: np.ndarray) -> tuple[int, int] | None:
        uv = project(np.asarray(p, dtype=float).reshape(1, 3), intr)[0]
        if not np.all(np.isfinite(uv)) or np.abs(uv).max() > 1e5:
            return None
        used.append((round(float(uv[0])), round(float(uv[1]))))
        return used[-1]

    def line(pa: tuple[int, int] | None, pb: tuple[int, int] | None, arrow: bool = False) -> None:
        if pa is None or pb is None:
            return
        for color, extra in (((0, 0, 0), 2), (GRASP_COLOR, 0)):
            if arrow:
                cv2.arrowedLine(image, pa, pb, color, thickness + extra, cv2.LINE_AA, tipLength=0.25)
            else:
                cv2.line(image, pa, pb, color, thickness + extra, cv2.LINE_AA)

    def circle(centre: tuple[int, int], radius: int) -> None:
        for color, extra in (((0, 0, 0), 2), (GRASP_COLOR, 0)):
            cv2.circle(image, centre, radius, color, thickness + extra, cv2.LINE_AA)

    start, tip = px(pts["from"]), px(pts["tip"])
    radius = 5 * thickness + 2
    if start is not None and tip is not None and math.dist(start, tip) < 2 * radius:
        circle(tip, radius)  # end-on: ⊗ away from the camera, ⊙ towards it
        if float((pts["tip"] - pts["from"])[2]) >= 0:
            d = round(radius * 0.7)
            line((tip[0] - d, tip[1] - d), (tip[0] + d, tip[1] + d))
            line((tip[0] - d, tip[1] + d), (tip[0] + d, tip[1] - d))
        else:
            cv2.circle(image, tip, thickness + 1, GRASP_COLOR, -1, cv2.LINE_AA)
    else:
        line(start, tip, arrow=True)
    if grasp.get("kind") == "suction" or float(pts["width"]) <= 0:
        if tip is not None:
            circle(tip, 3 * thickness + 1)
        return used
    for finger in pts["fingers"]:
        line(px(finger[0]), px(finger[1]))
    line(px(pts["palm"][0]), px(pts["palm"][1]))
    return used


@dataclass
class Overlay:
    """What :func:`draw_overlay` returns.

    Attributes:
        image: (scale·H, scale·W, 3) uint8 RGB with the drawings.
        notes: what could not be drawn, or how (for example on the depth).
        box: (x0, y0, x1, y1) px around everything drawn, or None when nothing was.
    """

    image: np.ndarray
    notes: list[str]
    box: tuple[int, int, int, int] | None
    chosen_grasps: list[int] = field(default_factory=list)  # indices into ``grasps``, drawn in full


def chosen_grasps(grasps: Sequence[Mapping[str, Any]], poses: Sequence[Mapping[str, Any]] = ()) -> list[int]:
    """Indices of the grasp a robot would execute on each object: the best-scoring one (the first
    on a tie) among the grasps of each estimated instance.

    A grasp belongs to the estimated pose of its ``obj_id`` nearest its position, so that two
    instances of one object keep one grasp each; grasps of an object without a pose form one group.
    """
    centres: dict[Any, list[np.ndarray]] = {}
    for pose in poses:
        try:
            t = np.asarray(pose["cam_from_obj"], dtype=float).reshape(4, 4)[:3, 3]
        except (KeyError, TypeError, ValueError):
            continue
        centres.setdefault(pose.get("obj_id"), []).append(t)
    best: dict[tuple[Any, int], tuple[float, int]] = {}
    for i, grasp in enumerate(grasps):
        obj_id = grasp.get("obj_id")
        instance = -1
        if obj_id in centres:
            try:
                tip = np.asarray(grasp["cam_from_gripper"], dtype=float).reshape(4, 4)[:3, 3]
                instance = int(np.argmin(np.linalg.norm(np.asarray(centres[obj_id]) - tip, axis=1)))
            except (KeyError, TypeError, ValueError):
                pass
        score = grasp.get("score")
        score = float(score) if _is_number(score) else -math.inf
        key = (obj_id, instance)
        if key not in best or score > best[key][0]:
            best[key] = (score, i)
    return sorted(i for _, i in best.values())


def _mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return None
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def _union(boxes: Sequence[tuple[int, int, int, int] | None]) -> tuple[int, int, int, int] | None:
    real = [b for b in boxes if b is not None]
    if not real:
        return None
    return min(b[0] for b in real), min(b[1] for b in real), max(b[2] for b in real), max(b[3] for b in real)


def draw_overlay(
    frame: Frame,
    models: Mapping[int, ObjectModel],
    *,
    poses: Sequence[Mapping[str, Any]] = (),
    grasps: Sequence[Mapping[str, Any]] = (),
    draw_gt: bool = True,
    scale: int = 1,
    other_grasps: str = "faint",
) -> Overlay:
    """The frame's image with GT contours, estimated contours and grasps drawn on it.

    Silhouettes are rendered with posekit's renderer at each pose and their outer contours drawn
    (GT in :data:`GT_COLOR`, thicker and underneath; estimates in :data:`EST_COLOR`), each with a
    black outline so that they stay visible on any background.

    Args:
        frame: the frame (its ``gt`` gives the GT contours); without rgb the depth is shown.
        models: obj_id -> model.
        poses: prediction records' poses (``obj_id``, ``cam_from_obj`` nested lists, metres).
        grasps: prediction records' grasps (``cam_from_gripper``, ``approach``, ``width``, ``kind``,
            ``pre_grasp_cam_from_gripper``). The chosen grasp of each object (:func:`chosen_grasps`)
            is drawn in full; a planner's other candidates only clutter the picture.
        draw_gt: draw the GT contours.
        other_grasps: the other candidates: ``"faint"`` (blended in lightly, at most 40) or
            ``"none"``.
        scale: integer enlargement of the image before drawing (so that lines stay thin on small
            images); the result is (scale·H, scale·W, 3).
    """
    import cv2

    notes: list[str] = []
    if frame.rgb is not None:
        image = np.ascontiguousarray(frame.rgb, dtype=np.uint8).copy()
    elif frame.depth is not None:
        image = depth_visualisation(frame.depth)
        notes.append("no RGB: drawn on the depth")
    else:  # pragma: no cover - Frame requires one of them
        image = np.zeros((frame.intrinsics.height, frame.intrinsics.width, 3), dtype=np.uint8)
    intr = frame.intrinsics
    if scale > 1:  # draw thin lines on small images: enlarge the image, render at the enlarged size
        image = cv2.resize(image, (intr.width * scale, intr.height * scale), interpolation=cv2.INTER_NEAREST)
        intr = intr.scaled(scale)
    thickness = max(1, round(max(intr.width, intr.height) / 400))
    boxes: list[tuple[int, int, int, int] | None] = []
    if draw_gt and frame.gt:
        gt_inst = [(models[g.obj_id], g.cam_from_obj) for g in frame.gt if g.obj_id in models]
        for mask in _silhouettes(intr, gt_inst):
            if mask is not None:
                _draw_contour(image, mask, GT_COLOR, thickness + 2)
                boxes.append(_mask_box(mask))
    est_inst = []
    for pose in poses:
        obj_id = pose.get("obj_id")
        if obj_id not in models:
            notes.append(f"no model for obj_id {obj_id}")
            continue
        try:
            est_inst.append((models[obj_id], np.asarray(pose["cam_from_obj"], dtype=float).reshape(4, 4)))
        except (KeyError, TypeError, ValueError):
            notes.append(f"unreadable pose of obj_id {obj_id}")
    for mask in _silhouettes(intr, est_inst):
        if mask is None:
            notes.append("an estimated pose could not be rendered (not a rigid transform?)")
            continue
        if not mask.any():
            notes.append("an estimate projects outside the image")
        _draw_contour(image, mask, EST_COLOR, thickness)
        boxes.append(_mask_box(mask))
    h, w = image.shape[:2]
    if other_grasps not in ("faint", "none"):
        raise ValueError(f"other_grasps must be 'faint' or 'none', not {other_grasps!r}")
    grasps = list(grasps)
    chosen = chosen_grasps(grasps, poses)
    others = [g for i, g in enumerate(grasps) if i not in set(chosen)][:40]
    if others and other_grasps == "faint":
        layer = image.copy()
        for grasp in others:
            _draw_grasp(layer, grasp, intr, max(1, thickness - 1))
        cv2.addWeighted(layer, 0.3, image, 0.7, 0.0, dst=image)
    for i in chosen:
        used = [(u, v) for u, v in _draw_grasp(image, grasps[i], intr, thickness) if 0 <= u < w and 0 <= v < h]
        if used:
            us, vs = zip(*used, strict=True)
            boxes.append((min(us), min(vs), max(us) + 1, max(vs) + 1))
    return Overlay(image, sorted(set(notes)), _union(boxes), chosen)


def crop_box(
    box: tuple[int, int, int, int] | None,
    shape: tuple[int, int],
    *,
    margin: float = 0.4,
    min_frac: float = 0.4,
    min_px: int = 240,
) -> tuple[int, int, int, int]:
    """A window (x0, y0, x1, y1) around ``box`` with the image's aspect ratio, inside the image.

    Args:
        box: what must be visible (None: the whole image).
        shape: (H, W) of the image.
        margin: added on each side, as a fraction of the box size.
        min_frac: the window is at least this fraction of the image size...
        min_px: ... and at least this many pixels across (small images are not blown up).
    """
    h, w = shape
    if box is None:
        return 0, 0, w, h
    x0, y0, x1, y1 = box
    bw, bh = (x1 - x0) * (1 + 2 * margin) + 16, (y1 - y0) * (1 + 2 * margin) + 16
    scale = min(1.0, max(bw / w, bh / h, min_frac, min_px / max(w, h)))
    cw, ch = max(1, round(w * scale)), max(1, round(h * scale))
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    left = int(min(max(round(cx - cw / 2), 0), w - cw))
    top = int(min(max(round(cy - ch / 2), 0), h - ch))
    return left, top, left + cw, top + ch


@dataclass
class Panel:
    """One image of an overlay figure: the picture (or a message) and its caption."""

    title: str
    image: np.ndarray | None = None
    caption: str = ""


def overlay_figure(panels: Sequence[Panel], *, title: str, ncols: int = 3) -> Any:
    """A grid of overlay panels with a shared legend (GT, estimate, grasp)."""
    from matplotlib.lines import Line2D

    ncols = max(1, min(ncols, len(panels)))
    nrows = max(1, math.ceil(len(panels) / ncols))
    aspect = 0.75
    for p in panels:
        if p.image is not None:
            aspect = p.image.shape[0] / p.image.shape[1]
            break
    panel_w = 4.6
    lines = max((p.title.count("\n") + 1 + (p.caption.count("\n") + 1 if p.caption else 0)) for p in panels)
    fig = _new_figure(panel_w * ncols, nrows * (panel_w * aspect + 0.1 + 0.16 * lines) + 0.6)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, panel in zip(axes.ravel(), panels, strict=False):
        if panel.image is not None:
            ax.imshow(panel.image, interpolation="antialiased")
        else:
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1)
            ax.text(
                0.5,
                0.5,
                textwrap.fill(panel.caption or "nothing to draw", 40),
                ha="center",
                va="center",
                fontsize=9,
                transform=ax.transAxes,
            )
        text = panel.title if panel.image is None else panel.title + ("\n" + panel.caption if panel.caption else "")
        ax.set_title(_plain(text), fontsize=9)
    handles = [
        Line2D([], [], color=np.array(GT_COLOR) / 255, linewidth=2.5, label="ground truth contour"),
        Line2D([], [], color=np.array(EST_COLOR) / 255, linewidth=3, label="estimated contour"),
        Line2D([], [], color=np.array(GRASP_COLOR) / 255, linewidth=2.5, label="chosen grasp (others faint)"),
    ]
    for h in handles:
        h.set_path_effects([])
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=9, facecolor="0.85")
    fig.suptitle(_plain(title), fontsize=11, fontweight="bold")
    fig.get_layout_engine().set(h_pad=0.1)
    return fig


# --------------------------------------------------------------------------------------------
# Assembling the report
# --------------------------------------------------------------------------------------------


@dataclass
class ReportImage:
    """A figure of the report: the image bytes (PNG, or JPEG for overlays), its file stem in
    plots/, title and caption."""

    stem: str
    title: str
    caption: str
    png: bytes
    section: str

    @property
    def is_jpeg(self) -> bool:
        return self.png[:2] == b"\xff\xd8"

    @property
    def filename(self) -> str:
        return f"{self.stem}.{'jpg' if self.is_jpeg else 'png'}"

    @property
    def mime(self) -> str:
        return "image/jpeg" if self.is_jpeg else "image/png"


@dataclass
class _Context:
    metrics: Mapping[str, Any]
    pipelines: dict[str, Mapping[str, Any]]
    evaluations: Mapping[str, Any]
    records: Mapping[str, Sequence[Mapping[str, Any]]]
    dataset: Any
    models: Mapping[int, ObjectModel]
    colors: dict[str, Any]
    names: dict[int, str] = field(default_factory=dict)  # obj_id -> readable name
    outcomes: dict[str, list[InstanceOutcome]] = field(default_factory=dict)  # pipeline -> per GT instance
    problems: list[str] = field(default_factory=list)
    notes: dict[str, list[str]] = field(default_factory=dict)  # section -> remarks
    _frames: dict[tuple[int, int], Frame | str] = field(default_factory=dict)

    def frame(self, key: tuple[int, int]) -> Frame | str:
        """The frame, or the message of why it could not be read (cached)."""
        if key not in self._frames:
            try:
                self._frames[key] = self.dataset.frame(FrameId(*key), load_masks=False)
            except Exception as exc:  # a report must not fail on one unreadable frame
                self._frames[key] = f"frame {FrameId(*key)} could not be read: {_one_line(exc, 200)}"
        return self._frames[key]


def _safe_figure(ctx: _Context, what: str, build: Callable[[], Any], *, photo: bool = False) -> bytes | None:
    """PNG (JPEG when ``photo``) bytes of ``build()``; a failure is noted in the report instead of
    stopping the bench."""
    try:
        fig = build()
        if fig is None:
            return None
        return figure_jpeg(fig) if photo else figure_png(fig)
    except Exception as exc:
        ctx.problems.append(f"{what}: {type(exc).__name__}: {_one_line(exc, 300)}")
        return None


def _cdf_images(ctx: _Context) -> list[ReportImage]:
    specs = [
        ("cdf_te", "te_mm", "Translation error", "translation error te (mm)", None, None),
        ("cdf_re", "re_deg", "Rotation error (symmetry-aware)", "rotation error re (°)", None, None),
        (
            "cdf_adds",
            "adds_diam",
            "ADD-S error",
            "ADD-S error (fraction of the object diameter)",
            0.1,
            "ADD-S recall threshold (0.1 × diameter)",
        ),
    ]
    out = []
    for stem, qty, title, xlabel, thr, thr_label in specs:
        series = {}
        empty = []
        for name in ctx.pipelines:
            ev = ctx.evaluations.get(name)
            vals, denom = error_series(ev, qty, ctx.models) if ev is not None else (np.zeros(0), 0)
            if len(vals):
                series[name] = (vals, denom)
            else:
                empty.append(name)
        caption = f"{title}, one curve per pipeline" + (" (log x axis)." if cdf_uses_log(series) else ".")
        if empty:
            caption += f" No matched estimate (not drawn): {', '.join(empty)}."
        if not series:
            ctx.notes.setdefault("cdf", []).append(f"{title}: no pipeline has an estimate matched to a GT instance.")
            continue
        png = _safe_figure(
            ctx,
            f"{title} plot",
            lambda s=series, t=title, x=xlabel, th=thr, tl=thr_label: error_cdf_figure(
                s, title=f"{t}: cumulative distribution", xlabel=x, colors=ctx.colors, threshold=th, threshold_label=tl
            ),
        )
        if png:
            out.append(ReportImage(stem, f"{title}: cumulative distribution", caption, png, "cdf"))
    return out


def _latency_image(ctx: _Context) -> list[ReportImage]:
    points, missing = {}, []
    for name, entry in ctx.pipelines.items():
        ar = entry.get("AR")
        lat = (entry.get("time_ms") or {}).get("object_median")
        if _is_number(ar) and _is_number(lat):
            points[name] = (max(float(lat), 1e-3), float(ar))
        else:
            why = null_reason(entry, "AR") if not _is_number(ar) else "no time per object (no frame produced a pose)"
            missing.append(f"{name} ({why})")
    not_drawn = (" Not drawn: " + "; ".join(missing) + ".") if missing else ""
    if not points:
        ctx.notes.setdefault("latency", []).append("No pipeline has both an AR and a time per object." + not_drawn)
        return []
    caption = (
        "One point per pipeline: AR against the median time per object (frame time / objects estimated). "
        "Circled points are on the Pareto front (no other pipeline is both faster and more accurate), "
        "joined by the dashed line." + not_drawn
    )
    png = _safe_figure(ctx, "accuracy/latency plot", lambda: accuracy_latency_figure(points, colors=ctx.colors))
    if not png:
        return []
    front = pareto_front(points)
    caption += f" Pareto front: {', '.join(front)}."
    return [ReportImage("accuracy_latency", "Accuracy against latency", caption, png, "latency")]


def _per_object_image(ctx: _Context) -> list[ReportImage]:
    per_obj: dict[str, dict[int, float | None]] = {}
    for name, entry in ctx.pipelines.items():
        scores = entry.get("per_object") or {}
        per_obj[name] = {int(k): (v.get("ar") if _is_number(v.get("ar")) else None) for k, v in scores.items()}
    if not any(per_obj.values()):
        ctx.notes.setdefault("per_object", []).append("No per-object scores (no target was evaluated).")
        return []
    labels = {o: object_label(o, ctx.names) for d in per_obj.values() for o in d}
    png = _safe_figure(
        ctx, "per-object plot", lambda: per_object_figure(per_obj, object_labels=labels, colors=ctx.colors)
    )
    if not png:
        return []
    caption = "AR of each object; \u201c–\u201d above a bar means the value could not be computed (see the table)."
    return [ReportImage("per_object_ar", "AR per object", caption, png, "per_object")]


def _stage_image(ctx: _Context) -> list[ReportImage]:
    stages = {n: dict((e.get("time_ms") or {}).get("stages") or {}) for n, e in ctx.pipelines.items()}
    if not any(stages.values()):
        ctx.notes.setdefault("stages", []).append("No stage timings (no node ran).")
        return []
    frame_ms = {n: (e.get("time_ms") or {}).get("frame_median") for n, e in ctx.pipelines.items()}
    png = _safe_figure(ctx, "stage time plot", lambda: stage_time_figure(stages, frame_ms=frame_ms))
    if not png:
        return []
    caption = (
        "Median time of each node over the frames it ran on, stacked per pipeline; the black tick is the "
        "median time of the whole frame (which includes the runner's overhead)."
    )
    return [ReportImage("stage_times", "Time per stage", caption, png, "stages")]


def _records_by_frame(records: Sequence[Mapping[str, Any]]) -> dict[tuple[int, int], Mapping[str, Any]]:
    return {(int(r["scene_id"]), int(r["im_id"])): r for r in records if "scene_id" in r and "im_id" in r}


def _panel(
    ctx: _Context, key: tuple[int, int], record: Mapping[str, Any] | None, title: str, caption: str = ""
) -> tuple[Panel, tuple[int, int, int, int] | None]:
    """The uncropped panel of one pipeline's record on one frame, and the box of what it drew."""
    frame = ctx.frame(key)
    if isinstance(frame, str):
        return Panel(title, None, frame), None
    scale = max(1, math.ceil(_MIN_DRAW_PX / max(frame.intrinsics.width, frame.intrinsics.height)))
    if record is None:
        drawn = draw_overlay(frame, ctx.models, scale=scale)
        return Panel(title, drawn.image, "the pipeline has no record of this frame"), drawn.box
    poses, grasps = record.get("poses") or [], record.get("grasps") or []
    drawn = draw_overlay(frame, ctx.models, poses=poses, grasps=grasps, scale=scale)
    parts = [caption] if caption else []
    n_p, n_g = len(record.get("poses") or []), len(record.get("grasps") or [])
    if not caption:
        shown = f" ({len(drawn.chosen_grasps)} chosen)" if n_g > len(drawn.chosen_grasps) else ""
        parts.append(f"{n_p} pose(s), {n_g} grasp candidate(s){shown}")
    errors = record.get("errors") or {}
    if errors:
        node, message = next(iter(errors.items()))
        parts.append(f"error at {node}: {_one_line(message, 60)}")
    parts.extend(drawn.notes)
    return Panel(title, drawn.image, "\n".join(textwrap.shorten(p, 70) for p in parts)), drawn.box


def _cropped(panels: Sequence[tuple[Panel, tuple[int, int, int, int] | None]], *, shared: bool) -> list[Panel]:
    """Crop each panel's image around what was drawn: one window for all (``shared``) or one each."""
    out = []
    common = _union([b for _, b in panels]) if shared else None
    for panel, box in panels:
        if panel.image is not None:
            x0, y0, x1, y1 = crop_box(common if shared else box, panel.image.shape[:2])
            panel = Panel(panel.title, panel.image[y0:y1, x0:x1], panel.caption)
        out.append(panel)
    return out


def _sample_keys(ctx: _Context, n: int) -> list[tuple[int, int]]:
    keys = sorted({k for recs in ctx.records.values() for k in _records_by_frame(recs)})
    if n <= 0 or not keys:
        return []
    if len(keys) <= n:
        return keys
    idx = np.linspace(0, len(keys) - 1, n).round().astype(int)
    return [keys[i] for i in sorted(set(idx.tolist()))]


def _error_caption(est: Mapping[str, Any], names: Mapping[int, str]) -> str:
    parts = [object_label(est.get("obj_id"), names)]
    if est.get("mssd_m") is not None:
        parts.append(f"MSSD {est['mssd_m'] * 1e3:.1f} mm")
    if est.get("te_m") is not None:
        parts.append(f"te {est['te_m'] * 1e3:.1f} mm")
    if est.get("re_deg") is not None:
        parts.append(f"re {est['re_deg']:.1f}°")
    return " · ".join(parts)


def _overlay_images(ctx: _Context, max_overlays: int) -> list[ReportImage]:
    n_sample = math.ceil(max_overlays / 2)
    n_worst = max_overlays - n_sample if max_overlays > 1 else 0
    by_frame = {name: _records_by_frame(ctx.records.get(name, [])) for name in ctx.pipelines}
    out = []
    for key in _sample_keys(ctx, n_sample):
        fid = FrameId(*key)

        def build(key: tuple[int, int] = key, fid: FrameId = fid) -> Any:
            panels = [_panel(ctx, key, by_frame[name].get(key), name) for name in ctx.pipelines]
            return overlay_figure(_cropped(panels, shared=True), title=f"Frame {fid}: estimates of each pipeline")

        png = _safe_figure(ctx, f"overlay of frame {fid}", build, photo=True)
        if png:
            caption = f"Frame {fid} (scene {key[0]}, image {key[1]}), one panel per pipeline."
            out.append(ReportImage(f"overlay_frame_{key[0]:06d}_{key[1]:06d}", f"Frame {fid}", caption, png, "samples"))
    if n_worst <= 0:
        return out
    for i, name in enumerate(ctx.pipelines):
        ev = ctx.evaluations.get(name)
        ests = [e for e in (getattr(ev, "per_estimate", None) or []) if e.get("gt_index") is not None]

        def badness(e: Mapping[str, Any]) -> float:
            v = e.get("mssd_m") if e.get("mssd_m") is not None else e.get("te_m")
            return float(v) if v is not None and np.isfinite(v) else math.inf

        ests.sort(key=badness, reverse=True)
        chosen, seen = [], set()
        for e in ests:
            key = (int(e["scene_id"]), int(e["im_id"]))
            if key not in seen:
                seen.add(key)
                chosen.append((key, e))
            if len(chosen) >= n_worst:
                break
        if not chosen:
            ctx.notes.setdefault("worst", []).append(f"{name}: no estimate was matched to a GT instance.")
            continue

        def build(name: str = name, chosen: list = chosen) -> Any:  # type: ignore[type-arg]
            panels = [
                _panel(ctx, key, by_frame[name].get(key), f"frame {FrameId(*key)}", _error_caption(e, ctx.names))
                for key, e in chosen
            ]
            return overlay_figure(_cropped(panels, shared=False), title=f"{name}: worst estimates (largest MSSD)")

        png = _safe_figure(ctx, f"worst estimates of {name}", build, photo=True)
        if png:
            caption = f"The {len(chosen)} estimate(s) of {name} with the largest MSSD (one per frame)."
            out.append(ReportImage(f"overlay_worst_{i:02d}_{name}", f"{name}: worst estimates", caption, png, "worst"))
    return out


def _safe_stem(stem: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in stem)


_CSS = """
body { font-family: -apple-system, "Segoe UI", Roboto, "DejaVu Sans", Arial, sans-serif; margin: 0 auto;
       max-width: 1320px; padding: 16px 24px 48px; color: #1b1b1b; background: #fff; line-height: 1.45; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { border-bottom: 2px solid #ddd; padding-bottom: 4px;
     margin-top: 1.8em; } h3 { margin-bottom: 0.3em; }
.meta { color: #555; }
.scroll { overflow-x: auto; max-width: 100%; }
table { border-collapse: collapse; font-size: 13px; margin: 6px 0; }
th, td { border: 1px solid #d0d0d0; padding: 4px 7px; }
td { white-space: nowrap; }
th { background: #f0f0f0; text-align: center; vertical-align: bottom; font-size: 12px; }
tbody tr:nth-child(even) { background: #fafafa; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.null { color: #555; }
td.best { font-weight: 700; }
td.msg { white-space: normal; max-width: 760px; font-family: monospace; font-size: 12px; }
td.ok { color: #1a7f37; }
ol.notes { font-size: 12px; color: #444; margin-top: 4px; }
sup a { text-decoration: none; color: #0072b2; }
figure { margin: 10px 0 22px; } figcaption { font-size: 13px; color: #444; max-width: 1000px; }
figure img { max-width: 100%; height: auto; border: 1px solid #e4e4e4; }
.grid { display: grid; grid-template-columns: repeat(auto-fit, minmax(560px, 1fr)); gap: 8px 20px; }
.remark { color: #7a4b00; background: #fff6e0; border-left: 4px solid #e69f00; padding: 6px 10px; }
code { background: #f3f3f3; padding: 0 3px; }
"""

_HOW_TO_READ = (
    "AR is the BOP average recall, mean of AR_VSD, AR_MSSD and AR_MSPD; ADD-S and ADD are recalls at "
    "0.1 × the object diameter; te and re are the median translation and (symmetry-aware) rotation errors of "
    "the estimates matched to a ground-truth instance; detections are counted at IoU 0.5. Grasp success is the "
    "fraction of valid ground-truth instances whose grasp holds on the true pose; placement success the fraction "
    "whose estimated pose would fit the 2 mm slot. Times are medians "
    "over frames. Bold marks the best value of a column; \u201c–\u201d means the value could not be computed, "
    "and the numbered note below the table says why."
)


def _errors_markdown(rows: list[ErrorRow], totals: dict[str, int]) -> str:
    if not any(totals.values()):
        return "No frame recorded an error."
    lines = [
        "Errors per pipeline: " + ", ".join(f"{p}: {n}" for p, n in totals.items()) + f" (first {_MAX_ERRORS_LISTED} "
        "of each listed).",
        "",
        "| Pipeline | Frame | Node | Message |",
        "|---|---|---|---|",
    ]
    for r in rows:
        msg = r.message.replace("|", "\\|")
        lines.append(f"| {r.pipeline} | {r.frame} | {r.node} | {msg} |")
    return "\n".join(lines)


def _errors_html(rows: list[ErrorRow], totals: dict[str, int]) -> str:
    esc = html.escape
    if not any(totals.values()):
        return "<p>No frame recorded an error.</p>"
    out = [
        "<p>Errors per pipeline: " + ", ".join(f"{esc(p)}: {n}" for p, n in totals.items()),
        f" (first {_MAX_ERRORS_LISTED} of each listed).</p>",
        '<div class="scroll"><table id="errors"><thead><tr><th>Pipeline</th><th>Frame</th><th>Node</th>'
        "<th>Message</th></tr></thead><tbody>",
    ]
    for r in rows:
        out.append(
            f"<tr><td>{esc(r.pipeline)}</td><td>{esc(r.frame)}</td><td>{esc(r.node)}</td>"
            f'<td class="msg">{esc(r.message)}</td></tr>'
        )
    out.append("</tbody></table></div>")
    return "\n".join(out)


_SECTIONS = [
    ("latency", "Accuracy against latency"),
    ("cdf", "Error distributions"),
    ("per_object", "Per object"),
    ("stages", "Time per stage"),
    ("samples", "Overlays: sample frames"),
    ("worst", "Overlays: worst estimates"),
]


def _header_lines(ctx: _Context) -> tuple[str, str]:
    m = ctx.metrics
    meta = (
        f"Dataset {m.get('dataset', '?')}, split {m.get('split', '?')}, {m.get('frames', '?')} frame(s), "
        f"{len(ctx.pipelines)} pipeline(s): {', '.join(ctx.pipelines) or 'none'}."
    )
    return "posekit benchmark report", meta


_OVERLAY_LEGEND = (
    "Contours: ground truth in sky blue, estimates in yellow (each outlined in black). Grasps in purple: "
    "the chosen grasp of each object (its best-scoring candidate) in full, the planner's other candidates "
    "faint (arrow: approach from the pre-grasp pose; two finger segments joined by the palm, spaced by the "
    "opening width; a circle for suction; an approach seen end-on is a circled cross). Each image is cropped "
    "around what is drawn."
)

#: Text shown once at the top of a section (when it has figures).
_SECTION_INTRO = {
    "cdf": (
        "Each curve is the fraction of targets whose best-matching estimate has an error at most x; targets "
        "without an estimate count as failures, so a curve can end below 1. When the pipelines' errors span "
        "more than a decade the x axis is logarithmic, so that small errors (0.3° against 1.8°) stay apart "
        "beside large ones; otherwise it is linear and ends at 1.1 × the largest per-pipeline 95th percentile."
    ),
    "samples": _OVERLAY_LEGEND,
    "worst": _OVERLAY_LEGEND,
}


_FAILURES_INTRO = (
    "Each valid ground-truth instance (at least 10 % visible) is checked with the pipeline's best-scoring "
    "grasp of that object nearest the instance, on the true pose and mesh (contact, closing width, approach "
    "and support collisions), and with its nearest estimated pose in the 2 mm slot. A missing pose or grasp "
    "counts as a failure. Listed: the instances where either failed, with the reason (the first "
    f"{_MAX_ERRORS_LISTED} of each pipeline)."
)


def _failures_markdown(ctx: _Context) -> list[str]:
    rows, tally = failure_rows(ctx.outcomes, ctx.names)
    if not tally:
        return []
    out = ["## Grasp and placement failures", "", _FAILURES_INTRO, ""]
    out += [f"- {name}: {text}" for name, text in tally.items()] + [""]
    out += [f"> {r}" for r in ctx.notes.get("failures", [])] + ([""] if ctx.notes.get("failures") else [])
    if not rows:
        return [*out, "Every valid instance was grasped and placed.", ""]

    def esc(text: str) -> str:
        return text.replace("|", "\\|")

    out += ["| " + " | ".join(FAILURE_HEADERS) + " |", "|" + "---|" * len(FAILURE_HEADERS)]
    out += ["| " + " | ".join(esc(c) for c in row) + " |" for row in rows]
    return [*out, ""]


def _failures_html(ctx: _Context) -> list[str]:
    esc = html.escape
    rows, tally = failure_rows(ctx.outcomes, ctx.names)
    if not tally:
        return []
    out = ['<h2 id="failures">Grasp and placement failures</h2>', f"<p>{esc(_FAILURES_INTRO)}</p>", "<ul>"]
    out += [f"<li>{esc(name)}: {esc(text)}</li>" for name, text in tally.items()] + ["</ul>"]
    out += [f'<p class="remark">{esc(r)}</p>' for r in ctx.notes.get("failures", [])]
    if not rows:
        return [*out, "<p>Every valid instance was grasped and placed.</p>"]
    out.append('<div class="scroll"><table id="failures-table"><thead><tr>')
    out += [f"<th>{esc(h)}</th>" for h in FAILURE_HEADERS] + ["</tr></thead><tbody>"]
    for row in rows:
        cells = "".join(f"<td>{esc(c)}</td>" for c in row[:3])
        cells += "".join(f'<td class="{"ok" if c.startswith("✓") else "msg"}">{esc(c)}</td>' for c in row[3:])
        out.append(f"<tr>{cells}</tr>")
    out.append("</tbody></table></div>")
    return out


def render_markdown(ctx: _Context, tables: dict[str, Table], images: list[ReportImage], errors: Any) -> str:
    """The text of report.md."""
    title, meta = _header_lines(ctx)
    out = [f"# {title}", "", meta, "", "## Summary", "", _HOW_TO_READ, "", table_markdown(tables["summary"]), ""]
    add_note = symmetric_add_note(ctx.pipelines, ctx.models, ctx.names)
    if add_note:
        out += [f"> **Why ADD is low:** {add_note}", ""]
    out += _failures_markdown(ctx)
    for section, heading in _SECTIONS:
        imgs = [im for im in images if im.section == section]
        remarks = ctx.notes.get(section, [])
        if section == "per_object":
            out += [f"## {heading}", "", table_markdown(tables["per_object"]), ""]
        elif section == "stages":
            out += [f"## {heading}", "", "Median ms per node.", "", table_markdown(tables["stages"]), ""]
        elif imgs or remarks:
            out += [f"## {heading}", ""]
            if section in _SECTION_INTRO and imgs:
                out += [_SECTION_INTRO[section], ""]
        for r in remarks:
            out += [f"> {r}", ""]
        for im in imgs:
            out += [f"![{im.title}](plots/{im.filename})", "", f"*{im.caption}*", ""]
    out += ["## Errors", "", _errors_markdown(*errors), ""]
    if ctx.problems:
        out += ["## Report problems", "", *[f"- {p}" for p in ctx.problems], ""]
    return "\n".join(out)


def render_html(ctx: _Context, tables: dict[str, Table], images: list[ReportImage], errors: Any) -> str:
    """The text of report.html (self-contained: inline CSS, figures as data URIs, no scripts)."""
    esc = html.escape
    title, meta = _header_lines(ctx)

    def figure(im: ReportImage) -> str:
        data = base64.b64encode(im.png).decode("ascii")
        return (
            f'<figure id="fig-{esc(im.stem)}"><img alt="{esc(im.title, quote=True)}" '
            f'src="data:{im.mime};base64,{data}"><figcaption>{esc(im.caption)}</figcaption></figure>'
        )

    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{esc(title)}</h1><p class='meta'>{esc(meta)}</p>",
        "<h2>Summary</h2>",
        f"<p>{esc(_HOW_TO_READ)}</p>",
        table_html(tables["summary"]),
    ]
    add_note = symmetric_add_note(ctx.pipelines, ctx.models, ctx.names)
    if add_note:
        out.append(f'<p class="remark" id="add-note"><b>Why ADD is low:</b> {esc(add_note)}</p>')
    out += _failures_html(ctx)
    for section, heading in _SECTIONS:
        imgs = [im for im in images if im.section == section]
        remarks = ctx.notes.get(section, [])
        if section not in ("per_object", "stages") and not imgs and not remarks:
            continue
        out.append(f"<h2>{esc(heading)}</h2>")
        if section == "per_object":
            out.append(table_html(tables["per_object"]))
        if section == "stages":
            out += ["<p>Median ms per node.</p>", table_html(tables["stages"])]
        if section in _SECTION_INTRO and imgs:
            out.append(f"<p>{esc(_SECTION_INTRO[section])}</p>")
        out.extend(f'<p class="remark">{esc(r)}</p>' for r in remarks)
        if section == "cdf" and imgs:
            out.append('<div class="grid">' + "".join(figure(im) for im in imgs) + "</div>")
        else:
            out.extend(figure(im) for im in imgs)
    out += ["<h2>Errors</h2>", _errors_html(*errors)]
    if ctx.problems:
        out.append("<h2>Report problems</h2><ul>" + "".join(f"<li>{esc(p)}</li>" for p in ctx.problems) + "</ul>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def write_reports(
    out_dir: Path,
    *,
    metrics: Mapping[str, Any],
    evaluations: Mapping[str, Any],
    records: Mapping[str, Sequence[Mapping[str, Any]]],
    dataset: Any,
    models: Mapping[int, ObjectModel],
    max_overlays: int = 6,
    grippers: Mapping[str, Any] | None = None,
    status: Callable[[str], None] | None = None,
) -> list[Path]:
    """Write ``report.md``, ``report.html`` and ``plots/*.png`` into ``out_dir``.

    Args:
        out_dir: the bench output folder.
        metrics: the ``metrics.json`` content (``pipelines``: name -> entry, see
            :mod:`posekit.harness.evaluate`).
        evaluations: pipeline -> :class:`~posekit.metrics.recall.EvalResult` (its ``per_estimate``
            gives the error distributions and the worst estimates).
        records: pipeline -> its ``predictions.jsonl`` records (poses, grasps, times, errors).
        dataset: the :class:`~posekit.datasets.bop.BopDataset` (images for the overlays).
        models: obj_id -> model (contours, diameters, names).
        max_overlays: overlay panels per set: ``ceil(max_overlays / 2)`` sample frames (each with
            one panel per pipeline) and ``floor(max_overlays / 2)`` worst estimates per pipeline.
        grippers: pipeline -> the :class:`~posekit.metrics.grasp.ParallelGripper` it planned for
            (None or missing: the default gripper), to list the failed grasps as the evaluation
            judged them.
        status: called with a short text as each part starts ("plots", "overlays", ...), for a
            progress line.

    Returns:
        The paths written: report.md, report.html, then the PNGs in plots/.
    """
    out = Path(out_dir)
    plots = out / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    pipelines = dict(metrics.get("pipelines") or {})
    for name in list(evaluations) + list(records):
        if name not in pipelines:
            from posekit.harness.evaluate import timing_ms

            recs = records.get(name) or []
            pipelines[name] = {_NOT_EVALUATED: True, "time_ms": timing_ms(recs) if recs else {}}
    palette = _palette(len(pipelines))
    say = status or (lambda _text: None)
    ctx = _Context(
        metrics=metrics,
        pipelines=pipelines,
        evaluations=evaluations,
        records=records,
        dataset=dataset,
        models=models,
        colors=dict(zip(pipelines, palette, strict=True)),
        names=object_names(models, dataset),
    )
    say("checking grasps and placements")
    for name in pipelines:
        try:
            outs = instance_outcomes(
                name, records.get(name) or [], ctx.frame, models, gripper=(grippers or {}).get(name)
            )
        except Exception as exc:  # the report goes on without this pipeline's failure list
            ctx.problems.append(f"grasp/placement failures of {name}: {type(exc).__name__}: {_one_line(exc, 300)}")
            continue
        ctx.outcomes[name] = outs
        remark = _rate_check(pipelines[name], outs)
        if remark:
            ctx.notes.setdefault("failures", []).append(f"{name}: {remark}")
    tables = {
        "summary": summary_table(pipelines),
        "stages": stage_table(pipelines),
        "per_object": per_object_table(pipelines, models, evaluations, ctx.names),
    }
    images: list[ReportImage] = []
    say("drawing plots")
    for builder in (_latency_image, _cdf_images, _per_object_image, _stage_image):
        images.extend(builder(ctx))
    say("drawing overlays")
    images.extend(_overlay_images(ctx, max(0, int(max_overlays))))
    say("writing report.md and report.html")
    for im in images:
        im.stem = _safe_stem(im.stem)
    errors = collect_errors(records)

    written = []
    md_path, html_path = out / "report.md", out / "report.html"
    md_path.write_text(render_markdown(ctx, tables, images, errors), encoding="utf-8")
    html_path.write_text(render_html(ctx, tables, images, errors), encoding="utf-8")
    written += [md_path, html_path]
    for im in images:
        path = plots / im.filename
        path.write_bytes(im.png)
        written.append(path)
    return written
