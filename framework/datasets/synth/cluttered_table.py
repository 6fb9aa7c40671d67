"""Scenario ``cluttered-table``: printed boxes and cans touching each other and a pitcher on a cloth-covered table.

The hard case of a training-free detector: a Kinect v1 sees a table whose cloth sags towards the
edges and is creased (the top is planar only near its middle), a wall behind it and the floor in
front; the objects stand and lie in touching groups, and a large pitcher (not a known object)
touches them too.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np

from posekit.datasets.objects.grocery import GROCERY
from posekit.datasets.synth.composer import _centroid, _lights, _rest, _static_frame, _wall, _world_from_base
from posekit.datasets.synth.resting import _hull_xy, footprint_circles
from posekit.datasets.synth.scene import Placement, PoseWeights, Scenario, SceneContext, SceneLayout, Support, Surface
from posekit.types import ObjectModel

_TABLE_HALF = (0.45, 0.60)  # half depth (x) and half width (y) of the table top, m
_TABLE_CELL_M = 0.02  # the cloth's mesh resolution, m
_SAG_M = 0.035  # how far the cloth drops at the table's corners, m
_CREASE_M = 0.006  # amplitude of the cloth's creases, m
_CREASE_WAVELENGTH_M = 0.22
_POSES: PoseWeights = {"standing": 0.6, "lying": 0.4}


def _cloth_height(xy: np.ndarray, phase: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Cloth height above z = 0 at (k, 2) points: a sag growing with the square of the distance
    from the centre (flat within ~15 cm) and two crease waves (amplitudes ``_CREASE_M``)."""
    r2 = (xy[:, 0] / _TABLE_HALF[0]) ** 2 + (xy[:, 1] / _TABLE_HALF[1]) ** 2
    sag = -_SAG_M * np.clip(r2 - 0.08, 0.0, None) / 1.92
    waves = sum(
        np.sin(2 * math.pi * (xy @ d) / _CREASE_WAVELENGTH_M + p) for d, p in zip(direction, phase, strict=True)
    )
    return sag + 0.5 * _CREASE_M * waves


def _cloth(rng: np.random.Generator, seed: int) -> tuple[Surface, np.ndarray, np.ndarray]:
    """The table top: a grid mesh following :func:`_cloth_height`, and the height function's phases."""
    phase = rng.uniform(0, 2 * math.pi, 2)
    ang = rng.uniform(0, math.pi, 2)
    direction = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    nx = round(2 * _TABLE_HALF[0] / _TABLE_CELL_M) + 1
    ny = round(2 * _TABLE_HALF[1] / _TABLE_CELL_M) + 1
    gx, gy = np.meshgrid(
        np.linspace(-_TABLE_HALF[0], _TABLE_HALF[0], nx), np.linspace(-_TABLE_HALF[1], _TABLE_HALF[1], ny)
    )
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    verts = np.column_stack([xy, _cloth_height(xy, phase, direction)])
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    color = (0.78, 0.80, 0.83) if rng.random() < 0.5 else (0.70, 0.58, 0.45)
    return Surface("cloth", verts, faces, "cloth", color=color, seed=seed), phase, direction


@functools.cache
def _pitcher() -> ObjectModel:
    """The distractor (obj_id 0: not a known object)."""
    return GROCERY["pitcher"](0)


