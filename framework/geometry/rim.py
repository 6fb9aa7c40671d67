"""The open rim of tableware (a plate, bowl or cup), as a circle in the object frame (+z up)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Rim", "rim_of_box", "rim_of_mesh"]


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
