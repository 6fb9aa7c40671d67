"""``paper002_analytic`` detect + pose per 1280×720 frame, against its goal (≤ 5 ms; paper 002: 2 ms).

    .venv/bin/python benchmarks/bench_analytic.py [--frames 8] [--rounds 5] [--source OLD_CHECKOUT]

Rendered ``brake-plates`` frames (seed 3, one plate on the conveyor, 1280×720). Each round runs,
in a fresh process per source, ten passes over the frames after one warm-up pass and reads the
``detect`` and ``pose`` node times the runner records (wall clock, input checks included, as
``posekit bench`` reports them), set up as the source's bench workers are
(``_compare.WORKER_SETUP``). Rounds alternate between the sources. Reported: the fastest
and the median frame, and the median CPU of a whole pipeline call (grasp and runner included;
OpenCV's own threads count here, so it can exceed the wall time).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import textwrap
from pathlib import Path

from _compare import WORKER_SETUP, add_comparison_args, emit, pipeline_of, run_child
from _compare import sources as measured_sources

GOAL_MS = 5.0

CHILD = WORKER_SETUP + textwrap.dedent(
    """
    import json, sys, time
    from posekit.datasets.bop import BopDataset
    from posekit.runner import load_pipeline
    root, pipeline = sys.argv[1], sys.argv[2]
    ds = BopDataset(root)
    models = ds.models()
    frames = [f.without_gt() for f in ds]
    pipe = load_pipeline(pipeline)
    for f in frames:
        pipe(f, models)
    _as_bench_worker()  # after the warm-up pass, as in a bench worker
    wall, cpu, found = [], [], []
    for _ in range(10):
        for f in frames:
            t = time.process_time()
            r = pipe(f, models)
            cpu.append(1e3 * (time.process_time() - t))
            wall.append(1e3 * (r.node_seconds["detect"] + r.node_seconds["pose"]))
            found.append(len(r.poses))
    print(json.dumps({"ms": wall, "cpu_ms": cpu, "poses": sum(found) / len(found)}))
    """
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=5)
    add_comparison_args(parser)
    args = parser.parse_args()

    from posekit.datasets.synth import generate

    tmp = Path(tempfile.mkdtemp(prefix="posekit-bench-analytic-"))
    root = generate("brake-plates", tmp / "brake-plates", scenes=1, frames=args.frames, seed=3, objects=1)
    sources = measured_sources(args.source)
    runs: dict[str, list[dict]] = {s: [] for s in sources}
    for _ in range(args.rounds):
        for name, env in sources.items():
            pipeline = str(pipeline_of("paper002_analytic", name, args.source))
            runs[name].append(run_child(CHILD, [str(root), pipeline], env, "the analytic pipeline"))
    lines = [
        f"paper002_analytic, brake-plates 1280×720, {args.frames} frames × 10 passes × {args.rounds} rounds",
        "",
        "| source | detect + pose fastest, ms | median, ms | goal | met | pipeline CPU median, ms | poses per frame |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, values in runs.items():
        ms = [m for v in values for m in v["ms"]]
        cpu = [c for v in values for c in v["cpu_ms"]]
        med = statistics.median(ms)
        lines.append(
            f"| {name} | {min(ms):.2f} | {med:.2f} | ≤ {GOAL_MS:g} | {'yes' if med <= GOAL_MS else 'no'} | "
            f"{statistics.median(cpu):.2f} | {values[0]['poses']:.2f} |"
        )
    emit(lines, args.out)


if __name__ == "__main__":
    main()
