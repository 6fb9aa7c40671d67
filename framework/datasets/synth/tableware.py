"""Scenario ``tableware`` (paper 003): plates, bowls and cups on a table, some with food residue."""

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
    _residue,
    _spread,
    _static_frame,
    _world_from_base,
)
from posekit.datasets.synth.scene import Placement, Scenario, SceneContext, SceneLayout, Support


def _build_tableware(ctx: SceneContext, rng: np.random.Generator) -> SceneLayout:
    """A restaurant table (wood or a checked cloth) with tableware, some with food residue."""
    seed = int(rng.integers(1 << 30))
    cloth = rng.random() < 0.5
    checks = [(0.25, 0.40, 0.75), (0.30, 0.60, 0.35), (0.55, 0.55, 0.58), (0.80, 0.70, 0.45)]
    top = ("cloth", checks[int(rng.integers(len(checks)))]) if cloth else ("wood", (0.55, 0.36, 0.2))
    surfaces = [
        _box_surface(
            (1.4, 0.9, 0.03),
            (0.0, 0.0, -0.015),
            top[0],
            "table",
            color=top[1],
            seed=seed,
            angle_rad=float(rng.uniform(0, math.pi)),
        ),
        _quad((0.0, 0.0, -0.75), (3.0, 3.0), "tiles", "floor", seed=seed),
    ]
    support = Support("table", (0.0, 0.0), _spread(ctx, 5, (0.50, 0.34)))
    placed: list[Placement] = []
    placed = _place_all(ctx.instances, rng, support, [], {"standing": 0.92, "lying": 0.08})
    for item in placed:
        if item.model.annotations.get("category") in ("plate", "bowl") and rng.random() < 0.6:
            item.residue = _residue(item.model, rng, int(rng.integers(1, 4)))
    placed += _add_clutter(ctx, rng, [support], placed, 4, 0.08)
    lights, ambient = _lights(rng)
    return SceneLayout(
        surfaces, placed, lights, ambient, _world_from_base(-0.55), _centroid(placed, (0, 0, 0)), [support]
    )


SCENARIO = Scenario(
    "tableware",
    "003",
    "plates, bowls and cups of several sizes on a table, some with food residue, 0.3–1.2 m away",
    "l515",
    (
        "plate_small",
        "plate_medium",
        "plate_large",
        "bowl_small",
        "bowl_medium",
        "bowl_large",
        "cup_mug",
        "cup_tea",
        "cup_espresso",
        "cup_yunomi",
    ),
    5,
    0.2,
    _build_tableware,
    _static_frame(distance=(0.3, 1.2), elevation_deg=(30, 75), occluder_scale=0.08, focus=0.4),
)
