"""A 90 × 60 × 35 mm box 0.45 m in front of a wall, rendered at 320 × 240: the registration tests' scene."""

from __future__ import annotations

import numpy as np
import trimesh

from posekit.geometry.se3 import from_euler_xyz_deg, make_transform
from posekit.types import CameraIntrinsics, ObjectModel

INTR = CameraIntrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5, width=320, height=240)
GT = make_transform(from_euler_xyz_deg([25.0, -35.0, 10.0]), [0.005, -0.01, 0.45])
BOX = trimesh.creation.box(extents=(0.09, 0.06, 0.035))
MODEL = ObjectModel.from_arrays(1, BOX.vertices, BOX.faces)
WALL = (np.array([[-1, -1, 0.6], [1, -1, 0.6], [1, 1, 0.6], [-1, 1, 0.6]], float), np.array([[0, 1, 2], [0, 2, 3]]))
