"""The ``posekit`` command line.

Exit codes: 0 ok, 2 bad input or config (with a ``file: node: field: message`` line) or a usage
error, 1 an internal error. Long work shows a progress bar on a terminal and stays quiet when
piped. Each command lives in a module of this package and registers on :data:`app`.
"""

from __future__ import annotations

import typer

from posekit.cli import (  # noqa: F401  (registers the commands)
    annotate,
    annotate_grasp,
    annotate_hull,
    calibrate,
    data,
    methods,
    runs,
    train,
)
from posekit.cli.app import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK, app, err_console, out_console
from posekit.cli.runs import DEMO_PIPELINES, _print_metrics, _written, pipeline_path
from posekit.errors import PosekitError
from posekit.process import keep_freed_memory

__all__ = [
    "DEMO_PIPELINES",
    "EXIT_INPUT",
    "EXIT_INTERNAL",
    "EXIT_OK",
    "_print_metrics",
    "_written",
    "app",
    "err_console",
    "main",
    "out_console",
    "pipeline_path",
]


def _click_exception_types() -> tuple[tuple[type, ...], tuple[type, ...]]:
    """(UsageError, ClickException) classes of every click in use: typer >= 0.29 carries its own copy."""
    import importlib

    usage: list[type] = []
    click_base: list[type] = []
    for name in ("typer._click.exceptions", "click.exceptions"):
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        usage.append(module.UsageError)
        click_base.append(module.ClickException)
    return tuple(usage), tuple(click_base)


def _is_usage_error(err: BaseException, usage_types: tuple[type, ...]) -> bool:
    """A click-style usage error, also from a click copy this module does not know (duck-typed)."""
    if isinstance(err, usage_types):
        return True
    names = {cls.__name__ for cls in type(err).__mro__}
    return "UsageError" in names and callable(getattr(err, "show", None))


def main(argv: list[str] | None = None) -> int:
    """Console entry point mapping errors to exit codes (2: bad input/config or usage, 1: internal)."""
    keep_freed_memory()  # image-sized temporaries are reused, not page-faulted in again per frame
    try:
        rc = app(args=argv, prog_name="posekit", standalone_mode=False)
    except PosekitError as err:
        for line in str(err).splitlines() or [type(err).__name__]:
            err_console.print(f"error: {line}" if line == str(err).splitlines()[0] else line,
                              highlight=False, markup=False, soft_wrap=True)  # fmt: skip
        return EXIT_INPUT
    except typer.Exit as exit_:
        return int(exit_.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        err_console.print("aborted")
        return 130
    except Exception as err:
        usage_types, click_types = _click_exception_types()
        if _is_usage_error(err, usage_types):
            err.show()  # type: ignore[attr-defined]
            return EXIT_INPUT
        if isinstance(err, click_types):
            err.show()  # type: ignore[attr-defined]
            return int(getattr(err, "exit_code", EXIT_INTERNAL))
        err_console.print_exception(show_locals=False)
        err_console.print(f"internal error: {type(err).__name__}: {err}", highlight=False, markup=False)
        return EXIT_INTERNAL
    return rc if isinstance(rc, int) else EXIT_OK
