"""Test helpers of the learned detectors: a sampler of coloured rectangles on noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# One saturated colour per class, far apart so that a tiny model separates them quickly.
COLOURS = np.array([[230, 40, 40], [40, 200, 60], [50, 80, 230], [230, 210, 40]], np.uint8)


@dataclass(frozen=True)
class ToySample:
    """The shape of posekit.learn.data's DetectionSample."""

    image: np.ndarray
    boxes_xyxy: np.ndarray
    classes: np.ndarray
    keypoints: np.ndarray | None = None


class RectangleSampler:
    """Coloured rectangles on grey noise; the class is the colour; keypoints: 4 corners + centre (K=5)."""

    def __init__(self, num_classes: int = 2, size: int = 64, seed: int = 0, keypoints: bool = False) -> None:
        self.nc, self.size, self.seed, self.with_kpts = num_classes, size, seed, keypoints

    def sample(self, index: int) -> ToySample:
        rng = np.random.default_rng([self.seed, index])
        s = self.size
        image = rng.integers(60, 140, (s, s, 3), dtype=np.uint8)
        n = int(rng.integers(1, 3))
        boxes, classes, kpts = [], [], []
        for _ in range(n):
            w, h = rng.integers(s // 5, s // 2, 2)
            x0, y0 = rng.integers(0, s - w), rng.integers(0, s - h)
            c = int(rng.integers(self.nc))
            image[y0 : y0 + h, x0 : x0 + w] = COLOURS[c]
            boxes.append([x0, y0, x0 + w, y0 + h])
            classes.append(c)
            corners = [[x0, y0 + h], [x0 + w, y0 + h], [x0 + w, y0], [x0, y0], [x0 + w / 2, y0 + h / 2]]
            kpts.append([[x, y, 2.0] for x, y in corners])
        return ToySample(
            image,
            np.array(boxes, np.float32),
            np.array(classes, np.int64),
            np.array(kpts, np.float32) if self.with_kpts else None,
        )
