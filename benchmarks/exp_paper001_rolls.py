"""How different paper 001's tools look in their resting rolls, against small turns about the vertical.

Run ``.venv/bin/python benchmarks/exp_paper001_rolls.py``. For random views drawn as the
RotationCNN's training crops are (a resting pose, a turn about the vertical, a camera 35–80° above
the table at 0.65–1.0 m, the same lights for all variants of a view), each tool is rendered in
every lying rest that is a different pose modulo its declared symmetries, and in the first rest
turned by 2°, 5° and 10° about the vertical. All variants of a view share one 128 px crop window
(the CNN's input size) around the first render. The table gives the median over views of the mean
absolute grey difference (0–255) over the pixels either render covers. A rest that differs from
another less than a 2° turn does is, to a 128 px RGB crop, the same picture: a CNN cannot tell it
apart, and its Table I error counts the whole turn between the rests. Writes
``benchmarks/results/paper001_rolls.{md,json,png}``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import cv2
import numpy as np

from posekit.datasets.objects.library import get_object
from posekit.datasets.shaded import shade_render, shot_lights
from posekit.datasets.synth.resting import resting_poses
from posekit.geometry.render import ModelRenderer
from posekit.metrics.pose_errors import re_deg
from posekit.metrics.symmetry import symmetry_transforms
from posekit.types import CameraIntrinsics, ObjectModel

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
TOOLS = ("tool_yellow", "tool_green", "tool_black")
TURNS_DEG = (2.0, 5.0, 10.0)
SIZE_PX, FOCAL_PX, MARGIN = 128, 525.0, 1.2


def distinct_lying_rests(model: ObjectModel) -> list[np.ndarray]:
    """world_from_obj rotations (3, 3) of the lying rests, one per pose class modulo the symmetries."""
    syms = symmetry_transforms(model)
    out: list[np.ndarray] = []
    for rest in resting_poses(model):
        if rest.kind == "lying" and all(float(re_deg(rest.rotation, r, syms)) > 1.0 for r in out):
            out.append(rest.rotation)
    return out


def _camera(yaw: float, elevation: float) -> np.ndarray:
    """cam_from_world rotation of a camera ``elevation`` above the table, the object turned by ``yaw``."""
    z = np.array([math.cos(elevation), 0.0, -math.sin(elevation)])
    x = np.array([0.0, -1.0, 0.0])
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack([x, np.cross(z, x), z]) @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _render(renderer: ModelRenderer, model: ObjectModel, rot: np.ndarray, distance: float, lights) -> tuple:
    """Shaded grey image and mask of ``model`` at ``rot`` (cam_from_obj), its centre ``distance`` ahead."""
    side = math.ceil(2.2 * 0.5 * model.diameter * FOCAL_PX / (distance - 0.5 * model.diameter)) + 8
    intr = CameraIntrinsics(fx=FOCAL_PX, fy=FOCAL_PX, cx=(side - 1) / 2, cy=(side - 1) / 2, width=side, height=side)
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rot, np.array([0.0, 0.0, distance]) - rot @ model.center
    out = renderer.render_scene(intr, [(model, pose)], uvs=True)
    linear = shade_render(model, out, intr, rot, *lights)
    grey = 255.0 * np.clip(linear, 0.0, 1.0).mean(axis=2)
    return grey, out.depth > 0


def _crop(image: np.ndarray, warp: np.ndarray) -> np.ndarray:
    return cv2.warpAffine(image.astype(np.float32), warp, (SIZE_PX, SIZE_PX), flags=cv2.INTER_AREA)


def view_differences(model: ObjectModel, rng: np.random.Generator, renderer: ModelRenderer) -> dict[str, float]:
    """Mean |grey difference| over the covered pixels, first rest against the other rests and the turns."""
    rests = distinct_lying_rests(model)
    yaw, elevation = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(35.0, 80.0))
    distance = float(rng.uniform(0.65, 1.0))
    lights = shot_lights(rng, False)
    first, mask = _render(renderer, model, _camera(yaw, elevation) @ rests[0], distance, lights)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    centre = np.array([cols[0] + cols[-1], rows[0] + rows[-1]]) / 2.0
    scale = SIZE_PX / (MARGIN * max(cols[-1] - cols[0] + 1, rows[-1] - rows[0] + 1))
    warp = np.array([[scale, 0.0, SIZE_PX / 2 - scale * centre[0]], [0.0, scale, SIZE_PX / 2 - scale * centre[1]]])
    ref, ref_mask = _crop(first, warp), _crop(mask, warp) > 0.5
    variants = {f"rest {k + 1}": _camera(yaw, elevation) @ r for k, r in enumerate(rests[1:])}
    variants |= {f"turn {t:g}°": _camera(yaw + math.radians(t), elevation) @ rests[0] for t in TURNS_DEG}
    out = {}
    for name, rot in variants.items():
        grey, m = _render(renderer, model, rot, distance, lights)
        other, other_mask = _crop(grey, warp), _crop(m, warp) > 0.5
        union = ref_mask | other_mask
        out[name] = float(np.abs(ref - other)[union].mean())
    return out


def markdown(raw: dict) -> str:
    lines = ["# Paper 001's tools: resting rolls against small turns, as a 128 px crop sees them", "",
             f"{raw['views']} random views per tool (seed {raw['seed']}). Regenerate: "
             "`.venv/bin/python benchmarks/exp_paper001_rolls.py`. Median over the views of the mean absolute "
             "grey difference (0–255) between the first lying rest and each other distinct lying rest (modulo the "
             "declared symmetries), and the first rest turned about the vertical, over the pixels either covers.",
             ""]  # fmt: skip
    for tool, row in raw["tools"].items():
        lines += [f"## {tool} ({row['rests']} distinct lying rests)", "", "| variant | median difference | "
                  "turn between the poses (°) |", "|---|---|---|"]  # fmt: skip
        for name, v in row["median"].items():
            lines.append(f"| {name} | {v:.1f} | {row['angle_deg'][name]:.0f} |")
        lines.append("")
    lines += ["![the black screwdriver in its three lying rests, two views](paper001_rolls.png)", ""]
    return "\n".join(lines)


def figure(path: Path, renderer: ModelRenderer) -> None:
    """The black screwdriver in its distinct lying rests (columns) from two views (rows)."""
    model = get_object("tool_black", 1)
    rests = distinct_lying_rests(model)
    lights = shot_lights(np.random.default_rng(0), False)
    rows = []
    for yaw, elevation in ((0.3, 50.0), (1.6, 50.0)):
        tiles = [_render(renderer, model, _camera(yaw, math.radians(elevation)) @ r, 0.7, lights)[0] for r in rests]
        rows.append(np.concatenate([cv2.resize(t.astype(np.uint8), (256, 256)) for t in tiles], axis=1))
    cv2.imwrite(str(path), np.concatenate(rows, axis=0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--views", type=int, default=40, help="random views per tool")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    renderer = ModelRenderer()
    raw: dict = {"views": args.views, "seed": args.seed, "tools": {}}
    for tool in TOOLS:
        model = get_object(tool, 1)
        rng = np.random.default_rng([args.seed, TOOLS.index(tool)])
        diffs = [view_differences(model, rng, renderer) for _ in range(args.views)]
        rests = distinct_lying_rests(model)
        syms = symmetry_transforms(model)
        angle = {f"rest {k + 1}": float(re_deg(r, rests[0], syms)) for k, r in enumerate(rests[1:])}
        angle |= {f"turn {t:g}°": t for t in TURNS_DEG}
        raw["tools"][tool] = {"rests": len(rests), "angle_deg": angle,
                              "median": {k: float(np.median([d[k] for d in diffs])) for k in diffs[0]}}  # fmt: skip
    RESULTS.mkdir(parents=True, exist_ok=True)
    figure(RESULTS / "paper001_rolls.png", renderer)
    (RESULTS / "paper001_rolls.json").write_text(json.dumps(raw, indent=2) + "\n")
    (RESULTS / "paper001_rolls.md").write_text(markdown(raw) + "\n")
    print(markdown(raw))


if __name__ == "__main__":
    main()
