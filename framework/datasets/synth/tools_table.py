"""Scenario ``tools-table`` (paper 001): hand tools standing and lying on a desk, tiles or carpet."""

from __future__ import annotations

import math

import numpy as np

from posekit.datasets.synth.composer import (
    _add_clutter,
    _centroid,
    _lights,
    _place_all,
    _quad,
    _spread,
    _static_frame,
    _world_from_base,
)
from posekit.datasets.synth.scene import Placement, Scenario, SceneContext, SceneLayout, Support


def _build_tools(ctx: SceneContext, rng: np.random.Generator) -> SceneLayout:
    """A tool on a desk, tiles or carpet (the paper's three backgrounds), standing or lying."""
    seed = int(rng.integers(1 << 30))
    texture = ("wood", "tiles", "carpet")[int(rng.integers(3))]
    colors = {"wood": (0.58, 0.40, 0.24), "tiles": (0.74, 0.73, 0.70), "carpet": (0.36, 0.30, 0.34)}
    surfaces = [
        _quad(
            (0.0, 0.0, 0.0),
            (3.0, 3.0),
            texture,
            texture,
            color=colors[texture],
            seed=seed,
            angle_rad=float(rng.uniform(0, math.pi)),
        )
    ]
    support = Support(texture, (0.0, 0.0), _spread(ctx, 3, (0.30, 0.25)))
    placed: list[Placement] = []
    placed = _place_all(ctx.instances, rng, support, [], {"standing": 0.25, "lying": 0.75})
    placed += _add_clutter(ctx, rng, [support], placed, 5, 0.12)
    lights, ambient = _lights(rng)
    return SceneLayout(
        surfaces,
        placed,
        lights,
        ambient,
        _world_from_base(-0.45),
        _centroid(placed, (0, 0, 0)),
        [support],
        {"background": texture},
    )


SCENARIO = Scenario(
    "tools-table",
    "001",
    "yellow, green and black hand tools standing and lying on a desk, tiles or carpet",
    "kinect-v1",
    ("tool_yellow", "tool_green", "tool_black"),
    3,
    0.2,
    _build_tools,
    _static_frame(distance=(0.65, 1.0), elevation_deg=(35, 80), occluder_scale=0.1),
)
