"""Scenario ``retail-fallen`` (paper 000): noodle cups on a shop shelf and fallen on the floor."""

from __future__ import annotations

import math

import numpy as np

from posekit.datasets.synth.composer import (
    _add_clutter,
    _box_surface,
    _centroid,
    _lights,
    _place_all,
    _quad,
    _spread,
    _static_frame,
    _wall,
    _world_from_base,
)
from posekit.datasets.synth.scene import Scenario, SceneContext, SceneLayout, Support

_SHELF_X, _SHELF_DEPTH, _SHELF_WIDTH, _SHELF_BOARD_Z = 0.55, 0.40, 1.2, 0.42


def _build_retail(ctx: SceneContext, rng: np.random.Generator) -> SceneLayout:
    """A convenience-store aisle: vinyl floor, a shelf unit at +x; cups on a shelf and fallen on the floor."""
    seed = int(rng.integers(1 << 30))
    x0, x1 = _SHELF_X, _SHELF_X + _SHELF_DEPTH
    shelf_kw = {"color": (0.85, 0.86, 0.86), "seed": seed}
    surfaces = [
        _quad((0.3, 0.0, 0.0), (3.0, 3.0), "tiles", "floor", color=(0.80, 0.80, 0.76), seed=seed),
        _box_surface((_SHELF_DEPTH, _SHELF_WIDTH, 0.10), ((x0 + x1) / 2, 0.0, 0.05), "plain", "shelf_base", **shelf_kw),
        _box_surface(
            (_SHELF_DEPTH, _SHELF_WIDTH, 0.02),
            ((x0 + x1) / 2, 0.0, _SHELF_BOARD_Z - 0.01),
            "plain",
            "shelf_board",
            **shelf_kw,
        ),
        _box_surface(
            (_SHELF_DEPTH, _SHELF_WIDTH, 0.02), ((x0 + x1) / 2, 0.0, 0.80), "plain", "shelf_board2", **shelf_kw
        ),
        _box_surface((0.02, _SHELF_WIDTH, 1.4), (x1, 0.0, 0.7), "plain", "shelf_back", **shelf_kw),
        _wall((x1 + 0.02, -1.5), (x1 + 0.02, 1.5), 0.0, 2.0, "plain", "wall", color=(0.9, 0.88, 0.82), seed=seed),
    ]
    surfaces += [
        _box_surface(
            (_SHELF_DEPTH, 0.02, 1.4), ((x0 + x1) / 2, s * _SHELF_WIDTH / 2, 0.7), "plain", f"shelf_side{s}", **shelf_kw
        )
        for s in (-1, 1)
    ]
    floor = Support("floor", (0.28, 0.0), _spread(ctx, 3, (0.2, 0.3)))
    shelf = Support("shelf", (x0 + 0.17, 0.0), (0.16, 0.5), _SHELF_BOARD_Z)
    n = len(ctx.instances)
    n_fallen = n if n < 2 else max(1, math.ceil(2 * n / 3))
    placed = _place_all(ctx.instances[:n_fallen], rng, floor, [], {"lying": 1.0})
    for item in placed:
        item.label = "fallen"
    on_shelf = _place_all(ctx.instances[n_fallen:], rng, shelf, placed, {"standing": 1.0})
    for item in on_shelf:
        item.label = "on_shelf"
    placed += on_shelf
    palette = [(0.85, 0.15, 0.1), (0.95, 0.8, 0.1), (0.1, 0.5, 0.2), (0.15, 0.3, 0.7), (0.95, 0.95, 0.9)]
    placed += _add_clutter(ctx, rng, [shelf, shelf, floor], placed, 8, 0.12, palette)
    lights, ambient = _lights(rng, key_elevation_deg=(70, 88), key=(0.6, 0.85))
    return SceneLayout(
        surfaces,
        placed,
        lights,
        ambient,
        _world_from_base(-0.75),
        _centroid(placed, (0.2, 0.0, 0.1)) + np.array([0.05, 0.0, 0.05]),
        [floor],
    )


SCENARIO = Scenario(
    "retail-fallen",
    "000",
    "three noodle-cup variants that differ only in the label: on a shelf and fallen on the floor",
    "carmine-1.09",
    ("cup_noodle", "cup_noodle_curry", "cup_noodle_seafood"),
    3,
    0.2,
    _build_retail,
    _static_frame(distance=(0.75, 1.05), elevation_deg=(40, 62), azimuth_deg=(150, 210), occluder_scale=0.1),
)
