"""Benchmark reports a person can read: ``report.md``, a self-contained ``report.html`` and ``plots/``.

:func:`write_reports` is what ``posekit bench`` calls once every pipeline has been evaluated.
Modules: :mod:`.tables` (tables with reasons for null cells), :mod:`.plots` (pure figure
functions), :mod:`.overlays` (contours and grasps on the images), :mod:`.failures` (the grasp
and placement failure list), :mod:`.figures` (the report's figures) and :mod:`.writers` (the
Markdown and HTML files). What the report shows and why: docs/methods/report.md.
"""

from posekit.harness.evaluate import InstanceOutcome
from posekit.harness.report.common import NULL, figure_jpeg, figure_png, object_label, object_names
from posekit.harness.report.common import _palette as _palette  # the colours of the figures
from posekit.harness.report.failures import FAILURE_HEADERS, failure_rows, instance_outcomes
from posekit.harness.report.figures import ReportImage
from posekit.harness.report.overlays import (
    EST_COLOR,
    GRASP_COLOR,
    GT_COLOR,
    Overlay,
    Panel,
    chosen_grasps,
    crop_box,
    depth_visualisation,
    draw_overlay,
    grasp_points_cam,
    overlay_figure,
)
from posekit.harness.report.plots import (
    accuracy_latency_figure,
    cdf_uses_log,
    error_cdf_figure,
    error_series,
    pareto_front,
    per_object_figure,
    place_labels,
    stage_time_figure,
)
from posekit.harness.report.tables import (
    SUMMARY_HEADERS,
    Cell,
    ErrorRow,
    Table,
    collect_errors,
    null_reason,
    per_object_table,
    stage_names,
    stage_table,
    summary_table,
    symmetric_add_note,
    table_html,
    table_markdown,
)
from posekit.harness.report.writers import render_html, render_markdown, write_reports

__all__ = [
    "EST_COLOR",
    "FAILURE_HEADERS",
    "GRASP_COLOR",
    "GT_COLOR",
    "NULL",
    "SUMMARY_HEADERS",
    "Cell",
    "ErrorRow",
    "InstanceOutcome",
    "Overlay",
    "Panel",
    "ReportImage",
    "Table",
    "accuracy_latency_figure",
    "cdf_uses_log",
    "chosen_grasps",
    "collect_errors",
    "crop_box",
    "depth_visualisation",
    "draw_overlay",
    "error_cdf_figure",
    "error_series",
    "failure_rows",
    "figure_jpeg",
    "figure_png",
    "grasp_points_cam",
    "instance_outcomes",
    "null_reason",
    "object_label",
    "object_names",
    "overlay_figure",
    "pareto_front",
    "per_object_figure",
    "per_object_table",
    "place_labels",
    "render_html",
    "render_markdown",
    "stage_names",
    "stage_table",
    "stage_time_figure",
    "summary_table",
    "symmetric_add_note",
    "table_html",
    "table_markdown",
    "write_reports",
]
