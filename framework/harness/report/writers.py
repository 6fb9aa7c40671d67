"""The report files: ``report.md``, a self-contained ``report.html`` (inline CSS, figures as data URIs,
no scripts) and the figures in ``plots/``, written by :func:`write_reports`.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from posekit.harness.evaluate import timing_ms
from posekit.harness.report.common import _MAX_ERRORS_LISTED, _palette, object_names
from posekit.harness.report.failures import failures_html, failures_markdown
from posekit.harness.report.figures import (
    ReportContext,
    ReportImage,
    _cdf_images,
    _latency_image,
    _overlay_images,
    _per_object_image,
    _safe_stem,
    _stage_image,
)
from posekit.harness.report.tables import (
    _NOT_EVALUATED,
    ErrorRow,
    Table,
    collect_errors,
    diagnostics_table,
    per_object_table,
    pose_parameter_table,
    stage_table,
    summary_table,
    symmetric_add_note,
    table_html,
    table_markdown,
)
from posekit.harness.run import unlink_symlink
from posekit.types import ObjectModel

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


def _md_cell(text: Any) -> str:
    """Text for a Markdown table cell: raw HTML escaped (Markdown renders it), pipes and newlines kept out."""
    return html.escape(str(text)).replace("|", "\\|").replace("\n", " ")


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
        cells = (_md_cell(r.pipeline), _md_cell(r.frame), _md_cell(r.node), _md_cell(r.message))
        lines.append("| " + " | ".join(cells) + " |")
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


_POSE_PARAMETERS_INTRO = (
    "The model-free measures of paper 003 (§3.5): geodesic rotation error, translation error and the mean "
    "reprojection error of the 3-D box corners, symmetry-aware, for each target's best-scored estimate; the "
    "ratios are the share of all targets below the threshold (a target without an estimate counts as above)."
)

_LEFT_OUT_INTRO = (
    "Candidates a node dropped or flagged, counted by the reason it recorded (a detector's region \"merged with the "
    'support" or "rejected by size"; a pose left "ambiguous twin" because neither shape nor print tells it from a '
    "turned copy); predictions.jsonl lists each one under diagnostics, with its details."
)

_SECTIONS = [
    ("latency", "Accuracy against latency"),
    ("cdf", "Error distributions"),
    ("per_object", "Per object"),
    ("pose_parameters", "Pose-parameter errors (paper 003)"),
    ("stages", "Time per stage"),
    ("left_out", "What the stages left out or flagged"),
    ("samples", "Overlays: sample frames"),
    ("worst", "Overlays: worst estimates"),
]


def _header_lines(ctx: ReportContext) -> tuple[str, str]:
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


def render_markdown(ctx: ReportContext, tables: dict[str, Table], images: list[ReportImage], errors: Any) -> str:
    """The text of report.md."""
    title, meta = _header_lines(ctx)
    out = [f"# {title}", "", meta, "", "## Summary", "", _HOW_TO_READ, "", table_markdown(tables["summary"]), ""]
    add_note = symmetric_add_note(ctx.pipelines, ctx.models, ctx.names)
    if add_note:
        out += [f"> **Why ADD is low:** {add_note}", ""]
    out += failures_markdown(ctx.outcomes, ctx.names)
    for section, heading in _SECTIONS:
        imgs = [im for im in images if im.section == section]
        remarks = ctx.notes.get(section, [])
        if section == "per_object":
            out += [f"## {heading}", "", table_markdown(tables["per_object"]), ""]
        elif section == "pose_parameters":
            out += [f"## {heading}", "", _POSE_PARAMETERS_INTRO, "", table_markdown(tables["pose_parameters"]), ""]
        elif section == "stages":
            out += [f"## {heading}", "", "Median ms per node.", "", table_markdown(tables["stages"]), ""]
        elif section == "left_out" and "left_out" in tables:
            out += [f"## {heading}", "", _LEFT_OUT_INTRO, "", table_markdown(tables["left_out"]), ""]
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


def render_html(ctx: ReportContext, tables: dict[str, Table], images: list[ReportImage], errors: Any) -> str:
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
    out += failures_html(ctx.outcomes, ctx.names)
    for section, heading in _SECTIONS:
        imgs = [im for im in images if im.section == section]
        remarks = ctx.notes.get(section, [])
        if section == "left_out" and "left_out" not in tables:
            continue
        if section not in ("per_object", "pose_parameters", "stages", "left_out") and not imgs and not remarks:
            continue
        out.append(f"<h2>{esc(heading)}</h2>")
        if section == "per_object":
            out.append(table_html(tables["per_object"]))
        if section == "pose_parameters":
            out += [f"<p>{esc(_POSE_PARAMETERS_INTRO)}</p>", table_html(tables["pose_parameters"])]
        if section == "stages":
            out += ["<p>Median ms per node.</p>", table_html(tables["stages"])]
        if section == "left_out":
            out += [f"<p>{esc(_LEFT_OUT_INTRO)}</p>", table_html(tables["left_out"])]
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


def _report_pipelines(
    metrics: Mapping[str, Any], evaluations: Mapping[str, Any], records: Mapping[str, Sequence[Mapping[str, Any]]]
) -> dict[str, Mapping[str, Any]]:
    """The metrics.json entries, plus a marked entry (with times) for each pipeline that has none."""
    pipelines = dict(metrics.get("pipelines") or {})
    for name in list(evaluations) + list(records):
        if name not in pipelines:
            recs = records.get(name) or []
            pipelines[name] = {_NOT_EVALUATED: True, "time_ms": timing_ms(recs) if recs else {}}
    return pipelines


def _write_files(
    out: Path, ctx: ReportContext, tables: dict[str, Table], images: list[ReportImage], errors: Any
) -> list[Path]:
    """Write report.md, report.html and plots/; returns their paths in that order."""
    plots = out / "plots"
    unlink_symlink(plots)  # a planted link is replaced, never written through
    plots.mkdir(parents=True, exist_ok=True)
    md_path, html_path = out / "report.md", out / "report.html"
    for path in (md_path, html_path, *(plots / im.filename for im in images)):
        unlink_symlink(path)
    md_path.write_text(render_markdown(ctx, tables, images, errors), encoding="utf-8")
    html_path.write_text(render_html(ctx, tables, images, errors), encoding="utf-8")
    written = [md_path, html_path]
    for im in images:
        path = plots / im.filename
        path.write_bytes(im.png)
        written.append(path)
    return written


def write_reports(
    out_dir: Path,
    *,
    metrics: Mapping[str, Any],
    evaluations: Mapping[str, Any],
    records: Mapping[str, Sequence[Mapping[str, Any]]],
    dataset: Any,
    models: Mapping[int, ObjectModel],
    max_overlays: int = 6,
    status: Callable[[str], None] | None = None,
) -> list[Path]:
    """Write ``report.md``, ``report.html`` and ``plots/`` into ``out_dir``; returns the paths written.

    Args:
        metrics: the ``metrics.json`` content (``pipelines``: name -> entry).
        evaluations: pipeline -> :class:`~posekit.harness.evaluate.PipelineEvaluation` (its
            ``per_estimate`` gives the error plots and worst estimates, its ``instances`` the
            failure list); a plain :class:`~posekit.metrics.recall.EvalResult` gives no failure list.
        records: pipeline -> its ``predictions.jsonl`` records.
        dataset: the :class:`~posekit.datasets.bop.BopDataset` (images for the overlays).
        models: obj_id -> model (contours, diameters, names).
        max_overlays: ``ceil(max_overlays / 2)`` sample frames, ``floor(max_overlays / 2)`` worst
            estimates per pipeline.
        status: called with a short text as each part starts, for a progress line.
    """
    pipelines = _report_pipelines(metrics, evaluations, records)
    say = status or (lambda _text: None)
    ctx = ReportContext(
        metrics=metrics,
        pipelines=pipelines,
        evaluations=evaluations,
        records=records,
        dataset=dataset,
        models=models,
        colors=dict(zip(pipelines, _palette(len(pipelines)), strict=True)),
        names=object_names(models, dataset),
    )
    for name in pipelines:
        instances = getattr(evaluations.get(name), "instances", None)
        if instances is not None:
            ctx.outcomes[name] = list(instances)
    tables = {
        "summary": summary_table(pipelines),
        "stages": stage_table(pipelines),
        "per_object": per_object_table(pipelines, models, evaluations, ctx.names),
        "pose_parameters": pose_parameter_table(pipelines),
    }
    left_out = diagnostics_table(pipelines)
    if left_out is not None:
        tables["left_out"] = left_out
    say("drawing plots")
    images = [im for build in (_latency_image, _cdf_images, _per_object_image, _stage_image) for im in build(ctx)]
    say("drawing overlays")
    images.extend(_overlay_images(ctx, max(0, int(max_overlays))))
    say("writing report.md and report.html")
    for im in images:
        im.stem = _safe_stem(im.stem)
    return _write_files(Path(out_dir), ctx, tables, images, collect_errors(records))
