"""Paper 004, §3–4: tip and axis of held screws and driver bits by image moments, on rendered frames.

Run ``.venv/bin/python benchmarks/exp_paper004_tips.py`` (``--frames 60`` ``small-parts`` frames by
default, seed 0). Frame ``k`` is scene ``k`` of the scenario (one part held in a parallel gripper
0.2–0.3 m from the camera, D435 preset, 640×480). Each frame goes through
``pipelines/paper004_moment_tip_gt.yaml`` (the oracle detector's GT boxes and visible masks, then
``estimators.moment_tip``), and the estimated tip and axis are scored against the GT pose with
:mod:`posekit.metrics.tips`: the tip error in px and in mm at the true tip's depth (px · z / f),
the axis error (θ as a line, degrees) and the share of frames whose tip end was the wrong one.
``--no-masks`` runs the detector without masks, so that the estimator fills the region from its
edge points (the paper's §3.2 as written); ``--param KEY=VALUE`` overrides an estimator param.

It prints and writes ``benchmarks/results/paper004_tips.{json,md}`` (``--out``): median and 90th
percentile per part type (the three screws together and one by one, each bit) and over all frames.
The issue's target: tip error median ≤ 1 mm and axis error median ≤ 2°. A frame whose estimator
raised (no edges in its box) counts as a miss and is listed; one whose part is less than 10 % visible
is no target (as for the oracle detector and BOP) and is skipped.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import yaml

from posekit.datasets.synth.synthesizer import Synthesizer
from posekit.metrics.tips import tip_errors, tip_summary
from posekit.runner import load_pipeline

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PIPELINE = ROOT / "pipelines" / "paper004_moment_tip_gt.yaml"
TARGET = {"tip_mm_median_max": 1.0, "axis_deg_median_max": 2.0}
MIN_VISIB = 0.1  # the oracle detector's (and BOP's) least visible fraction of a target
GROUPS = ("screws", "screw_m3x12", "screw_m4x20", "screw_m5x30", "bit_ph2", "bit_slot6", "bit_hex4", "all")


def progress_bar() -> Any:
    """A rich progress bar on stderr, live only when stderr is a terminal."""
    from rich import progress as rp
    from rich.console import Console

    return rp.Progress(
        rp.TextColumn("{task.description}"), rp.BarColumn(), rp.MofNCompleteColumn(), rp.TimeElapsedColumn(),
        console=Console(stderr=True), disable=not sys.stderr.isatty(),
    )  # fmt: skip


def _pipeline(masks: bool, overrides: dict[str, Any]) -> Any:
    spec = yaml.safe_load(PIPELINE.read_text())
    spec["nodes"]["detect"]["params"] = {"with_masks": masks}
    spec["nodes"]["tip"]["params"] = {**spec["nodes"]["tip"].get("params", {}), **overrides}
    return load_pipeline(spec)


def run(frames: int, seed: int, masks: bool, overrides: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per frame: the part, visibility, the estimate's extra and its errors (or the node's error)."""
    synth = Synthesizer("small-parts", seed=seed)
    pipe = _pipeline(masks, overrides)
    rows = []
    with progress_bar() as bar:
        task = bar.add_task("small-parts frames", total=frames)
        for k in range(frames):
            frame = synth.render(k, 0).frame
            gt = frame.gt[0]
            model = synth.models[gt.obj_id]
            row: dict[str, Any] = {"scene_id": k, "part": model.name, "visib_fract": gt.visib_fract}
            rows.append(row)
            bar.update(task, advance=1)
            if (gt.visib_fract or 0.0) < MIN_VISIB:
                row["skipped"] = f"visib_fract {gt.visib_fract:.2f} < {MIN_VISIB} (not a target)"
                continue
            result = pipe(frame, synth.models)
            poses = [p for p in result.poses if p.obj_id == gt.obj_id]
            if poses:
                extra = poses[0].diagnostics.extra
                direction = math.radians(float(extra["tip_direction_deg"]))
                row.update(tip_errors(extra["tip_uv"], direction, gt.cam_from_obj, model, frame.intrinsics))
                row["estimate"] = {k2: extra[k2] for k2 in ("tip_uv", "theta_deg", "tip_direction_deg", "depth_source")}
            else:
                row["error"] = "; ".join(f"{n}: {e}" for n, e in result.errors.items()) or "no pose"
    return rows


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out = {}
    for group in GROUPS:
        sel = [
            r
            for r in rows
            if "skipped" not in r
            and (group == "all" or r["part"] == group or (group == "screws" and "screw" in r["part"]))
        ]
        scored = [r for r in sel if "tip_px" in r]
        out[group] = {**tip_summary(scored), "frames": len(sel), "misses": len(sel) - len(scored)}
    return out


