"""Mesh helpers of the object library (pure functions, metres): primitives, extrusions, tubes, assembly."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from posekit.errors import InputError
from posekit.lazy import lazy_module
from posekit.types import ObjectModel

trimesh = lazy_module("trimesh")
spatial = lazy_module("scipy.spatial")

Color = tuple[float, float, float]

# colours (linear 0..1 RGB)
_WHITE: Color = (0.93, 0.93, 0.91)
_STEEL: Color = (0.62, 0.63, 0.65)
_DARK_STEEL: Color = (0.35, 0.36, 0.38)
_BLACK: Color = (0.06, 0.06, 0.06)
_WOOD: Color = (0.80, 0.64, 0.44)


@dataclass(frozen=True)
class _Part:
    """A watertight piece of a model with per-vertex colours (N, 3) in 0..1."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray


def _part(mesh: trimesh.Trimesh, color: Color | np.ndarray | Callable[[np.ndarray], np.ndarray]) -> _Part:
    """Wrap a mesh; ``color`` is one RGB, an (N, 3) array or a function of the (N, 3) vertices."""
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    if callable(color):
        cols = np.asarray(color(verts), dtype=np.float64)
    else:
        cols = np.broadcast_to(np.asarray(color, dtype=np.float64), verts.shape)
    return _Part(verts, np.asarray(mesh.faces, dtype=np.int64), np.array(cols, dtype=np.float64))


def _transform(
    mesh: trimesh.Trimesh, rot: np.ndarray | None = None, trans: Sequence[float] = (0, 0, 0)
) -> trimesh.Trimesh:
    mat = np.eye(4)
    if rot is not None:
        mat[:3, :3] = rot
    mat[:3, 3] = trans
    out = mesh.copy()
    out.apply_transform(mat)
    return out


def _rot(axis: str, angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


# a rotation taking the +z axis to +x (extrusions and revolutions are built along z)
_Z_TO_X = _rot("y", math.pi / 2)


def _box(size: Sequence[float], centre: Sequence[float] = (0, 0, 0)) -> trimesh.Trimesh:
    return _transform(trimesh.creation.box(extents=np.asarray(size, dtype=np.float64)), trans=centre)


def _revolve(profile_rz: Sequence[Sequence[float]], sections: int) -> trimesh.Trimesh:
    """Solid of revolution about +z of a closed (r, z) profile that starts and ends on the axis.

    Args:
        profile_rz: (n, 2) metres, counter-clockwise in the (r, z) half plane.
        sections: segments around the axis.
    """
    prof = np.asarray(profile_rz, dtype=np.float64)
    if abs(prof[0, 0]) > 1e-12 or abs(prof[-1, 0]) > 1e-12:
        raise InputError("revolve: the profile must start and end on the axis (r = 0)")
    mesh = trimesh.creation.revolve(prof, sections=sections)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _resample_ring(ring: np.ndarray, max_edge: float) -> np.ndarray:
    """Insert points so that no edge of the closed ring (n, 2) is longer than ``max_edge``."""
    out = []
    for a, b in zip(ring, np.roll(ring, -1, axis=0), strict=True):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / max_edge))
        out.append(a + (b - a) * (np.arange(n)[:, None] / n))
    return np.concatenate(out)


