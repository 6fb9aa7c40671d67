"""Bench workers: the first frame against later ones, and the scaling from 1 to 2 local workers.

    .venv/bin/python benchmarks/bench_workers.py [--scenes 2 --frames 10] [--repeats 3]
        [--pipeline paper000_fibonacci_icp_gt] [--source OLD_CHECKOUT]

A synthetic ``retail-fallen`` set is generated (seed 0). Each repeat runs ``posekit bench``'s
run phase (``run_bench(..., evaluate=False)``) in a fresh process, once with 1 worker and once
with 2, and reads the frame times back from ``predictions.jsonl``:

* **first frame / later**: a 1-worker run's first frame time over the median of the others (the
  goal is ≤ 1.5: imports and per-model caches belong to the worker's warm-up, not to a frame);
* **scaling**: the 1-worker run's wall time over the 2-worker run's (ideal 2.0 on 2 cores; the
  goal ≥ 1.7). It includes the fixed costs (the parent reading the dataset and models, each
  worker's start-up and warm-up), so the *steady state* is also given: frames per second once
  every worker has delivered its first frame, 2 workers over 1.

With ``--source``, the same runs also go to another checkout (first on ``PYTHONPATH``) in the
same rounds, which gives the before figures. Wall times on a shared machine are noisy: the
medians over the repeats are reported with their spread.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import textwrap
from pathlib import Path

from _compare import add_comparison_args, emit, pipeline_of, run_child
from _compare import sources as measured_sources

CHILD = textwrap.dedent(
    """
    import json, sys, time
    from pathlib import Path
    from posekit import hookimpl
    from posekit.harness.bench import run_bench
    from posekit.registry import get_registry
    root, pipeline, out, workers = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])

    class Arrivals:
        times = []

        @hookimpl
        def posekit_frame_finished(self, pipeline, frame_id, result):
            Arrivals.times.append(time.perf_counter())

    get_registry().pm.register(Arrivals())
    t0 = time.perf_counter()
    run_bench([pipeline], dataset_root=root, out_dir=out, workers=workers, evaluate=False, reports=False)
    wall = time.perf_counter() - t0
    name = Path(pipeline).stem
    lines = (Path(out) / name / "predictions.jsonl").read_text().splitlines()
    seconds = [json.loads(line)["seconds"] for line in lines if line.strip()]
    # steady state: the frames after each worker's first, over the time from the last first result
    times = sorted(Arrivals.times)
    steady = (len(times) - workers) / max(times[-1] - times[workers - 1], 1e-9)
    print(json.dumps({"wall_s": wall, "frame_s": seconds, "steady_fps": steady}))
    """
)


def run_once(env: dict[str, str], root: Path, pipeline: Path, out: Path, workers: int) -> dict:
    """One fresh-process run phase: wall seconds and the frame times in the order they were written."""
    return run_child(CHILD, [str(root), str(pipeline), str(out), str(workers)], env, "the run")


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):.2f} ({min(values):.2f} – {max(values):.2f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--frames", type=int, default=10, help="frames per scene")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--pipeline", default="paper000_fibonacci_icp_gt")
    add_comparison_args(parser)
    args = parser.parse_args()

    from posekit.datasets.synth import generate

    tmp = Path(tempfile.mkdtemp(prefix="posekit-bench-workers-"))
    root = generate("retail-fallen", tmp / "retailfallen", scenes=args.scenes, frames=args.frames, seed=0)
    sources = measured_sources(args.source)
    first_ratio: dict[str, list[float]] = {s: [] for s in sources}
    scaling: dict[str, list[float]] = {s: [] for s in sources}
    steady: dict[str, list[float]] = {s: [] for s in sources}
    walls: dict[str, dict[int, list[float]]] = {s: {1: [], 2: []} for s in sources}
    for rep in range(args.repeats):
        for name, env in sources.items():
            pipeline = pipeline_of(args.pipeline, name, args.source)
            one = run_once(env, root, pipeline, tmp / f"{name}-{rep}-1".replace(" ", "_"), 1)
            two = run_once(env, root, pipeline, tmp / f"{name}-{rep}-2".replace(" ", "_"), 2)
            first_ratio[name].append(one["frame_s"][0] / statistics.median(one["frame_s"][1:]))
            scaling[name].append(one["wall_s"] / two["wall_s"])
            steady[name].append(two["steady_fps"] / one["steady_fps"])
            walls[name][1].append(one["wall_s"])
            walls[name][2].append(two["wall_s"])
    lines = [
        f"{args.pipeline} on retail-fallen, {args.scenes * args.frames} frames · median (min – max) of "
        f"{args.repeats} fresh-process runs",
        "",
        "| source | first frame / later (goal ≤ 1.5) | 1 → 2 workers (goal ≥ 1.7) | steady state 1 → 2 | "
        "wall 1 worker, s | 2 workers, s |",
        "|---|---|---|---|---|---|",
    ]
    for name in sources:
        lines.append(
            f"| {name} | {spread(first_ratio[name])} | {spread(scaling[name])} | {spread(steady[name])} | "
            f"{spread(walls[name][1])} | "
            f"{spread(walls[name][2])} |"
        )
    emit(lines, args.out)


if __name__ == "__main__":
    main()
