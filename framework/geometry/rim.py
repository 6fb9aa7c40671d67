"""The open rim of tableware (a plate, bowl or cup), as a circle in the object frame (+z up)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Rim", "band_reach_m", "rim_of_box", "rim_of_mesh"]


@dataclass(frozen=True)
class Rim:
    """The rim circle, object frame, m: centre (3,) at the rim's height, radius (wall middle), object height."""

    centre: np.ndarray
    radius_m: float
    height_m: float

    def to_dict(self) -> dict[str, Any]:
        return {"centre": self.centre.tolist(), "radius": self.radius_m, "height": self.height_m}

    @staticmethod
    def from_dict(doc: Mapping[str, Any]) -> Rim:
        return Rim(np.asarray(doc["centre"], dtype=float), float(doc["radius"]), float(doc["height"]))


def rim_of_box(size_m: np.ndarray, centre_obj: np.ndarray) -> Rim:
    """The rim as the top of the object's box: radius ½ · min(size_x, size_y) (a model-free estimate)."""
    centre = np.array([centre_obj[0], centre_obj[1], centre_obj[2] + 0.5 * size_m[2]])
    return Rim(centre, 0.5 * float(min(size_m[0], size_m[1])), float(size_m[2]))


def rim_of_mesh(vertices: np.ndarray, band_m: float = 0.002) -> Rim:
    """The rim from a mesh's vertices (N, 3), +z up: its top band's centre and mean radius.

    The centre is the middle of the band's x and y extents, so that a cup's handle (below the
    rim) does not move it; the mean radius of the band's inner and outer edges is the wall's middle.
    """
    top = vertices[:, 2].max()
    ring = vertices[vertices[:, 2] >= top - band_m]
    mid = 0.5 * (ring[:, :2].min(axis=0) + ring[:, :2].max(axis=0))
    radius = float(np.linalg.norm(ring[:, :2] - mid, axis=1).mean())
    return Rim(np.array([mid[0], mid[1], top]), radius, float(top - vertices[:, 2].min()))


def band_reach_m(vertices: np.ndarray, faces: np.ndarray, axis_xy: np.ndarray, z_lo: float, z_hi: float) -> float:
    """How far from the vertical axis through ``axis_xy`` (2,) the mesh's surface enters the slab z_lo ≤ z ≤ z_hi, m.

    ``vertices`` (N, 3) and ``faces`` (M, 3), object frame, +z up; 0 when no triangle meets the slab. Exact
    for the triangles: the distance from the axis is convex, so over a triangle's part inside the slab it
    peaks at a vertex inside the slab or where an edge crosses one of the slab's planes. A plate's edge
    pinch reads it to keep the lower finger, a slab above the support, out from under the lip.
    """
    v = np.asarray(vertices, dtype=float) - [axis_xy[0], axis_xy[1], 0.0]
    z = v[:, 2]
    reach = [np.hypot(v[:, 0], v[:, 1])[(z >= z_lo) & (z <= z_hi)]]
    edges = np.asarray(faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    a, b = v[edges[:, 0]], v[edges[:, 1]]
    dz = b[:, 2] - a[:, 2]
    for plane in (z_lo, z_hi):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (plane - a[:, 2]) / dz
        cross = (dz != 0) & (t >= 0) & (t <= 1)
        p = a[cross] + t[cross, None] * (b[cross] - a[cross])
        reach.append(np.hypot(p[:, 0], p[:, 1]))
    every = np.concatenate(reach)
    return float(every.max()) if every.size else 0.0
