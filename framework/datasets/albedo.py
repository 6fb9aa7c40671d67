"""Surface colours of object models: the texture sampled at the interpolated uv, else vertex colours.

A point of face ``f`` with barycentric weights ``(w0, w1, w2)`` has the texture coordinates
``Σ w_k uv[faces[f, k]]``. Texture coordinates follow trimesh and OpenGL: u runs to the right
and v up across the image, 0..1 from edge to edge, so texel (i, j) of an (h, w) image has its
centre at ``u = (j + 0.5) / w``, ``v = 1 − (i + 0.5) / h``; lookups are bilinear and wrap around
(OpenGL's ``GL_REPEAT``). Models without a texture get their vertex colours interpolated
(:func:`~posekit.datasets.textures.vertex_rgb`, a muted colour from the id when they have none).

:func:`render_albedo` renders these colours at a pose (no lighting): what a person, or a check
of a pose against the colour image, compares with the camera's picture.
"""

from __future__ import annotations

import weakref
from typing import TYPE_CHECKING, Any

import numpy as np

from posekit.datasets.textures import remap_points, vertex_rgb
from posekit.types import CameraIntrinsics, ObjectModel

if TYPE_CHECKING:
    from posekit.geometry.render import ModelRenderer

__all__ = [
    "barycentric_weights",
    "has_colors",
    "render_albedo",
    "render_albedo_depth",
    "render_albedo_depth_batch",
    "surface_rgb",
    "texture_rgb",
]

_CORNER_RGB: weakref.WeakKeyDictionary[ObjectModel, np.ndarray] = weakref.WeakKeyDictionary()
_CORNER_UV: weakref.WeakKeyDictionary[ObjectModel, np.ndarray] = weakref.WeakKeyDictionary()


def barycentric_weights(bary_uv: np.ndarray) -> np.ndarray:
    """(k, 3) weights of a triangle's corners from the renderer's barycentric ``(u, v)`` (k, 2).

    Embree's convention (:class:`~posekit.geometry.render.RenderOutput`): ``p = (1 − u − v) v₀ + u v₁ + v v₂``.
    """
    u, v = bary_uv[:, 0], bary_uv[:, 1]
    return np.stack([1.0 - u - v, u, v], axis=1)


def texture_rgb(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear, wrap-around lookup of a texture at texture coordinates.

    Args:
        texture: (h, w, 3) uint8 RGB.
        uv: (k, 2) texture coordinates (u right, v up, 0..1 across the image, wrapping outside).

    Returns:
        (k, 3) float32 RGB 0..1; at a texel's centre, exactly that texel.
    """
    h, w = texture.shape[:2]
    uv = np.asarray(uv, dtype=np.float64)
    # fold into [0, 1) first: texel coordinates stay small, and the lookup wraps across the seam
    x = np.mod(uv[:, 0], 1.0) * w - 0.5
    y = (1.0 - np.mod(uv[:, 1], 1.0)) * h - 0.5  # v up, image rows down
    rgb = remap_points(texture, x.astype(np.float32), y.astype(np.float32)).astype(np.float32)
    rgb *= np.float32(1.0 / 255.0)
    return rgb


def _corner_rgb(model: ObjectModel) -> np.ndarray:
    """(M, 3, 3) float32 vertex colours 0..1 of each face corner (cached per model)."""
    cached = _CORNER_RGB.get(model)
    if cached is None:
        cached = np.ascontiguousarray(vertex_rgb(model)[model.faces])
        _CORNER_RGB[model] = cached
    return cached


def _corner_uv(model: ObjectModel) -> np.ndarray:
    """(M, 3, 2) float64 texture coordinates of each face corner of a textured model (cached per model)."""
    cached = _CORNER_UV.get(model)
    if cached is None:
        assert model.uv is not None
        cached = np.ascontiguousarray(model.uv[model.faces], dtype=np.float64)
        _CORNER_UV[model] = cached
    return cached


def surface_rgb(model: ObjectModel, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Colours of surface points given by their face and barycentric weights.

    Args:
        model: the object.
        face: (k,) face indices.
        bary: (k, 3) weights of the face's corners (:func:`barycentric_weights`), summing to 1.

    Returns:
        (k, 3) float32 RGB 0..1: the texture at the interpolated uv (:func:`texture_rgb`) when the
        model has one, else the interpolated vertex colours.
    """
    if model.texture is None:
        return np.asarray(np.einsum("kc,kcd->kd", bary, _corner_rgb(model)[face]), dtype=np.float32)
    uv = np.einsum("kc,kcd->kd", bary, _corner_uv(model)[face])
    return texture_rgb(model.texture, uv)


def has_colors(model: ObjectModel) -> bool:
    """Whether a model carries colours of its own (a texture or vertex colours)."""
    return model.texture is not None or model.vertex_colors is not None


def render_albedo(
    model: ObjectModel,
    cam_from_obj: Any,
    intrinsics: CameraIntrinsics,
    *,
    renderer: ModelRenderer | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The model's surface colours (:func:`surface_rgb`, unlit) rendered at a pose.

    Args:
        model: the object (metres).
        cam_from_obj: (4, 4) pose.
        intrinsics: camera.
        renderer: the renderer (its BVH cache); the process-wide one by default.

    Returns:
        rgb (H, W, 3) float32 0..1, 0 outside the silhouette, and the silhouette mask (H, W) bool.

    Raises:
        InputError: not a rigid pose, bad intrinsics or a mesh that cannot be rendered.
    """
    rgb, mask, _ = render_albedo_depth(model, cam_from_obj, intrinsics, renderer=renderer)
    return rgb, mask


def render_albedo_depth(
    model: ObjectModel,
    cam_from_obj: Any,
    intrinsics: CameraIntrinsics,
    *,
    renderer: ModelRenderer | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`render_albedo` and the rendered depth (H, W) float32 m (0 outside), from one ray cast."""
    rgb, mask, depth = render_albedo_depth_batch(model, np.asarray(cam_from_obj)[None], intrinsics, renderer=renderer)
    return rgb[0], mask[0], depth[0]


def render_albedo_depth_batch(
    model: ObjectModel,
    cam_from_objs: Any,
    intrinsics: CameraIntrinsics,
    *,
    renderer: ModelRenderer | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`render_albedo_depth` at B poses (B, 4, 4) with one ray cast: rgb (B, H, W, 3) float32,
    silhouettes (B, H, W) bool and depth (B, H, W) float32."""
    from posekit.geometry.render import default_renderer

    depth, face, uv = (renderer or default_renderer()).render_surface_batch(model, cam_from_objs, intrinsics)
    mask = face >= 0
    idx = np.flatnonzero(mask)
    rgb = np.zeros((mask.size, 3), dtype=np.float32)
    rgb[idx] = surface_rgb(model, face.reshape(-1)[idx], barycentric_weights(uv.reshape(-1, 2)[idx]))
    return rgb.reshape(*mask.shape, 3), mask, depth
