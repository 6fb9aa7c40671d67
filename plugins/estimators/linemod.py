"""LINEMOD poses for detections: the detector's own pose, or a LINEMOD match inside the box.

A detection from ``detectors.linemod`` carries ``extra["cam_from_obj"]`` (the matched template's
rotation turned onto the viewing ray, at the distance the depth gives); it is returned as is, with
the detection's score. Any other detection (a ground-truth box, a learned detector's box) gets a
LINEMOD search restricted to its box (:func:`posekit.features.linemod.posed_matches` with a region):
the most similar template whose object centre falls inside the box gives the pose, score =
similarity / 100. This makes the ``_gt`` twin of the LINEMOD pipeline measure LINEMOD's poses
on perfect boxes.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from posekit.features.linemod import LinemodParams, posed_matches
from posekit.stages import Estimator, Models, StageParams
from posekit.types import Detection, Frame, PoseDiagnostics, PoseHypothesis, check_rigid

__all__ = ["LinemodEstimator"]


class LinemodEstimator(Estimator):
    """The detection's LINEMOD pose when it has one, else the best LINEMOD match inside its box."""

    class Params(StageParams, LinemodParams):
        threshold: float = Field(
            60.0, ge=0, le=100, description="least LINEMOD similarity of a match inside a box, percent"
        )
        box_margin: float = Field(
            0.1, ge=0, le=2, description="the box is searched widened by this fraction of its size on each side"
        )
        max_candidates: int = Field(
            300, ge=1, le=100_000, description="best raw matches per box given a pose and checked, by similarity"
        )
        depth_tolerance_m: float = Field(
            0.02, gt=0, description="a template depth sample agrees with the scene within this distance, m"
        )
        min_depth_inliers: float = Field(
            0.0, ge=0, le=1, description="least share of a template's depth samples that agree with the scene"
        )
        use_detection_pose: bool = Field(
            True, description="return a detection's extra['cam_from_obj'] when it has one (detectors.linemod)"
        )

    requires = frozenset({"rgb", "depth", "mesh"})
    #: A few templates of the contract scene's box at its distance (the contract test stays fast).
    contract_params: ClassVar[dict[str, Any]] = {
        "distances_m": [0.5],
        "elevation_deg": [-90.0, 90.0],
        "view_step_deg": 45.0,
        "inplane_step_deg": 45.0,
    }

    def estimate(self, *, frame: Frame, detections: list[Detection], models: Models) -> list[PoseHypothesis]:
        out = []
        for det in detections:
            if det.obj_id is None or det.obj_id not in models:
                continue
            carried = det.extra.get("cam_from_obj") if self.params.use_detection_pose else None
            if carried is not None:
                pose = check_rigid("detection.extra['cam_from_obj']", np.asarray(carried, dtype=np.float64))
                diag = PoseDiagnostics(extra={"source": "detection", "template_id": det.extra.get("template_id")})
                out.append(PoseHypothesis(det.obj_id, pose, score=det.score, detection=det, diagnostics=diag))
                continue
            hyp = self._search_box(frame, det, models)
            if hyp is not None:
                out.append(hyp)
        return out

    def _search_box(self, frame: Frame, det: Detection, models: Models) -> PoseHypothesis | None:
        """The best LINEMOD match whose centre lies in the (widened) box, as a hypothesis (None: no match)."""
        p = self.params
        assert frame.rgb is not None and frame.depth is not None and det.obj_id is not None
        model = models[det.obj_id]
        bank = p.templates(model, frame.intrinsics)
        x0, y0, x1, y1 = det.bbox_xyxy
        mx, my = p.box_margin * (x1 - x0), p.box_margin * (y1 - y0)
        roi = (x0 - mx, y0 - my, x1 + mx, y1 + my)
        found = posed_matches(
            bank,
            model,
            frame.rgb,
            frame.depth,
            frame.intrinsics,
            p.threshold,
            roi_xyxy=roi,
            max_candidates=p.max_candidates,
            tolerance_m=p.depth_tolerance_m,
            min_depth_inliers=p.min_depth_inliers,
        )
        if not found:
            return None
        best = max(found, key=lambda f: (f.match.similarity, f.pose.depth_inliers))  # first of equals wins
        diag = PoseDiagnostics(
            inlier_ratio=best.pose.depth_inliers,
            extra={"source": "box search", "template_id": best.match.template_id, "similarity": best.match.similarity},
        )
        return PoseHypothesis(det.obj_id, best.pose.cam_from_obj, score=best.score, detection=det, diagnostics=diag)
