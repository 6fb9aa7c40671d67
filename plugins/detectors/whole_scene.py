"""Whole-scene "detector": one full-image detection per known object, meaning "search the whole scene".

The global point-cloud peers (``estimators.ppf``, ``estimators.fpfh_ransac``) given such a detection
match the model against every valid depth point of the frame, as their papers run them, instead of
the region of a real detector.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from posekit.stages import Detector, Models, StageParams
from posekit.types import Detection, Frame

__all__ = ["WholeSceneDetector"]


class WholeSceneDetector(Detector):
    """One Detection per model: obj_id = the model's id, the full-image box, no mask."""

    class Params(StageParams):
        score: float = Field(1.0, ge=0, le=1, description="score given to every detection")

    requires = frozenset()

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        height, width = frame.shape
        box = np.array([0.0, 0.0, float(width), float(height)])
        return [
            Detection(obj_id=obj_id, score=self.params.score, bbox_xyxy=box, extra={"whole_scene": True})
            for obj_id in sorted(models)
        ]
