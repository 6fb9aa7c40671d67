"""Principal-axis two-finger grasp selection (paper 000, §III-C).

Approaches lie in the plane orthogonal to the model's first PCA axis, the fingers closing along
axis × approach where the width fits the gripper; the most vertical one (the best aligned with the
robot-to-object direction when the axis is vertical) and pre-defined tilts of it are ranked by a
reachability check (a workspace sphere, or the ``posekit_grasp_reachability`` hook). Gripper +z is
the approach, +x the closing direction. Rationale: docs/methods/000.md, ``graspers.principal_axis``.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from posekit.geometry.frames import gravity_in_camera, robot_in_camera
from posekit.geometry.surface import surface_principal_axes
from posekit.stages import Grasper, Models, ReachSettings, StageParams
from posekit.types import Frame, Grasp, ObjectModel, PoseHypothesis

__all__ = ["PrincipalAxisGrasper", "approach_candidates", "principal_axis", "widths_along"]


def principal_axis(model: ObjectModel) -> np.ndarray:
    """(3,) unit first principal axis of the model's surface, area-weighted (sign: largest |component| positive).

    The surface's moments, not the vertices': the axis does not move when one end is tessellated
    more finely (:func:`posekit.geometry.surface.surface_principal_axes`).
    """
    axis = surface_principal_axes(model.vertices, model.faces)[0][0]
    return axis * np.sign(axis[np.argmax(np.abs(axis))])


def plane_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane orthogonal to ``axis``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def widths_along(points_obj: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(K,) extent of ``points_obj: (N, 3)`` along each of ``directions: (K, 3)``."""
    proj = points_obj @ directions.T
    return proj.max(axis=0) - proj.min(axis=0)


