"""Per-frame time of the nano YOLO detector on 640×480 frames: ONNX Runtime against torch eager, same weights.

Run ``.venv/bin/python benchmarks/bench_detectors.py`` (options: ``--imgsz``, 320 by default as the
shipped ``models/retail-fallen/detector``, ``--repeats``, ``--threads``, ``--size``,
``--no-depth-clusters``). The network is a freshly initialised posekit
``nano`` detector (3 classes; the weights do not change the speed), exported to ONNX; both paths
run the same frame through the same letterbox, decoding and NMS
(:mod:`posekit.learn.runtime`), so the ratio isolates the network's execution:

* ``onnxruntime``: :meth:`YoloSession.predict` (what ``detectors.yolo_onnx`` runs);
* ``torch eager``: the same weights in torch, ``no_grad``, eval mode;
* ``network only``: the forward pass alone in each;
* ``detectors.depth_clusters`` (the training-free detector of the paper-000 pipelines) on a
  rendered ``retail-fallen`` frame, for reference.

The figures are medians over the repeats of wall-clock ms per frame, plus the process CPU time
per frame: on a shared machine the CPU time is what a frame costs, the wall clock what it took.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from posekit.learn.export import export_onnx
from posekit.learn.models import build_model, count_parameters
from posekit.learn.runtime import decode_output, letterbox, load_yolo, to_blob, unletterbox

WIDTH, HEIGHT = 640, 480


def _timed(fn: Callable[[], Any], repeats: int, warmup: int = 3) -> tuple[float, float]:
    """Median wall-clock and mean process-CPU ms per call of ``fn``."""
    for _ in range(warmup):
        fn()
    walls = []
    cpu0 = time.process_time()
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
    cpu = (time.process_time() - cpu0) / repeats
    return statistics.median(walls) * 1e3, cpu * 1e3


def _frame(seed: int) -> np.ndarray:
    """A 640×480 frame of noise with a few boxes (the content does not change the speed)."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    for _ in range(5):
        x, y = rng.integers(0, WIDTH - 80), rng.integers(0, HEIGHT - 80)
        rgb[y : y + 60, x : x + 60] = rng.integers(0, 255, 3)
    return rgb


def _torch_predict(net: torch.nn.Module, rgb: np.ndarray, imgsz: int) -> Any:
    image, r, offset = letterbox(rgb, imgsz)
    with torch.no_grad():
        out = net.inference(torch.from_numpy(to_blob(image)))[0].numpy()
    return unletterbox(decode_output(out, num_classes=net.nc), r, offset, (WIDTH, HEIGHT))


def _depth_clusters(repeats: int) -> tuple[float, float] | None:
    """ms per frame of detectors.depth_clusters on a rendered retail-fallen frame."""
    from posekit.datasets.synth import Synthesizer
    from posekit.plugins.detectors.depth_clusters import DepthClusterDetector

    synth = Synthesizer("retail-fallen", seed=0, width=WIDTH, height=HEIGHT)
    frame = synth.render(0, 0).frame.without_gt()
    det = DepthClusterDetector()
    return _timed(lambda: det.detect(frame=frame, models=synth.models), repeats, warmup=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--imgsz", type=int, default=320,
                    help="square network input (the frame is letterboxed); 320: the shipped detector's")  # fmt: skip
    ap.add_argument("--size", default="nano", help="size preset")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2, help="threads of both runtimes")
    ap.add_argument("--no-depth-clusters", action="store_true", help="skip the depth_clusters reference")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    net = build_model(3, args.size, seed=0).eval()
    rgb = _frame(0)
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(net, Path(tmp) / "model.onnx", input_size=(args.imgsz, args.imgsz), class_names="abc")
        model = load_yolo(path, class_obj_ids=[1, 2, 3], threads=args.threads)
        blob = to_blob(letterbox(rgb, args.imgsz)[0])
        rows = {
            "onnxruntime": _timed(lambda: model.predict(rgb), args.repeats),
            "torch eager": _timed(lambda: _torch_predict(net, rgb, args.imgsz), args.repeats),
            "onnxruntime, network only": _timed(lambda: model.run(blob), args.repeats),
        }
        tblob = torch.from_numpy(blob)
        with torch.no_grad():
            rows["torch eager, network only"] = _timed(lambda: net.inference(tblob), args.repeats)
    if not args.no_depth_clusters:
        rows["detectors.depth_clusters"] = _depth_clusters(max(3, args.repeats // 5))
    ref = rows["onnxruntime"][0]
    print(f"{args.size} detector, {count_parameters(net) / 1e6:.2f} M parameters, {WIDTH}×{HEIGHT} frames letterboxed "
          f"to {args.imgsz}×{args.imgsz}, {args.threads} threads, median of {args.repeats}")  # fmt: skip
    print(f"{'path':32s} {'ms/frame':>9s} {'CPU ms':>8s} {'× onnxruntime':>14s}")
    for name, (wall, cpu) in rows.items():
        print(f"{name:32s} {wall:9.1f} {cpu:8.1f} {wall / ref:14.2f}")


if __name__ == "__main__":
    main()
