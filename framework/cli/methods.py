"""``posekit plugins``, ``validate`` and ``models-info``: installed methods, pipeline checks, BOP models_info."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from posekit.cli.app import EXIT_INPUT, app, err_console, out_console
from posekit.cli.app import registry_with_warnings as _registry
from posekit.errors import ConfigError, PosekitError

# ---------------------------------------------------------------------------------------------
# plugins
# ---------------------------------------------------------------------------------------------


@app.command("plugins")
def plugins_cmd(
    names: Annotated[
        list[str] | None, typer.Argument(metavar="[METHOD]...", help="show these methods' params in full")
    ] = None,
    stage: Annotated[
        str | None, typer.Option(help="only this stage: detector, estimator, refiner, grasper, selector")
    ] = None,
    params: Annotated[bool, typer.Option("--params", help="every listed method's params in full")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="machine-readable output")] = False,
) -> None:
    """List the registered methods (stage, paper, needs, summary); with METHOD or --params, their params."""
    from posekit.stages import STAGE_KINDS

    if stage is not None and stage not in STAGE_KINDS:
        stage = stage.rstrip("s") if stage.rstrip("s") in STAGE_KINDS else stage
        if stage not in STAGE_KINDS:
            raise ConfigError(f"unknown stage {stage!r} (expected one of {', '.join(STAGE_KINDS)})", field="--stage")
    registry = _registry()
    full = bool(names or params or as_json)  # the table alone needs neither params nor their schemas
    methods = (
        [registry.get(n).describe() for n in names] if names else registry.describe(stage, schema=full, params=full)
    )
    if as_json:
        payload = {
            "methods": methods,
            "load_errors": [{"distribution": e.distribution, "error": e.message} for e in registry.load_errors],
        }
        sys.stdout.write(json.dumps(payload, indent=2) + "\n")
        return
    if not names:
        _print_methods(methods)
    if names or params:
        for method in methods:
            _print_params(method)


def _print_methods(methods: list[dict]) -> None:
    """One row per method, grouped by stage; the params are left to METHOD or --params (no class is imported)."""
    table = Table(title="posekit methods", show_lines=False, title_justify="left")
    table.add_column("name", no_wrap=True)
    table.add_column("paper", no_wrap=True)
    table.add_column("requires")
    table.add_column("summary", ratio=1)
    stage = None
    for m in methods:
        if m["stage"] != stage:
            stage = m["stage"]
            table.add_section()
        origin = "" if m["distribution"] == "posekit" else f" [from {m['distribution']}]"
        table.add_row(
            m["name"], m["paper"] or "-", ", ".join(m["requires"]) or "-",
            f"{m['summary']}{origin}" + (f" ({len(m['defaults'])} params)" if "defaults" in m else ""),
        )  # fmt: skip
    out_console.print(table)
    out_console.print("params: posekit plugins METHOD (or --params)", highlight=False)


def _print_params(method: dict) -> None:
    """A method's params: name, default, and the one-line description with unit and paper value."""
    props = method["params_schema"].get("properties", {})
    table = Table(title=f"{method['name']} ({method['stage']}, paper {method['paper'] or '-'})", title_justify="left")
    table.add_column("param", no_wrap=True)
    table.add_column("default", overflow="fold", max_width=24)
    table.add_column("what it is", ratio=1)
    for key, default in method["defaults"].items():
        table.add_row(key, json.dumps(default), props.get(key, {}).get("description", ""))
    out_console.print(table)


# ---------------------------------------------------------------------------------------------
# validate
# ---------------------------------------------------------------------------------------------


@app.command("validate")
def validate_cmd(
    pipelines: Annotated[list[Path], typer.Argument(metavar="PIPELINE.yaml", help="pipeline YAML files")],
) -> None:
    """Check pipeline files: YAML, methods, params, keys, cycles, edge types, and that every node builds."""
    from posekit.config import check_pipeline, read_yaml
    from posekit.runner import Pipeline

    registry = _registry()
    failed = False
    for path in pipelines:
        try:
            data = read_yaml(path)
            spec, problems = check_pipeline(data, registry, file=str(path))
            if spec is not None and not problems:
                Pipeline(spec, registry)  # a node whose params name a missing file fails here, not at frame 1
        except ConfigError as err:
            problems = err.problems
        except PosekitError as err:
            problems = [err]
        for problem in problems:
            err_console.print(str(problem), highlight=False, markup=False, soft_wrap=True)
        if problems:
            failed = True
        else:
            out_console.print(f"{path}: ok ({len(data['nodes'])} nodes)", highlight=False)
    if failed:
        raise typer.Exit(EXIT_INPUT)


# ---------------------------------------------------------------------------------------------
# models-info
# ---------------------------------------------------------------------------------------------


@app.command("models-info")
def models_info_cmd(
    models: Annotated[
        Path, typer.Argument(metavar="MODELS", help="a BOP models/ folder, a folder of meshes or one mesh file")
    ],
    out: Annotated[Path | None, typer.Option(help="where to write models_info.json (default: stdout)")] = None,
    units: Annotated[str, typer.Option(help="mesh units: auto, m, mm or cm")] = "auto",
    detect_symmetries: Annotated[
        bool, typer.Option("--detect-symmetries", help="find discrete and continuous symmetries numerically")
    ] = False,
) -> None:
    """Compute BOP models_info (diameter, box, symmetries) for object models, in millimetres."""
    from dataclasses import replace

    from posekit.datasets.models import compute_models_info, format_bop_json, load_models
    from posekit.datasets.models import detect_symmetries as find_symmetries

    if units not in ("auto", "m", "mm", "cm"):
        raise ConfigError(f"unknown units {units!r} (expected auto, m, mm or cm)", field="--units")
    loaded = load_models(models, units=units)  # type: ignore[arg-type]
    info = {}
    for obj_id, model in sorted(loaded.items()):
        if detect_symmetries:
            discrete, continuous = find_symmetries(model)
            model = replace(model, symmetries_discrete=tuple(discrete), symmetries_continuous=tuple(continuous))
            found = f"{len(discrete)} discrete, {len(continuous)} continuous"
            err_console.print(f"obj {obj_id} ({model.name}): {found} symmetries", highlight=False)
        info[str(obj_id)] = compute_models_info(model, relative_to=out.parent if out else None)
    text = format_bop_json(info)
    if out is None:
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text if text.endswith("\n") else text + "\n")
        out_console.print(f"wrote {out} ({len(info)} models)", highlight=False)
