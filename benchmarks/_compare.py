"""Shared by the before/after benchmarks: run another checkout's code, and print or save a table."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


#: Child-code prologue: set the process up as the measured source's bench workers are
#: (``posekit.worker.tune_worker_process`` where it has one, else one BLAS thread).
WORKER_SETUP = """
def _as_bench_worker():
    try:
        from posekit.worker import tune_worker_process
    except ImportError:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1, "blas")
    else:
        tune_worker_process()
"""


def source_env(source: Path | None, bytecode: bool) -> dict[str, str]:
    """The children's environment: bytecode on or off, and another checkout first on the path."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if not bytecode:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    if source is not None:
        shim = Path(tempfile.mkdtemp(prefix="posekit-bench-cli-"))
        (shim / "posekit").symlink_to(source.resolve() / "framework")
        plugins = source.resolve() / "framework" / "plugins"
        if not plugins.exists():
            plugins.symlink_to(source.resolve() / "plugins")  # posekit.plugins of that checkout
        env["PYTHONPATH"] = f"{shim}{os.pathsep}{env.get('PYTHONPATH', '')}"
    return env


def sources(before: Path | None) -> dict[str, dict[str, str]]:
    """The environments to measure, in round order: ``"before"`` (``--source``, when given), then
    ``"this checkout"``; both with bytecode on, as a user's install."""
    envs = {"this checkout": source_env(None, bytecode=True)}
    return envs if before is None else {"before": source_env(before, bytecode=True), **envs}


def pipeline_of(pipeline: str, source: str, before: Path | None) -> Path:
    """``pipelines/<pipeline>.yaml`` of the measured source (``"before"``: the ``--source`` checkout), whose
    params are the ones that source's code knows."""
    root = before if source == "before" and before is not None else ROOT
    return root / "pipelines" / f"{pipeline}.yaml"


def add_comparison_args(parser: argparse.ArgumentParser) -> None:
    """``--source OLD_CHECKOUT`` (measured in the same rounds) and ``--out FILE`` (the table as Markdown)."""
    parser.add_argument("--source", type=Path, default=None, help="another checkout, measured in the same rounds")
    parser.add_argument("--out", type=Path, default=None, help="also write the table here (Markdown)")


def emit(lines: list[str], out: Path | None) -> None:
    """Print the table and, with ``out``, write it there too (Markdown)."""
    text = "\n".join(lines)
    print(text)
    if out is not None:
        out.write_text(text + "\n")


def run_child(code: str, args: list[str], env: dict[str, str], what: str) -> dict:
    """Run ``python -c code *args`` in ``env`` from the repository root; its last stdout line, as JSON."""
    out = subprocess.run(
        [sys.executable, "-c", code, *args], env=env, cwd=ROOT, capture_output=True, text=True, check=False
    )
    if out.returncode != 0:
        raise SystemExit(f"{what} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])
