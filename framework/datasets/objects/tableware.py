"""Paper 003's objects: plates, bowls and cups as solids of revolution (cups with a handle)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from posekit.datasets.objects.meshes import Color, _assemble, _material, _part, _revolve, _tube
from posekit.geometry.rim import rim_of_mesh
from posekit.lazy import lazy_module
from posekit.types import ObjectModel

trimesh = lazy_module("trimesh")


def _plate_profile(radius: float, height: float, thickness: float = 0.004) -> np.ndarray:
    foot = 0.55 * radius
    well = 0.62 * radius
    top = thickness + 0.002
    return np.array(
        [[0.0, 0.002], [foot - 0.004, 0.002], [foot - 0.002, 0.0], [foot + 0.002, 0.0], [foot + 0.005, 0.004],
         [radius - 0.004, height - 0.002], [radius, height], [radius - 0.003, height], [well + 0.003, top + 0.001],
         [well - 0.004, top], [0.0, top]]
    )  # fmt: skip


def _bowl_profile(radius: float, height: float, foot_r: float, wall: float = 0.004) -> np.ndarray:
    foot_h = 0.006
    ang = np.linspace(0.0, math.pi / 2, 12)
    # outer wall: quarter ellipse from (foot_r, foot_h) to (radius, height)
    outer = np.stack([foot_r + (radius - foot_r) * np.sin(ang), height - (height - foot_h) * np.cos(ang)], axis=1)
    inner_r, inner_bottom = radius - wall, foot_h + wall
    inner = np.stack(
        [(inner_r - 0.6 * foot_r) * np.sin(ang) + 0.6 * foot_r, height - (height - inner_bottom) * np.cos(ang)], axis=1
    )[::-1]
    foot = [[0.0, 0.002], [foot_r - 0.006, 0.002], [foot_r - 0.004, 0.0], [foot_r, 0.0]]
    return np.concatenate([foot, outer[1:], [[radius - wall, height]], inner[1:], [[0.0, inner_bottom]]])


def _cup_profile(
    top_r: float, bottom_r: float, height: float, wall: float = 0.003, bottom: float = 0.006
) -> np.ndarray:
    z = np.linspace(0.002, height, 10)
    outer_r = bottom_r + (top_r - bottom_r) * (z / height)
    inner_z = np.linspace(height, bottom, 10)
    inner_r = bottom_r - wall + (top_r - bottom_r) * (inner_z / height)
    return np.concatenate(
        [[[0.0, 0.0], [bottom_r - 0.002, 0.0]], np.stack([outer_r, z], axis=1), np.stack([inner_r, inner_z], axis=1),
         [[0.0, bottom]]]
    )  # fmt: skip


def _handle(top_r: float, bottom_r: float, height: float, reach: float) -> trimesh.Trimesh:
    """A C-shaped handle on the +x side of a cup: an elliptic tube whose ends sink into the wall."""
    ang = np.linspace(-math.pi / 2, math.pi / 2, 25)
    z = 0.52 * height + 0.30 * height * np.sin(ang)
    wall_r = bottom_r + (top_r - bottom_r) * z / height
    path = np.stack([wall_r - 0.0015 + reach * np.cos(ang), np.zeros_like(ang), z], axis=1)
    return _tube(path, (0.0045, 0.0035), sections=14)


def _tableware(
    name: str,
    kind: str,
    profile: np.ndarray,
    color: Color,
    *,
    handle: tuple[float, float, float, float] | None = None,
    sections: int = 64,
) -> Callable[[int], ObjectModel]:
    def build(obj_id: int = 1) -> ObjectModel:
        parts = [_part(_revolve(profile, sections), color)]
        if handle is not None:
            parts.append(_part(_handle(*handle), color))
        model = _assemble(
            obj_id,
            name,
            parts,
            continuous_axes=[] if handle is not None else [(0.0, 0.0, 1.0)],
            annotations={
                "paper": "003",
                "category": kind,
                "material": _material(0.55, 70.0),
                "up_axis": [0.0, 0.0, 1.0],
            },
        )
        rim = rim_of_mesh(model.vertices).to_dict()  # graspers.rim reads it (a handle hides the box's rim)
        return dataclasses.replace(model, annotations={**model.annotations, "rim": rim})

    return build