def _signed_area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def triangulate_polygon(
    outer: np.ndarray, holes: Sequence[np.ndarray] = (), *, max_edge: float
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate a polygon with holes (no shapely needed).

    The rings are resampled densely, triangulated by spatial.Delaunay and the triangles outside the
    polygon or inside a hole are dropped. The result is checked: its area must equal the polygon's.

    Args:
        outer: (n, 2) outer ring, metres.
        holes: (m, 2) rings inside it.
        max_edge: resampling step, metres (small against the polygon's features).

    Returns:
        vertices (V, 2) and counter-clockwise faces (F, 3).
    """
    from matplotlib.path import Path as PolygonPath  # 0.15 s of import, only for the mesh builders

    rings = [_resample_ring(np.asarray(outer, dtype=np.float64), max_edge)]
    rings += [_resample_ring(np.asarray(h, dtype=np.float64), max_edge) for h in holes]
    pts = np.concatenate(rings)
    simplices = spatial.Delaunay(pts).simplices
    centroids = pts[simplices].mean(axis=1)
    inside = PolygonPath(rings[0]).contains_points(centroids)
    for hole in rings[1:]:
        inside &= ~PolygonPath(hole).contains_points(centroids)
    faces = simplices[inside]
    a, b, c = pts[faces[:, 0]], pts[faces[:, 1]], pts[faces[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    faces = np.where((cross < 0)[:, None], faces[:, [0, 2, 1]], faces)
    want = abs(_signed_area(rings[0])) - sum(abs(_signed_area(h)) for h in rings[1:])
    got = 0.5 * float(np.abs(cross).sum())
    if abs(got - want) > 1e-6 * max(want, 1e-12):
        raise InputError(f"triangulate_polygon: area {got:.6g} m² differs from the polygon's {want:.6g} m²")
    return pts, faces


def _extrude(
    outer: np.ndarray, holes: Sequence[np.ndarray] = (), *, height: float, max_edge: float, z0: float | None = None
) -> trimesh.Trimesh:
    """Prism of a polygon with holes, from z = z0 to z0 + height (centred on z = 0 by default)."""
    verts2d, faces = triangulate_polygon(outer, holes, max_edge=max_edge)
    mesh = trimesh.creation.extrude_triangulation(verts2d, faces, height)
    mesh.apply_translation([0.0, 0.0, -0.5 * height if z0 is None else z0])
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _circle(radius: float, n: int, centre: Sequence[float] = (0, 0), phase: float = 0.0) -> np.ndarray:
    """(n, 2) counter-clockwise points on a circle."""
    ang = phase + 2 * math.pi * np.arange(n) / n
    return np.stack([centre[0] + radius * np.cos(ang), centre[1] + radius * np.sin(ang)], axis=1)


def _tube(path: np.ndarray, radius: float | Sequence[float], sections: int = 16) -> trimesh.Trimesh:
    """A closed tube of (elliptic) cross-section swept along an open path (n, 3), with flat caps."""
    path = np.asarray(path, dtype=np.float64)
    ry, rz = (radius, radius) if np.isscalar(radius) else radius  # type: ignore[misc]
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    ref = np.array([0.0, 1.0, 0.0]) if abs(tangents[0, 1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    ang = 2 * math.pi * np.arange(sections) / sections
    rings = []
    for t in tangents:
        n1 = ref - (ref @ t) * t
        n1 /= np.linalg.norm(n1)
        n2 = np.cross(t, n1)
        rings.append(np.cos(ang)[:, None] * ry * n1 + np.sin(ang)[:, None] * rz * n2)
    verts = (path[:, None, :] + np.asarray(rings)).reshape(-1, 3)
    n = len(path)
    faces = []
    for i in range(n - 1):
        for j in range(sections):
            a, b = i * sections + j, i * sections + (j + 1) % sections
            c, d = a + sections, b + sections
            faces += [[a, b, d], [a, d, c]]
    start, end = len(verts), len(verts) + 1
    verts = np.vstack([verts, path[0], path[-1]])
    for j in range(sections):
        faces.append([start, (j + 1) % sections, j])
        last = (n - 1) * sections
        faces.append([end, last + j, last + (j + 1) % sections])
    mesh = trimesh.Trimesh(verts, np.asarray(faces), process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def rotation_symmetries(
    axis: Sequence[float], order: int, *, offset: Sequence[float] = (0, 0, 0)
) -> tuple[np.ndarray, ...]:
    """The n-fold rotations (4, 4) about the line through ``offset`` along ``axis``, identity excluded."""
    ax = np.asarray(axis, dtype=np.float64)
    ax = ax / np.linalg.norm(ax)
    centre = np.asarray(offset, dtype=np.float64)
    out = []
    for k in range(1, order):
        ang = 2 * math.pi * k / order
        K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
        rot = np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * (K @ K)
        mat = np.eye(4)
        mat[:3, :3] = rot
        mat[:3, 3] = centre - rot @ centre
        out.append(mat)
    return tuple(out)


def _box_symmetries() -> tuple[np.ndarray, ...]:
    """The three 180° turns about x, y and z of a box with three different side lengths."""
    return tuple(np.diag([*d, 1.0]) for d in ((1, -1, -1), (-1, 1, -1), (-1, -1, 1)))


def _assemble(
    obj_id: int,
    name: str,
    parts: Sequence[_Part],
    *,
    symmetries_discrete: Sequence[np.ndarray] = (),
    continuous_axes: Sequence[Sequence[float]] = (),
    annotations: dict[str, Any] | None = None,
    points: dict[str, np.ndarray] | None = None,
) -> ObjectModel:
    """Concatenate the parts, move the frame to the bounding-box centre and build the model.

    Symmetries are given in the *centred* frame (the builders design them about the box centre).
    ``points`` (design-frame arrays of shape (..., 3)) are shifted with the frame and stored in the
    annotations under their keys; grasp points are passed in ``annotations`` and shifted too.
    """
    verts = np.concatenate([p.vertices for p in parts])
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    faces = np.concatenate([p.faces + off for p, off in zip(parts, offsets, strict=True)])
    colors = np.concatenate([p.colors for p in parts])
    centre = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
    verts = verts - centre
    ann: dict[str, Any] = dict(annotations or {})
    for key, value in (points or {}).items():
        ann[key] = np.asarray(value, dtype=np.float64) - centre
    if "grasp_points" in ann:
        ann["grasp_points"] = [
            {**g, "position": np.asarray(g["position"], dtype=np.float64) - centre,
             "normal": np.asarray(g["normal"], dtype=np.float64) / np.linalg.norm(g["normal"])}
            for g in ann["grasp_points"]
        ]  # fmt: skip
    cont = tuple({"axis": np.asarray(a, dtype=np.float64), "offset": np.zeros(3)} for a in continuous_axes)
    return ObjectModel.from_arrays(
        obj_id,
        verts,
        faces,
        name=name,
        vertex_colors=np.clip(np.rint(colors * 255.0), 0, 255).astype(np.uint8),
        symmetries_discrete=tuple(symmetries_discrete),
        symmetries_continuous=cont,
        annotations=ann,
    )


def _material(specular: float, shininess: float, metallic: bool = False) -> dict[str, Any]:
    return {"specular": float(specular), "shininess": float(shininess), "metallic": bool(metallic)}
