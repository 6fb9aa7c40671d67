"""The typer app of the ``posekit`` command, its consoles and exit codes; commands register on it."""

from __future__ import annotations

import sys
from typing import Annotated, Any

import typer
from rich.console import Console

app = typer.Typer(
    name="posekit",
    help="6-DoF pose estimation and grasping pipelines for robot pick-and-place.",
    no_args_is_help=True,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    pretty_exceptions_enable=False,
)
# Piped output gets a wide console so that tables keep every column (a terminal uses its own width).
err_console = Console(stderr=True, width=None if sys.stderr.isatty() else 200)
out_console = Console(width=None if sys.stdout.isatty() else 200)

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT = 0, 1, 2


def _print_version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        out_console.print(f"posekit {version('posekit')}", highlight=False)
        raise typer.Exit(EXIT_OK)


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_print_version, is_eager=True, help="print the version and exit")
    ] = False,
) -> None:
    """6-DoF pose estimation and grasping pipelines for robot pick-and-place."""


def registry_with_warnings() -> Any:
    """The process registry; plugin packages that failed to load are reported on stderr."""
    from posekit.registry import get_registry

    registry = get_registry()
    for problem in registry.load_errors:
        err_console.print(f"[yellow]warning:[/] plugin package not loaded: {problem}", highlight=False)
    return registry
