"""Scene composer: background meshes, clutter, object placement without overlap, lights and occluders.

The building blocks the scenario modules (listed in :mod:`posekit.datasets.synth.scenarios`) compose.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from posekit.datasets.models import sample_points
from posekit.datasets.synth.camera import _orbit_camera
from posekit.datasets.synth.resting import _circles_overlap, choose_resting_pose, footprint_circles
from posekit.datasets.synth.scene import FrameSetup, Placement, PoseWeights, SceneContext, SceneLayout, Support, Surface
from posekit.datasets.textures import Light
from posekit.geometry import se3
from posekit.lazy import lazy_module
from posekit.types import ObjectModel

trimesh = lazy_module("trimesh")


def _box_mesh(size: Sequence[float], centre: Sequence[float], yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.box(extents=np.asarray(size, dtype=np.float64))
    verts = np.asarray(mesh.vertices) @ se3.from_euler_xyz([0.0, 0.0, yaw]).T + np.asarray(centre)
    return verts, np.asarray(mesh.faces)


def _quad(centre: Sequence[float], size: Sequence[float], texture: str, name: str, **kw: Any) -> Surface:
    """A horizontal rectangle (two triangles, facing +z) centred at ``centre``."""
    cx, cy, cz = centre
    hx, hy = 0.5 * size[0], 0.5 * size[1]
    verts = np.array([[cx - hx, cy - hy, cz], [cx + hx, cy - hy, cz], [cx + hx, cy + hy, cz], [cx - hx, cy + hy, cz]])
    return Surface(name, verts, np.array([[0, 1, 2], [0, 2, 3]]), texture, **kw)


def _wall(
    p0: Sequence[float], p1: Sequence[float], z0: float, z1: float, texture: str, name: str, **kw: Any
) -> Surface:
    """A vertical rectangle from ``p0`` to ``p1`` (xy) between heights z0 and z1."""
    a, b = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    verts = np.array([[*a, z0], [*b, z0], [*b, z1], [*a, z1]])
    return Surface(name, verts, np.array([[0, 1, 2], [0, 2, 3]]), texture, **kw)


def _box_surface(
    size: Sequence[float], centre: Sequence[float], texture: str, name: str, yaw: float = 0.0, **kw: Any
) -> Surface:
    verts, faces = _box_mesh(size, centre, yaw)
    return Surface(name, verts, faces, texture, **kw)


def _bin_surfaces(
    centre: Sequence[float], size: Sequence[float], wall: float, texture: str, name: str, **kw: Any
) -> list[Surface]:
    """An open-topped bin: a floor plate and four walls (boxes)."""
    cx, cy, z0 = centre
    sx, sy, sz = size
    parts = [((sx, sy, wall), (cx, cy, z0 + wall / 2))]
    parts += [((wall, sy, sz), (cx + s * (sx - wall) / 2, cy, z0 + sz / 2)) for s in (-1, 1)]
    parts += [((sx, wall, sz), (cx, cy + s * (sy - wall) / 2, z0 + sz / 2)) for s in (-1, 1)]
    return [_box_surface(sz_, c, texture, f"{name}_{i}", **kw) for i, (sz_, c) in enumerate(parts)]


def _clutter_model(
    rng: np.random.Generator, scale: float, palette: Sequence[tuple[float, float, float]] | None = None
) -> ObjectModel:
    """A distractor: a box (package, book) or a cylinder (can, mug), about ``scale`` metres, obj_id 0."""
    color = np.asarray(palette[rng.integers(len(palette))] if palette else rng.uniform(0.1, 0.9, 3))
    if rng.random() < 0.55:
        size = scale * rng.uniform([0.4, 0.3, 0.2], [1.0, 0.8, 1.0])
        mesh = trimesh.creation.box(extents=size)
    else:
        mesh = trimesh.creation.cylinder(
            radius=scale * rng.uniform(0.2, 0.4), height=scale * rng.uniform(0.4, 1.0), sections=32
        )
    verts = np.asarray(mesh.vertices)
    # a label band in a second colour, so clutter is not uniformly coloured
    band = np.abs(verts[:, 2]) < 0.25 * np.ptp(verts[:, 2])
    colors = np.where(band[:, None], 1.0 - color * 0.7, color)
    return ObjectModel.from_arrays(
        0,
        verts,
        mesh.faces,
        name="clutter",
        vertex_colors=np.rint(colors * 255).astype(np.uint8),
        annotations={"material": {"specular": float(rng.uniform(0.05, 0.4)), "shininess": 20.0, "metallic": False}},
    )


def _mesh_model(
    vertices: np.ndarray, faces: np.ndarray, color: Sequence[float], *, specular: float = 0.2, metallic: bool = False
) -> ObjectModel:
    colors = np.broadcast_to(np.rint(np.asarray(color) * 255).astype(np.uint8), (len(vertices), 3))
    return ObjectModel.from_arrays(
        0,
        vertices,
        faces,
        name="clutter",
        vertex_colors=colors,
        annotations={"material": {"specular": specular, "shininess": 30.0, "metallic": metallic}},
    )


def _rest(model: ObjectModel, rng: np.random.Generator, weights: PoseWeights) -> np.ndarray:
    """A random ``support_from_obj`` (4, 4) resting on z = 0: a stable pose of a chosen kind
    (:func:`~posekit.datasets.synth.resting.choose_resting_pose`), a random yaw."""
    pose = choose_resting_pose(model, rng, weights)
    rot = se3.from_euler_xyz([0.0, 0.0, rng.uniform(0, 2 * math.pi)]) @ pose.rotation
    out = np.eye(4)
    out[:3, :3] = rot
    out[2, 3] = -float((model.vertices @ rot[2]).min())
    return out


def _place(
    model: ObjectModel,
    rng: np.random.Generator,
    support: Support,
    placed: list[Placement],
    weights: PoseWeights,
    *,
    gap: float = 0.005,
    tries: int = 60,
    annotated: bool = True,
) -> Placement | None:
    """Drop ``model`` on ``support`` in a resting pose where its footprint misses the others'."""
    for _ in range(tries):
        pose = _rest(model, rng, weights)
        pts = model.vertices @ pose[:3, :3].T
        circles = footprint_circles(pts[:, :2])
        radius = float(np.max(np.linalg.norm(circles[:, :2], axis=1) + circles[:, 2]))
        hx = max(support.half_size[0] - radius, 0.0)
        hy = max(support.half_size[1] - radius, 0.0)
        xy = np.array(support.centre) + rng.uniform([-hx, -hy], [hx, hy])
        world = pose.copy()
        world[:2, 3] = xy
        world[2, 3] += support.height
        circles_w = circles + np.array([xy[0], xy[1], 0.0])
        if any(_circles_overlap(circles_w, p.circles, gap) for p in placed):
            continue
        return Placement(model, world, annotated=annotated, circles=circles_w)
    return None


