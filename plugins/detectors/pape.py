"""PAPE detector (paper 004, PAPE): textureless parts found and posed from edges, depth and hue.

Every object's training views (:mod:`posekit.features.pape_views`; ``posekit train pape`` or
rendered from the mesh on first use and cached) are matched against the frame by the Monte-Carlo
cross-correlation of eq. 3–5 as a voting table (eq. 6), refined by the precision search
(§II-C) and verified by the confidence rate (eq. 7–9): a hypothesis below ``τ_c`` (0.5 for
detection, §IV-A) is rejected. Hypotheses of all objects compete for image regions, so a part is
given to the object that explains it best. Each Detection carries the view's silhouette as its
mask, the confidence as its score, the 6-DoF pose in ``extra["cam_from_obj"]`` and the
hypothesis in ``extra["pape"]``: ``estimators.pape`` turns it into a pose, and any refiner can
take it from there (the paper suggests ICP). Search details: :mod:`posekit.features.pape_search`.
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field

from posekit.features.pape_model import (
    CONTRACT_PARAMS,
    PapeParams,
    find_objects,
    frame_scene,
    load_view_sets,
    match_extra,
)
from posekit.stages import Detector, Models, StageParams
from posekit.types import Detection, Frame

__all__ = ["PapeDetector"]


class PapeDetector(Detector):
    """PAPE over the whole frame for every model: detections with masks, scores and poses."""

    class Params(StageParams, PapeParams):
        confidence_threshold: float = Field(
            0.5, ge=0.0, le=1.0, description="τ_c: hypotheses below it are rejected (§IV-A: 0.5 for detection)"
        )
        max_overlap: float = Field(
            0.5, gt=0.0, le=1.0, description="a hypothesis overlapping a more confident one by more is dropped"
        )

    requires = frozenset({"rgb", "mesh"})
    contract_params: ClassVar[dict[str, float]] = CONTRACT_PARAMS

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        p = self.params
        views = load_view_sets(models, p)
        scene = frame_scene(frame, p, self.rng(frame))
        matches = find_objects(scene, models, views, p, threshold=p.confidence_threshold, max_overlap=p.max_overlap)
        return [
            Detection(
                obj_id=m.obj_id,
                score=float(m.hypothesis.confidence),
                bbox_xyxy=m.box.astype(float),
                mask=m.mask,
                extra={"cam_from_obj": m.cam_from_obj.tolist(), "pape": match_extra(m, views[m.obj_id])},
            )
            for m in matches
        ]
