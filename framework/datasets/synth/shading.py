"""Shading of a rendered frame: Lambertian + Blinn–Phong lights and soft cast shadows of the key light."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from posekit.datasets.synth.camera import _ray_tables
from posekit.datasets.synth.scene import Placement
from posekit.datasets.synth.state import _SKY, _Maps, _SceneState
from posekit.datasets.textures import Light, blinn_phong
from posekit.lazy import lazy_module, open3d
from posekit.types import CameraIntrinsics

cv2 = lazy_module("cv2")


def _world_scene(vertices: np.ndarray, faces: np.ndarray, places: Sequence[Placement]) -> Any:
    """A world-frame ``RaycastingScene`` of some background triangles and placed models (None if empty)."""
    o3d = open3d()

    verts = [np.asarray(vertices, dtype=np.float64).reshape(-1, 3)]
    tris = [np.asarray(faces, dtype=np.int64).reshape(-1, 3)]
    base = len(verts[0])
    for p in places:
        verts.append(p.model.vertices @ p.world_from_obj[:3, :3].T + p.world_from_obj[:3, 3])
        tris.append(p.model.faces + base)
        base += len(p.model.vertices)
    all_faces = np.concatenate(tris)
    if len(all_faces) == 0:
        return None
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.concatenate(verts).astype(np.float32)),
        o3d.core.Tensor.from_numpy(all_faces.astype(np.uint32)),
    )
    return scene


def shade(
    maps: _Maps,
    lights: Sequence[Light],
    ambient: float,
    view: np.ndarray,
    world_from_cam: np.ndarray,
    shadow: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Shaded colours (n, 3) float32 and the specular highlight (n,) of every pixel (:func:`blinn_phong`).

    Args:
        maps: the frame's buffers.
        lights: world-frame lights; ambient: the ambient level.
        view: (3, n) unit vectors towards the camera.
        world_from_cam: (4, 4) camera pose.
        shadow: ``light_world (3,) -> (n,)`` lit fraction for a light that casts shadows; None = no shadows.
    """
    everything = bool(maps.hit.all())
    hi = slice(None) if everything else np.flatnonzero(maps.hit)
    terms = []
    for light in lights:
        ldir = world_from_cam[:3, :3].T @ np.asarray(light.direction, dtype=np.float64)
        ldir /= np.linalg.norm(ldir)
        lit = None
        if light.shadows and shadow is not None:
            lit = shadow(np.asarray(light.direction))[hi]
        terms.append((ldir.astype(np.float32), light.intensity, np.asarray(light.color, dtype=np.float32), lit))
    rgb, highlight = blinn_phong(
        maps.albedo[hi],
        maps.shade_n[:, hi],
        view[:, hi],
        terms,
        ambient=ambient,
        specular=maps.ks[hi],
        shininess=maps.shin[hi],
        metallic=maps.metal[hi],
    )
    if everything:
        return rgb, highlight
    shaded = np.empty((len(maps.depth), 3), dtype=np.float32)
    shaded[:] = _SKY
    shaded[hi] = rgb
    spec = np.zeros(len(maps.depth), dtype=np.float32)
    spec[hi] = highlight
    return shaded, spec


def cast_shadow(
    state: _SceneState,
    maps: _Maps,
    places: list[Placement],
    world_from_cam: np.ndarray,
    light_world: np.ndarray,
    intr: CameraIntrinsics,
) -> np.ndarray:
    """(n,) float32 in 0..1: 1 = lit by the key light, 0 = in its shadow (soft, half resolution).

    Shadow rays leave every other pixel's surface point (lifted off it along the normal) towards
    the light; the static scene's BVH is built once per scene, the frame's extra placements' per frame.
    """
    o3d = open3d()

    static_ids = {id(p) for p in state.layout.placements}
    if state.shadow_scene is None:
        state.shadow_scene = _world_scene(state.background.vertices, state.background.faces, state.layout.placements)
    extra = [p for p in places if id(p) not in static_ids]
    scenes = [state.shadow_scene] + ([_world_scene(np.zeros((0, 3)), np.zeros((0, 3)), extra)] if extra else [])
    h, w = intr.height, intr.width
    h2, w2 = max(1, h // 2), max(1, w // 2)
    sub = (slice(0, 2 * h2, 2), slice(0, 2 * w2, 2))
    depth = maps.depth.reshape(h, w)[sub].reshape(-1)
    valid = np.flatnonzero(depth > 0)
    lit = np.ones(h2 * w2, dtype=np.float32)
    if len(valid):
        normals = maps.normals.reshape(3, h, w)[:, sub[0], sub[1]].reshape(3, -1)[:, valid]
        rays = _ray_tables(intr).half[:, valid]
        z = depth[valid]
        rays *= z
        normals *= np.float32(0.002) + np.float32(0.003) * z
        rays += normals  # (3, k) camera-frame ray origins, lifted off the surface
        q = np.empty((len(valid), 6), dtype=np.float32)
        for c in range(3):  # world frame, component by component (no BLAS call: see blinn_phong)
            rc = world_from_cam[c, :3].astype(np.float32)
            q[:, c] = rc[0] * rays[0] + rc[1] * rays[1] + rc[2] * rays[2] + np.float32(world_from_cam[c, 3])
        q[:, 3:] = (light_world / np.linalg.norm(light_world)).astype(np.float32)
        rays_t = o3d.core.Tensor.from_numpy(q)
        occluded = np.zeros(len(valid), dtype=bool)
        for scene in scenes:
            if scene is not None:
                occluded |= scene.test_occlusions(rays_t, tnear=1e-4).numpy().astype(bool)
        lit[valid[occluded]] = 0.0
    full = cv2.resize(lit.reshape(h2, w2), (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.GaussianBlur(full, (0, 0), sigmaX=1.0 + w / 640.0).reshape(-1)
