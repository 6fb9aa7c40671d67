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


def test_the_brake_plates_keypoints_are_mirror_symmetric_and_wind_one_way_face_up() -> None:
    from posekit.datasets.objects import brake_plate
    from posekit.geometry.keypoints import CAM_FROM_LOOKING_DOWN, keypoint_mirror, relabel_by_winding, signed_area

    plate = brake_plate(1)
    kps = np.asarray(plate.annotations["keypoints"]).reshape(-1, 3)
    mirror = keypoint_mirror(kps, plate.annotations["up_axis"])
    assert mirror is not None and mirror.permutation == (1, 0, 3, 2, 4) and mirror.polygon == (0, 1, 2, 3)
    intr = CameraIntrinsics(fx=900.0, fy=900.0, cx=639.5, cy=359.5, width=1280, height=720)
    rng = np.random.default_rng(0)
    for _ in range(20):  # any yaw, tilts up to 50°: the top face looks at the camera
        tilt = rng.uniform(-50, 50, 2)
        rot = CAM_FROM_LOOKING_DOWN @ from_euler_xyz_deg([tilt[0], tilt[1], rng.uniform(-180, 180)])
        uv = project_model_keypoints(plate, make_transform(rot, [0.02, -0.01, 0.75]), intr)
        assert np.sign(signed_area(uv[:4])) == mirror.image_sign
        np.testing.assert_allclose(relabel_by_winding(uv, mirror), uv)  # right as labelled
        np.testing.assert_allclose(relabel_by_winding(uv[list(mirror.permutation)], mirror), uv)  # mirrored: undone
    lopsided = kps.copy()
    lopsided[0, 0] -= 0.02  # one corner moved: no mirror maps the layout onto itself
    assert keypoint_mirror(lopsided) is None