def _spread(ctx: SceneContext, usual: int, half_size: tuple[float, float]) -> tuple[float, float]:
    """A support's half size, grown with the square root of the instance count beyond ``usual``."""
    k = math.sqrt(max(1.0, len(ctx.instances) / usual))
    return (half_size[0] * k, half_size[1] * k)


def _place_all(
    models: Sequence[ObjectModel],
    rng: np.random.Generator,
    support: Support,
    placed: list[Placement],
    weights: PoseWeights,
    **kw: Any,
) -> list[Placement]:
    """Place the models (largest first); warn about any that found no free spot."""
    out: list[Placement] = []
    for model in _largest_first(models):
        item = _place(model, rng, support, placed + out, weights, **kw)
        if item is None:
            warnings.warn(
                f"synth: no free spot for {model.name} on the {support.name}; it is left out of this scene",
                stacklevel=3,
            )
        else:
            out.append(item)
    return out


def _largest_first(models: Sequence[ObjectModel]) -> list[ObjectModel]:
    """Models by decreasing diameter (stable): big footprints are placed while there is room."""
    return sorted(models, key=lambda m: -m.diameter)


def _add_clutter(
    ctx: SceneContext,
    rng: np.random.Generator,
    supports: Sequence[Support],
    placed: list[Placement],
    n_max: int,
    scale: float,
    palette: Sequence[tuple[float, float, float]] | None = None,
) -> list[Placement]:
    """``round(occlusion · n_max)`` distractors on the supports (no interpenetration)."""
    out: list[Placement] = []
    for _ in range(round(ctx.occlusion * n_max)):
        support = supports[int(rng.integers(len(supports)))]
        model = _clutter_model(rng, scale, palette)
        item = _place(model, rng, support, placed + out, {"standing": 1.0, "lying": 0.3}, annotated=False)
        if item is not None:
            out.append(item)
    return out


def _residue(model: ObjectModel, rng: np.random.Generator, n: int) -> tuple[tuple[np.ndarray, float, np.ndarray], ...]:
    """``n`` food patches on the upward-facing inner surfaces of a plate or bowl."""
    pts, normals = sample_points(model, 400, rng)
    top = normals[:, 2] > 0.5
    if not np.any(top) or n == 0:
        return ()
    cand = pts[top]
    colours = [(0.45, 0.22, 0.08), (0.75, 0.45, 0.10), (0.35, 0.45, 0.12), (0.60, 0.10, 0.05), (0.85, 0.80, 0.60)]
    out = []
    for _ in range(n):
        centre = cand[int(rng.integers(len(cand)))]
        radius = float(rng.uniform(0.08, 0.2) * model.diameter)
        out.append((centre, radius, np.asarray(colours[int(rng.integers(len(colours)))])))
    return tuple(out)


def _lights(
    rng: np.random.Generator,
    *,
    key_elevation_deg: tuple[float, float] = (35, 80),
    key: tuple[float, float] = (0.55, 0.8),
) -> tuple[list[Light], float]:
    el = math.radians(rng.uniform(*key_elevation_deg))
    az = rng.uniform(0, 2 * math.pi)
    key_dir = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
    el2, az2 = math.radians(rng.uniform(20, 60)), az + math.pi + rng.uniform(-0.8, 0.8)
    fill_dir = (math.cos(el2) * math.cos(az2), math.cos(el2) * math.sin(az2), math.sin(el2))
    warm = rng.uniform(-0.06, 0.06)
    lights = [
        Light(key_dir, float(rng.uniform(*key)), (1.0 + warm, 1.0, 1.0 - warm), shadows=True),
        Light(fill_dir, float(rng.uniform(0.12, 0.25)), (1.0, 1.0, 1.0)),
    ]
    return lights, float(rng.uniform(0.22, 0.34))


