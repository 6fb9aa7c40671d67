"""Milliseconds per object of paper 003's grid features: posekit's one-pass cells against a per-cell loop.

Run with ``.venv/bin/python benchmarks/bench_grid.py``. It synthesises fresh ``tableware`` frames
(the L515's 1024×768 depth, 0.3–1.2 m) and, for every instance at least 30 % visible, times on its GT mask:

* ``grid_features`` (:mod:`posekit.features.grid`: the tensor and the rim points);
* ``grid_tensor_loop`` (:mod:`posekit.features.reference`: one loop over cells, one SVD per cell,
  the paper's procedure), the reference measured in the same process;

at 16 × 16 and 32 × 32. A repeat runs both on every object in turn; the table gives the median
over repeats of each object's time, then the median (and the 90th percentile) over objects, beside
the paper's 0.8 s (16 × 16) and more than 4 s (32 × 32) per object (§5, an unnamed CPU with an
RTX 2060 mobile GPU). With the shipped model (``models/tableware/grid-transformer``) it also
times the transformer through ONNX Runtime, one object per call and a frame's objects in one
batch, beside the paper's share: 10 % of about 1 s per object (§5). Results go to
``benchmarks/results/bench_grid.md``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from posekit.datasets.bop import BopDataset
from posekit.datasets.synth import generate
from posekit.features.grid import grid_features
from posekit.features.reference import grid_tensor_loop

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
MODEL = ROOT / "models" / "tableware" / "grid-transformer"
PAPER_S = {16: 0.8, 32: 4.0}


def objects(scenes: int, seed: int) -> list[tuple]:
    """(depth_m, mask, intrinsics) of every GT instance at least 30 % visible."""
    with tempfile.TemporaryDirectory(prefix="posekit-bench-grid-") as tmp:
        generate("tableware", Path(tmp) / "t", scenes=scenes, frames=2, seed=seed)
        out = []
        for frame in BopDataset(Path(tmp) / "t"):
            for g in frame.gt:
                if (g.visib_fract or 0.0) >= 0.3 and g.mask_visib is not None:
                    depth = np.array(frame.depth)
                    if (g.mask_visib & (depth > 0)).sum() >= 50:
                        out.append((depth, np.array(g.mask_visib), frame.intrinsics))
    return out


def _ms(fn, *args, **kw) -> float:
    t0 = time.perf_counter()
    fn(*args, **kw)
    return (time.perf_counter() - t0) * 1e3


def transformer_lines(items: list[tuple], repeats: int) -> list[str]:
    """Milliseconds per object of the shipped grid transformer: one object per call, and batches of 5."""
    from posekit.learn.grid_runtime import GridSession

    feats = [grid_features(d, m, k, grid=16) for d, m, k in items]
    grids = np.stack([f.tensor for f in feats])
    rims = np.stack([f.rim.vector() for f in feats])
    out = ["| transformer (ONNX Runtime) | threads | ms per object (median) | paper |", "|---|---|---|---|"]
    for threads in (1, 2):
        session = GridSession(MODEL, threads=threads)
        session.predict(grids[:1], rims[:1])
        single = [min(_ms(session.predict, grids[i : i + 1], rims[i : i + 1]) for _ in range(repeats))
                  for i in range(len(items))]  # fmt: skip
        batched = [min(_ms(session.predict, grids[i : i + 5], rims[i : i + 5]) for _ in range(repeats)) / 5
                   for i in range(0, len(items) - 4, 5)]  # fmt: skip
        out.append(f"| one object per call | {threads} | {np.median(single):.2f} | ~100 ms (10 % of ~1 s) |")
        if batched:
            out.append(f"| a frame's 5 objects per call | {threads} | {np.median(batched):.2f} | |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=4, help="tableware scenes (2 frames each, up to 5 objects)")
    ap.add_argument("--repeats", type=int, default=5, help="repeats of the fast path (the loop runs 1)")
    ap.add_argument("--seed", type=int, default=3100, help="the frames' seed")
    args = ap.parse_args()
    items = objects(args.scenes, args.seed)
    pixels = [int(m.sum()) for _, m, _ in items]
    h, w = items[0][0].shape
    lines = [f"# Grid features per object ({len(items)} tableware objects, {w}×{h} depth; mask pixels: median "
             f"{statistics.median(pixels):.0f}, max {max(pixels)})", "",
             "| grid | posekit ms (median / p90) | per-cell loop ms (median) | speed-up | paper |",
             "|---|---|---|---|---|"]  # fmt: skip
    for grid in (16, 32):
        for d, m, k in items[:2]:  # warm caches (rays per intrinsics)
            grid_features(d, m, k, grid=grid)
        fast = [[_ms(grid_features, d, m, k, grid=grid) for d, m, k in items] for _ in range(args.repeats)]
        loop = [_ms(grid_tensor_loop, d, m, k, grid=grid) for d, m, k in items]
        per_obj = np.median(np.array(fast), axis=0)
        ratio = np.array(loop) / per_obj
        lines.append(f"| {grid}×{grid} | {np.median(per_obj):.2f} / {np.percentile(per_obj, 90):.2f} | "
                     f"{np.median(loop):.1f} | {np.median(ratio):.0f}× | {PAPER_S[grid] * 1e3:.0f} ms "
                     f"({PAPER_S[grid] * 1e3 / np.median(per_obj):.0f}×) |")  # fmt: skip
    if MODEL.is_dir():
        lines += ["", *transformer_lines(items, args.repeats)]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "bench_grid.md").write_text(text)


if __name__ == "__main__":
    main()
