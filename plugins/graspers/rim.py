"""A pinch on the rim of a plate, bowl or cup from its estimated pose (paper 003's tableware collection).

Paper 003 grasps tableware by its open upper rim (§3.3: the rim normals "tend to align in a
consistent direction when the object is placed on a table"). The rim is the model's ``rim``
annotation (:mod:`posekit.geometry.rim`, object frame +z up; the object library's tableware
carries it), else the top of the model's box; without a model (``estimators.grid_transformer``
is model-free) it is the circle of radius ½ · min(size_x, size_y) at the top of the estimated
box ``size_m``, centred on the object frame (the box-centred frames the network is trained on).
Candidates sit at ``rim_points`` angles round the rim. For a bowl or cup the gripper comes down
the rim normal (the object's +z) with its fingers either side of the wall, closing radially
across it. A plate's low rim gets an edge pinch instead: the gripper comes in horizontally
towards the centre and closes vertically on the lip, its lower finger ``support_margin_m`` above
the table (``plate_grasp: suction``: a suction cup down the plate's normal onto the middle of
its well instead, for a gripper with one). A lying bowl or cup is pinched across its wall at the
top of its rim, the gripper coming in along the axis into the opening. Cups keep
``handle_clearance_deg`` away from their handle (the frame's ±x).
Candidates outside the reach sphere, or refused by the ``posekit_grasp_reachability`` hook, are
dropped; the rest are ranked by approach verticality (an edge pinch by how level it is: there a tilted
estimate moves the lip least), then by nearness to the robot. An edge pinch on a mesh stops its finger
tips where the underside comes within ``lip_clearance_m`` of the lower finger (:func:`edge_reach`).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field

from posekit.geometry.frames import gravity_in_camera, robot_in_camera
from posekit.geometry.rim import Rim, band_reach_m, rim_of_box
from posekit.stages import Grasper, Models, ReachSettings, StageParams
from posekit.types import Frame, Grasp, ObjectModel, PoseHypothesis

__all__ = ["RimGrasper", "edge_candidates", "edge_reach", "rim_candidates"]


def rim_candidates(rim: Rim, angles_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TCP positions (K, 3) on the rim and radial closing directions (K, 3), object frame.

    ``angles_rad``: (K,) round the +z axis from +x.
    """
    radial = np.stack([np.cos(angles_rad), np.sin(angles_rad), np.zeros_like(angles_rad)], axis=1)
    return rim.centre + rim.radius_m * radial, radial