def _occluder(
    ctx: SceneContext,
    rng: np.random.Generator,
    layout: SceneLayout,
    world_from_cam: np.ndarray,
    placed: list[Placement],
    scale: float,
) -> Placement | None:
    """With probability ``occlusion``, a box standing in front of a random object, as tall as the
    line of sight to that object's centre (±), shifted sideways: it hides part of the object."""
    annotated = [p for p in placed if p.annotated]
    if not layout.supports or not annotated or rng.random() >= ctx.occlusion:
        return None
    support = layout.supports[0]
    eye = world_from_cam[:3, 3]
    for _ in range(20):
        obj = annotated[int(rng.integers(len(annotated)))]
        centre = obj.world_from_obj[:3, :3] @ obj.model.center + obj.world_from_obj[:3, 3]
        reach = float(np.max(np.linalg.norm(obj.circles[:, :2] - centre[:2], axis=1) + obj.circles[:, 2]))
        horiz = eye[:2] - centre[:2]
        dist = float(np.linalg.norm(horiz))
        if dist < 1e-6:
            return None
        ahead, side = horiz / dist, np.array([-horiz[1], horiz[0]]) / dist
        depth = rng.uniform(0.3, 0.8) * scale
        width = rng.uniform(0.6, 1.2) * max(scale, reach)
        offset = reach + 0.5 * depth + rng.uniform(0.01, 0.08)
        if offset + 0.5 * depth > 0.8 * dist:
            continue
        xy = centre[:2] + ahead * offset + side * rng.uniform(-0.7, 0.7) * reach
        los = centre[2] + (offset / dist) * (eye[2] - centre[2]) - support.height
        height = float(np.clip(los * rng.uniform(0.85, 1.25), 0.02, 1.5))
        top = np.array([xy[0], xy[1], support.height + height])
        if np.linalg.norm(eye - top) < ctx.min_range_m + 0.05:  # not inside the sensor's blind zone
            continue
        verts, faces = _box_mesh((depth, width, height), (0.0, 0.0, 0.0))
        model = _mesh_model(verts, faces, rng.uniform(0.15, 0.85, 3), specular=0.15)
        world = np.eye(4)
        world[:3, :3] = se3.from_euler_xyz([0.0, 0.0, math.atan2(ahead[1], ahead[0])])
        world[:3, 3] = [xy[0], xy[1], support.height + height / 2]
        circles = footprint_circles((model.vertices @ world[:3, :3].T)[:, :2]) + np.array([xy[0], xy[1], 0.0])
        if any(_circles_overlap(circles, p.circles, 0.005) for p in placed):
            continue
        return Placement(model, world, annotated=False, circles=circles)
    return None


def _static_frame(
    *,
    distance: tuple[float, float],
    elevation_deg: tuple[float, float],
    azimuth_deg: tuple[float, float] = (0, 360),
    occluder_scale: float = 0.1,
    focus: float = 0.0,
) -> Callable[[SceneContext, SceneLayout, int, np.random.Generator], FrameSetup]:
    """Frames of a static arrangement: orbiting viewpoints and, with ``occlusion``, an occluder.

    ``focus`` is the probability of aiming at one random object instead of the target (close-ups).
    """

    def frame(ctx: SceneContext, layout: SceneLayout, im_id: int, rng: np.random.Generator) -> FrameSetup:
        annotated = [p for p in layout.placements if p.annotated]
        centres = np.array([p.world_from_obj[:3, :3] @ p.model.center + p.world_from_obj[:3, 3] for p in annotated])
        target, look = layout.target, centres
        if annotated and rng.random() < focus:
            pick = int(rng.integers(len(annotated)))
            target, look = centres[pick], centres[pick : pick + 1]
        pose = _orbit_camera(
            ctx, rng, target, look, distance=distance, elevation_deg=elevation_deg, azimuth_deg=azimuth_deg
        )
        placements = list(layout.placements)
        occ = _occluder(ctx, rng, layout, pose, placements, occluder_scale)
        if occ is not None:
            placements.append(occ)
        return FrameSetup(pose, _annotated_first(placements))

    return frame


def _annotated_first(placements: list[Placement]) -> list[Placement]:
    return [p for p in placements if p.annotated] + [p for p in placements if not p.annotated]


def _world_from_base(x: float, y: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = se3.from_euler_xyz_deg([0.0, 0.0, yaw_deg])
    out[:3, 3] = [x, y, 0.0]
    return out


def _centroid(placements: list[Placement], fallback: Sequence[float]) -> np.ndarray:
    pts = [p.world_from_obj[:3, :3] @ p.model.center + p.world_from_obj[:3, 3] for p in placements if p.annotated]
    return np.mean(pts, axis=0) if pts else np.asarray(fallback, dtype=np.float64)
