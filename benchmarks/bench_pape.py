"""Seconds per 640 × 480 frame of PAPE for three objects, against LINEMOD and PPF on the same frames; training time.

    .venv/bin/python benchmarks/bench_pape.py [--frames 3] [--repeats 3] [--source OLD [--rounds 3]] [--out FILE]

(``--frames 1 --repeats 1`` for a quick look.) It synthesises fresh ``chair-parts`` frames with
three parts (a leg, the seat and the wide board; the Kinect v1's 640 × 480) and times, in one
process:

* **training** per object: PAPE's view set (:func:`posekit.features.pape_views.render_views`, the
  default grid), LINEMOD's templates and PPF's model, each on a cold cache (the issue's bound:
  2 minutes per object for PAPE);
* **matching** per frame, every method's models already trained: ``detectors.pape`` over the
  whole frame, ``detectors.linemod`` over the whole frame, and ``estimators.ppf`` from
  ``detectors.whole_scene`` (the peers' "scene alone" mode).

A repeat runs every method on every frame in turn; the table gives the median over repeats and
frames, and the ratio of each peer's time to PAPE's (the issue's bound: PAPE ≤ 1 s per frame for
three objects). Results go to ``benchmarks/results/bench_pape.md`` (or ``--out``).

With ``--source OLD_CHECKOUT``, PAPE alone is also timed in fresh processes, one per source and
round, the rounds alternating between the other checkout and this one so that the machine's load
hits both alike: each child trains (its own cache), makes one warm-up pass over the frames, sets
itself up as the source's bench workers are (``_compare.WORKER_SETUP``) and times ``repeats``
passes. Reported below the table: each source's median over all its calls, the spread of its
round medians, the speed-up and whether the two sources gave the same detections (object, score
and box of every detection on every frame).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import textwrap
import time
from pathlib import Path

from _compare import WORKER_SETUP, add_comparison_args, run_child
from _compare import sources as measured_sources

from posekit.datasets.synth import Synthesizer
from posekit.registry import Registry

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PARTS = ["chair_leg", "chair_seat", "board_wide"]
SEED = 40_500


CHILD = WORKER_SETUP + textwrap.dedent(
    """
    import json, os, sys, time
    os.environ["POSEKIT_CACHE"] = sys.argv[1]
    from posekit.datasets.synth import Synthesizer
    from posekit.registry import get_registry
    n_frames, repeats, parts, seed = int(sys.argv[2]), int(sys.argv[3]), json.loads(sys.argv[4]), int(sys.argv[5])
    synth = Synthesizer("chair-parts", seed=seed, objects=parts)
    frames = [synth.render(i, 0).frame for i in range(n_frames)]
    det = get_registry().build("detectors.pape")
    found = [[[d.obj_id, d.score, [float(v) for v in d.bbox_xyxy]] for d in det.detect(frame=f, models=synth.models)]
             for f in frames]
    _as_bench_worker()  # after the warm-up pass (training included), as in a bench worker
    seconds = []
    for _ in range(repeats):
        for f in frames:
            t = time.perf_counter()
            det.detect(frame=f, models=synth.models)
            seconds.append(time.perf_counter() - t)
    print(json.dumps({"s": seconds, "found": found}))
    """
)


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3, help="with --source: rounds of fresh processes per source")
    add_comparison_args(parser)
    args = parser.parse_args()
    comparison = _compare_sources(args) if args.source is not None else []
    os.environ["POSEKIT_CACHE"] = tempfile.mkdtemp(prefix="bench-pape-")  # cold caches
    reg = Registry()
    reg.load_builtins()
    synth = Synthesizer("chair-parts", seed=SEED, objects=PARTS)
    frames = [synth.render(i, 0).frame for i in range(args.frames)]
    models = synth.models
    methods = {"PAPE": reg.build("detectors.pape"), "PPF (whole scene)": reg.build("estimators.ppf")}
    if "detectors.linemod" in reg.names():
        methods["LINEMOD"] = reg.build("detectors.linemod")
    whole = reg.build("detectors.whole_scene")

    def call(name: str, frame, subset) -> None:
        stage = methods[name]
        if name.startswith("PPF"):
            stage.estimate(frame=frame, detections=whole.detect(frame=frame, models=subset), models=subset)
        else:
            stage.detect(frame=frame, models=subset)

    train: dict[str, list[float]] = {name: [] for name in methods}
    for oid, model in models.items():  # cold caches: the first call on a frame with one model trains it
        one = {oid: model}
        for name in methods:
            train[name].append(_timed(lambda name=name, one=one: call(name, frames[0], one)))
    times: dict[str, list[float]] = {name: [] for name in methods}
    for _ in range(args.repeats):
        for frame in frames:
            for name in methods:
                times[name].append(_timed(lambda name=name, frame=frame: call(name, frame, models)))
    pape = statistics.median(times["PAPE"])
    lines = [
        f"# PAPE speed ({len(frames)} chair-parts frames, 640 × 480, {len(models)} objects, {args.repeats} repeats)",
        "",
        "| method | s per frame (median) | peer / PAPE | first call per object, s (training + one match) |",
        "|---|---|---|---|",
    ]
    for name in methods:
        med = statistics.median(times[name])
        first = ", ".join(f"{t:.1f}" for t in train[name])
        lines.append(f"| {name} | {med:.2f} | {med / pape:.2f} | {first} |")
    lines += ["", "Issue bounds: PAPE ≤ 1 s per frame for three objects; training ≤ 2 min per object."]
    text = "\n".join(lines + comparison) + "\n"
    out = args.out if args.out is not None else RESULTS / "bench_pape.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)


def _compare_sources(args: argparse.Namespace) -> list[str]:
    """PAPE's seconds per frame in this checkout and ``args.source``, in alternating rounds (Markdown lines)."""
    sources = measured_sources(args.source)
    caches = {name: tempfile.mkdtemp(prefix="bench-pape-cache-") for name in sources}
    calls: dict[str, list[float]] = {name: [] for name in sources}
    rounds: dict[str, list[float]] = {name: [] for name in sources}
    found: dict[str, list] = {}
    for _ in range(args.rounds):
        for name, env in sources.items():
            argv = [caches[name], str(args.frames), str(args.repeats), json.dumps(PARTS), str(SEED)]
            run = run_child(CHILD, argv, env, f"PAPE in {name}")
            calls[name] += run["s"]
            rounds[name].append(statistics.median(run["s"]))
            found[name] = run["found"]
    lines = [
        "",
        f"PAPE in fresh processes, {args.rounds} alternating rounds × {args.frames} frames × {args.repeats} repeats:",
        "",
        "| source | s per frame (median) | round medians min – max | detections per frame |",
        "|---|---|---|---|",
    ]
    for name in sources:
        r = rounds[name]
        lines.append(
            f"| {name} | {statistics.median(calls[name]):.2f} | {min(r):.2f} – {max(r):.2f} | "
            f"{[len(f) for f in found[name]]} |"
        )
    ratio = statistics.median(calls["before"]) / statistics.median(calls["this checkout"])
    same = "the same" if found["before"] == found["this checkout"] else "DIFFERENT"
    return [*lines, "", f"speed-up before / after: {ratio:.2f}× · detections (object, score, box): {same}"]


if __name__ == "__main__":
    main()
