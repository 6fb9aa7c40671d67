"""Grocery items of the tabletop and shelf scenes: printed cartons and cans (YCB-like sizes) and a pitcher.

The cartons and cans are not declared symmetric: their shape nearly is (a box turned 180°, a can
turned about its axis), but their print is not, as in the BOP YCB-V models. The meat can's key and
the pitcher's handle break the shape's symmetry as well. Print is carried by vertex colours on
dense face grids (about 6 mm), so a label's edges show in the rendered colour image.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from posekit.datasets.objects.meshes import (
    _STEEL,
    _WHITE,
    Color,
    _assemble,
    _extrude,
    _material,
    _Part,
    _part,
    _revolve,
    _tube,
)
from posekit.datasets.objects.parts import _rounded_rect
from posekit.types import ObjectModel

#: A face's print: (u, v) in 0..1 across its two in-plane axes (k, 2) -> (k, 3) colours 0..1.
Print = Callable[[np.ndarray], np.ndarray]

_GRID_M = 0.006  # print resolution of the carton faces and can walls, m


def _rects(base: Color, *rects: tuple[float, float, float, float, Color]) -> Print:
    """A face of colour ``base`` with rectangles (u0, v0, u1, v1, colour), later ones on top."""

    def paint(uv: np.ndarray) -> np.ndarray:
        out = np.broadcast_to(np.asarray(base, dtype=np.float64), (len(uv), 3)).copy()
        for u0, v0, u1, v1, color in rects:
            inside = (uv[:, 0] >= u0) & (uv[:, 0] <= u1) & (uv[:, 1] >= v0) & (uv[:, 1] <= v1)
            out[inside] = color
        return out

    return paint


def _face_grid(size: np.ndarray, axis: int, sign: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One face of a box of ``size`` (3,) centred at 0: vertices (n, 3), outward faces (m, 3), uv (n, 2)."""
    b, c = [i for i in range(3) if i != axis]
    nb = max(2, math.ceil(size[b] / _GRID_M) + 1)
    nc = max(2, math.ceil(size[c] / _GRID_M) + 1)
    u, v = np.meshgrid(np.linspace(0.0, 1.0, nb), np.linspace(0.0, 1.0, nc), indexing="ij")
    verts = np.zeros((nb * nc, 3))
    verts[:, axis] = sign * size[axis] / 2
    verts[:, b] = (u.ravel() - 0.5) * size[b]
    verts[:, c] = (v.ravel() - 0.5) * size[c]
    idx = np.arange(nb * nc).reshape(nb, nc)
    a0, a1, a2, a3 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a0, a1, a2], 1), np.stack([a0, a2, a3], 1)])
    normal = np.cross(verts[faces[0, 1]] - verts[faces[0, 0]], verts[faces[0, 2]] - verts[faces[0, 0]])
    if normal[axis] * sign < 0:
        faces = faces[:, ::-1]
    return verts, faces, np.stack([u.ravel(), v.ravel()], axis=1)


def _carton(size: Sequence[float], prints: dict[str, Print]) -> _Part:
    """A closed box of ``size`` (x, y, z) with one print per face ("+x", "-x", "+y", "-y", "+z", "-z").

    The faces' grids share their edge vertices (a watertight surface); an edge vertex keeps the
    colour of the first face that has it.
    """
    ext = np.asarray(size, dtype=np.float64)
    verts, faces, colors = [], [], []
    offset = 0
    for axis, name in enumerate("xyz"):
        for sign in (1, -1):
            v, f, uv = _face_grid(ext, axis, sign)
            verts.append(v)
            faces.append(f + offset)
            colors.append(prints[f"{'+' if sign > 0 else '-'}{name}"](uv))
            offset += len(v)
    all_verts = np.concatenate(verts)
    _, first, inverse = np.unique(
        np.round(all_verts / 1e-7).astype(np.int64), axis=0, return_index=True, return_inverse=True
    )
    return _Part(all_verts[first], inverse.ravel()[np.concatenate(faces)], np.concatenate(colors)[first])


#: A patch of a can's label: (angle0°, angle1°, height0, height1, colour) in angle about the axis
#: and height fraction.
_Patch = tuple[float, float, float, float, Color]


