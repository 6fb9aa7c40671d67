"""Seconds per 640 × 480 frame of PAPE for three objects, against LINEMOD and PPF on the same frames; training time.

Run with ``.venv/bin/python benchmarks/bench_pape.py`` (``--frames 1 --repeats 1`` for a quick
look). It synthesises fresh ``chair-parts`` frames with three parts (a leg, the seat and the wide
board; the Kinect v1's 640 × 480) and times, in one process:

* **training** per object: PAPE's view set (:func:`posekit.features.pape_views.render_views`, the
  default grid), LINEMOD's templates and PPF's model, each on a cold cache (the issue's bound:
  2 minutes per object for PAPE);
* **matching** per frame, every method's models already trained: ``detectors.pape`` over the
  whole frame, ``detectors.linemod`` over the whole frame, and ``estimators.ppf`` from
  ``detectors.whole_scene`` (the peers' "scene alone" mode).

A repeat runs every method on every frame in turn; the table gives the median over repeats and
frames, and the ratio of each peer's time to PAPE's (the issue's bound: PAPE ≤ 1 s per frame for
three objects). Results go to ``benchmarks/results/bench_pape.md``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from posekit.datasets.synth import Synthesizer
from posekit.registry import Registry

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PARTS = ["chair_leg", "chair_seat", "board_wide"]
SEED = 40_500


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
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
    text = "\n".join(lines) + "\n"
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "bench_pape.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
