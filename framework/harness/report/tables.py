"""Report tables whose null cells carry the reason the value is missing, rendered to Markdown and HTML."""

from __future__ import annotations

import html
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from posekit.harness.report.common import (
    _MAX_ERRORS_LISTED,
    NULL,
    _fmt_1,
    _fmt_2,
    _fmt_ms,
    _fmt_recall,
    _is_number,
    _one_line,
    object_label,
)
from posekit.types import FrameId, ObjectModel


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
    # only `posekit eval` counts frames without results: the column appears when some entry has it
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


def diagnostics_table(pipelines: Mapping[str, Mapping[str, Any]]) -> Table | None:
    """What each node left out and why (its ``diagnose`` records counted by reason); None when nothing was."""
    rows = []
    for name, entry in pipelines.items():
        counts = entry.get("diagnostics")
        if not isinstance(counts, Mapping):
            continue
        frames = entry.get("frames")
        for node, reasons in counts.items():
            for reason, n in sorted(reasons.items(), key=lambda kv: -kv[1]):
                per_frame = f"{n / frames:.1f}" if _is_number(frames) and frames else ""
                count = Cell(str(n), value=float(n), align="right")
                rows.append([Cell(name), Cell(str(node)), Cell(str(reason)), count, Cell(per_frame, align="right")])
    if not rows:
        return None
    return Table("left-out", ["Pipeline", "Node", "Reason", "Count", "Per frame"], rows)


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


#: The below-threshold ratios the pose-parameter table shows: (metrics key, threshold, header).
_BELOW_COLUMNS = (
    [("re_deg", t, f"re within {t:g}°") for t in (5, 10, 20)]
    + [("te_mm", t, f"te within {t:g} mm") for t in (10, 20, 50)]
    + [("box_px", t, f"box within {t:g} px") for t in (5, 10, 20)]
)


def pose_parameter_table(pipelines: Mapping[str, Mapping[str, Any]]) -> Table:
    """Paper 003's errors (symmetry-aware) per pipeline: medians and the below-threshold ratios over the targets."""
    rows = []
    for name, entry in pipelines.items():
        pp = entry.get("pose_parameters")
        row = [Cell(name)]
        if not isinstance(pp, Mapping):
            why = "pose_parameters is not in this pipeline's metrics (an older metrics.json)"
            rows.append(row + [Cell(None, why, align="right")] * (3 + len(_BELOW_COLUMNS)))
            continue
        for key in ("re_deg_median", "te_mm_median", "box_px_median"):
            v = pp.get(key)
            row.append(Cell(_fmt_1(v), value=float(v), align="right") if _is_number(v)
                       else Cell(None, "no estimate matched a target", align="right"))  # fmt: skip
        below = pp.get("below") or {}
        for key, t, _ in _BELOW_COLUMNS:
            v = (below.get(key) or {}).get(f"{t:g}")
            row.append(Cell(_fmt_recall(v), value=float(v), align="right") if _is_number(v)
                       else Cell(None, "no targets", align="right"))  # fmt: skip
        rows.append(row)
    headers = ["Pipeline", "re median (°)", "te median (mm)", "box median (px)", *[h for *_, h in _BELOW_COLUMNS]]
    better: list[str | None] = [None, "low", "low", "low", *["high"] * len(_BELOW_COLUMNS)]
    return Table("pose-parameters", headers, rows, better)