def _can_label(bands: Sequence[tuple[float, float, Color]], patches: Sequence[_Patch] = ()) -> Print:
    """Can wall print from (z0, z1, colour) bands in height fraction, then patches on top (title
    letters, a medallion, the nutrition panel, a bar code: a real label's print runs all round)."""

    def paint(verts: np.ndarray) -> np.ndarray:
        z = verts[:, 2]
        h = (z - z.min()) / max(float(np.ptp(z)), 1e-9)
        out = np.broadcast_to(np.asarray(_STEEL), verts.shape).copy()
        for z0, z1, color in bands:
            out[(h >= z0) & (h <= z1)] = color
        theta = np.degrees(np.arctan2(verts[:, 1], verts[:, 0])) % 360.0
        for a0, a1, h0, h1, color in patches:
            out[(theta >= a0) & (theta <= a1) & (h >= h0) & (h <= h1)] = color
        return out

    return paint


def _can_profile(radius: float, height: float) -> np.ndarray:
    """(r, z) profile of a food can: rolled rims at both ends, a wall sampled every few mm."""
    wall_z = np.linspace(0.004, height - 0.004, max(3, math.ceil((height - 0.008) / 0.004)))
    rim = radius + 0.001
    wall = np.stack([np.full_like(wall_z, radius), wall_z], axis=1)
    bottom = [[0.0, 0.001], [radius - 0.004, 0.001], [rim, 0.0], [rim, 0.004]]
    top = [[rim, height - 0.004], [rim, height], [radius - 0.004, height - 0.001], [0.0, height - 0.001]]
    return np.concatenate([bottom, wall, top])


def _item(
    name: str, parts_fn: Callable[[], list[_Part]], category: str, material: dict
) -> Callable[[int], ObjectModel]:
    def build(obj_id: int = 1) -> ObjectModel:
        return _assemble(
            obj_id,
            name,
            parts_fn(),
            annotations={
                "paper": None,  # no paper's object: the cluttered tabletop and the shelf of printed boxes
                "category": category,
                "material": material,
                "up_axis": [0.0, 0.0, 1.0],
                "appearance_symmetric": False,
            },
        )

    build.__doc__ = f"The {name.replace('_', ' ')} ({category})."
    return build


_RED: Color = (0.75, 0.08, 0.07)
_YELLOW: Color = (0.95, 0.78, 0.12)
_BLUE: Color = (0.10, 0.25, 0.60)
_CREAM: Color = (0.93, 0.89, 0.76)
_GREY: Color = (0.45, 0.45, 0.47)


def _cereal_box() -> list[_Part]:
    """A cereal carton, 60 × 160 × 210 mm: red front with a yellow bowl panel and a white title, pale back."""
    front = _rects(_RED, (0.05, 0.72, 0.95, 0.92, _WHITE), (0.08, 0.10, 0.62, 0.55, _YELLOW))
    back = _rects(_CREAM, (0.1, 0.7, 0.9, 0.85, _BLUE), (0.1, 0.15, 0.45, 0.6, _GREY), (0.55, 0.15, 0.9, 0.6, _RED))
    side = _rects(_RED, (0.15, 0.3, 0.85, 0.6, _CREAM))
    lid = _rects(_RED)
    return [_carton((0.060, 0.160, 0.210), {"+x": front, "-x": back, "+y": side, "-y": side, "+z": lid, "-z": lid})]


def _sugar_box() -> list[_Part]:
    """A sugar carton, 38 × 89 × 175 mm: white with a yellow and blue band in front, small print at the back."""
    front = _rects(_WHITE, (0.0, 0.55, 1.0, 0.8, _YELLOW), (0.0, 0.45, 1.0, 0.55, _BLUE), (0.2, 0.1, 0.8, 0.3, _RED))
    back = _rects(_WHITE, (0.1, 0.6, 0.9, 0.9, _GREY), (0.1, 0.1, 0.5, 0.5, _BLUE))
    side = _rects(_WHITE, (0.0, 0.55, 1.0, 0.8, _YELLOW))
    lid = _rects(_WHITE)
    return [_carton((0.038, 0.089, 0.175), {"+x": front, "-x": back, "+y": side, "-y": side, "+z": lid, "-z": lid})]


def _gelatin_box() -> list[_Part]:
    """A gelatin carton, 85 × 73 × 28 mm (it lies flat): red top with a white logo, cream underside."""
    top = _rects(_RED, (0.1, 0.55, 0.6, 0.9, _WHITE), (0.65, 0.1, 0.95, 0.4, _YELLOW))
    bottom = _rects(_CREAM, (0.1, 0.1, 0.9, 0.4, _GREY))
    side = _rects(_RED)
    return [_carton((0.085, 0.073, 0.028), {"+x": side, "-x": side, "+y": side, "-y": side, "+z": top, "-z": bottom})]


