"""Scenario ``brake-plates`` (paper 002): a brake-pad plate on a conveyor in the poses of the paper's Table 2."""

from __future__ import annotations

from typing import Any

import numpy as np

from posekit.datasets.synth.camera import _look_at
from posekit.datasets.synth.composer import _add_clutter, _annotated_first, _box_surface, _lights, _mesh_model, _quad
from posekit.datasets.synth.resting import _circles_overlap, footprint_circles
from posekit.datasets.synth.scene import FrameSetup, Placement, Scenario, SceneContext, SceneLayout, Support
from posekit.geometry import se3
from posekit.lazy import lazy_module
from posekit.types import ObjectModel

trimesh = lazy_module("trimesh")

#: Paper 002, Table 2: desired plate poses relative to the robot tool frame {T}:
#: name → (px, py, pz) m and (rx, ry, rz) degrees (roll, pitch, yaw).
BRAKE_TABLE2: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "negative_slope": ((0.226, 0.206, 0.265), (2.1, -46.5, 42.3)),
    "positive_slope": ((0.509, 0.182, 0.263), (2.0, 43.0, 12.0)),
    "flat_horizontal": ((0.347, 0.187, 0.275), (0.9, 1.0, 121.1)),
    "yawed_horizontal": ((0.380, 0.192, 0.306), (0.8, 0.7, -90.0)),
}

_CAMERA_HEIGHT_002 = 0.750  # paper 002 § 3: camera 750 mm above the table


def _build_brake(ctx: SceneContext, rng: np.random.Generator) -> SceneLayout:
    """A 650 × 450 mm conveyor table (paper 002 § 3.1) over a concrete floor."""
    seed = int(rng.integers(1 << 30))
    surfaces = [
        _box_surface((0.65, 0.45, 0.04), (0.0, 0.0, -0.02), "belt", "line", seed=seed),
        _box_surface((0.75, 0.06, 0.08), (0.0, 0.255, 0.02), "brushed", "rail_left", seed=seed),
        _box_surface((0.75, 0.06, 0.08), (0.0, -0.255, 0.02), "brushed", "rail_right", seed=seed),
        _quad((0.0, 0.0, -0.80), (3.0, 3.0), "concrete", "floor", seed=seed),
    ]
    support = Support("line", (0.0, 0.0), (0.30, 0.20))
    lights, ambient = _lights(rng, key_elevation_deg=(60, 85))
    eye = np.array([rng.normal(0, 0.01), rng.normal(0, 0.01), _CAMERA_HEIGHT_002])
    world_from_cam = _look_at(eye, eye - [0.0, 0.0, 1.0] + [rng.normal(0, 0.01), rng.normal(0, 0.01), 0.0])
    clutter = _add_clutter(ctx, rng, [support], [], 4, 0.08)
    return SceneLayout(
        surfaces, clutter, lights, ambient, np.eye(4), np.zeros(3), [support], {"world_from_cam": world_from_cam}
    )


def _plate_on_ramp(model: ObjectModel, rotation: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, ObjectModel | None]:
    """``world_from_obj`` of a plate with ``rotation`` whose lowest point touches the line, and the
    wedge (a convex hull, None when flat) that supports its underside."""
    world = np.eye(4)
    world[:3, :3] = rotation
    z = model.vertices @ rotation.T
    world[:3, 3] = [xy[0], xy[1], -float(z[:, 2].min())]
    bottom = model.vertices[:, 2] < model.bbox_min[2] + 1e-6
    pts = model.vertices[bottom] @ rotation.T + world[:3, 3]
    if np.ptp(pts[:, 2]) < 0.002:
        return world, None
    centre = pts.mean(axis=0)
    top = centre + (pts - centre) * 0.96 - [0.0, 0.0, 0.0003]
    floor = top.copy()
    floor[:, 2] = 0.0
    hull = trimesh.convex.convex_hull(np.concatenate([top, floor]))
    return world, _mesh_model(np.asarray(hull.vertices), np.asarray(hull.faces), (0.55, 0.56, 0.58), specular=0.3)


def _frame_brake(ctx: SceneContext, layout: SceneLayout, im_id: int, rng: np.random.Generator) -> FrameSetup:
    """Frame ``im_id`` shows the plate in Table 2's pose ``im_id mod 4`` (extra plates in random ones)."""
    names = list(BRAKE_TABLE2)
    placed = list(layout.placements)
    labels: dict[str, Any] = {"poses": []}
    support = layout.supports[0]
    for k, model in enumerate(ctx.instances):
        name = names[im_id % 4] if k == 0 else names[int(rng.integers(4))]
        rot = se3.from_euler_xyz_deg(BRAKE_TABLE2[name][1])
        for _ in range(40):
            xy = np.array(support.centre) + rng.uniform(-1, 1, 2) * (np.array(support.half_size) - 0.08)
            world, ramp = _plate_on_ramp(model, rot, xy)
            circles = footprint_circles((model.vertices @ rot.T)[:, :2]) + np.array([xy[0], xy[1], 0.0])
            if not any(_circles_overlap(circles, p.circles, 0.005) for p in placed):
                break
        else:
            continue
        placed.append(Placement(model, world, circles=circles, label=name))
        if ramp is not None:
            placed.append(Placement(ramp, np.eye(4), annotated=False, circles=circles))
        labels["poses"].append(name)
    return FrameSetup(layout.extra["world_from_cam"], _annotated_first(placed), labels)


SCENARIO = Scenario(
    "brake-plates",
    "002",
    "an 8 mm brake-pad plate on a conveyor, camera 750 mm above, in the four poses of Table 2",
    "d435",
    ("brake_plate",),
    1,
    0.0,
    _build_brake,
    _frame_brake,
)
