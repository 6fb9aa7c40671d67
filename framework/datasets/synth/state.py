"""Per-scene and per-frame render state of the synthesizer (cached layout, flattened pixel buffers)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posekit.datasets.synth.background import _Background
from posekit.datasets.synth.scene import SceneContext, SceneLayout

_SKY = np.array([0.32, 0.33, 0.35], dtype=np.float32)  # colour where a ray hits nothing


@dataclass(eq=False)
class _SceneState:
    layout: SceneLayout
    context: SceneContext
    background: _Background
    shadow_scene: Any = None


@dataclass(eq=False)
class _Maps:
    """Flattened (row-major) per-pixel buffers of one frame."""

    depth: np.ndarray  # (n,) float32, 0 = miss
    hit: np.ndarray  # (n,) bool
    instance: np.ndarray  # (n,) int32, -1 = background
    normals: np.ndarray  # (3, n) float32 geometric, camera frame, facing the camera
    albedo: np.ndarray  # (n, 3) float32
    shade_n: np.ndarray  # (3, n) float32 shading normals
    ks: np.ndarray  # (n,) float32
    shin: np.ndarray  # (n,) float32
    metal: np.ndarray  # (n,) bool
    bg_t: np.ndarray  # (n,) float32 background z-depth, inf = miss
    bg_prim: np.ndarray  # (n,) int64 background face, -1 = miss
    pixels: dict[int, np.ndarray] = field(default_factory=dict)  # instance → its visible flat pixel indices
