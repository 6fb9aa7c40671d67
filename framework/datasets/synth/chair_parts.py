"""Scenario ``chair-parts`` (paper 004): textureless boards and chair parts in clutter."""

from __future__ import annotations

import numpy as np

from posekit.datasets.synth.composer import (
    _add_clutter,
    _bin_surfaces,
    _centroid,
    _lights,
    _place_all,
    _quad,
    _spread,
    _static_frame,
    _world_from_base,
)
from posekit.datasets.synth.scene import Placement, Scenario, SceneContext, SceneLayout, Support


def _build_chair(ctx: SceneContext, rng: np.random.Generator) -> SceneLayout:
    """Chair parts and boards lying on a workshop floor or bench, with boxes and cans as clutter."""
    seed = int(rng.integers(1 << 30))
    bench = rng.random() < 0.5
    surfaces = [
        _quad(
            (0.0, 0.0, 0.0),
            (3.0, 3.0),
            "wood" if bench else "concrete",
            "ground",
            seed=seed,
            color=(0.45, 0.33, 0.22) if bench else None,
        )
    ]
    surfaces += _bin_surfaces(
        (0.0, 0.75, 0.0), (0.5, 0.35, 0.22), 0.012, "plain", "bin", color=(0.2, 0.35, 0.6), seed=seed
    )
    support = Support("ground", (0.0, 0.0), _spread(ctx, 6, (0.95, 0.72)))
    placed: list[Placement] = []
    placed = _place_all(ctx.instances, rng, support, [], {"any": 1.0}, gap=0.01, tries=100)
    placed += _add_clutter(ctx, rng, [support], placed, 10, 0.16)
    lights, ambient = _lights(rng)
    return SceneLayout(
        surfaces, placed, lights, ambient, _world_from_base(-0.9), _centroid(placed, (0, 0, 0)), [support]
    )


SCENARIO = Scenario(
    "chair-parts",
    "004",
    "flat textureless boards and chair parts among clutter, with occlusions",
    "kinect-v1",
    ("chair_leg", "chair_leg", "chair_seat", "chair_back", "board_long", "board_wide"),
    6,
    0.5,
    _build_chair,
    _static_frame(distance=(1.5, 2.1), elevation_deg=(45, 75), occluder_scale=0.2),
)
