"""Start-up CPU of the ``posekit`` command: ``--help``, ``plugins`` and ``validate`` against their goals.

    .venv/bin/python benchmarks/bench_cli.py [--repeats 9] [--source OLD_CHECKOUT] [--out FILE.md]

Each command runs as a fresh ``python -m posekit.cli`` process; its CPU time (user + system, from
``os.wait4``) is what counts, since wall time on a shared 2-core machine mostly measures the other
jobs. The runs are interleaved (one of each command per round) and the median over rounds is
reported with the spread. Two references run in the same rounds: the bare interpreter
(``python -c pass``) and ``import numpy, pydantic`` (the floor of anything that builds a
pipeline's types). With ``--source``, the same commands also run on another checkout's
``framework/`` and ``plugins/`` (put first on ``PYTHONPATH``) in the same rounds, which gives the
before column and the ratio after / before of a change.

Bytecode: this machine sets ``PYTHONDONTWRITEBYTECODE=1``, so every run would recompile every
module (about 0.2 s more for ``plugins``). A user's install has ``.pyc`` files, so the bench
warms them once and runs with bytecode on; ``--no-bytecode`` measures the other case.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

from _compare import add_comparison_args, emit, source_env

ROOT = Path(__file__).resolve().parents[1]
GOALS_S = {"--help": 0.3, "plugins": 0.8, "validate": 0.8}


def commands(python: str, root: Path = ROOT) -> dict[str, list[str]]:
    """Label -> argv; the posekit commands run through ``-m posekit.cli`` so that PYTHONPATH picks the source,
    and ``validate`` reads that source's own pipeline file (its params are the ones that code knows)."""
    cli = [python, "-m", "posekit.cli"]
    return {
        "python -c pass": [python, "-c", "pass"],
        "import numpy, pydantic": [python, "-c", "import numpy, pydantic"],
        "--help": [*cli, "--help"],
        "plugins": [*cli, "plugins"],
        "validate": [*cli, "validate", str(root / "pipelines" / "paper000_fibonacci_icp.yaml")],
    }


def cpu_seconds(argv: list[str], env: dict[str, str]) -> float:
    """User + system CPU of one child process (it must exit 0)."""
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} exited {proc.returncode}: {proc.stderr.read().decode()[-2000:]}")
    return usage.ru_utime + usage.ru_stime


def table(label: str, samples: dict[str, list[float]], base: dict[str, list[float]] | None) -> list[str]:
    """Markdown rows of one source: median, spread, goal, and the ratio to ``base`` (the before) if given."""
    med = {k: statistics.median(v) for k, v in samples.items()}
    head = "| command | median | min – max | goal | met | × bare interpreter |" + (" × before |" if base else "")
    lines = [f"**{label}**", "", head, "|---" * (head.count("|") - 1) + "|"]
    for cmd, values in samples.items():
        goal = GOALS_S.get(cmd)
        met = "-" if goal is None else ("yes" if med[cmd] <= goal else "no")
        row = (
            f"| `{cmd}` | {med[cmd]:.3f} | {min(values):.3f} – {max(values):.3f} | "
            f"{'-' if goal is None else f'≤ {goal}'} | {met} | {med[cmd] / med['python -c pass']:.1f} |"
        )
        if base:
            row += f" {med[cmd] / statistics.median(base[cmd]):.2f} |"
        lines.append(row)
    return [*lines, ""]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=15, help="rounds; each runs every command once")
    add_comparison_args(parser)
    parser.add_argument("--no-bytecode", action="store_true", help="recompile every module on every run")
    args = parser.parse_args()

    sources = {"this checkout": source_env(None, bytecode=not args.no_bytecode)}
    if args.source is not None:
        sources = {f"before: {args.source}": source_env(args.source, not args.no_bytecode), **sources}
    cmds = {src: commands(sys.executable, ROOT if src == "this checkout" else args.source) for src in sources}
    for src, env in sources.items():  # warm the .pyc files and the page cache
        for argv in cmds[src].values():
            cpu_seconds(argv, env)
    samples = {src: {label: [] for label in cmds[src]} for src in sources}
    for _ in range(args.repeats):
        for src, env in sources.items():
            for label, argv in cmds[src].items():
                samples[src][label].append(cpu_seconds(argv, env))

    lines = [
        f"bytecode {'off' if args.no_bytecode else 'on'} · {args.repeats} interleaved rounds · "
        "CPU seconds (user + system) per process",
        "",
    ]
    before = samples[next(iter(sources))] if args.source is not None else None
    for src in sources:
        lines += table(src, samples[src], before if src == "this checkout" else None)
    emit(lines, args.out)


if __name__ == "__main__":
    main()
