"""Surface measures of a model: area-weighted centroid, centre of mass, solidity, uniform surface samples."""

from __future__ import annotations

import warnings
import weakref

import numpy as np

from posekit.errors import InputError
from posekit.lazy import lazy_module
from posekit.types import ObjectModel

trimesh = lazy_module("trimesh")


class MeshWarning(UserWarning):
    """A mesh property was approximated (for example the centroid of a non-watertight mesh)."""


def _triangles(model: ObjectModel) -> np.ndarray:
    """(M, 3, 3) triangle corners, metres."""
    if len(model.faces) == 0:
        raise InputError(f"model {model.obj_id}: the mesh has no faces")
    return model.vertices[model.faces]


def _face_areas(tris: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)


def surface_centroid(model: ObjectModel) -> np.ndarray:
    """(3,) area-weighted centroid of the surface, metres."""
    tris = _triangles(model)
    areas = _face_areas(tris)
    total = areas.sum()
    if total <= 0:
        raise InputError(f"model {model.obj_id}: the mesh has zero surface area")
    return (areas[:, None] * tris.mean(axis=1)).sum(axis=0) / total


def volume_centroid(model: ObjectModel) -> np.ndarray:
    """(3,) centre of mass of the solid (uniform density), metres.

    Uses trimesh's mass properties for a watertight mesh; for a mesh that is not watertight
    it warns (:class:`MeshWarning`) and returns the area-weighted surface centroid.
    """
    mesh = trimesh.Trimesh(vertices=model.vertices, faces=model.faces, process=True)
    if mesh.is_watertight and abs(mesh.volume) > 1e-12 * model.diameter**3:
        return np.asarray(mesh.center_mass, dtype=np.float64)
    warnings.warn(
        f"model {model.obj_id} ({model.name}): the mesh is not watertight; using the surface centroid",
        MeshWarning,
        stacklevel=2,
    )
    return surface_centroid(model)


_SOLIDITY: weakref.WeakKeyDictionary[ObjectModel, float | None] = weakref.WeakKeyDictionary()


def solidity(model: ObjectModel) -> float | None:
    """Volume over convex-hull volume, 0..1 (cached): ~1 for a carton or a can, small for a cup or a
    pitcher, whose opening shows a cavity; None when the mesh is not watertight (no volume)."""
    if model in _SOLIDITY:
        return _SOLIDITY[model]
    mesh = trimesh.Trimesh(vertices=model.vertices, faces=model.faces, process=True)
    out = None
    if mesh.is_watertight and abs(mesh.volume) > 1e-12 * model.diameter**3:
        out = float(min(1.0, abs(mesh.volume) / max(mesh.convex_hull.volume, 1e-300)))
    _SOLIDITY[model] = out
    return out


def sample_points(model: ObjectModel, n: int, rng: np.random.Generator | int) -> tuple[np.ndarray, np.ndarray]:
    """Sample the surface uniformly by area.

    Args:
        model: the model.
        n: number of points.
        rng: generator or seed; the same state gives the same points.

    Returns:
        points: (n, 3) metres; normals: (n, 3) unit — the interpolated vertex normals when the
        model has them, else the face normals.
    """
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if n < 0:
        raise InputError(f"sample_points: n must be ≥ 0, got {n}")
    tris = _triangles(model)
    areas = _face_areas(tris)
    total = areas.sum()
    if not total > 0:
        raise InputError(f"model {model.obj_id}: the mesh has zero surface area")
    face = gen.choice(len(tris), size=n, p=areas / total)
    u, v = gen.random(n), gen.random(n)
    flip = u + v > 1.0
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    w = np.stack([1.0 - u - v, u, v], axis=1)  # (n, 3) barycentric weights
    points = np.einsum("nk,nkd->nd", w, tris[face])
    face_n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])[face]
    normals = face_n
    if model.vertex_normals is not None:
        interp = np.einsum("nk,nkd->nd", w, model.vertex_normals[model.faces[face]])
        ok = np.linalg.norm(interp, axis=1) > 1e-9
        normals = np.where(ok[:, None], interp, face_n)
    return points, normals / np.linalg.norm(normals, axis=1, keepdims=True)
