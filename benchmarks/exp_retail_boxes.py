"""Textured look-alikes (issue 17 part 2): paper 000's pipeline on fresh ``retail-boxes`` frames, with and
without twin verification.

Printed cartons and labelled cans have nearly symmetric shapes: depth-only ICP may return a pose
turned 180° (or a can turned about its axis), which passes ADD-S and fails ADD, MSSD and MSPD.
With oracle boxes and masks (``detectors.ground_truth``), the run scores

- ``paper000_fibonacci_icp_gt`` as shipped (``refiners.twin_verification`` after the multi-start ICP);
- the same without the verification node;
- the Randomized and single-start variants without it (the meat can's key: does geometry alone
  resolve it?).

Reported: AR, AR_MSSD, ADD recall (0.1 × diameter, not symmetric-aware), ADD-S recall, the poses
flagged ambiguous, CPU ms per object, and ADD recall per object.

    .venv/bin/python benchmarks/exp_retail_boxes.py --scenes 2 --frames 3 --seed 23 \\
        --out benchmarks/results/retail_boxes.md
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _compare import ROOT, emit

from posekit.config import read_yaml

VARIANTS = {  # label: (shipped pipeline, drop the verification node)
    "Fibonacci N = 24 + twin verification (shipped)": ("paper000_fibonacci_icp_gt", False),
    "Fibonacci N = 24, no verification": ("paper000_fibonacci_icp_gt", True),
    "Randomized N = 24, no verification": ("paper000_random_icp_gt", True),
    "single start, no verification": ("paper000_single_icp_gt", True),
}


def _pipeline_file(name: str, drop_verify: bool, label: str, tmp: Path) -> Path:
    """The shipped pipeline ``name`` written to ``tmp`` under its own name, without its verify node if asked."""
    spec = read_yaml(ROOT / "pipelines" / f"{name}.yaml")
    nodes = dict(spec["nodes"])
    if drop_verify and "verify" in nodes:
        inputs = nodes.pop("verify")["inputs"]
        for node in nodes.values():
            node["inputs"] = [i for x in node.get("inputs", []) for i in (inputs if x == "verify" else [x])]
    safe = "".join(c if c.isalnum() else "_" for c in label.lower()).strip("_")
    spec = {**spec, "name": f"rb_{safe}"[:60], "nodes": nodes}
    path = tmp / f"{spec['name']}.yaml"
    path.write_text(json.dumps(spec))  # JSON is YAML
    return path


def _add_per_object(dataset: Path, predictions: Path) -> dict[str, list[bool]]:
    """ADD < 0.1 × diameter per GT instance (≥ 10 % visible) by object name, from an oracle run's records."""
    from posekit.datasets.bop import BopDataset
    from posekit.datasets.synth import SCENARIOS
    from posekit.metrics.pose_errors import add
    from posekit.types import FrameId

    ds = BopDataset(dataset)
    models = ds.models()
    names = SCENARIOS["retail-boxes"].objects  # obj_id k is the scenario's k-th object
    out: dict[str, list[bool]] = defaultdict(list)
    for line in predictions.read_text().splitlines():
        rec = json.loads(line)
        frame = ds.frame(FrameId(rec["scene_id"], rec["im_id"]))
        by_gt = {d["extra"]["gt_index"]: p for d, p in zip(rec["detections"], rec["poses"], strict=False)}
        for k, gt in enumerate(frame.gt):
            if gt.visib_fract is not None and gt.visib_fract < 0.1:
                continue
            model = models[gt.obj_id]
            ok = False
            if k in by_gt:
                pose = np.asarray(by_gt[k]["cam_from_obj"])
                err = add(pose[:3, :3], pose[:3, 3], gt.cam_from_obj[:3, :3], gt.cam_from_obj[:3, 3], model.vertices)
                ok = float(err) < 0.1 * model.diameter
            out[names[gt.obj_id - 1] if gt.obj_id <= len(names) else model.name].append(ok)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--seed", type=int, default=23)
    parser.add_argument("--out", type=Path, default=None, help="also write the table here (Markdown)")
    args = parser.parse_args()

    from posekit.datasets.synth import generate
    from posekit.harness.bench import run_bench
    from posekit.runner import load_pipeline

    with tempfile.TemporaryDirectory(prefix="posekit-retail-boxes-") as tmp_name:
        tmp = Path(tmp_name)
        data = generate("retail-boxes", tmp / "data", scenes=args.scenes, frames=args.frames, seed=args.seed)
        files = {label: _pipeline_file(name, drop, label, tmp) for label, (name, drop) in VARIANTS.items()}
        pipes = [load_pipeline(f) for f in files.values()]
        result = run_bench(pipes, dataset_root=data, out_dir=tmp / "bench", workers=2, progress=True, reports=False)
        entries = result.metrics["pipelines"]
        lines = [
            f"# retail-boxes: twin verification, fresh frames ({args.scenes} scenes × {args.frames}, seed {args.seed})",
            "",
            "Oracle boxes and masks. ADD recall at 0.1 × diameter (the models are not declared symmetric: a",
            "carton turned 180° fails it). Command: `.venv/bin/python " + " ".join(sys.argv) + "`.",
            "",
            "| pipeline | AR | AR_MSSD | ADD | ADD-S | flagged ambiguous | ms / object |",
            "|---|---|---|---|---|---|---|",
        ]
        per_object = {}
        for label, path in files.items():
            name = path.stem
            e = entries[name]
            flagged = sum(e.get("diagnostics", {}).get("verify", {}).values())
            lines.append(
                f"| {label} | {e['AR']:.3f} | {e['AR_MSSD']:.3f} | **{e['add_recall']:.3f}** | "
                f"{e['add_s_recall']:.3f} | {flagged} of {e['n_targets']} | {e['time_ms']['object_median']:.0f} |"
            )
            per_object[label] = _add_per_object(data, tmp / "bench" / name / "predictions.jsonl")
        names = sorted({n for v in per_object.values() for n in v})
        lines += ["", "ADD recall per object:", "", "| pipeline | " + " | ".join(names) + " |"]
        lines.append("|---|" + "---|" * len(names))
        for label, objs in per_object.items():
            cells = [f"{sum(objs[n])}/{len(objs[n])}" if n in objs else "–" for n in names]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    emit(lines, args.out)


if __name__ == "__main__":
    main()
