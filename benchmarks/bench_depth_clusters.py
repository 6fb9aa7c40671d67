"""CPU per 640×480 frame of ``detectors.depth_clusters``, against its goal (≤ 30 ms) and another checkout.

    .venv/bin/python benchmarks/bench_depth_clusters.py [--frames 8] [--rounds 5] [--params JSON] [--source OLD]

Eight rendered ``retail-fallen`` frames (seed 0, 640×480, 5 objects on the floor). Each round
runs, in a fresh process per source, every frame three times after one warm-up pass, set up as
the source's bench workers are (``posekit.worker.tune_worker_process`` where it has one, else one
BLAS thread), and records the CPU time of each ``detect`` call. The rounds alternate between the
sources so that the machine's load hits both alike. Reported: the median over all calls, the
median of the per-round medians' spread, the detections per frame (the two sources must agree on
them) and the share of the main steps (cProfile, one extra run).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import textwrap
from pathlib import Path

from _compare import WORKER_SETUP, add_comparison_args, emit, run_child
from _compare import sources as measured_sources

GOAL_MS = 30.0
#: The functions whose share of the time is reported (cumulative, so nested ones overlap); a source
#: without one shows "–".
STEPS = {
    "find_support_planes": "planes",
    "support_tests": "support tests",
    "curved_support_pixels": "curved supports",
    "concave_creases": "creases",
    "_cut_bridges": "necks",
    "_regrow": "regrow",
    "_fit": "model fits",
    "_split": "splits",
    "_classify": "classify (old)",
}

CHILD = WORKER_SETUP + textwrap.dedent(
    """
    import json, sys, time, cProfile, pstats
    STEPS = json.loads(sys.argv[4])
    from posekit.datasets.bop import BopDataset
    from posekit.registry import get_registry
    root, n_frames, profile = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1"
    ds = BopDataset(root)
    models = ds.models()
    frames = [ds.frame(k).without_gt() for k in list(ds.keys())[:n_frames]]
    det = get_registry().build("detectors.depth_clusters", json.loads(sys.argv[5]))
    found = [len(det.detect(frame=f, models=models)) for f in frames]
    _as_bench_worker()  # after the warm-up pass, as in a bench worker
    if profile:
        prof = cProfile.Profile()
        prof.enable()
        for f in frames:
            det.detect(frame=f, models=models)
        prof.disable()
        stats = pstats.Stats(prof).stats
        total = sum(row[2] for row in stats.values())
        steps = {}
        for (file, _, name), row in stats.items():
            if name in STEPS:
                steps[name] = steps.get(name, 0.0) + row[3] / total
        print(json.dumps({"steps": steps}))
        raise SystemExit
    cpu = []
    for _ in range(3):
        for f in frames:
            t = time.process_time()
            det.detect(frame=f, models=models)
            cpu.append(time.process_time() - t)
    print(json.dumps({"cpu_ms": [1e3 * c for c in cpu], "found": found}))
    """
)


def child(env: dict[str, str], root: Path, frames: int, params: str, profile: bool = False) -> dict:
    argv = [str(root), str(frames), "1" if profile else "0", json.dumps(list(STEPS)), params]
    return run_child(CHILD, argv, env, "the detector run")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--params", default="{}", help="the detector's params, JSON (both sources)")
    add_comparison_args(parser)
    args = parser.parse_args()

    from posekit.datasets.synth import generate

    tmp = Path(tempfile.mkdtemp(prefix="posekit-bench-depth-clusters-"))
    root = generate("retail-fallen", tmp / "retailfallen", scenes=1, frames=args.frames, seed=0)
    sources = measured_sources(args.source)
    calls: dict[str, list[float]] = {s: [] for s in sources}
    rounds: dict[str, list[float]] = {s: [] for s in sources}
    found: dict[str, list[int]] = {}
    for _ in range(args.rounds):
        for name, env in sources.items():
            run = child(env, root, args.frames, args.params)
            calls[name] += run["cpu_ms"]
            rounds[name].append(statistics.median(run["cpu_ms"]))
            found[name] = run["found"]
    steps = {name: child(env, root, args.frames, args.params, profile=True)["steps"] for name, env in sources.items()}
    lines = [
        f"detectors.depth_clusters, retail-fallen 640×480, {args.frames} frames × 3 calls × {args.rounds} rounds, "
        f"CPU ms per frame (one BLAS thread), params {args.params}; the steps are shares of the profiled time",
        "",
        "| source | median | round medians min – max | goal | met | detections per frame | "
        + " | ".join(STEPS.values())
        + " |",
        "|---|---|---|---|---|---|" + "---|" * len(STEPS),
    ]
    for name in sources:
        med = statistics.median(calls[name])
        shares = " | ".join(f"{100 * steps[name][k]:.0f} %" if k in steps[name] else "–" for k in STEPS)
        lines.append(
            f"| {name} | {med:.1f} | {min(rounds[name]):.1f} – {max(rounds[name]):.1f} | ≤ {GOAL_MS:g} | "
            f"{'yes' if med <= GOAL_MS else 'no'} | {found[name]} | {shares} |"
        )
    if args.source is not None:
        ratio = statistics.median(calls["before"]) / statistics.median(calls["this checkout"])
        same = "the same" if found["before"] == found["this checkout"] else "DIFFERENT"
        lines += ["", f"speed-up before / after: {ratio:.2f}× · detections per frame: {same}"]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
