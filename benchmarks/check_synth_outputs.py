"""Do this checkout's synthetic frames equal another checkout's? (RGB, depth, masks, GT, BOP files.)

    .venv/bin/python benchmarks/check_synth_outputs.py --source OLD_CHECKOUT [--frames 10]

Each checkout renders, in its own process, ``--frames`` frames (640×480, 5 objects, seed 3) of
each scenario with :meth:`Synthesizer.render` and writes 3 frames with :func:`generate`; the
arrays are saved and compared here. Reported per scenario: the pixels that differ and the largest
absolute difference of every map (noisy and clean depth in metres, RGB in 8-bit steps, albedo,
specular, normals), whether the instance map, the GT (poses, boxes, visible fractions, masks) and
the labels are equal, and whether the BOP depth PNGs and masks decode to the same values.
Exits with status 1 when the depth, masks or GT differ, or RGB by more than one step.
"""

from __future__ import annotations

import argparse
import tempfile
import textwrap
from pathlib import Path

import numpy as np
from _compare import run_child, source_env

SCENARIOS = ("retail-fallen", "tableware", "tools-table")

CHILD = textwrap.dedent(
    """
    import json, sys
    from pathlib import Path
    import cv2
    import numpy as np
    from posekit.datasets.synth import Synthesizer, generate
    out, frames, scenarios = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3].split(",")
    common = {"objects": 5, "width": 640, "height": 480, "seed": 3}
    for sc in scenarios:
        synth = Synthesizer(sc, **common)
        arrays, labels = {}, []
        for i in range(frames):
            r = synth.render(0, i)
            f = r.frame
            arrays[f"{i}/rgb"], arrays[f"{i}/depth"] = f.rgb, f.depth
            arrays[f"{i}/depth_clean"], arrays[f"{i}/albedo"] = r.depth_clean, r.albedo
            arrays[f"{i}/specular"], arrays[f"{i}/normals"] = r.specular, np.ascontiguousarray(r.normals)
            arrays[f"{i}/instance"] = r.instance
            for k, g in enumerate(f.gt):
                arrays[f"{i}/gt{k}/mask"] = g.mask_visib
                arrays[f"{i}/gt{k}/pose"] = g.cam_from_obj
                arrays[f"{i}/gt{k}/box"] = np.asarray(g.bbox_visib_xyxy if g.bbox_visib_xyxy is not None else [])
                arrays[f"{i}/gt{k}/fract"] = np.asarray([g.visib_fract, g.obj_id])
            labels.append(r.labels)
        root = generate(sc, out / f"bop-{sc}", frames=3, **common)
        for png in sorted((root / "test").rglob("*.png")):
            key = "bop/" + str(png.relative_to(root / "test"))
            arrays[key] = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        np.savez(out / f"{sc}.npz", **arrays)
        (out / f"{sc}.json").write_text(json.dumps(labels, sort_keys=True, default=str))
    print(json.dumps({"ok": True}))
    """
)

# maps that may differ by float rounding (reported, not failed); the rest must be equal
_ROUNDING_OK = ("albedo", "rgb")


def _compare(old: Path, new: Path, scenario: str) -> tuple[list[str], bool]:
    """Lines of the report for one scenario and whether it passes."""
    a, b = np.load(old / f"{scenario}.npz"), np.load(new / f"{scenario}.npz")
    ok = sorted(a.files) == sorted(b.files)
    lines = [] if ok else [f"  different keys: {sorted(set(a.files) ^ set(b.files))[:6]}"]
    worst: dict[str, tuple[int, float, int]] = {}
    for key in sorted(set(a.files) & set(b.files)):
        x, y = a[key], b[key]
        kind = key.split("/")[-1] if not key.startswith("bop/") else "bop " + key.split("/")[2]
        if x.shape != y.shape:
            ok = False
            lines.append(f"  {key}: shape {x.shape} vs {y.shape}")
            continue
        differ = ~((x == y) | (np.isnan(x) & np.isnan(y)) if x.dtype.kind == "f" else x == y)
        n = int(np.count_nonzero(differ))
        big = float(np.max(np.abs(x.astype(np.float64) - y.astype(np.float64)))) if n else 0.0
        px, mx, size = worst.get(kind, (0, 0.0, 0))
        worst[kind] = (px + n, max(mx, big), size + x.size)
        if n and not (kind in _ROUNDING_OK and (kind != "rgb" or big <= 1)):
            ok = False
    for kind, (px, mx, size) in sorted(worst.items()):
        lines.append(f"  {kind:14s} {px:8d} of {size:9d} values differ, max |Δ| {mx:.3g}")
    same_labels = (old / f"{scenario}.json").read_text() == (new / f"{scenario}.json").read_text()
    lines.append(f"  labels {'equal' if same_labels else 'DIFFER'}")
    return lines, ok and same_labels


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--source", type=Path, required=True, help="the other checkout")
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="posekit-check-synth-"))
    dirs = {"before": tmp / "before", "this checkout": tmp / "this"}
    envs = {"before": source_env(args.source, bytecode=True), "this checkout": source_env(None, bytecode=True)}
    for name, env in envs.items():
        dirs[name].mkdir()
        run_child(CHILD, [str(dirs[name]), str(args.frames), args.scenarios], env, f"rendering with {name}")
    passed = True
    for scenario in args.scenarios.split(","):
        lines, ok = _compare(dirs["before"], dirs["this checkout"], scenario)
        passed &= ok
        print(f"{scenario}: {'same' if ok else 'DIFFERENT'}")
        print("\n".join(lines))
    raise SystemExit(0 if passed else 1)


if __name__ == "__main__":
    main()
