"""Background images of a scenario's work cell without its objects: rendered frames, objects painted out.

Stands in for the photos of an empty work cell (conveyor, table, shelf) that a user passes to
``posekit train --backgrounds DIR``: posekit renders ``--scenes × --frames`` frames of the
scenario (``posekit.datasets.synth.generate``; use seeds that validation and tests do not,
which draw 900 000+ and 700 000+), dilates every object's visible mask by ``--grow`` px and fills
it with ``cv2.inpaint`` (Telea), then writes ``DIR/bg_SSSSSS_FFFFFF.jpg``. Shadows and the
objects' surroundings stay: they teach the detector what is not a part.

Run ``.venv/bin/python scripts/scene_backgrounds.py brake-plates --out data/conveyor-bg`` (the
shipped ``models/brake-plates/keypoints`` was trained with its defaults).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np

from posekit.datasets.bop import BopDataset
from posekit.datasets.synth import generate


def painted_out(rgb: np.ndarray, masks: list[np.ndarray], grow_px: int) -> np.ndarray:
    """``rgb: (H, W, 3)`` uint8 with the union of ``masks`` (each (H, W) bool), grown by ``grow_px``, inpainted."""
    hole = np.zeros(rgb.shape[:2], np.uint8)
    for m in masks:
        hole |= m.astype(np.uint8)
    if grow_px > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow_px + 1, 2 * grow_px + 1))
        hole = cv2.dilate(hole, kernel)
    return cv2.inpaint(rgb, hole * 255, 5, cv2.INPAINT_TELEA)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", help="a posekit scenario, e.g. brake-plates")
    ap.add_argument("--out", type=Path, required=True, help="folder for the background JPEGs")
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--seed", type=int, default=800_000, help="scene seed (validation: 900 000+, tests: 700 000+)")
    ap.add_argument("--grow", type=int, default=6, help="px added around each object's mask before inpainting")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        generate(args.scenario, Path(tmp), scenes=args.scenes, frames=args.frames, seed=args.seed)
        data = BopDataset(Path(tmp), "test")
        for key in data.keys():
            frame = data.frame(key, load_masks=True)
            assert frame.rgb is not None
            masks = [g.mask_visib for g in frame.gt or () if g.mask_visib is not None]
            bg = painted_out(frame.rgb, masks, args.grow)
            name = f"bg_{int(key.scene_id):06d}_{int(key.im_id):06d}.jpg"
            cv2.imwrite(str(args.out / name), bg[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 92])
    print(f"wrote {len(data)} backgrounds of {args.scenario} to {args.out}")


if __name__ == "__main__":
    main()
