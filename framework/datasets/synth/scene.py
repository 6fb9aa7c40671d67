"""Scene description of the synthetic generator: surfaces, supports, placements, layouts and scenarios."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posekit.datasets.textures import Light
from posekit.types import CameraIntrinsics, ObjectModel


@dataclass(frozen=True, eq=False)
class Surface:
    """A static background mesh in the world frame, with its procedural texture.

    Texture coordinates are triplanar (the world coordinates across the axis closest to the face
    normal), rotated by ``angle_rad`` and shifted by the seed.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    texture: str
    color: tuple[float, float, float] | None = None
    seed: int = 0
    angle_rad: float = 0.0


@dataclass(frozen=True)
class Support:
    """A horizontal rectangle objects rest on (world frame, metres)."""

    name: str
    centre: tuple[float, float]
    half_size: tuple[float, float]
    height: float = 0.0


@dataclass(eq=False)
class Placement:
    """One object in the world.

    Attributes:
        model: the model.
        world_from_obj: (4, 4).
        annotated: True for a ground-truth object, False for clutter.
        residue: food patches ``(centre (3,) object frame, radius m, colour (3,))``.
        circles: (k, 3) footprint circles in the world xy plane (for collision checks).
        label: free text (for example the Table 2 pose name).
    """

    model: ObjectModel
    world_from_obj: np.ndarray
    annotated: bool = True
    residue: tuple[tuple[np.ndarray, float, np.ndarray], ...] = ()
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    label: str = ""


@dataclass(eq=False)
class SceneLayout:
    """One arrangement: background, static placements, lights, robot base, and what frames see.

    Attributes:
        surfaces: static background meshes.
        placements: objects that stay put over the scene's frames.
        lights: world-frame lights (directions towards the light).
        ambient: ambient level.
        world_from_base: (4, 4) robot base frame, or None (no extrinsics).
        target: (3,) point the cameras look at.
        supports: where objects rest (for per-frame occluders).
        extra: scenario-specific data for its frame function.
    """

    surfaces: list[Surface]
    placements: list[Placement]
    lights: list[Light]
    ambient: float
    world_from_base: np.ndarray | None
    target: np.ndarray
    supports: list[Support] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(eq=False)
class FrameSetup:
    """One frame: the camera and every placement (annotated ones first)."""

    world_from_cam: np.ndarray
    placements: list[Placement]
    labels: dict[str, Any] = field(default_factory=dict)


@dataclass(eq=False)
class SceneContext:
    """What a scenario's builders get: the models to place and the user's settings."""

    instances: list[ObjectModel]
    occlusion: float
    intrinsics: CameraIntrinsics
    min_range_m: float
    max_range_m: float


@dataclass(frozen=True, eq=False)
class Scenario:
    """A paper's set-up.

    Attributes:
        name: the CLI name.
        paper: paper number ("000" … "004").
        description: one line.
        preset: camera preset name.
        objects: the library objects the scenario places by default (their ids are 1, 2, ...).
        count: default number of object instances per scene.
        occlusion: default clutter level 0..1.
        build: ``(context, rng) -> SceneLayout``.
        frame: ``(context, layout, im_id, rng) -> FrameSetup``.
    """

    name: str
    paper: str
    description: str
    preset: str
    objects: tuple[str, ...]
    count: int
    occlusion: float
    build: Callable[[SceneContext, np.random.Generator], SceneLayout]
    frame: Callable[[SceneContext, SceneLayout, int, np.random.Generator], FrameSetup]


PoseWeights = dict[str, float]
