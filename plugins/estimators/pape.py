"""PAPE pose (paper 004, PAPE): the pose of a detection from PAPE's view matching.

A detection from ``detectors.pape`` already holds its hypothesis (``extra["cam_from_obj"]``):
its pose is returned as is. Any other detection (an oracle box, another detector's) is searched:
PAPE's coarse-to-fine matching of the detection's object, on the edge points inside its box
grown by ``box_margin``, keeping the most confident hypothesis whose centre lies in the box. The
pose-estimation threshold is τ_c = 0.6 (§IV-B). See :mod:`posekit.plugins.detectors.pape`.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from posekit.features.pape_model import CONTRACT_PARAMS, PapeParams, find_objects, frame_scene, load_view_sets
from posekit.features.pape_search import SceneData, with_particles
from posekit.stages import Estimator, Models, StageParams
from posekit.types import Detection, Frame, PoseHypothesis

__all__ = ["PapeEstimator"]


class PapeEstimator(Estimator):
    """PAPE's pose for each detection: the detector's hypothesis, or a search inside the box."""

    class Params(StageParams, PapeParams):
        confidence_threshold: float = Field(
            0.6, ge=0.0, le=1.0, description="τ_c: a searched pose below it is dropped (§IV-B: 0.6 for pose)"
        )
        box_margin: float = Field(
            0.15, ge=0.0, le=2.0, description="a searched box grows by this share of its size on each side"
        )

    requires = frozenset({"rgb", "mesh"})
    contract_params: ClassVar[dict[str, float]] = CONTRACT_PARAMS

    def estimate(self, *, frame: Frame, detections: list[Detection], models: Models) -> list[PoseHypothesis]:
        out = []
        scene = None  # the frame's maps, prepared once for all the boxes searched
        for i, det in enumerate(detections):
            if det.obj_id is None or det.obj_id not in models:
                continue
            pose = det.extra.get("cam_from_obj") if isinstance(det.extra, dict) else None
            if pose is not None:
                out.append(
                    PoseHypothesis(obj_id=det.obj_id, cam_from_obj=np.asarray(pose), score=det.score, detection=det)
                )
                continue
            scene = scene if scene is not None else frame_scene(frame, self.params, self.rng(frame))
            found = self._search(scene, det, models, self.rng(frame, i))
            if found is not None:
                out.append(found)
        return out

    def _search(
        self, scene: SceneData, det: Detection, models: Models, rng: np.random.Generator
    ) -> PoseHypothesis | None:
        p = self.params
        one = {det.obj_id: models[det.obj_id]}
        views = load_view_sets(one, p)
        x0, y0, x1, y1 = (float(v) for v in det.bbox_xyxy)
        mx, my = p.box_margin * (x1 - x0), p.box_margin * (y1 - y0)
        region = (int(np.floor(x0 - mx)), int(np.floor(y0 - my)), int(np.ceil(x1 + mx)), int(np.ceil(y1 + my)))
        boxed = with_particles(scene, p.settings(), rng, region)
        matches = find_objects(boxed, one, views, p, threshold=p.confidence_threshold)
        inside = [m for m in matches if x0 <= m.hypothesis.center_px[0] <= x1 and y0 <= m.hypothesis.center_px[1] <= y1]
        if not inside:
            return None
        best = inside[0]
        return PoseHypothesis(
            obj_id=best.obj_id, cam_from_obj=best.cam_from_obj, score=float(best.hypothesis.confidence), detection=det
        )
