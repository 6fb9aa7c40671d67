"""Materials of every rendered pixel: albedo, shading normals and specular parameters."""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np

from posekit.datasets.albedo import barycentric_weights, surface_rgb
from posekit.datasets.synth.background import _Background
from posekit.datasets.synth.camera import _ray_tables, _RayTables
from posekit.datasets.synth.scene import Placement
from posekit.datasets.synth.state import _Maps
from posekit.datasets.textures import apply_residue, corner_normals, vertex_rgb
from posekit.lazy import lazy_module
from posekit.types import CameraIntrinsics, ObjectModel

cv2 = lazy_module("cv2")

_FLAT_SHADED: weakref.WeakKeyDictionary[ObjectModel, bool] = weakref.WeakKeyDictionary()
_UNIFORM_RGB: weakref.WeakKeyDictionary[ObjectModel, np.ndarray | None] = weakref.WeakKeyDictionary()


def _flat_shaded(model: ObjectModel) -> bool:
    """Whether every face corner's shading normal is the face's own normal (boxes, plates' flat
    parts meshed apart): then the geometric normal is the shading normal (cached per model)."""
    cached = _FLAT_SHADED.get(model)
    if cached is None:
        tri = model.vertices[model.faces]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        unit = cross / np.maximum(np.linalg.norm(cross, axis=1, keepdims=True), 1e-300)
        cached = bool(np.all(np.abs(corner_normals(model) - unit[:, None, :]) < 1e-9))
        _FLAT_SHADED[model] = cached
    return cached


def _uniform_rgb(model: ObjectModel) -> np.ndarray | None:
    """(3,) float32 colour of an untextured model whose vertices all have it, else None (cached per model)."""
    if model in _UNIFORM_RGB:
        return _UNIFORM_RGB[model]
    rgb = vertex_rgb(model)
    uniform = model.texture is None and len(rgb) and bool(np.all(rgb == rgb[0]))
    out = rgb[0].copy() if uniform else None
    _UNIFORM_RGB[model] = out
    return out


def fill_materials(
    background: _Background,
    maps: _Maps,
    objs: Any,
    places: list[Placement],
    poses: list[np.ndarray],
    world_from_cam: np.ndarray,
    intr: CameraIntrinsics,
) -> None:
    """Fill albedo, shading normals and specular parameters of every hit pixel of ``maps``.

    The background is textured at every pixel its cast hits (objects overwrite theirs), which
    avoids gathering the background pixels when it fills the view. Object pixels are grouped
    by instance with one stable sort; their colours (texture or vertex colours) and shading normals
    are interpolated with the renderer's barycentric coordinates.
    """
    _background_materials(background, maps, world_from_cam, intr)
    obj_px = np.flatnonzero(maps.instance >= 0)
    if not len(obj_px):
        return
    if not maps.albedo.flags.writeable:
        maps.albedo = np.array(maps.albedo)
    inst = maps.instance[obj_px]
    order = np.argsort(inst.astype(np.int16 if len(places) < 32768 else np.int32), kind="stable")
    obj_px = obj_px[order]
    counts = np.bincount(inst, minlength=len(places))
    ends = np.cumsum(counts)
    faces = objs.face.reshape(-1)
    uv = objs.uv.reshape(-1, 2)
    tables = _ray_tables(intr)
    shade_n = None
    for i in np.flatnonzero(counts):
        idx = obj_px[ends[i] - counts[i] : ends[i]]
        maps.pixels[int(i)] = idx
        shade_n = _object_materials(maps, idx, places[i], poses[i], faces[idx], uv, tables, shade_n)
    if shade_n is not None:
        maps.shade_n = shade_n


def _background_materials(
    background: _Background, maps: _Maps, world_from_cam: np.ndarray, intr: CameraIntrinsics
) -> None:
    """Texture colours and specular parameters at every pixel the background cast hits."""
    n = intr.height * intr.width
    bg_hit = maps.bg_prim >= 0
    n_bg = int(np.count_nonzero(bg_hit))
    if n_bg:
        pixels: slice | np.ndarray = slice(None) if n_bg == n else np.flatnonzero(bg_hit)
        rgb, ks, shin = background.albedo(world_from_cam, intr, maps.bg_t, maps.bg_prim, pixels)
        if isinstance(pixels, slice):
            maps.albedo, maps.ks, maps.shin = rgb, ks, shin
        else:
            maps.albedo = np.array(maps.albedo)
            maps.albedo[pixels], maps.ks[pixels], maps.shin[pixels] = rgb, ks, shin


def _object_materials(
    maps: _Maps,
    idx: np.ndarray,
    place: Placement,
    pose: np.ndarray,
    face: np.ndarray,
    uv: np.ndarray,
    tables: _RayTables,
    shade_n: np.ndarray | None,
) -> np.ndarray | None:
    """Materials of one instance's pixels.

    Args:
        maps: the frame's buffers (written at ``idx``).
        idx: (k,) flat indices of the instance's visible pixels.
        place, pose: the instance and its (4, 4) ``cam_from_obj``.
        face: (k,) the face each pixel sees.
        uv: (H·W, 2) the renderer's barycentric coordinates (u, v) of every pixel.
        tables: the camera's ray tables.
        shade_n: (3, n) shading normals so far, or None while they equal the geometric normals.

    Returns:
        ``shade_n``, copied from the geometric normals on the first smooth-shaded instance.
    """
    model = place.model
    rot = pose[:3, :3]
    wts = barycentric_weights(uv[idx])
    col = _uniform_rgb(model)
    if col is None:  # the texture or the vertex colours, per pixel
        col = surface_rgb(model, face, wts)
    if place.residue:
        p_obj = (tables.rays_aos[idx].astype(np.float64) * maps.depth[idx, None] - pose[:3, 3]) @ rot
        col = apply_residue(np.broadcast_to(col, (len(idx), 3)), p_obj, place.residue)
    maps.albedo[idx] = col
    if not _flat_shaded(model):  # else the geometric normal is the shading normal
        n_obj = np.einsum("kc,kcd->kd", wts, corner_normals(model)[face]).astype(np.float32)
        n_cam = cv2.transform(n_obj.reshape(-1, 1, 3), rot).reshape(-1, 3).T  # (3, k)
        scale = np.float32(1.0) / np.maximum(np.sqrt(np.einsum("ck,ck->k", n_cam, n_cam)), np.float32(1e-12))
        np.negative(scale, out=scale, where=np.einsum("ck,ck->k", n_cam, maps.normals[:, idx]) < 0)
        if shade_n is None:
            shade_n = maps.normals.copy()
        shade_n[:, idx] = n_cam * scale
    mat = model.annotations.get("material", {})
    maps.ks[idx] = float(mat.get("specular", 0.3))
    maps.shin[idx] = float(mat.get("shininess", 30.0))
    if bool(mat.get("metallic", False)):
        maps.metal[idx] = True
    return shade_n
