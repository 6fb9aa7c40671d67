"""Paper 001's objects: three hand tools (yellow hammer, green wrench, black screwdriver)."""

from __future__ import annotations

import math

import numpy as np

from posekit.datasets.objects.meshes import (
    _BLACK,
    _STEEL,
    _Z_TO_X,
    _assemble,
    _box,
    _circle,
    _extrude,
    _material,
    _part,
    _rot,
    _transform,
    rotation_symmetries,
)
from posekit.lazy import lazy_module
from posekit.types import ObjectModel

trimesh = lazy_module("trimesh")


def _handle_point(name: str, position: list[float], normal: list[float], width_m: float) -> dict[str, object]:
    """A parallel grasp point (design frame, metres) with its outward normal and the width across the fingers."""
    return {"name": name, "position": position, "normal": normal, "kind": "parallel", "width": width_m}


def tool_yellow(obj_id: int = 1) -> ObjectModel:
    """A claw hammer, 330 mm: yellow handle along x, steel head along y with a face and a claw."""
    handle = _transform(trimesh.creation.cylinder(radius=0.015, height=0.27, sections=32), _Z_TO_X, (-0.005, 0, 0))
    cap = _transform(trimesh.creation.cylinder(radius=0.016, height=0.012, sections=32), _Z_TO_X, (-0.146, 0, 0))
    head = _box((0.030, 0.060, 0.030), (0.140, 0.0, 0.0))
    face = _transform(
        trimesh.creation.cylinder(radius=0.0145, height=0.026, sections=32), _rot("x", math.pi / 2), (0.140, -0.043, 0)
    )
    claw_outline = np.array([[-0.014, 0.0], [0.014, 0.0], [0.006, 0.045], [-0.006, 0.045]])
    claw = _extrude(claw_outline, height=0.022, max_edge=0.005)
    claw = _transform(claw, _rot("z", math.radians(-8)), (0.140, 0.030, 0.0))
    # the round handle from above, below and both sides (lying), and the cap's end (standing on the head)
    grasp = [
        _handle_point("handle_top", [-0.06, 0.0, 0.015], [0.0, 0.0, 1.0], 0.03),
        _handle_point("handle_bottom", [-0.06, 0.0, -0.015], [0.0, 0.0, -1.0], 0.03),
        _handle_point("handle_side_pos_y", [-0.06, 0.015, 0.0], [0.0, 1.0, 0.0], 0.03),
        _handle_point("handle_side_neg_y", [-0.06, -0.015, 0.0], [0.0, -1.0, 0.0], 0.03),
        _handle_point("handle_end", [-0.152, 0.0, 0.0], [-1.0, 0.0, 0.0], 0.032),
    ]
    return _assemble(
        obj_id,
        "tool_yellow",
        [
            _part(handle, (0.95, 0.78, 0.05)),
            _part(cap, _BLACK),
            _part(head, _STEEL),
            _part(face, _STEEL),
            _part(claw, _STEEL),
        ],
        annotations={
            "paper": "001",
            "category": "hammer",
            "material": _material(0.5, 60.0),
            "up_axis": [-1.0, 0.0, 0.0],
            "grasp_points": grasp,
        },
    )


def tool_green(obj_id: int = 1) -> ObjectModel:
    """A combination wrench, 205 mm: flat steel bar with a green grip, open jaw at +x, ring at -x."""
    bar = _box((0.150, 0.018, 0.007))
    grip = _box((0.090, 0.024, 0.012), (-0.005, 0.0, 0.0))
    # open end: a C-shaped head with a 13 mm slot, turned 15° against the bar
    jaw_outline = np.array(
        [[-0.012, -0.016], [0.006, -0.018], [0.022, -0.012], [0.028, -0.0065], [0.008, -0.0065],
         [0.008, 0.0065], [0.028, 0.0065], [0.022, 0.012], [0.006, 0.018], [-0.012, 0.016]]
    )  # fmt: skip
    jaw = _transform(_extrude(jaw_outline, height=0.007, max_edge=0.003), _rot("z", math.radians(15)), (0.080, 0, 0))
    ring = _extrude(_circle(0.016, 40), [_circle(0.0075, 12)[::-1]], height=0.009, max_edge=0.003)
    ring = _transform(ring, trans=(-0.085, 0.0, 0.0))
    # the grip's middle from either flat face (lying), and from either edge across its 12 mm thickness (standing)
    grasp = [
        _handle_point("grip_top", [-0.005, 0.0, 0.006], [0.0, 0.0, 1.0], 0.024),
        _handle_point("grip_bottom", [-0.005, 0.0, -0.006], [0.0, 0.0, -1.0], 0.024),
        _handle_point("grip_edge_pos_y", [-0.005, 0.012, 0.0], [0.0, 1.0, 0.0], 0.012),
        _handle_point("grip_edge_neg_y", [-0.005, -0.012, 0.0], [0.0, -1.0, 0.0], 0.012),
    ]
    return _assemble(
        obj_id,
        "tool_green",
        [_part(bar, _STEEL), _part(grip, (0.10, 0.55, 0.20)), _part(jaw, _STEEL), _part(ring, _STEEL)],
        annotations={
            "paper": "001",
            "category": "wrench",
            "material": _material(0.6, 80.0, metallic=True),
            "up_axis": [1.0, 0.0, 0.0],
            "grasp_points": grasp,
        },
    )


def tool_black(obj_id: int = 1) -> ObjectModel:
    """A flat screwdriver, 225 mm along x: black hexagonal handle, steel shaft, flat blade.

    The hexagonal handle and the blade share a 180° turn about the shaft (paper 001 reports the
    black tool's roll angle as the hard one), which is declared as its only symmetry.
    """
    handle = _transform(
        _extrude(_circle(0.016, 6, phase=math.pi / 6), height=0.105, max_edge=0.004), _Z_TO_X, (-0.0575, 0, 0)
    )
    ferrule = _transform(trimesh.creation.cylinder(radius=0.006, height=0.012, sections=24), _Z_TO_X, (0.001, 0, 0))
    shaft = _transform(trimesh.creation.cylinder(radius=0.003, height=0.100, sections=24), _Z_TO_X, (0.055, 0, 0))
    blade_outline = np.array([[0.0, -0.003], [0.014, -0.0032], [0.014, 0.0032], [0.0, 0.003]])
    blade = _transform(_extrude(blade_outline, height=0.0014, max_edge=0.002), trans=(0.102, 0.0, 0.0))
    # the middle of each of the handle's six flats (normals at 30° + k·60° about x); fingers across the corners
    apothem = 0.016 * math.sqrt(3) / 2
    grasp = []
    for deg in (90, 270, 30, 150, 210, 330):
        normal = [0.0, math.cos(math.radians(deg)), math.sin(math.radians(deg))]
        position = [-0.06, apothem * normal[1], apothem * normal[2]]
        grasp.append(_handle_point(f"handle_flat_{deg}", position, normal, 0.032))
    return _assemble(
        obj_id,
        "tool_black",
        [_part(handle, _BLACK), _part(ferrule, _STEEL), _part(shaft, _STEEL), _part(blade, _STEEL)],
        symmetries_discrete=rotation_symmetries((1, 0, 0), 2),
        annotations={
            "paper": "001",
            "category": "screwdriver",
            "material": _material(0.45, 50.0),
            "up_axis": [1.0, 0.0, 0.0],
            "grasp_points": grasp,
        },
    )
