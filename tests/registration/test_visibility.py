"""Self-occlusion tests: a plate hidden behind another, by occlusion rays and by a render."""

from __future__ import annotations

import numpy as np
import trimesh

from posekit.registration import (
    LevelSamples,
    ModelSampleCache,
    render_visibility,
    self_occlusion_visibility,
    zbuffer_visibility,
)
from posekit.types import CameraIntrinsics, ObjectModel

INTR = CameraIntrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5, width=320, height=240)


def _two_plates() -> ObjectModel:
    """A 6 × 6 cm front plate and a 4 × 4 cm plate 5 cm behind it, both 1 cm thick (one mesh)."""
    front = trimesh.creation.box(extents=(0.06, 0.06, 0.01))
    back = trimesh.creation.box(extents=(0.04, 0.04, 0.01))
    back.apply_translation([0.0, 0.0, 0.05])
    mesh = trimesh.util.concatenate([front, back])
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)


def test_the_rear_plate_is_hidden() -> None:
    model = _two_plates()
    pts, nrm = ModelSampleCache(0, 4000).get(model)
    samples = LevelSamples.of(np.asarray(pts), np.asarray(nrm))
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 0.4]  # looking along +z: the front plate covers the rear one
    side = np.eye(4)
    side[:3, :3] = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])[:3, :3]
    side[:3, 3] = [0.0, 0.0, 0.4]  # seen edge-on: nothing hides the rear plate's facing side
    poses = np.stack([pose, side])
    rays = zbuffer_visibility(model, poses, samples, 0.01)
    assert rays.shape == (2, len(pts))
    rear_face = (pts[:, 2] < 0.0451) & (pts[:, 2] > 0.0449) & (nrm[:, 2] < -0.99)  # faces the camera, behind
    front_face = (pts[:, 2] < -0.0049) & (nrm[:, 2] < -0.99)
    assert rear_face.sum() > 50 and front_face.sum() > 50
    assert not rays[0, rear_face].any() and rays[0, front_face].all()
    away = nrm[:, 2] > 0.99
    assert rays[0, away].all()  # samples facing away are left to back-face culling
    render = render_visibility(model, poses, INTR, samples, 0.01)
    for b, cam_from_obj in enumerate(poses):
        rot, trans = cam_from_obj[:3, :3], cam_from_obj[:3, 3]
        facing = np.einsum("ni,ni->n", nrm @ rot.T, pts @ rot.T + trans) < 0
        assert np.mean(rays[b, facing] == render[b, facing]) > 0.95  # they differ only next to occluding edges
    np.testing.assert_array_equal(self_occlusion_visibility(model, poses, samples, INTR, 0.01), rays)
    np.testing.assert_array_equal(self_occlusion_visibility(model, poses, samples, INTR, 0.01, render=True), render)
