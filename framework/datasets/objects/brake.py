"""Paper 002's object: the 8 mm steel backing plate of a brake pad (§ 6), with its PnP keypoints."""

from __future__ import annotations

import math

import numpy as np

from posekit.datasets.objects.meshes import _assemble, _circle, _extrude, _material, _part
from posekit.types import ObjectModel

#: Outline corners of the brake plate (x, y) in metres: bottom-left, bottom-right, top-right, top-left.
BRAKE_PLATE_CORNERS = np.array([[-0.075, -0.028], [0.075, -0.028], [0.062, 0.018], [-0.062, 0.018]])
BRAKE_PLATE_THICKNESS = 0.008


def _brake_outline() -> np.ndarray:
    """(n, 2) counter-clockwise outline: straight bottom edge with a notch, slanted ends, arched top."""
    bl, br, tr, tl = BRAKE_PLATE_CORNERS
    notch = np.array([[0.044, -0.028], [0.044, -0.022], [0.056, -0.022], [0.056, -0.028]])
    # top arch from tr to tl through (0, 0.028): a circular arc
    sag = 0.028 - tr[1]
    half = tr[0]
    radius = (half**2 + sag**2) / (2 * sag)
    cy = 0.028 - radius
    a0, a1 = math.atan2(tr[1] - cy, tr[0]), math.atan2(tl[1] - cy, tl[0])
    ang = np.linspace(a0, a1, 25)[1:-1]
    arch = np.stack([radius * np.cos(ang), cy + radius * np.sin(ang)], axis=1)
    return np.concatenate([[bl], notch, [br], [tr], arch, [tl]])


def brake_plate(obj_id: int = 1) -> ObjectModel:
    """The 8 mm steel backing plate of a brake pad (paper 002), 150 × 56 mm, not symmetric.

    A notch in the bottom edge and two holes of different sizes break every symmetry of the
    outline. Keypoints (on the top face, z = +4 mm): the four outline corners and the reference
    point at the centre of the top face.
    """
    holes = [_circle(0.005, 32, (-0.042, 0.002))[::-1], _circle(0.003, 24, (0.038, 0.006))[::-1]]
    mesh = _extrude(_brake_outline(), holes, height=BRAKE_PLATE_THICKNESS, max_edge=0.002)
    top = BRAKE_PLATE_THICKNESS / 2
    keypoints = np.array([[x, y, top] for x, y in BRAKE_PLATE_CORNERS] + [[0.0, 0.0, top]])
    return _assemble(
        obj_id,
        "brake_plate",
        [_part(mesh, (0.42, 0.43, 0.45))],
        annotations={
            "paper": "002",
            "category": "brake_plate",
            "material": _material(0.7, 25.0, metallic=True),
            "up_axis": [0.0, 0.0, 1.0],
            "keypoint_names": [
                "corner_bottom_left",
                "corner_bottom_right",
                "corner_top_right",
                "corner_top_left",
                "reference",
            ],
        },
        points={"keypoints": keypoints},
    )
