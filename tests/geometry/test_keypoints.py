"""posekit.geometry.keypoints: projected model keypoints and the image angle of an object axis."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posekit.geometry.keypoints import image_angle_of_axis, image_angle_rad, project_model_keypoints
from posekit.geometry.se3 import from_euler_xyz_deg, make_transform
from posekit.types import CameraIntrinsics, ObjectModel

INTR = CameraIntrinsics(fx=600.0, fy=600.0, cx=319.5, cy=239.5, width=640, height=480)


def _model(keypoints: list[list[float]] | None) -> ObjectModel:
    mesh = trimesh.creation.box(extents=(0.1, 0.05, 0.01))
    annotations = {} if keypoints is None else {"keypoints": keypoints}
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces, annotations=annotations)


def test_keypoints_project_in_order() -> None:
    model = _model([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]])
    cam_from_obj = make_transform(np.eye(3), [0.0, 0.0, 0.6])
    uv = project_model_keypoints(model, cam_from_obj, INTR)
    np.testing.assert_allclose(uv, [[319.5, 239.5], [319.5 + 600 * 0.05 / 0.6, 239.5]])
    assert project_model_keypoints(_model(None), cam_from_obj, INTR) is None


@pytest.mark.parametrize("yaw", [-150.0, -30.0, 0.0, 45.0, 120.0])
def test_angle_conventions_agree(yaw: float) -> None:
    cam_from_obj = make_transform(from_euler_xyz_deg([0.0, 0.0, yaw]), [0.03, -0.02, 0.7])
    a = image_angle_rad(cam_from_obj, INTR, np.zeros(3))
    b = image_angle_of_axis(cam_from_obj, np.array([1.0, 0.0, 0.0]), np.zeros(3), INTR)
    assert a == pytest.approx(np.deg2rad(yaw), abs=1e-9)
    assert b == pytest.approx(a, abs=1e-9)
