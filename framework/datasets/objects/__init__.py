"""The papers' objects as procedural meshes at their real sizes (metres).

Every builder returns an :class:`~posekit.types.ObjectModel` centred on its bounding box (the BOP
convention), with per-vertex colours, the symmetries its *geometry* has, and ``annotations``:

- ``paper``, ``category``; ``material`` (``specular``, ``shininess``, ``metallic``) for the renderer;
- ``up_axis``: the object-frame direction that points up when the object stands;
- ``grasp_points`` (tools, paper 001), ``keypoints`` + ``keypoint_names`` (brake plate, paper 002);
- ``appearance_symmetric``: False when the texture breaks the geometric symmetry.

The builders are deterministic; sizes come from the papers where they state them, else from
common real objects (``docs/methods/synthetic-data.md``).
"""

from __future__ import annotations

from posekit.datasets.objects.brake import BRAKE_PLATE_CORNERS, BRAKE_PLATE_THICKNESS, brake_plate
from posekit.datasets.objects.brake import _brake_outline as _brake_outline  # the plate's outline, for tests
from posekit.datasets.objects.library import LIBRARY, PAPER_OBJECTS, get_object, object_names
from posekit.datasets.objects.meshes import rotation_symmetries, triangulate_polygon
from posekit.datasets.objects.parts import chair_back, chair_leg, chair_seat
from posekit.datasets.objects.tools import tool_black, tool_green, tool_yellow

__all__ = [
    "BRAKE_PLATE_CORNERS",
    "BRAKE_PLATE_THICKNESS",
    "LIBRARY",
    "PAPER_OBJECTS",
    "brake_plate",
    "chair_back",
    "chair_leg",
    "chair_seat",
    "get_object",
    "object_names",
    "rotation_symmetries",
    "tool_black",
    "tool_green",
    "tool_yellow",
    "triangulate_polygon",
]