def approach_candidates(axis: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """θ (K,), approach directions d(θ) (K, 3) and closing directions a × d (K, 3), object frame."""
    u, v = plane_basis(axis)
    theta = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    d = np.cos(theta)[:, None] * u + np.sin(theta)[:, None] * v
    return theta, d, np.cross(axis, d)


def _rotate(vectors: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation of ``vectors: (K, 3)`` about the unit ``axis`` by ``angle`` rad."""
    c, s = np.cos(angle), np.sin(angle)
    return vectors * c + np.cross(axis, vectors) * s + np.outer(vectors @ axis, axis) * (1 - c)


class PrincipalAxisGrasper(Grasper):
    """Most-vertical approach orthogonal to the principal axis, within the gripper's opening."""

    class Params(StageParams, ReachSettings):
        max_width_m: float = Field(0.085, gt=0, description="the gripper's maximum opening, m")
        clearance_m: float = Field(0.01, ge=0, description="opening beyond the object's width, m")
        n_directions: int = Field(72, ge=4, le=10_000, description="approach angles θ sampled in [0, 2π)")
        tilt_angles_deg: list[float] = Field(
            default_factory=lambda: [15.0, 30.0, 45.0],
            description="tilts of the ideal approach, degrees (paper 000 §III-C: pre-defined)",
        )
        pre_grasp_offset_m: float = Field(0.10, ge=0, description="pre-grasp distance back along the approach, m")
        finger_depth_m: float = Field(
            0.04, gt=0, description="finger length, m: the TCP is set so that the palm clears the object"
        )
        palm_clearance_m: float = Field(0.002, ge=0, description="gap between the palm and the object's near side, m")
        colinear_tol_deg: float = Field(
            10.0, gt=0, description="a principal axis this close to gravity is co-linear with it, degrees"
        )

    requires = frozenset({"mesh"})

    def plan(self, *, frame: Frame, poses: list[PoseHypothesis], models: Models) -> list[Grasp]:
        out: list[Grasp] = []
        for pose in poses:
            out.extend(self._plan_one(frame, pose, models[pose.obj_id]))
        return out

    def _plan_one(self, frame: Frame, pose: PoseHypothesis, model: ObjectModel) -> list[Grasp]:
        p = self.params
        pts = model.vertices
        axis = principal_axis(model)
        _, d_obj, c_obj = approach_candidates(axis, p.n_directions)
        widths = widths_along(pts, c_obj)
        fits = widths + p.clearance_m <= p.max_width_m
        if not fits.any():
            return []  # no direction fits the gripper: no grasp, rather than a bad one
        R = pose.cam_from_obj[:3, :3]
        center_cam = pose.cam_from_obj[:3, :3] @ model.center + pose.cam_from_obj[:3, 3]
        gravity = gravity_in_camera(frame, p.gravity_cam)
        robot = robot_in_camera(frame, p.robot_cam)
        d_cam, c_cam = d_obj @ R.T, c_obj @ R.T
        axis_cam = R @ axis
        colinear = abs(axis_cam @ gravity) > np.cos(np.deg2rad(p.colinear_tol_deg))
        if colinear:
            to_object = center_cam - robot
            goal = to_object / max(np.linalg.norm(to_object), 1e-9)
        else:
            goal = gravity
        alignment = np.where(fits, d_cam @ goal, -np.inf)
        best = int(np.argmax(alignment))
        approaches = [d_cam[best]]
        closings = [c_cam[best]]
        labels = ["ideal"]
        for tilt in p.tilt_angles_deg:
            for sign in (1.0, -1.0):
                # tilt about the closing axis: keeps the fingers, leans the approach toward the axis
                approaches.append(_rotate(d_cam[best][None], c_cam[best], sign * np.deg2rad(tilt))[0])
                closings.append(c_cam[best])
                labels.append(f"tilt {sign * tilt:+g}°")
        approach = np.array(approaches)
        closing = np.array(closings)
        score = np.clip(approach @ goal, 0.0, 1.0) * self._reachability(frame, center_cam, approach, robot)
        grasps = []
        width = float(min(p.max_width_m, widths[best] + p.clearance_m))
        cam_from_obj_inv = np.linalg.inv(pose.cam_from_obj)
        pts_cam = pts @ R.T + pose.cam_from_obj[:3, 3]
        # how far the object reaches back towards the gripper, from its centre, per candidate
        near_side = ((center_cam - pts_cam) @ approach.T).max(axis=0)
        tcp_back = np.maximum(0.0, near_side - 0.5 * p.finger_depth_m + p.palm_clearance_m)
        for k in np.argsort(-score, kind="stable"):
            z = approach[k] / np.linalg.norm(approach[k])
            x = closing[k] - z * (closing[k] @ z)
            x /= np.linalg.norm(x)
            cam_from_gripper = np.eye(4)
            cam_from_gripper[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
            cam_from_gripper[:3, 3] = center_cam - z * tcp_back[k]
            pre = cam_from_gripper.copy()
            pre[:3, 3] = cam_from_gripper[:3, 3] - z * p.pre_grasp_offset_m
            base_from_gripper = None if frame.base_from_cam is None else frame.base_from_cam @ cam_from_gripper
            grasps.append(
                Grasp(
                    obj_id=pose.obj_id,
                    cam_from_gripper=cam_from_gripper,
                    approach=z,
                    width=width,
                    score=float(score[k]) * pose.score,
                    pre_grasp_cam_from_gripper=pre,
                    kind="parallel",
                    base_from_gripper=base_from_gripper,
                    obj_from_gripper=cam_from_obj_inv @ cam_from_gripper,
                )
            )
        return grasps

    def _reachability(
        self, frame: Frame, center_cam: np.ndarray, approaches_cam: np.ndarray, robot: np.ndarray
    ) -> np.ndarray:
        """(K,) in [0, 1]: a plugin's ``posekit_grasp_reachability`` answer, else the workspace sphere."""
        inside = bool(np.linalg.norm(center_cam - robot) <= self.params.reach_radius_m)
        return self.reachability(frame, center_cam, approaches_cam, inside)
