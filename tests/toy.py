"""Toy stages and analytic frames shared by the core tests (imported as ``toy``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import Field

from posekit import Detection, Estimator, PoseHypothesis, Refiner, StageParams
from posekit.registry import Registry
from posekit.stages import Detector, Grasper
from posekit.types import CameraIntrinsics, Frame, FrameId, Grasp, GroundTruthInstance

INTR = CameraIntrinsics(fx=500.0, fy=500.0, cx=63.5, cy=47.5, width=128, height=96)


def box_frame(im_id: int = 0, *, z_plane: float = 1.0, z_box: float = 0.8) -> Frame:
    """A plane at z_plane with a square block at z_box in the middle; one GT instance."""
    depth = np.full((96, 128), z_plane, np.float32)
    depth[32:64, 48:80] = z_box
    rgb = np.zeros((96, 128, 3), np.uint8)
    rgb[32:64, 48:80] = (200, 30, 30)
    mask = np.zeros((96, 128), bool)
    mask[32:64, 48:80] = True
    cam_from_obj = np.eye(4)
    cam_from_obj[:3, 3] = [0.0, 0.0, z_box + 0.02]
    gt = GroundTruthInstance(
        obj_id=1, cam_from_obj=cam_from_obj, bbox_visib_xyxy=np.array([48, 32, 80, 64.0]), mask_visib=mask,
        visib_fract=1.0,
    )  # fmt: skip
    return Frame(rgb=rgb, depth=depth, intrinsics=INTR, frame_id=FrameId(0, im_id), gt=(gt,))


class BlobDetector(Detector):
    """Pixels nearer than the background plane form one detection of obj 1."""

    class Params(StageParams):
        margin_m: float = Field(0.05, gt=0)
        min_area_px: int = Field(0, ge=0)

    requires = frozenset({"depth"})

    def detect(self, *, frame, models):
        depth = frame.depth
        far = np.percentile(depth[depth > 0], 90)
        mask = (depth > 0) & (depth < far - self.params.margin_m)
        if not mask.any():
            return []
        if mask.sum() < self.params.min_area_px:
            self.diagnose("rejected by size", area_px=int(mask.sum()))
            return []
        ys, xs = np.nonzero(mask)
        box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
        return [Detection(obj_id=1, score=0.9, bbox_xyxy=box, mask=mask)]


class CenterEstimator(Estimator):
    requires = frozenset({"depth"})

    def estimate(self, *, frame, detections, models):
        out = []
        for det in detections:
            z = float(np.median(frame.depth[det.mask]))
            u, v = 0.5 * (det.bbox_xyxy[0] + det.bbox_xyxy[2]), 0.5 * (det.bbox_xyxy[1] + det.bbox_xyxy[3])
            pose = np.eye(4)
            pose[:3, 3] = [(u - frame.intrinsics.cx) * z / 500.0, (v - frame.intrinsics.cy) * z / 500.0, z]
            out.append(PoseHypothesis(obj_id=det.obj_id, cam_from_obj=pose, score=det.score, detection=det))
        return out


class ShiftRefiner(Refiner):
    """Moves every hypothesis by dz (and lowers or raises its score), to tell nodes apart."""

    class Params(StageParams):
        dz: float = 0.01
        score: float | None = None
        fail_on_im_ids: list[int] = Field(default_factory=list)

    def refine(self, *, frame, hypotheses, models):
        if frame.frame_id.im_id in self.params.fail_on_im_ids:
            raise RuntimeError(f"shift fails on frame {frame.frame_id}")
        out = []
        for hyp in hypotheses:
            pose = hyp.cam_from_obj.copy()
            pose[2, 3] += self.params.dz
            score = hyp.score if self.params.score is None else self.params.score
            out.append(hyp.with_pose(pose, score=score))
        return out


class TopGrasper(Grasper):
    def plan(self, *, frame, poses, models):
        out = []
        for pose in poses:
            approach = np.array([0.0, 0.0, 1.0])
            pre = pose.cam_from_obj.copy()
            pre[2, 3] -= 0.1
            out.append(Grasp(obj_id=pose.obj_id, cam_from_gripper=pose.cam_from_obj, approach=approach,
                             width=0.05, score=pose.score, pre_grasp_cam_from_gripper=pre))  # fmt: skip
        return out


class PeekingRefiner(Refiner):
    """Records whether it could see the ground truth (it must not)."""

    seen: ClassVar[list[bool]] = []

    def refine(self, *, frame, hypotheses, models):
        PeekingRefiner.seen.append(frame.gt is not None)
        return list(hypotheses)


TOY_STAGES = {
    "detectors.blob": BlobDetector,
    "estimators.center": CenterEstimator,
    "refiners.shift": ShiftRefiner,
    "refiners.peek": PeekingRefiner,
    "graspers.top": TopGrasper,
}


def make_registry() -> Registry:
    registry = Registry()
    registry.load_builtins()
    for name, cls in TOY_STAGES.items():
        registry.add(cls, name=name, summary="toy", distribution="posekit-tests")
    return registry


def plugin_env(site: Path) -> dict[str, str]:
    """The environment of a subprocess that sees the fixture plugin packages installed in ``site``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def write_toy_dataset(root: Path, n_frames: int = 5) -> Path:
    """A BOP folder of ``box_frame`` frames and a 32×32×40 mm box model (obj 1)."""
    import trimesh

    from posekit.datasets.bop import BopWriter
    from posekit.datasets.models import write_models
    from posekit.types import ObjectModel

    mesh = trimesh.creation.box(extents=(0.032, 0.032, 0.04))
    write_models({1: ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)}, root / "models")
    with BopWriter(root, split="test") as writer:
        for im_id in range(n_frames):
            writer.write_frame(box_frame(im_id), depth_scale=0.1)
        writer.write_targets()
    return root