def _cell(stats: dict[str, Any], key: str, digits: int = 2) -> str:
    s = stats[key]
    return "–" if s["median"] is None else f"{s['median']:.{digits}f} / {s['p90']:.{digits}f}"


def markdown(meta: dict[str, Any], summary: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    allrow = summary["all"]
    met = (
        allrow["tip_mm"]["median"] is not None
        and allrow["tip_mm"]["median"] <= TARGET["tip_mm_median_max"]
        and allrow["axis_deg"]["median"] <= TARGET["axis_deg_median_max"]
    )
    command = " ".join(["benchmarks/exp_paper004_tips.py", *meta["argv"]])
    lines = [
        "# Paper 004: tip and axis of held screws and bits by image moments",
        "",
        f"`{command}`: {meta['frames']} `small-parts` frames (seed "
        f"{meta['seed']}), `pipelines/paper004_moment_tip_gt.yaml`, GT boxes{' and masks' if meta['masks'] else ''}.",
        "Median / p90. Axis: θ as a line (eq. 7); flipped: the share whose tip end was the wrong one.",
        "",
        f"Target: tip median ≤ {TARGET['tip_mm_median_max']:g} mm, axis median ≤ {TARGET['axis_deg_median_max']:g}° "
        f"— {'met' if met else 'not met'} over all frames.",
        "",
        "| part | frames | misses | tip px | tip mm | axis ° | flipped |",
        "|---|---|---|---|---|---|---|",
    ]
    for group, s in summary.items():
        flipped = "–" if s["flipped"] is None else f"{s['flipped']:.0%}"
        lines.append(
            f"| {group} | {s['frames']} | {s['misses']} | {_cell(s, 'tip_px')} | {_cell(s, 'tip_mm')} | "
            f"{_cell(s, 'axis_deg')} | {flipped} |"
        )
    skipped = sum("skipped" in r for r in rows)
    if skipped:
        lines += ["", f"{skipped} frame(s) skipped: the held part is less than {MIN_VISIB:.0%} visible (not a target)."]
    missed = [r for r in rows if "error" in r]
    if missed:
        lines += ["", "Misses:", ""] + [f"- scene {r['scene_id']} ({r['part']}): {r['error']}" for r in missed]
    return "\n".join(lines) + "\n"


def _overrides(items: list[str]) -> dict[str, Any]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            sys.exit(f"--param: expected KEY=VALUE, got {item!r}")
        out[key] = yaml.safe_load(value)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=60, help="small-parts frames (scenes), default 60")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-masks", action="store_true", help="GT boxes only: the region from the edge points")
    parser.add_argument("--param", action="append", default=[], help="estimator param override KEY=VALUE")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--name", default="paper004_tips", help="results file stem")
    args = parser.parse_args()
    overrides = _overrides(args.param)
    rows = run(args.frames, args.seed, not args.no_masks, overrides)
    summary = summarise(rows)
    meta = {
        "frames": args.frames,
        "seed": args.seed,
        "masks": not args.no_masks,
        "params": overrides,
        "argv": sys.argv[1:],
        "target": TARGET,
    }
    text = markdown(meta, summary, rows)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps({**meta, "summary": summary, "rows": rows}, indent=1))
    (args.out / f"{args.name}.md").write_text(text)


if __name__ == "__main__":
    main()
