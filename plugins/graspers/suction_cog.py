"""Suction (or magnetic) cup at the centre of gravity, on the top face (paper 002, §1 and §6).

The cup point is the model's volume centroid moved along the top face's normal (the box face
most against gravity, else facing the camera) to the outermost surface; the approach runs along
the inward normal, with a pre-grasp ``approach_offset_m`` back. ``kind = "suction"``, ``width = 0``.
Rationale: docs/methods/002.md, ``graspers.suction_cog``.
"""

from __future__ import annotations

import warnings
import weakref

import numpy as np
from pydantic import Field

from posekit.geometry.frames import gravity_in_camera
from posekit.stages import Grasper, Models, StageParams
from posekit.types import Frame, Grasp, ObjectModel, PoseHypothesis

__all__ = ["SuctionCoGGrasper", "centre_of_gravity", "cup_point", "top_face_axis"]

#: The six outward face normals of a bounding box, model frame: +x, −x, +y, −y, +z, −z.
_FACES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)

_COG_CACHE: weakref.WeakKeyDictionary[ObjectModel, np.ndarray] = weakref.WeakKeyDictionary()
_CUP_CACHE: weakref.WeakKeyDictionary[ObjectModel, dict[int, np.ndarray]] = weakref.WeakKeyDictionary()


def centre_of_gravity(model: ObjectModel) -> np.ndarray:
    """(3,) volume centroid of the model (uniform density), model frame, metres (cached per model)."""
    cached = _COG_CACHE.get(model)
    if cached is None:
        from posekit.datasets.models import MeshWarning, volume_centroid

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MeshWarning)  # an open mesh falls back to the surface centroid
            cached = np.asarray(volume_centroid(model), dtype=np.float64)
        _COG_CACHE[model] = cached
    return cached


def top_face_axis(R_cam_obj: np.ndarray, up_cam: np.ndarray) -> int:
    """Index into the box faces (+x, −x, +y, −y, +z, −z): the face whose normal, rotated by ``R_cam_obj``
    into the camera frame, is most along ``up_cam`` (3,)."""
    return int(np.argmax(_FACES @ (R_cam_obj.T @ up_cam)))


def cup_point(model: ObjectModel, face: int) -> np.ndarray:
    """(3,) where the cup touches the top face ``face``: the CoG moved along the face normal to the
    outermost surface (model frame, metres; cached per model and face)."""
    per_model = _CUP_CACHE.setdefault(model, {})
    if face in per_model:
        return per_model[face]
    cog = centre_of_gravity(model)
    normal = _FACES[face]
    axis = face // 2
    box_face = model.bbox_min[axis] + (model.bbox_size[axis] if normal[axis] > 0 else 0.0)
    point = cog.copy()
    point[axis] = box_face
    try:
        import trimesh

        mesh = trimesh.Trimesh(model.vertices, model.faces, process=False)
        start = cog - normal * (model.diameter + 1e-3)  # from outside, through the whole part
        hits, _, _ = mesh.ray.intersects_location(start[None], normal[None], multiple_hits=True)
        if len(hits):
            point = hits[int(np.argmax(hits @ normal))]
    except Exception:  # no ray engine or a degenerate mesh: keep the box face
        pass
    per_model[face] = np.asarray(point, dtype=np.float64)
    return per_model[face]


class SuctionCoGGrasper(Grasper):
    """A suction / magnetic cup on the top face above the centre of gravity, approaching along its normal."""

    class Params(StageParams):
        approach_offset_m: float = Field(
            0.05, ge=0, description="pre-grasp distance back along the approach, m (not given in the paper)"
        )
        gravity_cam: tuple[float, float, float] | None = Field(
            None,
            description="gravity in the camera frame without extrinsics; None: the camera looks down (+z, §3)",
        )

    requires = frozenset({"mesh"})

    @staticmethod
    def contract_scene() -> object:
        """The brake plate sloped on a line 0.75 m under the camera, with extrinsics."""
        from posekit.testing.scenes import plate_contract_scene

        return plate_contract_scene()

    def plan(self, *, frame: Frame, poses: list[PoseHypothesis], models: Models) -> list[Grasp]:
        p = self.params
        if frame.base_from_cam is not None or p.gravity_cam is not None:
            up_cam = -gravity_in_camera(frame, p.gravity_cam or (0.0, 0.0, 1.0))
        else:
            up_cam = np.array([0.0, 0.0, -1.0])  # towards the camera
        out: list[Grasp] = []
        for pose in poses:
            model = models[pose.obj_id]
            out.append(self._plan_one(frame, pose, model, up_cam))
        return out

    def _plan_one(self, frame: Frame, pose: PoseHypothesis, model: ObjectModel, up_cam: np.ndarray) -> Grasp:
        cam_from_obj = pose.cam_from_obj
        R = cam_from_obj[:3, :3]
        face = top_face_axis(R, up_cam)
        normal_obj = _FACES[face]
        x_obj = np.eye(3)[(face // 2 + 1) % 3]  # the next axis in cyclic order
        z_obj = -normal_obj  # the approach, into the face
        obj_from_gripper = np.eye(4)
        obj_from_gripper[:3, :3] = np.stack([x_obj, np.cross(z_obj, x_obj), z_obj], axis=1)
        obj_from_gripper[:3, 3] = cup_point(model, face)
        cam_from_gripper = cam_from_obj @ obj_from_gripper
        approach = cam_from_gripper[:3, 2].copy()
        pre = cam_from_gripper.copy()
        pre[:3, 3] -= self.params.approach_offset_m * approach
        base_from_gripper = None if frame.base_from_cam is None else frame.base_from_cam @ cam_from_gripper
        # score: the pose's, times how squarely the cup meets the face from above
        score = pose.score * float(np.clip(-approach @ up_cam, 0.0, 1.0))
        return Grasp(
            obj_id=pose.obj_id,
            cam_from_gripper=cam_from_gripper,
            approach=approach,
            width=0.0,
            score=score,
            pre_grasp_cam_from_gripper=pre,
            kind="suction",
            base_from_gripper=base_from_gripper,
            obj_from_gripper=obj_from_gripper,
        )
