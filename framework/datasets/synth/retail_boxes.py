"""Scenario ``retail-boxes``: printed cartons and labelled cans standing, lying and touching on a
shop table and on a display shelf at its back.

The objects' shapes are nearly symmetric (a carton turned 180°, a can turned about its axis) but
their print is not: depth alone cannot tell a pose from its twin, the colour image can.
"""

from __future__ import annotations

import numpy as np

from posekit.datasets.synth.composer import _box_surface, _centroid, _lights, _static_frame, _wall, _world_from_base
from posekit.datasets.synth.scene import PoseWeights, Scenario, SceneContext, SceneLayout, Support, Surface
from posekit.datasets.synth.touching import place_group

_TABLE_HALF = (0.35, 0.50)  # half depth (x) and half width (y) of the table top, m
_RISER_X0, _RISER_X1, _RISER_Z = 0.10, 0.34, 0.22  # the display shelf on the table's back: x span, top height, m
_TABLE_POSES: PoseWeights = {"standing": 0.5, "lying": 0.5}
_SHELF_POSES: PoseWeights = {"standing": 1.0}


def _surfaces(rng: np.random.Generator, seed: int) -> list[Surface]:
    """The table (top at z = 0), a display shelf standing on its back half, the floor 0.75 m below, the wall."""
    wood = ((0.58, 0.40, 0.24), (0.72, 0.60, 0.45))[int(rng.integers(2))]
    floor = np.array([[-2.0, -2.0, -0.75], [2.0, -2.0, -0.75], [2.0, 2.0, -0.75], [-2.0, 2.0, -0.75]])
    riser = (_RISER_X1 - _RISER_X0, 2 * _TABLE_HALF[1], _RISER_Z)
    hx = _TABLE_HALF[0]
    return [
        _box_surface((2 * hx, 2 * _TABLE_HALF[1], 0.03), (0.0, 0.0, -0.015), "wood", "table", color=wood, seed=seed),
        _box_surface(
            riser,
            ((_RISER_X0 + _RISER_X1) / 2, 0.0, _RISER_Z / 2),
            "plain",
            "shelf",
            color=(0.86, 0.86, 0.85),
            seed=seed,
        ),
        Surface("floor", floor, np.array([[0, 1, 2], [0, 2, 3]]), "tiles", color=(0.62, 0.60, 0.57), seed=seed),
        _wall((hx + 0.02, -1.5), (hx + 0.02, 1.5), -0.75, 1.4, "plain", "wall", color=(0.9, 0.88, 0.82), seed=seed),
    ]


def _build_retail_boxes(ctx: SceneContext, rng: np.random.Generator) -> SceneLayout:
    """About a third of the objects on the shelf (standing side by side), the rest on the table in front."""
    seed = int(rng.integers(1 << 30))
    surfaces = _surfaces(rng, seed)
    models = list(ctx.instances)
    n_shelf = round(len(models) / 3)
    shelf_centre = ((_RISER_X0 + _RISER_X1) / 2, float(rng.uniform(-0.1, 0.1)))
    shelf_half = ((_RISER_X1 - _RISER_X0) / 2, 0.45)
    shelf = {"centre_xy": shelf_centre, "half_xy": shelf_half, "height": _RISER_Z, "margin": 0.02}
    placed = place_group([(m, "on_shelf", True) for m in models[:n_shelf]], rng, _SHELF_POSES, **shelf)
    table_centre, table_half = (-0.13, 0.0), (_RISER_X0 + 0.13 - 0.01, 0.45)  # in front of the shelf
    table = {"centre_xy": table_centre, "half_xy": table_half, "margin": 0.02}
    placed += place_group([(m, "on_table", True) for m in models[n_shelf:]], rng, _TABLE_POSES, **table)
    lights, ambient = _lights(rng, key_elevation_deg=(45, 80))
    supports = [Support("table", table_centre, (0.15, 0.35)), Support("shelf", shelf_centre, (0.1, 0.35), _RISER_Z)]
    return SceneLayout(
        surfaces, placed, lights, ambient, _world_from_base(-0.6), _centroid(placed, (0.1, 0.0, 0.1)), supports
    )


SCENARIO = Scenario(
    "retail-boxes",
    "000",
    "printed cartons and labelled cans standing, lying and touching on a shop table and a display shelf on it",
    "carmine-1.09",
    ("cereal_box", "sugar_box", "gelatin_box", "meat_can", "soup_can"),
    5,
    0.2,
    _build_retail_boxes,
    _static_frame(distance=(0.8, 1.1), elevation_deg=(25, 45), azimuth_deg=(155, 205), occluder_scale=0.1),
)
