"""The Ray executor: a fresh local Ray per run against a running cluster reused with ``--ray-address``.

    .venv/bin/python benchmarks/bench_ray.py [--scenes 2 --frames 10] [--repeats 3]
        [--pipeline paper000_single_icp_gt] [--out FILE]

A synthetic ``retail-fallen`` set is generated (seed 0). Each repeat runs ``posekit bench``'s run
phase (``run_bench(..., evaluate=False)``) with 2 workers in fresh processes, three ways in the
same round: the local executor (the reference), the Ray executor starting its own local Ray
(``ray.init`` in every run, what ``--executor ray`` does without an address), and the Ray
executor connecting to a cluster the benchmark started once with ``ray start --head``
(``--ray-address auto``). It reports the wall seconds of each (median and spread of the repeats),
the Ray set-up seconds the executor measured, and the line the progress output shows.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import tempfile
import textwrap
from pathlib import Path

from _compare import ROOT, emit, run_child, source_env

CHILD = textwrap.dedent(
    """
    import json, sys, time
    from posekit.harness import executors
    from posekit.harness.bench import run_bench
    root, pipeline, out, kind, address = sys.argv[1:6]
    clusters = []
    original = executors.RayExecutor.__init__

    def remember(self, *args, **kwargs):
        original(self, *args, **kwargs)
        clusters.append((self.cluster, self.setup_s))

    executors.RayExecutor.__init__ = remember
    t0 = time.perf_counter()
    run_bench([pipeline], dataset_root=root, out_dir=out, workers=2, executor=kind,
              ray_address=address or None, evaluate=False, reports=False)
    cluster, setup = clusters[0] if clusters else ("", None)
    print(json.dumps({"wall_s": time.perf_counter() - t0, "cluster": cluster, "setup_s": setup}))
    """
)

WAYS = {
    "local executor": ("local", ""),
    "ray, own local cluster": ("ray", ""),
    "ray, --ray-address auto": ("ray", "auto"),
}


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):.2f} ({min(values):.2f} – {max(values):.2f})" if values else "–"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--frames", type=int, default=10, help="frames per scene")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--pipeline", default="paper000_single_icp_gt")
    parser.add_argument("--out", type=Path, default=None, help="also write the table here (Markdown)")
    args = parser.parse_args()

    from posekit.datasets.synth import generate

    tmp = Path(tempfile.mkdtemp(prefix="posekit-bench-ray-"))
    root = generate("retail-fallen", tmp / "retailfallen", scenes=args.scenes, frames=args.frames, seed=0)
    pipeline = ROOT / "pipelines" / f"{args.pipeline}.yaml"
    env = source_env(None, bytecode=True)
    ray_cli = str(Path(__import__("sys").executable).with_name("ray"))
    subprocess.run([ray_cli, "start", "--head", "--num-cpus", "2", "--include-dashboard", "false",
                    "--disable-usage-stats"], check=True, capture_output=True)  # fmt: skip
    walls: dict[str, list[float]] = {w: [] for w in WAYS}
    setup: dict[str, list[float]] = {w: [] for w in WAYS}
    shown: dict[str, str] = {}
    try:
        for rep in range(args.repeats):
            for way, (kind, address) in WAYS.items():
                out = tmp / f"{rep}-{kind}-{address or 'own'}"
                res = run_child(CHILD, [str(root), str(pipeline), str(out), kind, address], env, way)
                walls[way].append(res["wall_s"])
                if res["setup_s"] is not None:
                    setup[way].append(res["setup_s"])
                shown[way] = res["cluster"]
    finally:
        subprocess.run([ray_cli, "stop"], check=False, capture_output=True)
    lines = [
        f"{args.pipeline} on retail-fallen, {args.scenes * args.frames} frames, 2 workers · median (min – max) of "
        f"{args.repeats} fresh-process runs, wall seconds",
        "",
        "| executor | run wall, s | × local executor | Ray set-up, s | the progress output says |",
        "|---|---|---|---|---|",
    ]
    base = statistics.median(walls["local executor"])
    for way in WAYS:
        ratio = statistics.median(walls[way]) / base
        lines.append(f"| {way} | {spread(walls[way])} | {ratio:.2f} | {spread(setup[way])} | {shown.get(way) or '–'} |")
    emit(lines, args.out)
    print(json.dumps({w: walls[w] for w in WAYS}))


if __name__ == "__main__":
    main()