def _meat_can() -> list[_Part]:
    """A potted-meat can, 97 × 50 × 82 mm, rounded corners, a key on the lid; blue label with an
    off-centre yellow panel in front and a white nutrition panel at the back."""
    outline = _rounded_rect(0.097, 0.050, 0.012, n=6)
    body = _extrude(outline, height=0.082, max_edge=0.006, z0=0.0)
    body = body.subdivide_to_size(max_edge=0.008)

    def label(verts: np.ndarray) -> np.ndarray:
        out = np.broadcast_to(np.asarray(_BLUE), verts.shape).copy()
        h = verts[:, 2] / 0.082
        out[(h < 0.08) | (h > 0.92)] = _STEEL
        x = verts[:, 0]
        out[(verts[:, 1] > 0.0) & (x > -0.038) & (x < 0.012) & (h > 0.35) & (h < 0.78)] = _YELLOW
        out[(verts[:, 1] < 0.0) & (x > 0.005) & (x < 0.040) & (h > 0.15) & (h < 0.55)] = _WHITE
        return out

    key_path = np.array([[0.030, 0.0, 0.0835], [0.042, 0.0, 0.0835], [0.050, 0.0, 0.088]])
    key = _tube(key_path, 0.0022, sections=8)
    return [_part(body, label), _part(key, _STEEL)]


def _soup_can() -> list[_Part]:
    """A soup can, 67 mm across, 101 mm tall: red upper and white lower label, white title letters
    on the red, a gold medallion, a grey nutrition panel and a black bar code on the white."""
    mesh = _revolve(_can_profile(0.0335, 0.101), sections=120)  # a vertex every 3° carries the print
    gold: Color = (0.85, 0.65, 0.15)
    letters = [(a, a + 14.0, 0.66, 0.84, _WHITE) for a in (0.0, 22.0, 44.0, 66.0)]
    patches = [*letters, (10.0, 50.0, 0.22, 0.45, gold), (150.0, 215.0, 0.12, 0.50, _GREY)]
    patches += [(a, a + 4.0, 0.15, 0.35, (0.05, 0.05, 0.05)) for a in (258.0, 267.0, 276.0, 285.0)]
    paint = _can_label([(0.06, 0.55, _WHITE), (0.55, 0.94, _RED)], patches)
    return [_part(mesh, paint)]


def _pitcher_profile() -> np.ndarray:
    """(r, z) of a plastic jug, 240 mm tall, 140 mm across the belly, 2.5 mm walls, open top."""
    z = np.linspace(0.0, 0.24, 25)
    outer = 0.055 + 0.015 * np.sin(np.pi * np.clip(z / 0.2, 0.0, 1.0))
    inner = outer - 0.0025
    return np.concatenate([[[0.0, 0.0]], np.stack([outer, z], 1), np.stack([inner, z], 1)[::-1][:-1], [[0.0, 0.0025]]])


def _pitcher() -> list[_Part]:
    """A pitcher (the cluttered table's large distractor): a blue jug with a handle."""
    jug = _revolve(_pitcher_profile(), sections=48)
    ang = np.linspace(-math.pi / 2, math.pi / 2, 17)
    path = np.stack([0.062 + 0.05 * np.cos(ang), np.zeros_like(ang), 0.13 + 0.07 * np.sin(ang)], axis=1)
    return [_part(jug, (0.20, 0.35, 0.70)), _part(_tube(path, 0.008, sections=10), (0.20, 0.35, 0.70))]


_PRINTED = _material(0.15, 12.0)
_TIN = _material(0.45, 40.0, metallic=True)

#: name → builder of the grocery items.
GROCERY: dict[str, Callable[[int], ObjectModel]] = {
    "cereal_box": _item("cereal_box", _cereal_box, "box", _PRINTED),
    "sugar_box": _item("sugar_box", _sugar_box, "box", _PRINTED),
    "gelatin_box": _item("gelatin_box", _gelatin_box, "box", _PRINTED),
    "meat_can": _item("meat_can", _meat_can, "can", _TIN),
    "soup_can": _item("soup_can", _soup_can, "can", _TIN),
    "pitcher": _item("pitcher", _pitcher, "pitcher", _material(0.3, 25.0)),
}

__all__ = ["GROCERY"]
