"""Oracle detector: the frame's ground-truth boxes and masks, optionally perturbed (as BOP's default detections).

It is the only method that sees the ground truth (``requires = {"gt"}``). When the model carries
``annotations["keypoints"]`` they are projected with the GT pose, with optional Gaussian noise, as
the keypoints paper 002 § 5.1 gets from YOLO-v8; ``angle_rad`` is the image angle of the object's
x axis (:func:`posekit.geometry.keypoints.image_angle_rad`, paper 002 § 4.1.4's r_z).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field, field_validator

from posekit.geometry.keypoints import image_angle_rad, project_model_keypoints
from posekit.stages import Detector, Models, StageParams
from posekit.types import Detection, Frame

__all__ = ["GroundTruthDetector", "with_outlier"]


def with_outlier(
    keypoints: np.ndarray, rng: np.random.Generator, rate: float, distance_px: tuple[float, float]
) -> np.ndarray:
    """``keypoints`` (K, 2) px with, at probability ``rate``, one of them moved ``distance_px`` away.

    The distance is uniform in [min, max], the direction uniform; four draws per call either way,
    so one instance's outlier does not change the next one's.
    """
    draw = rng.random(4)  # whether, which keypoint, how far, which direction
    if draw[0] >= rate:
        return keypoints
    out = keypoints.copy()
    lo, hi = distance_px
    angle = 2.0 * np.pi * draw[3]
    out[int(draw[1] * len(out))] += (lo + draw[2] * (hi - lo)) * np.array([np.cos(angle), np.sin(angle)])
    return out


class GroundTruthDetector(Detector):
    """GT instances with ``visib_fract >= min_visib_fract`` become detections."""

    class Params(StageParams):
        min_visib_fract: float = Field(
            0.1, ge=0, le=1, description="least visible fraction of a GT instance (BOP: 0.1)"
        )
        box_noise_px: float = Field(0.0, ge=0, description="σ of Gaussian noise on each box edge, px")
        score: float = Field(1.0, ge=0, le=1, description="score given to every detection")
        with_masks: bool = Field(True, description="pass the visible masks along")
        drop_rate: float = Field(0.0, ge=0, le=1, description="fraction of instances dropped (misses)")
        with_keypoints: bool = Field(
            True, description="project the model's annotated keypoints with the GT pose (paper 002 § 5.1)"
        )
        keypoint_noise_px: float = Field(0.0, ge=0, description="σ of Gaussian noise on each keypoint coordinate, px")
        keypoint_outlier_rate: float = Field(
            0.0,
            ge=0,
            le=1,
            description="share of instances with one keypoint misplaced (an occluded or misread corner)",
        )
        keypoint_outlier_px: tuple[float, float] = Field(
            (10.0, 60.0), description="how far an outlier keypoint moves, px: uniform in [min, max], any direction"
        )

        @field_validator("keypoint_outlier_px")
        @classmethod
        def _ordered_range(cls, value: tuple[float, float]) -> tuple[float, float]:
            if not 0 <= value[0] <= value[1]:
                raise ValueError(f"needs 0 ≤ min ≤ max, got {list(value)}")
            return value

    requires = frozenset({"gt"})

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        p = self.params
        rng = self.rng(frame)
        kp_rng = self.rng(frame, 1)  # its own stream: keypoint noise leaves the box noise unchanged
        outlier_rng = self.rng(frame, 2)  # a third: outliers leave the boxes and the keypoint noise unchanged
        height, width = frame.shape
        out: list[Detection] = []
        for gt_index, inst in enumerate(frame.gt or ()):
            if inst.visib_fract is not None and inst.visib_fract < p.min_visib_fract:
                continue
            if p.drop_rate and rng.random() < p.drop_rate:
                continue
            box = inst.bbox_visib_xyxy
            if box is None and inst.mask_visib is not None and inst.mask_visib.any():
                ys, xs = np.nonzero(inst.mask_visib)
                box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)
            if box is None:
                continue
            box = np.asarray(box, dtype=float)
            if p.box_noise_px:
                box = box + rng.normal(0.0, p.box_noise_px, 4)
            box = np.clip(box, [0, 0, 0, 0], [width, height, width, height])
            box = np.array([min(box[0], box[2]), min(box[1], box[3]), max(box[0], box[2]), max(box[1], box[3])])
            model = models.get(inst.obj_id)
            keypoints = angle = None
            if model is not None:
                angle = image_angle_rad(inst.cam_from_obj, frame.intrinsics, model.center)
                if p.with_keypoints:
                    keypoints = project_model_keypoints(model, inst.cam_from_obj, frame.intrinsics)
                if keypoints is not None and p.keypoint_noise_px:
                    keypoints = keypoints + kp_rng.normal(0.0, p.keypoint_noise_px, keypoints.shape)
                if keypoints is not None and p.keypoint_outlier_rate:
                    keypoints = with_outlier(keypoints, outlier_rng, p.keypoint_outlier_rate, p.keypoint_outlier_px)
            out.append(
                Detection(
                    obj_id=inst.obj_id,
                    score=p.score,
                    bbox_xyxy=box,
                    mask=inst.mask_visib if p.with_masks else None,
                    keypoints=keypoints,
                    angle_rad=angle,
                    extra={"gt_index": gt_index},
                )
            )
        return out

    @staticmethod
    def contract_scene() -> object:
        """The brake plate with keypoint annotations, so that the contract exercises keypoints and angle_rad."""
        from posekit.testing.scenes import default_plate_scene

        return default_plate_scene()

    #: Noisy keypoints in the contract, so that its determinism check covers the keypoint stream.
    contract_params: ClassVar[dict[str, float]] = {"keypoint_noise_px": 0.5}
