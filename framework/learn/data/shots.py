"""Step 1 of the cut-and-paste generator: isolated object shots rendered from meshes, with masks and keypoints.

A shot is rendered by :class:`~posekit.geometry.render.ModelRenderer` (Open3D ray casting) at a
random view, distance and light, shaded like the synthetic scenes (vertex colours, smooth
corner normals, :func:`~posekit.datasets.textures.blinn_phong`), and cropped to its mask. Its
``scale`` converts shot pixels to pixels of the target camera at the shot's distance, so a
pasted object has the size it would have in that camera.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import trimesh

from posekit.datasets.objects import get_object, object_names
from posekit.datasets.shaded import shade_render, shot_lights
from posekit.datasets.textures import sensor_rgb
from posekit.geometry.keypoints import project_model_keypoints
from posekit.geometry.render import ModelRenderer
from posekit.learn.data.config import ShotConfig
from posekit.types import CameraIntrinsics, ObjectModel

__all__ = ["Shot", "distractor_models", "render_shots", "view_rotation"]

_FILL = 0.9  # share of a shot's side the object's projection may span
_KEYPOINT_DEPTH_TOL = (0.002, 0.02)  # self-occlusion tolerance: max(2 mm, 2 % of the diameter)


@dataclass(frozen=True, eq=False)
class Shot:
    """One isolated object, cropped to its mask.

    Attributes:
        rgb: (h, w, 3) uint8 RGB, 0 outside the mask (premultiplied by ``alpha``).
        alpha: (h, w) uint8, 255 on the object.
        keypoints: (K, 3) float32 ``(x px, y px, seen)`` in the crop, seen = 0 when the object
            hides the point itself; None without keypoint annotations.
        scale: target-camera px per shot px at the shot's distance; None for a photo.
    """

    rgb: np.ndarray
    alpha: np.ndarray
    keypoints: np.ndarray | None
    scale: float | None


def _perpendicular(axis: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to the unit vector ``axis``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    p = np.cross(axis, helper)
    return p / np.linalg.norm(p)


def view_rotation(up_axis: np.ndarray, max_tilt_deg: float, rng: np.random.Generator) -> np.ndarray:
    """(3, 3) ``cam_from_obj`` rotation of a random view at most ``max_tilt_deg`` from ``up_axis``.

    The direction towards the camera is uniform on the spherical cap around the up axis and the
    roll about the viewing ray is uniform, so 180° gives uniformly random rotations.
    """
    up = np.asarray(up_axis, dtype=np.float64)
    up = up / np.linalg.norm(up)
    cos_t = rng.uniform(math.cos(math.radians(max_tilt_deg)), 1.0)
    phi, roll = rng.uniform(0.0, 2.0 * math.pi, 2)
    a = _perpendicular(up)
    b = np.cross(up, a)
    sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
    towards_cam = cos_t * up + sin_t * (math.cos(phi) * a + math.sin(phi) * b)
    z = -towards_cam  # the camera looks along its +z, at the object
    p = _perpendicular(z)
    x = math.cos(roll) * p + math.sin(roll) * np.cross(z, p)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=0)  # rows: camera axes in the object frame = cam_from_obj


def _shot_keypoints(
    model: ObjectModel, cam_from_obj: np.ndarray, intr: CameraIntrinsics, depth: np.ndarray
) -> np.ndarray | None:
    """(K, 3) float32 ``(x, y, seen)`` of the model's keypoints in the render, or None without keypoints."""
    uv = project_model_keypoints(model, cam_from_obj, intr)
    if uv is None:
        return None
    finite = np.all(np.isfinite(uv), axis=1)  # a point behind the camera projects to NaN
    uv = np.where(finite[:, None], uv, -1e6)
    kps = np.asarray(model.annotations["keypoints"], dtype=np.float64).reshape(-1, 3)
    z = kps @ cam_from_obj[2, :3] + cam_from_obj[2, 3]
    h, w = depth.shape
    col = np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, w - 1)
    row = np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, h - 1)
    surface = depth[row, col]
    tol = max(_KEYPOINT_DEPTH_TOL[0], _KEYPOINT_DEPTH_TOL[1] * model.diameter)
    seen = finite & ((surface <= 0) | (z <= surface + tol))
    return np.concatenate([uv, seen[:, None]], axis=1).astype(np.float32)


