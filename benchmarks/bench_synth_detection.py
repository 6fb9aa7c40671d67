"""Images per second of the cut-and-paste detection generator (``posekit.learn.data``) on one core.

Run ``.venv/bin/python benchmarks/bench_synth_detection.py`` (options: ``--scenario``,
``--size``, ``--images``, ``--repeats``). OpenCV is held to one thread, so the process CPU time
per image is the cost on one core; the figures are medians over the repeats of:

* ``sampler init``: rendering the shot caches (once per sampler);
* ``sample``: :meth:`DetectionSampler.sample` with every step on (the default config), and with
  each of Table I's configs;
* the reference, in the same process: :meth:`Synthesizer.render` of a full frame of the
  scenario at the same size (what the trainer's validation scenes cost), as a ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2

from posekit.datasets.synth import Synthesizer
from posekit.learn.data import CutPasteConfig, DetectionSampler, detection_source, parse_size

TABLE_I = {
    "isolated objects": {"backgrounds": False, "transforms": False, "distractors": False},
    "+ backgrounds": {"transforms": False, "distractors": False},
    "+ transforms": {"distractors": False},
    "+ distractors (default)": {},
}


def _rate(fn, n: int, repeats: int, start: int = 0) -> tuple[float, float]:
    """Median over repeats of (images/s by CPU time, images/s by wall clock) of ``fn(index)``."""
    fn(start)
    cpu, wall = [], []
    index = start + 1
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        for _ in range(n):
            fn(index)
            index += 1
        cpu.append(n / (time.process_time() - c0))
        wall.append(n / (time.perf_counter() - w0))
    return statistics.median(cpu), statistics.median(wall)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="retail-fallen")
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--images", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    source = detection_source(scenario=args.scenario, size=parse_size(args.size))
    print(f"{args.scenario} at {args.size}, {len(source.models)} classes, OpenCV on 1 thread")
    rates = {}
    for name, switches in TABLE_I.items():
        config = CutPasteConfig.model_validate({**source.config().model_dump(), **switches})
        c0 = time.process_time()
        sampler = DetectionSampler(source.models, config, seed=0, image_size=source.image_size,
                                   intrinsics=source.intrinsics)  # fmt: skip
        init = time.process_time() - c0
        rates[name] = _rate(sampler.sample, args.images, args.repeats)
        print(f"  {name:26s} init {init:5.1f} s CPU   {rates[name][0]:6.1f} images/s (CPU)   "
              f"{rates[name][1]:6.1f} images/s (wall)")  # fmt: skip
    synth = Synthesizer(args.scenario, seed=0, width=source.image_size[0], height=source.image_size[1])
    ref = _rate(lambda i: synth.render(0, i), max(5, args.images // 5), args.repeats)
    full = rates["+ distractors (default)"][0]
    print(f"  reference: Synthesizer.render {ref[0]:.1f} frames/s (CPU); cut-and-paste is {full / ref[0]:.1f}x faster")


if __name__ == "__main__":
    main()
