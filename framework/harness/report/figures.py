"""The report's figures: which plots and overlays a bench gets, with their titles and captions.

A figure that fails to draw is noted under "Report problems" instead of stopping the bench.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posekit.datasets.albedo import has_colors
from posekit.harness.evaluate import InstanceOutcome
from posekit.harness.report.common import _is_number, _one_line, figure_jpeg, figure_png, object_label
from posekit.harness.report.overlays import Panel, _union, crop_box, draw_overlay, overlay_figure
from posekit.harness.report.plots import (
    accuracy_latency_figure,
    cdf_uses_log,
    error_cdf_figure,
    error_series,
    pareto_front,
    per_object_figure,
    stage_time_figure,
)
from posekit.harness.report.tables import null_reason
from posekit.types import Frame, FrameId, ObjectModel

_MIN_DRAW_PX = 480  # overlays of smaller images are drawn on an enlarged copy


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
class ReportContext:
    """What the report is written from, and what it gathers on the way (problems, remarks per section)."""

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


def _safe_figure(ctx: ReportContext, what: str, build: Callable[[], Any], *, photo: bool = False) -> bytes | None:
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


def _cdf_images(ctx: ReportContext) -> list[ReportImage]:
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


def _latency_image(ctx: ReportContext) -> list[ReportImage]:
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


def _per_object_image(ctx: ReportContext) -> list[ReportImage]:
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


def _stage_image(ctx: ReportContext) -> list[ReportImage]:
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
    ctx: ReportContext, key: tuple[int, int], record: Mapping[str, Any] | None, title: str, caption: str = ""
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


def _sample_keys(ctx: ReportContext, n: int) -> list[tuple[int, int]]:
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


def _overlay_images(ctx: ReportContext, max_overlays: int) -> list[ReportImage]:
    n_sample = math.ceil(max_overlays / 2)
    n_worst = max_overlays - n_sample if max_overlays > 1 else 0
    by_frame = {name: _records_by_frame(ctx.records.get(name, [])) for name in ctx.pipelines}
    colored = any(has_colors(m) for m in ctx.models.values())  # draw_overlay blends their colours in
    out = []
    for key in _sample_keys(ctx, n_sample):
        fid = FrameId(*key)

        def build(key: tuple[int, int] = key, fid: FrameId = fid) -> Any:
            panels = [_panel(ctx, key, by_frame[name].get(key), name) for name in ctx.pipelines]
            return overlay_figure(
                _cropped(panels, shared=True), title=f"Frame {fid}: estimates of each pipeline", model_colors=colored
            )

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
            return overlay_figure(
                _cropped(panels, shared=False), title=f"{name}: worst estimates (largest MSSD)", model_colors=colored
            )

        png = _safe_figure(ctx, f"worst estimates of {name}", build, photo=True)
        if png:
            caption = f"The {len(chosen)} estimate(s) of {name} with the largest MSSD (one per frame)."
            out.append(ReportImage(f"overlay_worst_{i:02d}_{name}", f"{name}: worst estimates", caption, png, "worst"))
    return out


def _safe_stem(stem: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in stem)
