"""Evaluation time of ``posekit bench``: one trivial oracle pipeline's frames, evaluated before and after.

    .venv/bin/python benchmarks/bench_evaluate.py [--scenes 2 --frames 10] [--repeats 3] [--source OLD_CHECKOUT]

1. A synthetic ``retail-fallen`` set is generated (seed 0) and ``posekit bench`` runs the trivial
   oracle pipeline on it (``detectors.ground_truth`` → ``estimators.bbox_center``), without
   evaluation: that gives the records the evaluation reads.
2. Each repeat evaluates them in a fresh process, as ``posekit bench`` does after the run
   (``load_eval_images``, then ``evaluate_pipeline``: VSD, MSSD, MSPD, ADD, ADD-S, detections,
   grasps), and reports the CPU time of the evaluation alone and the share of each error kernel
   (from cProfile in one extra run). With ``--source``, the same evaluation also runs on another
   checkout (first on ``PYTHONPATH``), interleaved with this one: the ratio is before / after, and
   the two must give the same metrics (the check prints the largest difference).
3. ``posekit eval`` on the run's BOP results CSV, as a user runs it: the CPU of the whole process
   (start-up and reading included), in the same rounds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

from _compare import ROOT, add_comparison_args, emit, run_child
from _compare import sources as measured_sources

PIPELINE = """\
name: trivial_oracle
description: GT boxes and masks, the box-centre pose; the cheapest pipeline, so that the bench is its evaluation.
nodes:
  detect: {uses: detectors.ground_truth}
  init: {uses: estimators.bbox_center, inputs: [detect]}
"""

#: Run in the child: evaluate the records as posekit bench does; print CPU seconds and the metrics.
CHILD = textwrap.dedent(
    """
    import json, sys, time, cProfile, pstats
    from pathlib import Path
    from posekit.datasets.bop import BopDataset
    from posekit.harness.bench import read_records, _records_to_results
    from posekit.harness.evaluate import evaluate_pipeline, load_eval_images
    root, pred, profile = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
    dataset = BopDataset(root)
    models = dataset.models()
    records = _records_to_results(read_records(Path(pred)))
    prof = cProfile.Profile() if profile else None
    t0 = time.process_time()
    if prof: prof.enable()
    images = load_eval_images(dataset, list(dataset.keys()))
    entry, _ = evaluate_pipeline(records, images, models, targets=dataset.targets())
    if prof: prof.disable()
    cpu = time.process_time() - t0
    shares = {}
    if prof:
        stats = pstats.Stats(prof)
        for (file, _, name), row in stats.stats.items():
            if file.endswith("pose_errors.py") and name in ("mspd", "mssd", "adi", "add", "vsd_from_poses"):
                shares[name] = row[3]
        shares = {k: v / sum(row[2] for row in stats.stats.values()) for k, v in shares.items()}
    keep = {k: entry[k] for k in ("AR", "AR_VSD", "AR_MSSD", "AR_MSPD", "add_s_recall", "add_recall", "n_estimates")}
    print(json.dumps({"cpu_s": cpu, "metrics": keep, "shares": shares}))
    """
)


def evaluate_once(env: dict[str, str], root: Path, pred: Path, profile: bool = False) -> dict:
    """One fresh-process evaluation: its CPU seconds, metrics and (``profile``) kernel shares."""
    return run_child(CHILD, [str(root), str(pred), "1" if profile else "0"], env, "the evaluation")


def eval_cli_cpu(env: dict[str, str], csv: Path, root: Path, out: Path) -> float:
    """CPU seconds of one ``posekit eval RESULTS.csv`` process (start-up, reading, evaluation, metrics.json)."""
    argv = [sys.executable, "-m", "posekit.cli", "eval", str(csv), "--dataset", str(root), "--out", str(out)]
    proc = subprocess.Popen(argv, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"posekit eval failed: {proc.stderr.read().decode()[-2000:]}")  # type: ignore[union-attr]
    return usage.ru_utime + usage.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--frames", type=int, default=10, help="frames per scene")
    parser.add_argument("--repeats", type=int, default=3)
    add_comparison_args(parser)
    args = parser.parse_args()

    from posekit.datasets.synth import generate
    from posekit.harness.bench import run_bench

    tmp = Path(tempfile.mkdtemp(prefix="posekit-bench-evaluate-"))
    root = generate("retail-fallen", tmp / "retailfallen", scenes=args.scenes, frames=args.frames, seed=0)
    (tmp / "trivial_oracle.yaml").write_text(PIPELINE)
    run_bench([tmp / "trivial_oracle.yaml"], dataset_root=root, out_dir=tmp / "bench", evaluate=False)
    pred = tmp / "bench" / "trivial_oracle" / "predictions.jsonl"

    sources = measured_sources(args.source)
    runs: dict[str, list[dict]] = {name: [] for name in sources}
    cli: dict[str, list[float]] = {name: [] for name in sources}
    csv = next((tmp / "bench" / "trivial_oracle").glob("*.csv"))
    shares = {name: evaluate_once(env, root, pred, profile=True)["shares"] for name, env in sources.items()}
    for rep in range(args.repeats):
        for name, env in sources.items():
            runs[name].append(evaluate_once(env, root, pred))
            cli[name].append(eval_cli_cpu(env, csv, root, tmp / f"eval-{rep}-{name.replace(' ', '_')}"))

    frames = args.scenes * args.frames
    n_est = runs["this checkout"][0]["metrics"]["n_estimates"]
    lines = [
        f"retail-fallen, {frames} frames, trivial oracle pipeline, {n_est} "
        f"estimates · evaluation CPU seconds, median of {args.repeats} fresh processes",
        "",
        "| source | median | min – max | MSPD | MSSD | ADD-S | ADD | VSD | AR |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, values in runs.items():
        cpu = [v["cpu_s"] for v in values]
        sh = shares[name]
        cells = [f"{100 * sh.get(k, 0.0):.0f} %" for k in ("mspd", "mssd", "adi", "add", "vsd_from_poses")]
        lines.append(
            f"| {name} | {statistics.median(cpu):.2f} | {min(cpu):.2f} – {max(cpu):.2f} | {' | '.join(cells)} | "
            f"{values[0]['metrics']['AR']:.4f} |"
        )
    n_rows = len(csv.read_text().splitlines()) - 1
    lines += ["", f"`posekit eval` of the {n_rows}-row results CSV, CPU s per process (median of {args.repeats}):"]
    for name, values in cli.items():
        lines.append(f"- {name}: {statistics.median(values):.2f} ({min(values):.2f} – {max(values):.2f})")
    if args.source is not None:
        ratio = statistics.median(cli["before"]) / statistics.median(cli["this checkout"])
        lines.append(f"- speed-up before / after: {ratio:.2f}×")
    if args.source is not None:
        before = statistics.median(v["cpu_s"] for v in runs["before"])
        after = statistics.median(v["cpu_s"] for v in runs["this checkout"])
        m_b, m_a = runs["before"][0]["metrics"], runs["this checkout"][0]["metrics"]
        diff = max(abs((m_b[k] or 0.0) - (m_a[k] or 0.0)) for k in m_b)
        lines += ["", f"speed-up before / after: {before / after:.2f}× · largest metric difference: {diff:.2e}"]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
