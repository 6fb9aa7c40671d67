"""``posekit run``, ``bench``, ``eval`` and ``demo``: pipelines over datasets, their metrics and the results table."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from posekit.cli.app import app, err_console, out_console
from posekit.cli.app import registry_with_warnings as _registry
from posekit.errors import ConfigError

# ---------------------------------------------------------------------------------------------
# run
# ---------------------------------------------------------------------------------------------


EXTRINSICS_HELP = (
    "base_from_cam JSON (posekit calibrate's output) given to every frame: poses (base_from_obj) and grasps "
    "(base_from_gripper) are then also reported in the robot base frame"
)


#: Upper bound of ``--frame-timeout`` (one week): larger values overflow the worker's wait.
MAX_FRAME_TIMEOUT_S = 7 * 24 * 3600.0


def _check_frame_timeout(value: float | None) -> float | None:
    """``--frame-timeout``: None (no limit) or a finite number of seconds in (0, MAX_FRAME_TIMEOUT_S]."""
    import math

    if value is not None and not (math.isfinite(value) and 0 < value <= MAX_FRAME_TIMEOUT_S):
        raise typer.BadParameter(
            f"expected a number of seconds > 0 and at most {MAX_FRAME_TIMEOUT_S:g}, got {value!r} "
            "(leave the option out for no limit)"
        )
    return value


def _check_out_dir(value: Path) -> Path:
    """``--out``: a folder, or a path that can become one (no file on the way)."""
    probe = value
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise typer.BadParameter(f"{probe} is a file, not a folder")
    return value


def _extrinsics(path: Path | None) -> Any:
    if path is None:
        return None
    from posekit.geometry.calibration import read_extrinsics_json

    return read_extrinsics_json(path)


@app.command("run")
def run_cmd(
    pipeline: Annotated[Path, typer.Argument(metavar="PIPELINE.yaml", help="pipeline YAML")],
    dataset: Annotated[Path, typer.Option(help="BOP dataset root (scenewise layout)")],
    out: Annotated[Path, typer.Option(help="output folder", callback=_check_out_dir)],
    split: Annotated[str, typer.Option(help="split: test, val, train_pbr")] = "test",
    split_type: Annotated[str | None, typer.Option(help="split type, e.g. primesense")] = None,
    models: Annotated[Path | None, typer.Option(help="models folder (default: DATASET/models)")] = None,
    frame_timeout: Annotated[
        float | None,
        typer.Option(
            help="per-frame limit in seconds; frames then run in a worker process", callback=_check_frame_timeout
        ),
    ] = None,
    limit: Annotated[int | None, typer.Option(help="run only the first N frames")] = None,
    targets_only: Annotated[bool, typer.Option(help="only frames listed in test_targets_bop19.json")] = False,
    extrinsics: Annotated[Path | None, typer.Option(help=EXTRINSICS_HELP)] = None,
) -> None:
    """Run one pipeline over a dataset: predictions.jsonl, a BOP results CSV and the effective config."""
    from posekit.harness.run import run_pipeline_on_dataset

    registry = _registry()
    summary = run_pipeline_on_dataset(
        pipeline,
        dataset_root=dataset,
        out_dir=out,
        split=split,
        split_type=split_type,
        models_dir=models,
        frame_timeout_s=frame_timeout,
        limit=limit,
        targets_only=targets_only,
        registry=registry,
        progress=err_console.is_terminal,
        base_from_cam=_extrinsics(extrinsics),
    )
    table = Table(title=f"{summary.pipeline} on {dataset}")
    table.add_column("node")
    table.add_column("median ms", justify="right")
    table.add_column("errors", justify="right")
    for node, ms in summary.node_median_ms.items():
        table.add_row(node, f"{ms:.1f}", str(summary.node_errors.get(node, 0)))
    out_console.print(table)
    out_console.print(
        f"{summary.frames} frames, {summary.frames_with_errors} with errors; wrote {summary.csv_path}",
        highlight=False,
    )


# ---------------------------------------------------------------------------------------------
# demo
# ---------------------------------------------------------------------------------------------

#: The paper's own system (the shipped YOLO detector), the same with the training-free detector,
#: no multi-start (Table II's "Initial") and Open3D's ICP inside the same multi-start.
DEMO_PIPELINES = ("paper000_yolo_fibonacci_icp", "paper000_fibonacci_icp", "paper000_single_icp", "baseline_open3d_icp")


def pipeline_path(name: str) -> Path:
    """A shipped pipeline file by name (the repository's pipelines/, or the copy inside the package)."""
    from importlib import resources

    path = Path(str(resources.files("posekit").joinpath("pipelines", f"{name}.yaml")))
    if not path.exists():
        raise ConfigError(f"no shipped pipeline {name!r}", file=str(path))
    return path


@app.command("demo")
def demo_cmd(
    out: Annotated[Path, typer.Option(help="output folder")] = Path("demo-out"),
    frames: Annotated[int, typer.Option(min=1, help="frames to synthesise")] = 4,
    workers: Annotated[int, typer.Option(min=1, help="parallel workers")] = 2,
    seed: Annotated[int, typer.Option(help="random seed")] = 0,
) -> None:
    """The main job on an embedded default: synthesise fallen noodle cups, compare four pipelines."""
    from posekit.datasets.synth import generate
    from posekit.harness.bench import run_bench

    data = out / "retailfallen"
    out_console.print(f"[bold]1/2[/] synthesising {frames} frames of retail-fallen (paper 000) into {data}")
    generate("retail-fallen", data, scenes=1, frames=frames, seed=seed)
    out_console.print(f"[bold]2/2[/] benchmarking {', '.join(DEMO_PIPELINES)}")
    result = run_bench(
        [pipeline_path(n) for n in DEMO_PIPELINES], dataset_root=data, out_dir=out / "bench", workers=workers,
        registry=_registry(), progress=err_console.is_terminal,
    )  # fmt: skip
    _print_metrics(result.metrics)
    out_console.print(_written(out / "bench", result.reports), highlight=False)


# ---------------------------------------------------------------------------------------------
# bench and eval
# ---------------------------------------------------------------------------------------------


#: Rows of the results table: (label, short column header, how to read the value).
_METRIC_ROWS: tuple[tuple[str, str, str], ...] = (
    ("AR", "AR", "AR"),
    ("AR_VSD", "VSD", "AR_VSD"),
    ("AR_MSSD", "MSSD", "AR_MSSD"),
    ("AR_MSPD", "MSPD", "AR_MSPD"),
    ("ADD-S", "ADD-S", "add_s_recall"),
    ("te median (mm)", "te mm", "te_mm_median"),
    ("re median (°)", "re °", "re_deg_median"),
    ("grasp success", "grasp", "grasp_success_rate"),
    ("placement success", "place", "placement_success_rate"),
    ("ms / frame", "ms/frame", "time_ms.frame_median"),
    ("ms / object", "ms/obj", "time_ms.object_median"),
    ("frames with errors", "errors", "errors"),
    ("frames w/o results", "no result", "frames_without_results"),
)


def _metric_text(entry: dict[str, Any], key: str) -> str | None:
    """One metric of a pipeline's metrics.json entry as table text; None when it is null."""
    import math

    if key.startswith("time_ms."):
        value = (entry.get("time_ms") or {}).get(key.split(".", 1)[1])
    else:
        value = entry.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    if key in ("errors", "frames_without_results"):
        frames = entry.get("frames")
        return f"{int(value)} of {int(frames)}" if isinstance(frames, int) else str(int(value))
    if key.startswith("time_ms."):
        return f"{value:.0f}" if value >= 100 else f"{value:.1f}" if value >= 1 else f"{value:.2f}"
    if key in ("te_mm_median", "re_deg_median"):
        return f"{value:.2f}" if value < 10 else f"{value:.1f}"
    return f"{value:.3f}"


def _wrap_name(name: str, width: int) -> str:
    """``name`` on lines of at most ``width`` cells, broken after ``_``, ``-``, ``.`` or a space."""
    import re

    lines: list[str] = []
    for token in re.findall(r"[^_\-. ]*[_\-. ]+|[^_\-. ]+$", name) or [name]:
        while len(token) > width:  # a token longer than the column: fold it
            if lines and len(lines[-1]) < width:
                room = width - len(lines[-1])
                lines[-1] += token[:room]
                token = token[room:]
            else:
                lines.append(token[:width])
                token = token[width:]
        if lines and len(lines[-1]) + len(token.rstrip()) <= width:
            lines[-1] += token
        elif token:
            lines.append(token)
    return "\n".join(line.rstrip() for line in lines)


def _longest_part(name: str) -> int:
    """Width of the longest piece :func:`_wrap_name` keeps on one line (a word and its separator)."""
    return max(len(line) for line in _wrap_name(name, 1 << 16).replace("_", "_\n").split("\n"))


def _print_metrics(metrics: dict[str, Any], console: Console | None = None) -> None:
    """The results table, readable at any terminal width (80 columns included).

    One row per pipeline when that fits the console; otherwise the metrics run down the side and
    each pipeline is a column headed by its full name (wrapped at ``_``), in as many tables as
    needed. A null value shows "–" with a numbered note giving the reason from metrics.json.
    """
    from rich import box
    from rich.text import Text

    from posekit.harness.report import null_reason

    console = console or out_console
    pipelines: dict[str, dict[str, Any]] = dict(metrics.get("pipelines") or {})
    rows = [r for r in _METRIC_ROWS if r[2] != "frames_without_results"]
    if any("frames_without_results" in e for e in pipelines.values()):
        rows.append(_METRIC_ROWS[-1])
    notes: list[str] = []

    def cell(entry: dict[str, Any], key: str) -> str:
        text = _metric_text(entry, key)
        if text is not None:
            return text
        why = null_reason(entry, key.split(".")[-1] if key.startswith("time_ms.") else key, "not computed")
        if why not in notes:
            notes.append(why)
        return f"–[{notes.index(why) + 1}]"

    values = {name: [cell(e, key) for _, _, key in rows] for name, e in pipelines.items()}
    title = f"{metrics.get('dataset', '?')} ({metrics.get('frames', '?')} frames)"
    width = console.width
    # one row per pipeline: name + every column, with rich's padding (2) and borders (1 each)
    heads = [h for _, h, _ in rows]
    col_w = [max([len(h)] + [len(v[j]) for v in values.values()]) for j, h in enumerate(heads)]
    name_w = max([len("pipeline")] + [len(n) for n in pipelines])
    if name_w + sum(col_w) + 3 * (len(col_w) + 1) + 1 <= width:
        table = Table(title=title, box=box.HEAVY_HEAD)
        table.add_column("pipeline", no_wrap=True)
        for h in heads:
            table.add_column(h, justify="right", no_wrap=True)
        for name, vals in values.items():
            table.add_row(Text(name), *vals)
        console.print(table)
    else:
        label_w = max(len(label) for label, _, _ in rows)
        names = list(pipelines)
        while names:
            # as many pipelines per table as fit, each column wide enough for its values
            for k in range(len(names), 0, -1):
                cw = (width - (label_w + 3) - 1) // k - 3
                need = [max([len(v) for v in values[n]] + [_longest_part(n)]) for n in names[:k]]
                if k == 1 or cw >= max(need):
                    break
            chunk, names = names[:k], names[k:]
            table = Table(title=title, box=box.HEAVY_HEAD)
            table.add_column("", no_wrap=True)
            for n in chunk:
                # the narrowest wrap with as few lines as the column allows: balanced lines
                n_lines = _wrap_name(n, max(cw, 1)).count("\n")
                w = next(w for w in range(1, max(cw, 1) + 1) if _wrap_name(n, w).count("\n") <= n_lines)
                header = Text(_wrap_name(n, w), justify="center")
                table.add_column(header, justify="right", overflow="fold")
            for j, (label, _, _) in enumerate(rows):
                table.add_row(label, *(values[n][j] for n in chunk))
            console.print(table)
            title = f"{title.split(' (cont')[0]} (continued)"
    for i, why in enumerate(notes, 1):
        console.print(f"[{i}] {why}", highlight=False, markup=False, soft_wrap=False)


def _written(out: Path, reports: list[Path]) -> str:
    """One line for what a bench wrote: the folder, its main files and the number of plots."""
    main = ["metrics.json", *(p.name for p in reports if p.parent == out)]
    n_plots = sum(p.parent != out for p in reports)
    plots = f", {n_plots} images in plots/" if n_plots else ""
    return f"wrote {out}: {', '.join(main)}{plots}"


@app.command("bench")
def bench_cmd(
    pipelines: Annotated[list[Path], typer.Argument(metavar="PIPELINE.yaml", help="pipeline YAML files")],
    dataset: Annotated[Path, typer.Option(help="BOP dataset root")],
    out: Annotated[Path, typer.Option(help="output folder", callback=_check_out_dir)],
    workers: Annotated[int, typer.Option(min=1, help="parallel worker processes (or Ray actors)")] = 1,
    executor: Annotated[str, typer.Option(help="local or ray")] = "local",
    resume: Annotated[bool, typer.Option(help="keep the frames already done in OUT and run the rest")] = False,
    force: Annotated[
        bool, typer.Option(help="with --resume: restart afresh a pipeline whose config changed since")
    ] = False,
    frame_timeout: Annotated[
        float | None, typer.Option(help="per-frame limit in seconds", callback=_check_frame_timeout)
    ] = None,
    ray_address: Annotated[str | None, typer.Option(help="Ray cluster address (default: start a local Ray)")] = None,
    split: Annotated[str, typer.Option(help="split: test, val, train_pbr")] = "test",
    split_type: Annotated[str | None, typer.Option(help="split type, e.g. primesense")] = None,
    limit: Annotated[int | None, typer.Option(help="only the first N frames")] = None,
    report: Annotated[bool, typer.Option(help="write report.md, report.html and plots")] = True,
    extrinsics: Annotated[Path | None, typer.Option(help=EXTRINSICS_HELP)] = None,
    worker_memory: Annotated[
        str | None, typer.Option(help="memory cap of each worker process, e.g. 2G or 512M (default: none)")
    ] = None,
    recycle_every: Annotated[
        int | None, typer.Option(min=1, help="replace each worker process by a fresh one after N frames")
    ] = None,
) -> None:
    """Run and evaluate several pipelines on the same frames; write metrics.json and the reports."""
    from posekit.harness.bench import run_bench

    result = run_bench(
        pipelines, dataset_root=dataset, out_dir=out, split=split, split_type=split_type, workers=workers,
        executor=executor, resume=resume, frame_timeout_s=frame_timeout, ray_address=ray_address, limit=limit,
        registry=_registry(), progress=err_console.is_terminal, reports=report,
        base_from_cam=_extrinsics(extrinsics), force=force, worker_memory=worker_memory, recycle_every=recycle_every,
    )  # fmt: skip
    for line in result.warnings:
        err_console.print(f"warning: {line}", highlight=False, markup=False, soft_wrap=True)
    _print_metrics(result.metrics)
    out_console.print(_written(out, result.reports), highlight=False)


@app.command("eval")
def eval_cmd(
    results: Annotated[Path, typer.Argument(metavar="RESULTS.csv", help="BOP results CSV (METHOD_DATASET-SPLIT.csv)")],
    dataset: Annotated[Path, typer.Option(help="BOP dataset root")],
    out: Annotated[Path, typer.Option(help="output folder for metrics.json", callback=_check_out_dir)],
    split: Annotated[str, typer.Option(help="split: test, val, train_pbr")] = "test",
    split_type: Annotated[str | None, typer.Option(help="split type, e.g. primesense")] = None,
) -> None:
    """Evaluate a BOP results CSV against a dataset's ground truth: writes metrics.json."""
    from posekit.harness.eval_csv import csv_warnings, evaluate_csv

    metrics = evaluate_csv(results, dataset_root=dataset, out_dir=out, split=split, split_type=split_type)
    _print_metrics(metrics)
    for line in csv_warnings(metrics):
        err_console.print(f"warning: {line}", highlight=False, markup=False, soft_wrap=True)
    out_console.print(f"wrote {out / 'metrics.json'}", highlight=False)