def edge_candidates(
    rim: Rim, angles_rad: np.ndarray, *, tip_radius_m: float, finger_depth_m: float, opening_m: float,
    finger_m: float, clearance_m: float,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """An edge pinch of a low rim (a plate): TCPs (K, 3) and inward approach directions (K, 3), object frame.

    The gripper comes in horizontally towards the centre, its fingers closing vertically on the
    rim's lip: the lower finger under the lip, ``clearance_m`` above the support (the object's
    bottom), the finger tips ``tip_radius_m`` from the rim's axis (the TCP half a finger farther out).
    """
    radial = np.stack([np.cos(angles_rad), np.sin(angles_rad), np.zeros_like(angles_rad)], axis=1)
    tcp = rim.centre + (tip_radius_m + 0.5 * finger_depth_m) * radial
    tcp[:, 2] = rim.centre[2] - rim.height_m + clearance_m + finger_m + 0.5 * opening_m
    return tcp, -radial


def edge_reach(rim: Rim, model: ObjectModel | None, p: Any) -> tuple[float, float]:
    """Where an edge pinch's finger tips go and where the lip ends, both as radii from the rim's axis, m.

    With a mesh, the tips stop where the surface comes within ``lip_clearance_m`` of the lower finger's
    top (a plate's underside rises towards its edge), and the lip ends at the surface's reach between
    the fingers. Without one (a model-free estimate), the tips go ``edge_insertion_m`` inside
    the rim and the lip ends at the rim.
    """
    tip = rim.radius_m - p.edge_insertion_m
    if model is None or len(model.faces) == 0:
        return tip, rim.radius_m
    lower = rim.centre[2] - rim.height_m + p.support_margin_m
    upper = lower + p.finger_thickness_m
    under = band_reach_m(model.vertices, model.faces, rim.centre[:2], lower, upper + p.lip_clearance_m)
    lip = band_reach_m(model.vertices, model.faces, rim.centre[:2], upper, upper + p.edge_opening_m)
    return max(tip, under), lip


class RimGrasper(Grasper):
    """A pinch across the rim wall of bowls and cups, an edge pinch for plates, approached along the rim normal."""

    class Params(StageParams, ReachSettings):
        rim_points: int = Field(16, ge=1, le=360, description="candidate angles round the rim")
        opening_m: float = Field(0.03, gt=0, description="finger opening centred on the wall, m (fingers either side)")
        pregrasp_offset_m: float = Field(0.10, ge=0, description="pre-grasp distance above the rim, m")
        edge_below_m: float = Field(
            0.04, ge=0, description="rims lower than this get the edge pinch (a plate): the finger depth, m"
        )
        edge_opening_m: float = Field(0.02, gt=0, description="edge pinch: finger opening across the lip, m")
        edge_insertion_m: float = Field(
            0.006, ge=0, description="edge pinch: the finger tips at most this far inside the rim's middle, m"
        )
        finger_depth_m: float = Field(
            0.04, gt=0, description="the fingers' length along the approach, m (TCP at the middle)"
        )
        lip_clearance_m: float = Field(
            0.002, ge=0, description="edge pinch: the least height of the lip's underside over the lower finger, m"
        )
        min_bite_m: float = Field(
            0.002, ge=0, description="edge pinch: the least lip between the fingers, m (less: no edge pinch)"
        )
        finger_thickness_m: float = Field(0.01, gt=0, description="edge pinch: the lower finger's thickness, m")
        support_margin_m: float = Field(
            0.001,
            ge=0,
            description="edge pinch: the lower finger this far over the table, m (it slides in under the lip)",
        )
        handle_clearance_deg: float = Field(
            45.0, ge=0, le=90, description="cups: no candidate within this of the handle axis (the frame's ±x), deg"
        )
        max_tilt_deg: float = Field(
            30.0, ge=0, le=90, description="rim normals further than this from the vertical: the lying grasp, deg"
        )
        lying_window_deg: float = Field(
            35.0, ge=0, le=180, description="lying bowls and cups: candidates this close to the rim's top, deg"
        )
        plate_grasp: Literal["edge", "suction"] = Field(
            "edge", description="plates: the edge pinch under the lip, or a suction cup on the middle of the well"
        )

    requires = frozenset()

    def plan(self, *, frame: Frame, poses: list[PoseHypothesis], models: Models) -> list[Grasp]:
        p = self.params
        gravity = gravity_in_camera(frame, p.gravity_cam)
        robot = robot_in_camera(frame, p.robot_cam)
        out: list[Grasp] = []
        for pose in poses:
            shape = self._shape(pose, models)
            if shape is not None:
                out.extend(self._plan_one(frame, pose, models.get(pose.obj_id), *shape, gravity, robot))
        return out

    @staticmethod
    def _shape(pose: PoseHypothesis, models: Models) -> tuple[Rim, str] | None:
        """The rim and the category: the model's ``rim`` annotation or its box, else the estimate's size."""
        model = models.get(pose.obj_id)
        if model is not None:
            ann = model.annotations.get("rim")
            rim = Rim.from_dict(ann) if isinstance(ann, dict) else rim_of_box(model.bbox_size, model.center)
            return rim, str(model.annotations.get("category", model.name or ""))
        extra = pose.diagnostics.extra
        if "size_m" not in extra:
            return None
        return rim_of_box(np.asarray(extra["size_m"], dtype=float), np.zeros(3)), str(extra.get("category", ""))

    def _plan_one(
        self, frame: Frame, pose: PoseHypothesis, model: ObjectModel | None, rim: Rim, category: str,
        gravity: np.ndarray, robot: np.ndarray,
    ) -> list[Grasp]:  # fmt: skip
        p = self.params
        R, t = pose.cam_from_obj[:3, :3], pose.cam_from_obj[:3, 3]
        approach = -R[:, 2]  # down the rim normal
        angles = np.arange(p.rim_points) * (2 * np.pi / p.rim_points)
        if approach @ gravity < np.cos(np.radians(p.max_tilt_deg)):  # lying or tipped over
            if rim.height_m < p.edge_below_m:
                return []  # a plate on its edge
            # a lying bowl or cup: into its opening, fingers either side of the wall at the rim's top
            radial_cam = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1) @ R.T
            angles = angles[radial_cam @ -gravity >= np.cos(np.radians(p.lying_window_deg))]
        if "cup" in category or category.startswith("mug"):
            off_axis = np.degrees(np.abs(np.arctan2(np.sin(angles), np.abs(np.cos(angles)))))  # 0 on ±x
            angles = angles[off_axis >= p.handle_clearance_deg - 1e-9]
        kind, edge = "parallel", False
        if rim.height_m < p.edge_below_m and p.plate_grasp == "suction":  # down the plate's normal onto its well
            tcp_obj = (rim.centre - [0.0, 0.0, 0.5 * rim.height_m])[None]  # the box's centre: about the well
            approaches, closing = approach[None], R[:, 0][None]
            width, kind = 0.0, "suction"
        elif rim.height_m < p.edge_below_m:  # a plate: come in horizontally under the lip, close vertically
            tip, lip = edge_reach(rim, model, p)
            if lip - tip < p.min_bite_m:
                return []  # the lower finger cannot get under the lip
            tcp_obj, approach_obj = edge_candidates(
                rim, angles, tip_radius_m=tip, finger_depth_m=p.finger_depth_m, opening_m=p.edge_opening_m,
                finger_m=p.finger_thickness_m, clearance_m=p.support_margin_m,
            )  # fmt: skip
            approaches, closing = approach_obj @ R.T, np.tile(R[:, 2], (len(angles), 1))
            width, edge = p.edge_opening_m, True
        else:  # a bowl or cup: down the rim normal, fingers either side of the wall, closing radially
            tcp_obj, radial_obj = rim_candidates(rim, angles)
            approaches, closing = np.tile(approach, (len(angles), 1)), radial_obj @ R.T
            width = p.opening_m
        tcp = tcp_obj @ R.T + t
        pre = tcp - approaches * p.pregrasp_offset_m
        reach = np.array([self.reachability(frame, tcp[k], approaches[k : k + 1], bool(
            max(np.linalg.norm(tcp[k] - robot), np.linalg.norm(pre[k] - robot)) <= p.reach_radius_m))[0]
            for k in range(len(tcp))])  # fmt: skip
        near = -np.linalg.norm(tcp - robot, axis=1)
        if edge:  # the most level approach: where a tilt error of the estimate moves the lip least
            score = pose.score * reach * (1.0 - np.abs(approaches @ gravity))
        else:
            score = pose.score * reach * 0.5 * (1.0 + approaches @ gravity)
        order = [k for k in np.lexsort((-near, -score)) if reach[k] > 0]
        inverse = np.linalg.inv(pose.cam_from_obj)
        grasps = []
        for k in order:
            cam_from_gripper = np.eye(4)
            a = approaches[k]
            cam_from_gripper[:3, :3] = np.stack([closing[k], np.cross(a, closing[k]), a], axis=1)
            cam_from_gripper[:3, 3] = tcp[k]
            pre_pose = cam_from_gripper.copy()
            pre_pose[:3, 3] = pre[k]
            grasps.append(
                Grasp(
                    obj_id=pose.obj_id,
                    cam_from_gripper=cam_from_gripper,
                    approach=a,
                    width=width,
                    kind=kind,
                    score=float(score[k]),
                    pre_grasp_cam_from_gripper=pre_pose,
                    base_from_gripper=None if frame.base_from_cam is None else frame.base_from_cam @ cam_from_gripper,
                    obj_from_gripper=inverse @ cam_from_gripper,
                )
            )
        return grasps

    @staticmethod
    def contract_scene() -> Any:
        """The default scene: its box's estimate carries a size, as the grid transformer's do."""
        import dataclasses

        from posekit.testing.scenes import default_scene
        from posekit.types import PoseDiagnostics

        scene = default_scene()
        size = scene.models[1].bbox_size.tolist()
        poses = [dataclasses.replace(h, diagnostics=PoseDiagnostics(extra={"size_m": size, "category": "bowl"}))
                 for h in scene.poses]  # fmt: skip
        return dataclasses.replace(scene, poses=poses)
