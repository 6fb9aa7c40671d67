"""LINEMOD (Hinterstoisser et al.): gradient response maps + depth normals, paper 004's classical peer baseline.

Templates are rendered from each mesh over a view sphere (azimuth [0, 2π) × ``elevation_deg`` ×
in-plane rotations, at ``distances_m``) and trained into OpenCV's ``cv2.linemod`` detector, once
per mesh content, settings and focal length (:func:`posekit.features.linemod.trained_templates`).
Each model is matched over the whole image (LINEMOD's two-level pyramid); matches above
``threshold`` get a pose (:func:`posekit.features.linemod.pose_from_match`): the template's
rotation turned onto the viewing ray of the object-centre pixel, at the distance the scene depth
gives at the template's depth samples. Matches whose depth samples disagree with the scene are
dropped, the rest go through non-maximum suppression per object.

A Detection carries the template's silhouette box placed at the match, score = similarity / 100,
and ``extra["cam_from_obj"]``, the 4×4 pose in metres, so the detection alone is a 6-DoF
estimate (``estimators.linemod`` passes it on).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from posekit.features.linemod import LinemodParams, nms_per_object, posed_matches
from posekit.stages import Detector, Models, StageParams
from posekit.types import Detection, Frame

__all__ = ["LinemodDetector"]


class LinemodDetector(Detector):
    """Whole-image LINEMOD matching per model, depth check, per-object NMS, a pose per detection."""

    class Params(StageParams, LinemodParams):
        threshold: float = Field(
            80.0, ge=0, le=100, description="least LINEMOD similarity of a match, percent (OpenCV samples: 80)"
        )
        max_candidates: int = Field(
            300, ge=1, le=100_000, description="best raw matches per model given a pose and checked, by similarity"
        )
        depth_tolerance_m: float = Field(
            0.02, gt=0, description="a template depth sample agrees with the scene within this distance, m"
        )
        min_depth_inliers: float = Field(
            0.5, ge=0, le=1, description="least share of a template's depth samples that agree with the scene"
        )
        nms_iou: float = Field(0.3, ge=0, le=1, description="boxes of one object overlapping more are suppressed")
        max_per_object: int = Field(5, ge=1, le=1000, description="most detections kept per object")
        nms_across_objects: bool = Field(
            False, description="also suppress overlapping detections of different objects (best score wins)"
        )

    requires = frozenset({"rgb", "depth", "mesh"})
    #: A few templates of the contract scene's box at its distance (the contract test stays fast).
    contract_params: ClassVar[dict[str, Any]] = {
        "distances_m": [0.5],
        "elevation_deg": [-90.0, 90.0],
        "view_step_deg": 45.0,
        "inplane_step_deg": 45.0,
    }

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        p = self.params
        assert frame.rgb is not None and frame.depth is not None
        out: list[Detection] = []
        for obj_id in sorted(models):
            out += self._detect_model(frame, models, obj_id)
        if p.nms_across_objects and out:
            keep = nms_per_object(np.stack([d.bbox_xyxy for d in out]), np.array([d.score for d in out]), p.nms_iou)
            out = [out[int(i)] for i in sorted(keep)]
        return out

    def _detect_model(self, frame: Frame, models: Models, obj_id: int) -> list[Detection]:
        """One model's detections: matches with poses, the depth check, NMS, the best ``max_per_object``."""
        p = self.params
        assert frame.rgb is not None and frame.depth is not None
        model = models[obj_id]
        found = posed_matches(
            p.templates(model, frame.intrinsics),
            model,
            frame.rgb,
            frame.depth,
            frame.intrinsics,
            p.threshold,
            max_candidates=p.max_candidates,
            tolerance_m=p.depth_tolerance_m,
            min_depth_inliers=p.min_depth_inliers,
        )
        if not found:
            return []
        boxes = np.stack([f.pose.box_xyxy for f in found])
        kept: list[Detection] = []
        for i in nms_per_object(boxes, np.array([f.score for f in found]), p.nms_iou)[: p.max_per_object]:
            f = found[int(i)]
            box = np.clip(f.pose.box_xyxy, 0.0, [frame.shape[1], frame.shape[0]] * 2)
            if box[2] <= box[0] or box[3] <= box[1]:
                continue  # placed entirely outside the image
            extra = {
                "cam_from_obj": f.pose.cam_from_obj.tolist(),
                "template_id": f.match.template_id,
                "similarity": f.match.similarity,
                "depth_inliers": f.pose.depth_inliers,
                "center_px": f.pose.centre_px.tolist(),
            }
            kept.append(Detection(obj_id=obj_id, score=f.score, bbox_xyxy=box, extra=extra))
        return kept
