"""Paper 004's objects: chair parts and boards, ISO 4762 socket head screws and 1/4" driver bits."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from posekit.datasets.objects.meshes import (
    _DARK_STEEL,
    _STEEL,
    _WOOD,
    _assemble,
    _box,
    _box_symmetries,
    _circle,
    _extrude,
    _material,
    _part,
    _revolve,
    _transform,
    rotation_symmetries,
)
from posekit.lazy import lazy_module
from posekit.types import ObjectModel

trimesh = lazy_module("trimesh")


def _rounded_rect(width: float, depth: float, radius: float, n: int = 8) -> np.ndarray:
    pts = []
    for cx, cy, a0 in ((1, 1, 0.0), (-1, 1, 0.5), (-1, -1, 1.0), (1, -1, 1.5)):
        ang = math.pi * (a0 + 0.5 * np.arange(n + 1) / n)
        pts.append(
            np.stack(
                [cx * (width / 2 - radius) + radius * np.cos(ang), cy * (depth / 2 - radius) + radius * np.sin(ang)],
                axis=1,
            )
        )
    return np.concatenate(pts)


def _board(name: str, size: tuple[float, float, float]) -> Callable[[int], ObjectModel]:
    def build(obj_id: int = 1) -> ObjectModel:
        return _assemble(
            obj_id,
            name,
            [_part(_box(size), _WOOD)],
            symmetries_discrete=_box_symmetries(),
            annotations={
                "paper": "004",
                "category": "board",
                "material": _material(0.1, 10.0),
                "up_axis": [0.0, 0.0, 1.0],
            },
        )

    return build


def chair_leg(obj_id: int = 1) -> ObjectModel:
    """A tapered square chair leg, 450 mm: 40 × 40 mm at the top, 30 × 30 mm at the foot (4-fold)."""
    mesh = _box((0.04, 0.04, 0.45))
    verts = np.asarray(mesh.vertices).copy()
    foot = verts[:, 2] < 0
    verts[foot, :2] *= 0.75
    mesh = trimesh.Trimesh(verts, mesh.faces, process=False)
    return _assemble(
        obj_id,
        "chair_leg",
        [_part(mesh, _WOOD)],
        symmetries_discrete=rotation_symmetries((0, 0, 1), 4),
        annotations={
            "paper": "004",
            "category": "chair_leg",
            "material": _material(0.1, 10.0),
            "up_axis": [0.0, 0.0, 1.0],
        },
    )


def chair_seat(obj_id: int = 1) -> ObjectModel:
    """A 400 × 380 × 20 mm seat board with rounded corners (the three 180° turns of a box)."""
    mesh = _extrude(_rounded_rect(0.40, 0.38, 0.03), height=0.020, max_edge=0.01)
    return _assemble(
        obj_id,
        "chair_seat",
        [_part(mesh, _WOOD)],
        symmetries_discrete=_box_symmetries(),
        annotations={
            "paper": "004",
            "category": "chair_seat",
            "material": _material(0.1, 10.0),
            "up_axis": [0.0, 0.0, 1.0],
        },
    )


def chair_back(obj_id: int = 1) -> ObjectModel:
    """A 380 × 140 × 18 mm back rest with two 30 mm tenons on its lower edge (one 180° turn)."""
    board = _box((0.38, 0.018, 0.14))
    tenons = [_box((0.03, 0.010, 0.03), (x, 0.0, -0.085)) for x in (-0.15, 0.15)]
    return _assemble(
        obj_id,
        "chair_back",
        [_part(board, _WOOD)] + [_part(t, _WOOD) for t in tenons],
        symmetries_discrete=rotation_symmetries((0, 0, 1), 2, offset=(0.0, 0.0, 0.0)),
        annotations={
            "paper": "004",
            "category": "chair_back",
            "material": _material(0.1, 10.0),
            "up_axis": [0.0, 0.0, 1.0],
        },
    )


_ISO4762_HEAD = {3: 5.5, 4: 7.0, 5: 8.5}  # head diameter dk (mm) of ISO 4762 screws by thread size


def _screw(name: str, d: float, length: float) -> Callable[[int], ObjectModel]:
    """ISO 4762 socket head cap screw Md × length: head d high and as wide as the standard gives
    (5.5, 7 and 8.5 mm for M3, M4, M5; 1.6 d otherwise), hex socket 0.5 d across flats. Its
    ``tip`` annotation is the thread's end on the axis, and ``axis`` points from the head to it.

    The thread is modelled as rings (rotationally symmetric), so the hexagon socket sets the
    symmetry: six-fold about the axis.
    """

    def build(obj_id: int = 1) -> ObjectModel:
        pitch = 0.15 * d + 0.0002
        n = max(4, int(length / pitch))
        zs = np.linspace(0.0, length - 0.4 * d, 2 * n + 1)
        radii = np.where(np.arange(len(zs)) % 2 == 0, 0.5 * d, 0.41 * d)
        tip = [[0.0, -0.0], [0.35 * d, 0.0]]
        profile = np.concatenate(
            [tip, np.stack([radii, zs + 0.08 * d], axis=1)[1:], [[0.5 * d, length + 0.2 * d], [0.0, length + 0.2 * d]]]
        )
        shaft = _revolve(profile, sections=24)
        head_r = 0.5 * _ISO4762_HEAD.get(round(d * 1000), 1.6 * d * 1000) / 1000
        head_h, socket = d, 0.25 * d
        head_low = _transform(
            trimesh.creation.cylinder(radius=head_r, height=0.45 * head_h, sections=36),
            trans=(0, 0, length + 0.225 * head_h),
        )
        ring = _extrude(
            _circle(head_r, 36, phase=math.pi / 36),  # no vertex shared with the lower head
            [_circle(socket / math.cos(math.pi / 6), 6)[::-1]],
            height=0.55 * head_h,
            max_edge=0.0008,
            z0=length + 0.45 * head_h,
        )
        return _assemble(
            obj_id,
            name,
            [_part(shaft, _DARK_STEEL), _part(head_low, _DARK_STEEL), _part(ring, _DARK_STEEL)],
            symmetries_discrete=rotation_symmetries((0, 0, 1), 6),
            annotations={
                "paper": "004",
                "category": "screw",
                "material": _material(0.8, 60.0, metallic=True),
                "up_axis": [0.0, 0.0, 1.0],
                "size": {"thread_diameter_mm": d * 1000, "length_mm": length * 1000, "head_diameter_mm": 2000 * head_r},
                "axis": [0.0, 0.0, -1.0],  # head → tip (paper 004 §3.2)
            },
            points={"tip": np.zeros(3)},  # the thread's end, on the axis
        )

    return build


_HEX_SHANK_AF = 0.00635  # 1/4" hex shank across flats


def _bit(name: str, tip: str) -> Callable[[int], ObjectModel]:
    """A 25 mm 1/4" insert bit: hex shank (6.35 mm across flats) and a Phillips, slotted or hex tip.

    Its ``tip`` annotation is the centre of the tip's end face, and ``axis`` points from the hex
    holder end to it.
    """

    def build(obj_id: int = 1) -> ObjectModel:
        r_hex = _HEX_SHANK_AF / 2 / math.cos(math.pi / 6)
        shank = _extrude(_circle(r_hex, 6), height=0.016, max_edge=0.001, z0=0.0)
        neck = _transform(trimesh.creation.cylinder(radius=0.0022, height=0.004, sections=24), trans=(0, 0, 0.018))
        if tip == "phillips":  # a four-winged cross tapering to a point
            wing = np.arange(8) * math.pi / 4
            star = np.where((np.arange(8) % 2 == 0)[:, None], 0.0035, 0.0011) * np.stack(
                [np.cos(wing), np.sin(wing)], 1
            )
            head = _extrude(star, height=0.005, max_edge=0.0005, z0=0.020)
            verts = np.asarray(head.vertices).copy()
            scale = 1.0 - 0.8 * (verts[:, 2] - 0.020) / 0.005
            verts[:, :2] *= scale[:, None]
            head = trimesh.Trimesh(verts, head.faces, process=False)
            order, kind = 2, "bit_phillips"
        elif tip == "slot":  # a flat blade tapering in thickness
            head = _extrude(
                np.array([[-0.003, -0.0022], [0.003, -0.0022], [0.003, 0.0022], [-0.003, 0.0022]]),
                height=0.005,
                max_edge=0.001,
                z0=0.020,
            )
            verts = np.asarray(head.vertices).copy()
            verts[:, 1] *= 1.0 - 0.75 * (verts[:, 2] - 0.020) / 0.005
            head = trimesh.Trimesh(verts, head.faces, process=False)
            order, kind = 2, "bit_slot"
        else:  # hex key tip, aligned with the shank's hexagon
            head = _extrude(_circle(0.002 / math.cos(math.pi / 6), 6), height=0.005, max_edge=0.0008, z0=0.020)
            order, kind = 6, "bit_hex"
        return _assemble(
            obj_id,
            name,
            [_part(shank, _DARK_STEEL), _part(neck, _STEEL), _part(head, _STEEL)],
            symmetries_discrete=rotation_symmetries((0, 0, 1), order),
            annotations={
                "paper": "004",
                "category": kind,
                "material": _material(0.8, 60.0, metallic=True),
                "up_axis": [0.0, 0.0, 1.0],
                "axis": [0.0, 0.0, 1.0],  # hex holder end → tip (paper 004 §3.2)
            },
            points={"tip": np.array([0.0, 0.0, 0.025])},  # the tip's end face, on the axis
        )

    return build
