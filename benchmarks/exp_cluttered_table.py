"""Detection in clutter (issue 17 part 3): ``detectors.depth_clusters`` on fresh ``cluttered-table`` frames.

Counts the objects found at IoU ≥ 0.5 (visible box) with the right ``obj_id``, over the objects at
least 10 % visible (the harness's rule), the false positives, and what the detector dropped and
why (its diagnoses). Configurations, in the same run:

- ``defaults``: the shipped parameters;
- ``planes only``: curved supports, creases, neck cuts and the split-and-regroup switched off and
  depth cuts back at 3 %: support planes and depth jumps alone, as the detector was designed first;
- ``before`` (with ``--source OLD_CHECKOUT``): another checkout's detector with its own defaults.

The same counts on fresh ``retail-fallen`` and ``tools-table`` frames (``--also``) check that the
other scenes do not lose what they had.

    .venv/bin/python benchmarks/exp_cluttered_table.py --scenes 5 --frames 3 --seed 23 \\
        --also --source /tmp/before --out benchmarks/results/cluttered_table.md
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _compare import ROOT, add_comparison_args, emit, source_env

PLANES_ONLY = {
    "support_curve_m": 0.0,
    "crease_angle_deg": None,
    "bridge_px": 0,
    "split_regions": False,
    "depth_jump": 0.03,
}


def _iou(a, b) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def evaluate(dataset: str, params: dict) -> dict:
    """Recall, false positives, per-object misses and diagnoses of depth_clusters on a BOP folder."""
    import numpy as np

    from posekit.datasets.bop.reader import BopDataset
    from posekit.plugins.detectors.depth_clusters import DepthClusterDetector

    ds = BopDataset(dataset)
    models = ds.models()
    det = DepthClusterDetector(params)
    found = total = false_pos = 0
    missed: Counter = Counter()
    targets: Counter = Counter()
    reasons: Counter = Counter()
    for key in ds.keys():
        frame = ds.frame(key)
        dets = sorted(det.detect(frame=frame, models=models), key=lambda d: -d.score)
        for note in getattr(det, "last_diagnostics", []):
            reasons[note["reason"]] += 1
        gts = [g for g in frame.gt if (g.visib_fract is None or g.visib_fract >= 0.1) and g.bbox_visib_xyxy is not None]
        used: set[int] = set()
        for d in dets:
            best, pick = 0.0, None
            for j, g in enumerate(gts):
                if j not in used and g.obj_id == d.obj_id:
                    v = _iou(d.bbox_xyxy, np.asarray(g.bbox_visib_xyxy, dtype=float))
                    if v > best:
                        best, pick = v, j
            if best >= 0.5:
                used.add(pick)
            else:
                false_pos += 1
        for j, g in enumerate(gts):
            targets[models[g.obj_id].name] += 1
            if j not in used:
                missed[models[g.obj_id].name] += 1
        found += len(used)
        total += len(gts)
    return {
        "found": found,
        "total": total,
        "false_positives": false_pos,
        "frames": len(ds.keys()),
        "missed": dict(missed),
        "targets": dict(targets),
        "reasons": dict(reasons),
    }


def _child(source: Path | None, dataset: str, params: dict) -> dict:
    code = (
        f"import json, sys; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
        f"from exp_cluttered_table import evaluate; "
        f"print(json.dumps(evaluate({dataset!r}, {params!r})))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=source_env(source, bytecode=True), capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _generate(scenario: str, root: Path, scenes: int, frames: int, seed: int) -> str:
    out = root / scenario
    subprocess.run(
        [str(ROOT / ".venv" / "bin" / "posekit"), "synth", scenario, "--scenes", str(scenes), "--frames", str(frames),
         "--seed", str(seed), "--out", str(out)],
        check=True, capture_output=True,
    )  # fmt: skip
    return str(out)


def _row(name: str, r: dict) -> str:
    recall = r["found"] / max(r["total"], 1)
    targets = sorted(r["targets"].items())
    per_object = ", ".join(f"{k} {v - r['missed'].get(k, 0)}/{v}" for k, v in targets)
    reasons = ", ".join(f"{k}: {v}" for k, v in sorted(r["reasons"].items(), key=lambda kv: -kv[1])) or "–"
    found = f"{r['found']}/{r['total']} = **{recall:.3f}**"
    return f"| {name} | {found} | {r['false_positives']} | {per_object} | {reasons} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=5)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--seed", type=int, default=23)
    parser.add_argument("--also", action="store_true", help="also retail-fallen and tools-table (2 × 3 frames)")
    add_comparison_args(parser)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="posekit-clutter-") as tmp:
        sets = {"cluttered-table": _generate("cluttered-table", Path(tmp), args.scenes, args.frames, args.seed)}
        if args.also:
            for name in ("retail-fallen", "tools-table"):
                sets[name] = _generate(name, Path(tmp), 2, 3, args.seed)
        lines = [
            f"# depth_clusters in clutter: fresh frames, seed {args.seed}",
            "",
            "Objects found at IoU ≥ 0.5 with the right obj_id (of those ≥ 10 % visible), false positives,",
            f"per object, and what the detector dropped and why. Command: `.venv/bin/python {' '.join(sys.argv)}`.",
        ]
        for name, path in sets.items():
            configs = {"defaults": {}, "planes only": PLANES_ONLY}
            results = {label: _child(None, path, params) for label, params in configs.items()}
            if args.source is not None:
                results["before (--source)"] = _child(args.source, path, {})
            frames = next(iter(results.values()))["frames"]
            head = "| configuration | found | false positives | per object | dropped, by reason |"
            lines += ["", f"## {name} ({frames} frames)", "", head, "|---|---|---|---|---|"]
            lines += [_row(label, r) for label, r in results.items()]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
