"""Paper 000's objects: three noodle cups that differ only in the label (97 mm top, 68 mm bottom, 105 mm tall)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from posekit.datasets.objects.meshes import _WHITE, Color, _assemble, _material, _part, _revolve
from posekit.types import ObjectModel

_NOODLE_TOP_R = 0.0485  # 97 mm across the top
_NOODLE_BOTTOM_R = 0.034  # 68 mm across the bottom
_NOODLE_H = 0.105
_NOODLE_VARIANTS: dict[str, tuple[Color, Color]] = {
    # label colour, print colour
    "cup_noodle": ((0.80, 0.08, 0.10), (0.95, 0.95, 0.92)),  # red band, white print
    "cup_noodle_curry": ((0.92, 0.62, 0.10), (0.35, 0.16, 0.05)),  # curry yellow, brown print
    "cup_noodle_seafood": ((0.10, 0.45, 0.70), (0.95, 0.85, 0.20)),  # sea blue, yellow print
}


def _noodle_profile() -> np.ndarray:
    """(r, z) profile: bottom recess, tapered wall (sampled every 3 mm), lid rim and flat lid."""
    side_z = np.linspace(0.004, _NOODLE_H - 0.004, 34)
    side_r = _NOODLE_BOTTOM_R + (_NOODLE_TOP_R - _NOODLE_BOTTOM_R) * (side_z - 0.004) / (_NOODLE_H - 0.008)
    bottom = [[0.0, 0.003], [0.028, 0.003], [0.031, 0.0], [_NOODLE_BOTTOM_R - 0.0015, 0.0], [_NOODLE_BOTTOM_R, 0.002]]
    # the lid is sampled in rings (every 2.5 mm) so that its print has vertices to carry it
    lid = [[r, _NOODLE_H] for r in np.arange(0.045, 0.0, -0.0025)]
    rim = [[_NOODLE_TOP_R + 0.0012, _NOODLE_H - 0.004], [_NOODLE_TOP_R + 0.0012, _NOODLE_H], *lid, [0.0, _NOODLE_H]]
    return np.concatenate([bottom, np.stack([side_r, side_z], axis=1), rim])


def _noodle_label(label: Color, ink: Color) -> Callable[[np.ndarray], np.ndarray]:
    """Vertex colours of the printed cup: a coloured band with an asymmetric "logo" and lid print."""
    label_c, ink_c, white = np.asarray(label), np.asarray(ink), np.asarray(_WHITE)
    # fixed "letters": angular intervals (degrees) and height ranges (fraction of the height)
    letters = [(18, 34), (40, 52), (58, 80), (86, 96), (102, 118)]

    def colour(verts: np.ndarray) -> np.ndarray:
        theta = np.degrees(np.arctan2(verts[:, 1], verts[:, 0])) % 360.0
        h = verts[:, 2] / _NOODLE_H
        out = np.broadcast_to(white, verts.shape).copy()
        band = (h > 0.18) & (h < 0.86)
        out[band] = label_c
        logo = np.zeros(len(verts), dtype=bool)
        for a0, a1 in letters:
            logo |= (theta >= a0) & (theta < a1) & (h > 0.42) & (h < 0.66)
        out[logo] = ink_c
        stripe = (theta > 190) & (theta < 320) & (h > 0.26) & (h < 0.32)
        out[stripe] = ink_c
        lid = verts[:, 2] > _NOODLE_H - 1e-6
        r = np.hypot(verts[:, 0], verts[:, 1])
        out[lid & (r > 0.03) & (r < 0.04)] = label_c
        out[lid & (r < 0.02) & (theta < 120)] = ink_c  # print on the lid, off-centre in angle
        return out

    return colour


def _noodle_cup(name: str) -> Callable[[int], ObjectModel]:
    label, ink = _NOODLE_VARIANTS[name]

    def build(obj_id: int = 1) -> ObjectModel:
        mesh = _revolve(_noodle_profile(), sections=128)
        return _assemble(
            obj_id,
            name,
            [_part(mesh, _noodle_label(label, ink))],
            continuous_axes=[(0.0, 0.0, 1.0)],
            annotations={
                "paper": "000",
                "category": "noodle_cup",
                "material": _material(0.35, 30.0),
                "up_axis": [0.0, 0.0, 1.0],
                "appearance_symmetric": False,
            },
        )

    return build