def _render_shot(
    model: ObjectModel,
    rng: np.random.Generator,
    config: ShotConfig,
    *,
    lighting: bool,
    target_f_px: float,
    renderer: ModelRenderer,
) -> Shot | None:
    """One shot of ``model`` (None when the render is empty)."""
    radius = 0.5 * model.diameter
    distance = max(float(rng.uniform(*config.distance_m)), 2.0 * radius)
    size = config.size_px
    focal = 0.5 * _FILL * size * (distance - radius) / radius  # the nearest points project inside
    intr = CameraIntrinsics(fx=focal, fy=focal, cx=(size - 1) / 2.0, cy=(size - 1) / 2.0, width=size, height=size)
    pose = np.eye(4)
    up = np.asarray(model.annotations.get("up_axis", (0.0, 0.0, 1.0)), dtype=np.float64)
    pose[:3, :3] = view_rotation(up, config.max_tilt_deg, rng)
    pose[:3, 3] = np.array([0.0, 0.0, distance]) - pose[:3, :3] @ model.center
    lights, ambient = shot_lights(rng, lighting)
    out = renderer.render_scene(intr, [(model, pose)], uvs=True)
    mask = out.depth > 0
    if not mask.any():
        return None
    rgb = sensor_rgb(shade_render(model, out, intr, pose[:3, :3], lights, ambient), rng, noise=0.0)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    r0, r1 = max(rows[0] - 1, 0), min(rows[-1] + 2, size)
    c0, c1 = max(cols[0] - 1, 0), min(cols[-1] + 2, size)
    kps = _shot_keypoints(model, pose, intr, out.depth)
    if kps is not None:
        kps[:, 0] -= c0
        kps[:, 1] -= r0
    crop_mask = mask[r0:r1, c0:c1]
    crop_rgb = np.where(crop_mask[..., None], rgb[r0:r1, c0:c1], 0).astype(np.uint8)
    alpha = crop_mask.astype(np.uint8) * np.uint8(255)
    return Shot(np.ascontiguousarray(crop_rgb), alpha, kps, target_f_px / focal)


def render_shots(
    model: ObjectModel,
    n: int,
    rng: np.random.Generator,
    config: ShotConfig,
    *,
    lighting: bool = True,
    target_f_px: float = 554.0,
    renderer: ModelRenderer | None = None,
) -> list[Shot]:
    """``n`` shots of ``model`` at random views, distances and (when ``lighting``) lights.

    Args:
        model: the object (metres).
        n: number of shots.
        rng: their random stream.
        config: views, distances and render size.
        lighting: random lights per shot; False = one fixed studio light.
        target_f_px: focal length of the target camera, px (sets :attr:`Shot.scale`).
        renderer: the renderer (a fresh one by default, dropped afterwards).
    """
    renderer = renderer or ModelRenderer()
    shots: list[Shot] = []
    for _ in range(50 * n):
        if len(shots) == n:
            break
        shot = _render_shot(model, rng, config, lighting=lighting, target_f_px=target_f_px, renderer=renderer)
        if shot is not None:
            shots.append(shot)
    return shots


def _primitive(kind: str, rng: np.random.Generator) -> ObjectModel:
    """A random box, cylinder, sphere, cone or capsule of about 10 cm, in one or two colours."""
    size = rng.uniform(0.3, 1.0, 3) * 0.1
    if kind == "box":
        mesh = trimesh.creation.box(extents=size)
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=size[0] / 2, height=size[2], sections=32)
    elif kind == "cone":
        mesh = trimesh.creation.cone(radius=size[0] / 2, height=size[2], sections=32)
    elif kind == "capsule":
        mesh = trimesh.creation.capsule(radius=size[0] / 3, height=size[2], count=[16, 16])
    else:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0] / 2)
        mesh.apply_scale(size / size[0])
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    colours = rng.integers(20, 236, (2, 3))
    split = verts @ rng.normal(size=3) > rng.uniform(-0.02, 0.02) if rng.random() < 0.5 else np.ones(len(verts), bool)
    vertex_colors = np.where(split[:, None], colours[0], colours[1]).astype(np.uint8)
    material = {"specular": float(rng.uniform(0.0, 0.6)), "shininess": float(rng.uniform(5, 60)), "metallic": False}
    return ObjectModel.from_arrays(
        0,
        verts,
        np.asarray(mesh.faces),
        name=f"distractor_{kind}",
        vertex_colors=vertex_colors,
        annotations={"material": material},
    )


def distractor_models(exclude: Sequence[str], rng: np.random.Generator, *, library: bool, n: int) -> list[ObjectModel]:
    """``n`` distractor models: library objects whose names are not in ``exclude`` (when ``library``)
    and random primitives, alternately."""
    names = [name for name in object_names() if name not in set(exclude)] if library else []
    kinds = ("box", "cylinder", "sphere", "cone", "capsule")
    out = []
    for i in range(n):
        if names and i % 2 == 0:
            out.append(get_object(names[int(rng.integers(len(names)))]))
        else:
            out.append(_primitive(kinds[int(rng.integers(len(kinds)))], rng))
    return out
