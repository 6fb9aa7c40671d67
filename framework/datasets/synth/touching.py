"""Placement in touching groups: each object resting against one already placed (0–2 mm apart).

The hard case for segmentation and for pose verification alike: boxes and cans side by side on a
table or a shelf, their faces flush, no depth step between them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from posekit.datasets.synth.composer import _rest
from posekit.datasets.synth.resting import _hull_xy, footprint_circles
from posekit.datasets.synth.scene import Placement, PoseWeights
from posekit.types import ObjectModel

__all__ = ["place_group", "place_touching", "polygons_overlap"]


def polygons_overlap(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """Whether two convex polygons (n, 2) and (m, 2) come closer than ``gap`` (separating axes)."""
    edges = np.concatenate([np.roll(a, -1, 0) - a, np.roll(b, -1, 0) - b])
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    pa, pb = a @ normals.T, b @ normals.T
    separated = (pa.min(0) - pb.max(0) >= gap) | (pb.min(0) - pa.max(0) >= gap)
    return not bool(separated.any())


def place_touching(
    model: ObjectModel,
    rng: np.random.Generator,
    hulls: Sequence[np.ndarray],
    weights: PoseWeights,
    *,
    centre_xy: Sequence[float] = (0.0, 0.0),
    half_xy: Sequence[float] = (0.45, 0.60),
    height: float = 0.0,
    first_spread: float = 0.06,
    margin: float = 0.03,
    label: str = "",
    annotated: bool = True,
    tries: int = 40,
) -> tuple[Placement, np.ndarray] | None:
    """A resting pose of ``model`` on the plane z = ``height`` whose footprint touches (0–2 mm) one of
    the placed footprints ``hulls`` (convex (k, 2) polygons, world xy) and misses the others, inside
    the rectangle ``centre_xy`` ± ``half_xy`` less ``margin`` (m); with nothing placed yet, within
    ``first_spread`` of the centre. Returns the placement and its footprint, or None after ``tries``.
    """
    centre0 = np.asarray(centre_xy, dtype=np.float64)
    limit = np.asarray(half_xy, dtype=np.float64) - margin
    for _ in range(tries):
        pose = _rest(model, rng, weights)
        hull = _hull_xy(model.vertices @ pose[:3, :3].T)
        offset = hull.mean(axis=0)  # the model's origin relative to its footprint's centre is −offset
        hull = hull - offset
        if not hulls:
            xy = centre0 + rng.uniform(-first_spread, first_spread, 2)
        else:
            k = int(rng.integers(len(hulls)))
            ang = rng.uniform(0, 2 * math.pi)
            u = np.array([math.cos(ang), math.sin(ang)])
            centre = hulls[k].mean(axis=0)
            gap = rng.uniform(0.0, 0.002)
            lo, hi = 0.0, 0.6  # bisection on the distance from the neighbour's centre: overlapping at lo, apart at hi
            for _ in range(24):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if polygons_overlap(hulls[k], hull + centre + mid * u, gap) else (lo, mid)
            xy = centre + hi * u
        moved = hull + xy
        if np.any(np.abs(moved - centre0) > limit):
            continue
        if any(polygons_overlap(h, moved, 0.0) for h in hulls):
            continue
        origin = xy - offset
        world = pose.copy()
        world[:2, 3] = origin
        world[2, 3] += height
        circles = footprint_circles((model.vertices @ pose[:3, :3].T)[:, :2]) + np.array([*origin, 0.0])
        return Placement(model, world, annotated=annotated, circles=circles, label=label), moved
    return None


def place_group(
    items: Sequence[tuple[ObjectModel, str, bool]], rng: np.random.Generator, weights: PoseWeights, **region: Any
) -> list[Placement]:
    """``(model, label, annotated)`` items placed in turn as one touching group (:func:`place_touching`
    with ``region``'s keywords); those that find no spot are left out."""
    placed: list[Placement] = []
    hulls: list[np.ndarray] = []
    for model, label, annotated in items:
        got = place_touching(model, rng, hulls, weights, label=label, annotated=annotated, **region)
        if got is not None:
            placed.append(got[0])
            hulls.append(got[1])
    return placed
