"""Scenario ``cluttered-table``: printed boxes and cans touching each other and a pitcher on a cloth-covered table.

The hard case of a training-free detector: a Kinect v1 sees a table whose cloth sags towards the
edges and is creased (the top is planar only near its middle), a wall behind it and the floor in
front; the objects stand and lie in touching groups, and a large pitcher (not a known object)
touches them too.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from posekit.datasets.objects.grocery import GROCERY
from posekit.datasets.synth.composer import _centroid, _lights, _static_frame, _wall, _world_from_base
from posekit.datasets.synth.scene import PoseWeights, Scenario, SceneContext, SceneLayout, Support, Surface
from posekit.datasets.synth.touching import place_group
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
    items: list[tuple[ObjectModel, str, bool]] = [(m, "", True) for m in ctx.instances]
    items.insert(int(rng.integers(len(items) + 1)), (_pitcher(), "pitcher", False))
    placed = place_group(items, rng, _POSES, half_xy=_TABLE_HALF)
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