def _polygons_overlap(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """Whether two convex polygons (n, 2) and (m, 2) come closer than ``gap`` (separating axes)."""
    edges = np.concatenate([np.roll(a, -1, 0) - a, np.roll(b, -1, 0) - b])
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    pa, pb = a @ normals.T, b @ normals.T
    separated = (pa.min(0) - pb.max(0) >= gap) | (pb.min(0) - pa.max(0) >= gap)
    return not bool(separated.any())


def _place_touching(
    model_name: str | None,
    model: ObjectModel,
    rng: np.random.Generator,
    placed: Sequence[Placement],
    hulls: list[np.ndarray],
    *,
    annotated: bool,
    tries: int = 40,
) -> tuple[Placement, np.ndarray] | None:
    """A resting pose of ``model`` on z = 0 whose footprint touches (0–2 mm) one placed object's and
    misses the others' and stays on the table; the first object goes near the table's centre."""
    for _ in range(tries):
        pose = _rest(model, rng, _POSES)
        hull = _hull_xy(model.vertices @ pose[:3, :3].T)
        hull = hull - hull.mean(axis=0)
        if not placed:
            xy = rng.uniform(-0.06, 0.06, 2)
        else:
            k = int(rng.integers(len(placed)))
            ang = rng.uniform(0, 2 * math.pi)
            u = np.array([math.cos(ang), math.sin(ang)])
            centre = hulls[k].mean(axis=0)
            gap = rng.uniform(0.0, 0.002)
            lo, hi = 0.0, 0.6  # bisection on the distance from the neighbour's centre: overlapping at lo, apart at hi
            for _ in range(24):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if _polygons_overlap(hulls[k], hull + centre + mid * u, gap) else (lo, mid)
            xy = centre + hi * u
        moved = hull + xy
        if np.any(np.abs(moved) > np.array(_TABLE_HALF) - 0.03):
            continue
        if any(_polygons_overlap(h, moved, 0.0) for h in hulls):
            continue
        world = pose.copy()
        world[:2, 3] = xy
        circles = footprint_circles((model.vertices @ pose[:3, :3].T)[:, :2]) + np.array([xy[0], xy[1], 0.0])
        return Placement(model, world, annotated=annotated, circles=circles, label=model_name or ""), moved
    return None


def _build_cluttered(ctx: SceneContext, rng: np.random.Generator) -> SceneLayout:
    """The table, a wall behind it, the floor 0.75 m below; the objects and a pitcher in touching groups."""
    seed = int(rng.integers(1 << 30))
    cloth, phase, direction = _cloth(rng, seed)
    hx = _TABLE_HALF[0]
    surfaces = [
        cloth,
        _wall((hx + 0.05, -1.5), (hx + 0.05, 1.5), -0.75, 1.2, "plain", "wall", color=(0.88, 0.86, 0.80), seed=seed),
        Surface(
            "floor",
            np.array([[-2.0, -2.0, -0.75], [2.0, -2.0, -0.75], [2.0, 2.0, -0.75], [-2.0, 2.0, -0.75]]),
            np.array([[0, 1, 2], [0, 2, 3]]),
            "tiles",
            color=(0.55, 0.52, 0.50),
            seed=seed,
        ),
    ]
    items: list[tuple[str | None, ObjectModel, bool]] = [(None, m, True) for m in ctx.instances]
    items.insert(int(rng.integers(len(items) + 1)), ("pitcher", _pitcher(), False))
    placed: list[Placement] = []
    hulls: list[np.ndarray] = []
    for name, model, annotated in items:
        got = _place_touching(name, model, rng, placed, hulls, annotated=annotated)
        if got is not None:
            placed.append(got[0])
            hulls.append(got[1])
    for item in placed:  # rest on the cloth: lift by its height under the object's centre
        xy = item.world_from_obj[None, :2, 3]
        item.world_from_obj[2, 3] += float(_cloth_height(xy, phase, direction)[0])
    lights, ambient = _lights(rng, key_elevation_deg=(50, 85))
    support = Support("cloth", (0.0, 0.0), (0.25, 0.3))
    return SceneLayout(
        surfaces, placed, lights, ambient, _world_from_base(-0.6), _centroid(placed, (0.0, 0.0, 0.05)), [support]
    )


SCENARIO = Scenario(
    "cluttered-table",
    "000",
    "printed boxes and cans touching each other and a pitcher on a sagging, creased tablecloth (Kinect v1)",
    "kinect-v1",
    ("cereal_box", "sugar_box", "gelatin_box", "meat_can", "soup_can"),
    5,
    0.2,
    _build_cluttered,
    _static_frame(distance=(0.85, 1.2), elevation_deg=(35, 60), azimuth_deg=(150, 210), occluder_scale=0.1),
)
