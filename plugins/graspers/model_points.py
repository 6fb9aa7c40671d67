"""Grasp points defined on the model, moved by the estimated pose (paper 001, §VII).

Each grasp point of a model (models_info ``posekit.grasp_points``, or a side file written by
``posekit annotate grasp`` and named by ``grasp_file``) has a position and an outward surface
normal in the model frame. ``cam_from_obj`` moves both into the camera; the gripper approaches
against the normal ("the grasping orientation ... the direction of the point's normal vector")
with its TCP at the point, and the pre-grasp lies ``pregrasp_offset_m`` (10 cm) out along the
normal, from where the robot moves in a straight line to the point. Unreachable candidates are
dropped: approaches beyond ``max_approach_angle_deg`` from straight down (from under the table),
points or pre-grasps outside the workspace sphere (or refused by the ``posekit_grasp_reachability``
hook), and parallel grasps wider than the gripper. The rest are ranked by how vertical the
approach is: ``approach · gravity``, gravity from ``base_from_cam`` (the base's −z) as in
``graspers.principal_axis``, else ``gravity_cam``. Gripper +z is the approach, +x the closing
direction: the point's ``closing``, else across the model's principal axis (the tool's handle).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from posekit.errors import ConfigError, InputError
from posekit.geometry.frames import gravity_in_camera, robot_in_camera
from posekit.stages import Grasper, Models, ReachSettings, StageParams
from posekit.types import Frame, Grasp, ObjectModel, PoseHypothesis

__all__ = ["ModelPointsGrasper", "default_closing", "grasp_arrays"]


def default_closing(normals_obj: np.ndarray, points_obj: np.ndarray) -> np.ndarray:
    """(G, 3) unit closing directions across the model's principal axis, orthogonal to ``normals_obj: (G, 3)``.

    ``normal × e1`` with ``e1`` the first principal axis of ``points_obj: (N, 3)`` (fingers close
    across a handle); ``normal × e2`` where the normal runs along ``e1`` (a grasp on the handle's end).
    The sign makes the largest component positive (a parallel gripper is the same turned by 180°).
    """
    centred = points_obj - points_obj.mean(axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    across_e1 = np.cross(normals_obj, vecs[:, -1])
    across_e2 = np.cross(normals_obj, vecs[:, -2])
    use_e1 = np.linalg.norm(across_e1, axis=1) > 0.1  # normal more than ~6° off the principal axis
    closing = np.where(use_e1[:, None], across_e1, across_e2)
    closing /= np.linalg.norm(closing, axis=1, keepdims=True)
    biggest = np.abs(closing).argmax(axis=1)
    return closing * np.sign(closing[np.arange(len(closing)), biggest])[:, None]


def grasp_arrays(points: list[dict[str, Any]], model_points: np.ndarray) -> dict[str, np.ndarray]:
    """Stack parsed grasp points (metres, model frame) into arrays.

    Returns:
        ``position`` (G, 3), ``normal`` (G, 3) unit outward, ``closing`` (G, 3) unit and orthogonal
        to the normal, ``width`` (G,) metres (NaN: not given) and ``suction`` (G,) bool.
    """
    position = np.array([np.asarray(g["position"], dtype=np.float64) for g in points]).reshape(-1, 3)
    normal = np.array([np.asarray(g["normal"], dtype=np.float64) for g in points]).reshape(-1, 3)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    closing = default_closing(normal, model_points)
    given = np.array(["closing" in g for g in points])
    if given.any():
        closing[given] = np.array([np.asarray(g["closing"], dtype=np.float64) for g in points if "closing" in g])
    closing -= normal * np.sum(closing * normal, axis=1, keepdims=True)  # orthogonal to the approach
    closing /= np.linalg.norm(closing, axis=1, keepdims=True)
    width = np.array([float(g.get("width", np.nan)) for g in points])
    suction = np.array([g.get("kind", "parallel") == "suction" for g in points])
    return {"position": position, "normal": normal, "closing": closing, "width": width, "suction": suction}


class ModelPointsGrasper(Grasper):
    """Grasp points and normals annotated on the model, most vertical reachable approach first."""

    class Params(StageParams, ReachSettings):
        pregrasp_offset_m: float = Field(
            0.10, ge=0, description="pre-grasp distance out along the point's normal, m (paper 001 §VII: 10 cm)"
        )
        grasp_file: str | None = Field(
            None, description="side file of grasp points (posekit annotate grasp --out); overrides models_info's"
        )
        tcp_depth_m: float = Field(
            0.0, ge=0, description="TCP this far past the grasp point along the approach, m (0: at the point, §VII)"
        )
        max_width_m: float = Field(0.085, gt=0, description="the parallel gripper's maximum opening, m")
        clearance_m: float = Field(0.01, ge=0, description="opening beyond the grasp point's width, m")
        max_approach_angle_deg: float = Field(
            90.0, gt=0, le=180, description="approaches further than this from straight down are unreachable, degrees"
        )

    requires = frozenset({"mesh"})

    def __init__(self, params: StageParams | dict[str, Any] | None = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._file_points: dict[int, list[dict[str, Any]]] = {}
        if self.params.grasp_file is not None:  # read when the pipeline is built (posekit validate)
            from posekit.datasets.models.info import read_grasp_file

            path = Path(self.params.grasp_file)
            if not path.is_file():
                raise ConfigError(f"grasp file not found: {path}", node=type(self).__name__, field="params.grasp_file")
            self._file_points = read_grasp_file(path)

    @staticmethod
    def contract_scene() -> object:
        """The default contract box with a grasp point at the centre of each face."""
        from posekit.testing.scenes import default_scene

        scene = default_scene()
        box = scene.models[1]
        half = 0.5 * box.bbox_size
        points = []
        for axis, across in ((0, 1), (1, 0), (2, 1)):  # fingers across the narrower side of each face
            for sign in (1.0, -1.0):
                normal = np.zeros(3)
                normal[axis] = sign
                points.append({"position": box.center + normal * half[axis], "normal": normal,
                               "width": float(box.bbox_size[across])})  # fmt: skip
        model = dataclasses.replace(box, annotations={**box.annotations, "grasp_points": points})
        return dataclasses.replace(scene, models={1: model})

    def plan(self, *, frame: Frame, poses: list[PoseHypothesis], models: Models) -> list[Grasp]:
        p = self.params
        gravity = gravity_in_camera(frame, p.gravity_cam)
        robot = robot_in_camera(frame, p.robot_cam)
        out: list[Grasp] = []
        for pose in poses:
            out.extend(self._plan_one(frame, pose, models[pose.obj_id], gravity, robot))
        return out

    def grasp_points(self, model: ObjectModel) -> list[dict[str, Any]]:
        """The grasp points of ``model`` (metres, model frame): the grasp file's, else its models_info's."""
        points = self._file_points.get(model.obj_id) or model.annotations.get("grasp_points") or []
        if not points:
            source = f"in {self.params.grasp_file} or " if self.params.grasp_file else ""
            raise InputError(
                f"{type(self).__name__}: models[{model.obj_id}] ({model.name}): annotations.grasp_points: "
                f"no grasp points {source}in models_info (key 'posekit'); add them with `posekit annotate grasp`"
            )
        return list(points)

    def _plan_one(
        self, frame: Frame, pose: PoseHypothesis, model: ObjectModel, gravity: np.ndarray, robot: np.ndarray
    ) -> list[Grasp]:
        p = self.params
        g = grasp_arrays(self.grasp_points(model), model.vertices)
        R, t = pose.cam_from_obj[:3, :3], pose.cam_from_obj[:3, 3]
        approach = -g["normal"] @ R.T  # (G, 3): into the surface
        closing = g["closing"] @ R.T
        tcp = g["position"] @ R.T + t + approach * p.tcp_depth_m
        pre = tcp - approach * p.pregrasp_offset_m  # = the point + offset · normal when tcp_depth_m = 0
        opening = np.where(np.isnan(g["width"]), p.max_width_m, np.minimum(g["width"] + p.clearance_m, p.max_width_m))
        fits = g["suction"] | np.isnan(g["width"]) | (g["width"] + p.clearance_m <= p.max_width_m)
        vertical = approach @ gravity
        from_above = vertical >= np.cos(np.deg2rad(p.max_approach_angle_deg)) - 1e-12
        reach = self._reachability(frame, tcp, pre, approach, robot)
        score = pose.score * reach * 0.5 * (1.0 + vertical)  # 1 for straight down, 0.5 horizontal
        keep = np.flatnonzero(fits & from_above & (reach > 0))
        cam_from_obj_inv = np.linalg.inv(pose.cam_from_obj)
        grasps = []
        for k in keep[np.argsort(-score[keep], kind="stable")]:
            cam_from_gripper = np.eye(4)
            cam_from_gripper[:3, :3] = np.stack([closing[k], np.cross(approach[k], closing[k]), approach[k]], axis=1)
            cam_from_gripper[:3, 3] = tcp[k]
            pre_pose = cam_from_gripper.copy()
            pre_pose[:3, 3] = pre[k]
            grasps.append(
                Grasp(
                    obj_id=pose.obj_id,
                    cam_from_gripper=cam_from_gripper,
                    approach=approach[k],
                    width=0.0 if g["suction"][k] else float(opening[k]),
                    score=float(score[k]),
                    pre_grasp_cam_from_gripper=pre_pose,
                    kind="suction" if g["suction"][k] else "parallel",
                    base_from_gripper=None if frame.base_from_cam is None else frame.base_from_cam @ cam_from_gripper,
                    obj_from_gripper=cam_from_obj_inv @ cam_from_gripper,
                )
            )
        return grasps

    def _reachability(
        self, frame: Frame, tcp_cam: np.ndarray, pre_cam: np.ndarray, approaches_cam: np.ndarray, robot: np.ndarray
    ) -> np.ndarray:
        """(G,) in [0, 1] per candidate: a plugin's ``posekit_grasp_reachability`` answer, else whether the
        grasp point and its pre-grasp both lie in the workspace sphere around the robot base."""
        far = np.maximum(np.linalg.norm(tcp_cam - robot, axis=1), np.linalg.norm(pre_cam - robot, axis=1))
        inside = far <= self.params.reach_radius_m
        return np.array([self.reachability(frame, tcp_cam[k], approaches_cam[k : k + 1], bool(inside[k]))[0]
                         for k in range(len(tcp_cam))])  # fmt: skip
