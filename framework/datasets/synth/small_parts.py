"""Scenario ``small-parts`` (paper 004): a screw or driver bit held in a parallel gripper."""

from __future__ import annotations

import math

import numpy as np

from posekit.datasets.synth.camera import _orbit_camera
from posekit.datasets.synth.composer import (
    _annotated_first,
    _bin_surfaces,
    _box_mesh,
    _lights,
    _mesh_model,
    _place,
    _quad,
    _world_from_base,
)
from posekit.datasets.synth.scene import FrameSetup, Placement, Scenario, SceneContext, SceneLayout, Support
from posekit.geometry import se3

_GRIP_HEIGHT = 0.35  # the part is held 35 cm above the table


def _build_small(ctx: SceneContext, rng: np.random.Generator) -> SceneLayout:
    """A workbench with a parts bin; the parts are held by the gripper frame by frame."""
    seed = int(rng.integers(1 << 30))
    surfaces = [_quad((0.0, 0.0, 0.0), (2.5, 2.5), "wood", "bench", seed=seed, color=(0.5, 0.38, 0.26))]
    surfaces += _bin_surfaces(
        (0.12, -0.10, 0.0), (0.16, 0.11, 0.05), 0.004, "plain", "bin", color=(0.85, 0.35, 0.1), seed=seed
    )
    lights, ambient = _lights(rng, key_elevation_deg=(40, 75))
    return SceneLayout(
        surfaces, [], lights, ambient, _world_from_base(0.0, -0.45, 90.0), np.array([0.0, 0.0, _GRIP_HEIGHT]), []
    )


def _gripper_parts(
    half_gap: float, pad_width: float
) -> list[tuple[np.ndarray, np.ndarray, tuple[float, float, float]]]:
    """Gripper meshes in the gripper frame (+z away from the part, fingers closing along x)."""
    parts = []
    for s in (-1, 1):
        parts.append((*_box_mesh((0.008, pad_width, 0.045), (s * (half_gap + 0.004), 0.0, 0.0165)), (0.15, 0.15, 0.16)))
        parts.append((*_box_mesh((0.012, 0.024, 0.02), (s * (half_gap + 0.012), 0.0, 0.045)), (0.65, 0.66, 0.68)))
    parts.append((*_box_mesh((0.07, 0.05, 0.03), (0.0, 0.0, 0.07)), (0.25, 0.26, 0.3)))
    return parts


def _frame_small(ctx: SceneContext, layout: SceneLayout, im_id: int, rng: np.random.Generator) -> FrameSetup:
    """The first part is held in a parallel gripper at a random attitude; any others lie in view on the bench."""
    placed: list[Placement] = []
    grip_world = np.array([0.0, 0.0, _GRIP_HEIGHT])
    world_from_grip = np.eye(4)
    world_from_grip[:3, :3] = se3.from_euler_xyz(
        [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0, 2 * math.pi)]
    )
    world_from_grip[:3, 3] = grip_world
    if ctx.instances:
        model = ctx.instances[0]
        # grip a screw below its head and a bit by its shank, so that the tip points away from
        # the palm (+z of the gripper); the part hangs along -z, tilted and spun at random
        bit = str(model.annotations.get("category", "")).startswith("bit")
        grip_obj = model.center + np.array([0.0, 0.0, (-0.25 if bit else 0.3) * model.bbox_size[2]])
        flip = se3.from_euler_xyz([math.pi, 0.0, 0.0]) if bit else np.eye(3)
        grip_from_obj = np.eye(4)
        grip_from_obj[:3, :3] = se3.from_euler_xyz([rng.uniform(-0.6, 0.6), 0.0, rng.uniform(0, 2 * math.pi)]) @ flip
        grip_from_obj[:3, 3] = -grip_from_obj[:3, :3] @ grip_obj
        pts = model.vertices @ grip_from_obj[:3, :3].T + grip_from_obj[:3, 3]
        near = np.abs(pts[:, 2]) < 0.004
        half_gap = float(np.abs(pts[near, 0]).max()) if np.any(near) else 0.5 * model.bbox_size[0]
        placed.append(Placement(model, world_from_grip @ grip_from_obj, label="held"))
        for verts, faces, colour in _gripper_parts(half_gap + 1e-4, 0.010 + 0.02 * ctx.occlusion):
            gm = _mesh_model(verts, faces, colour, specular=0.3, metallic=colour[0] > 0.5)
            placed.append(Placement(gm, world_from_grip, annotated=False))
    bench = Support("bench", (0.0, 0.0), (0.08, 0.08))
    for model in ctx.instances[1:]:
        item = _place(model, rng, bench, placed, {"lying": 1.0}, gap=0.003)
        if item is not None:
            placed.append(item)
    # look across the fingers' closing axis (along it, a finger would hide the part)
    side = world_from_grip[:3, 1]
    az = math.degrees(math.atan2(side[1], side[0])) + (180.0 if rng.random() < 0.5 else 0.0)
    target = grip_world
    if placed and placed[0].annotated:
        target = placed[0].world_from_obj[:3, :3] @ placed[0].model.center + placed[0].world_from_obj[:3, 3]
    world_from_cam = _orbit_camera(
        ctx,
        rng,
        target,
        target[None],
        distance=(0.2, 0.3),
        elevation_deg=(-10, 35),
        azimuth_deg=(az - 50.0, az + 50.0),
        jitter=0.003,
    )
    return FrameSetup(world_from_cam, _annotated_first(placed))


SCENARIO = Scenario(
    "small-parts",
    "004",
    "screws and screw-driver bits held in a gripper, 0.2–0.3 m from the camera",
    "d435-640x480",
    ("screw_m3x12", "screw_m4x20", "screw_m5x30", "bit_ph2", "bit_slot6", "bit_hex4"),
    1,
    0.3,
    _build_small,
    _frame_small,
)
