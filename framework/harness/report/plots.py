"""Plots of the bench results, pure functions: plain data in, a matplotlib Figure on the Agg canvas out.

Error CDFs, accuracy against latency with the Pareto front, AR per object and time per stage.
pyplot and its global state are not used, so the caller's backend is untouched.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from posekit.harness.report.common import NULL, _fmt_ms, _new_figure, _palette, _plain
from posekit.types import ObjectModel

_LINESTYLES = ("-", "--", "-.", ":")
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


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


def _cdf_x_range(
    series: Mapping[str, tuple[np.ndarray, int]], threshold: float | None, *, log: bool
) -> tuple[float, float]:
    """(xmin, xmax) of an error CDF: the errors' span (log), or 0 to 1.1 × the largest 95th percentile."""
    vals_all = [np.asarray(v, dtype=float) for v, _ in series.values() if len(v)]
    p95 = [float(np.percentile(v, 95)) for v in vals_all]
    if log:
        every = np.concatenate(vals_all)
        positive = every[every > 0]
        top = max(float(every.max()), threshold or 0.0) * 1.3
        # errors of exactly 0 (or far below the rest) are drawn at the left edge
        return max(float(positive.min()) / 1.5, top * 1e-5), top
    xmax = max(p95) * 1.1 if p95 else 1.0
    if threshold is not None:
        xmax = max(xmax, threshold * 1.5)
    if not xmax > 0:
        xmax = 1.0
    return 0.0, xmax


def _log_x_axis(ax: Any, xmin: float, xmax: float) -> None:
    """A log x axis with plain numbers, and minor labels at 2 and 5 when few decades are shown."""
    from matplotlib.ticker import FuncFormatter

    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    few_decades = math.log10(xmax / xmin) < 2.5  # label 2 and 5 only where they do not crowd
    ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _pos: f"{v:g}" if few_decades and f"{v:g}"[0] in "25" else ""))
    ax.tick_params(axis="x", which="minor", labelsize=7)
    ax.grid(True, which="minor", alpha=0.12)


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
    fig = _new_figure(7.0, 4.2)
    ax = fig.add_subplot()
    log = cdf_uses_log(series)
    xmin, xmax = _cdf_x_range(series, threshold, log=log)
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
        _log_x_axis(ax, xmin, xmax)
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
