"""Shaded colour renders of one model: texture or interpolated vertex colours, smooth normals, Blinn–Phong.

Shared by the cut-and-paste shots (:mod:`posekit.learn.data.shots`) and the LINEMOD templates
(:mod:`posekit.features.linemod`): :func:`shot_lights` gives a fixed studio set-up or random
camera-frame lights, :func:`shade_render` turns a :class:`~posekit.geometry.render.RenderOutput`
(rendered with ``uvs=True``) into linear colours.
"""

from __future__ import annotations

import math

import numpy as np

from posekit.datasets.albedo import barycentric_weights, surface_rgb
from posekit.datasets.textures import Light, blinn_phong, corner_normals
from posekit.geometry.render import RenderOutput
from posekit.types import CameraIntrinsics, ObjectModel

__all__ = ["shade_render", "shot_lights"]


def shot_lights(rng: np.random.Generator | None, randomise: bool) -> tuple[list[Light], float]:
    """Camera-frame key and fill lights and the ambient level (random, or a fixed studio set-up).

    ``rng`` is only read when ``randomise`` is True.
    """
    if not randomise or rng is None:
        key = (math.radians(35.0), math.radians(-120.0), 0.7, 0.0)
        fill = (math.radians(50.0), math.radians(60.0), 0.18)
        ambient = 0.28
    else:
        key = (rng.uniform(0.0, 1.2), rng.uniform(0.0, 2 * math.pi), rng.uniform(0.5, 0.9), rng.uniform(-0.08, 0.08))
        fill = (rng.uniform(0.35, 1.2), key[1] + math.pi + rng.uniform(-0.8, 0.8), rng.uniform(0.08, 0.3))
        ambient = float(rng.uniform(0.15, 0.35))

    def direction(alpha: float, azimuth: float) -> tuple[float, float, float]:
        return (math.sin(alpha) * math.cos(azimuth), math.sin(alpha) * math.sin(azimuth), -math.cos(alpha))

    warm = float(key[3])
    lights = [
        Light(direction(key[0], key[1]), float(key[2]), (1.0 + warm, 1.0, 1.0 - warm)),
        Light(direction(fill[0], fill[1]), float(fill[2])),
    ]
    return lights, ambient


def shade_render(
    model: ObjectModel, out: RenderOutput, intr: CameraIntrinsics, rot: np.ndarray, lights: list[Light], ambient: float
) -> np.ndarray:
    """(H, W, 3) float32 linear colours of a render: surface colours (texture or vertex colours), smooth
    normals, Blinn–Phong.

    Args:
        model: the one model rendered (``out`` from ``render_scene(..., uvs=True)``).
        out: its render; pixels without a hit stay 0.
        intr: the render's camera.
        rot: (3, 3) the render's ``cam_from_obj`` rotation.
        lights: camera-frame lights (:func:`shot_lights`).
        ambient: ambient level.
    """
    h, w = out.depth.shape
    idx = np.flatnonzero(out.depth.reshape(-1) > 0)
    face = out.face.reshape(-1)[idx]
    assert out.uv is not None
    wts = barycentric_weights(out.uv.reshape(-1, 2)[idx])
    albedo = surface_rgb(model, face, wts)
    normals = np.einsum("kc,kcd->kd", wts, corner_normals(model)[face]) @ rot.T
    geometric = out.normals.reshape(-1, 3)[idx]
    normals *= np.where(np.einsum("kd,kd->k", normals, geometric) < 0, -1.0, 1.0)[:, None]
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    rows, cols = np.divmod(idx, w)
    rays = np.stack([(cols - intr.cx) / intr.fx, (rows - intr.cy) / intr.fy, np.ones(len(idx))], axis=0)
    view = -rays / np.linalg.norm(rays, axis=0, keepdims=True)
    material = model.annotations.get("material", {})
    terms = [
        (np.asarray(li.direction, np.float32), li.intensity, np.asarray(li.color, np.float32), None) for li in lights
    ]
    rgb, _ = blinn_phong(
        albedo,
        normals.T,
        view,
        terms,
        ambient=ambient,
        specular=np.float32(material.get("specular", 0.3)),
        shininess=np.float32(material.get("shininess", 30.0)),
        metallic=np.full(len(idx), bool(material.get("metallic", False))),
    )
    image = np.zeros((h * w, 3), dtype=np.float32)
    image[idx] = rgb
    return image.reshape(h, w, 3)
