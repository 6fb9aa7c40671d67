"""RotationCNN (paper 001 §IV-A): the rotation regressed from the detection's crop, the position from its box and depth.

Each box is cropped as the view along the ray through its centre (:func:`posekit.learn.rotation.box_crop`),
the crops of a frame go through the ONNX model in one batch, and each class's nine outputs are made a
rotation by the SVD polar decomposition with the determinant fixed to +1 (§IV-A). The rotation is turned
from the crop's virtual camera into the real one by the ray's rotation. Position from the box and the
depth (§IV), by default with the rotation's help: the model's visible side is put on the centroid of the
detection's points (its mask, or its box less the support plane around it:
:func:`posekit.registration.centroid_translation`). ``position: box_centre`` is ``estimators.bbox_center``'s
reading instead: the box centre at its depth pushed back by half the object's extent along the optical
axis (:mod:`posekit.geometry.boxes`). The model (``posekit train rotation``) is loaded and checked when
the node is built.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from posekit.errors import ConfigError
from posekit.geometry.boxes import box_centre_px, box_centre_ray, box_depth, half_depth_extent
from posekit.learn.rotation import RotationSession, box_crop, camera_rotation
from posekit.registration import ModelSampleCache, RegionSettings, centroid_translation, scene_region_points
from posekit.stages import Estimator, Models, StageParams
from posekit.testing.toy_models import LazyParams
from posekit.types import Detection, Frame, PoseDiagnostics, PoseHypothesis

__all__ = ["RotationCNNEstimator"]

_log = logging.getLogger(__name__)
#: model samples for the visible side, scene points kept, and the fewest scene points for a centroid
_MODEL_SAMPLES, _SCENE_POINTS, _MIN_SCENE_POINTS = 2000, 3000, 10


class RotationCNNEstimator(Estimator):
    """Rotation from a RotationCNN ONNX model on the box crop, position from the box centre and depth."""

    class Params(StageParams):
        model_path: str = Field(
            "models/tools-table/rotation", description="RotationCNN folder (model.onnx + model.json of kind rotation)"
        )
        window_px: int = Field(
            3, ge=0, le=256, description="half-size of the window used when the centre pixel has no depth, px"
        )
        centroid_shift: bool = Field(True, description="box_centre: push back by half the object's depth extent")
        position: Literal["visible_centroid", "box_centre"] = Field(
            "visible_centroid", description="the visible side on the detection's points, or the box centre at its depth"
        )
        support_gap_m: float = Field(
            0.004, ge=0.0, le=0.1, description="visible_centroid, bare box: drop points this low over the support, m"
        )
        threads: int | None = Field(None, ge=1, le=256, description="ONNX Runtime intra-op threads; None: its default")

    requires = frozenset({"rgb", "depth", "mesh"})

    def __init__(self, params: Any = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._session: RotationSession | None = self._load()  # at build time: `posekit validate` fails on a bad model
        self._samples = ModelSampleCache(self.seed, _MODEL_SAMPLES)

    def _load(self) -> RotationSession:
        try:
            return RotationSession(self.params.model_path, threads=self.params.threads)
        except ConfigError as err:
            raise ConfigError(err.message, node=type(self).__name__, field="params.model_path") from err

    def __getstate__(self) -> dict[str, Any]:
        """Picklable (for process executors): the onnxruntime session is re-created where it is used."""
        return {**self.__dict__, "_session": None}

    def estimate(self, *, frame: Frame, detections: list[Detection], models: Models) -> list[PoseHypothesis]:
        if self._session is None:
            self._session = self._load()
        session = self._session
        class_of = {obj_id: k for k, obj_id in enumerate(session.info.class_obj_ids)}
        known = [d for d in detections if d.obj_id in class_of and d.obj_id in models]
        if len(known) < len(detections):
            _log.debug("rotation_cnn: %d detections of objects the model does not know", len(detections) - len(known))
        if not known:
            return []
        assert frame.rgb is not None and frame.depth is not None
        K = frame.intrinsics.K
        crops, rays = zip(
            *(box_crop(frame.rgb, K, d.bbox_xyxy, size_px=session.size_px, margin=session.margin) for d in known),
            strict=True,
        )
        classes = np.array([class_of[d.obj_id] for d in known])
        rotations = camera_rotation(session.predict(np.stack(crops), classes), np.stack(rays))
        placed = (self._place(frame, d, R, models, i) for i, (d, R) in enumerate(zip(known, rotations, strict=True)))
        return [h for h in placed if h is not None]

    def _place(self, frame: Frame, det: Detection, R: np.ndarray, models: Models, index: int) -> PoseHypothesis | None:
        """The hypothesis of rotation ``R`` (3, 3) at the detection (None without depth there)."""
        p = self.params
        model = models[det.obj_id]
        u, v = box_centre_px(det.bbox_xyxy)
        assert frame.depth is not None
        z, source = box_depth(frame.depth, det.mask, u, v, p.window_px)
        if z is None:
            return None
        shift = half_depth_extent(R, model.bbox_size) if p.centroid_shift else 0.0
        cam_from_obj = np.eye(4)
        cam_from_obj[:3, :3] = R
        cam_from_obj[:3, 3] = box_centre_ray(frame.intrinsics, u, v) * (z + shift) - R @ model.center
        hyp = PoseHypothesis(obj_id=model.obj_id, cam_from_obj=cam_from_obj, score=det.score, detection=det)
        if p.position == "visible_centroid":
            region = RegionSettings(region="auto", support_gap_m=p.support_gap_m, max_scene_points=_SCENE_POINTS)
            scene, _, kind = scene_region_points(frame, hyp, model, region, self.rng(frame, index))
            if len(scene) >= _MIN_SCENE_POINTS:
                cam_from_obj = cam_from_obj.copy()
                cam_from_obj[:3, 3] = centroid_translation(scene, R, *self._samples.get(model))
                source = f"{kind} centroid"
        return hyp.with_pose(cam_from_obj, diagnostics=PoseDiagnostics(extra={"depth_source": source}))

    @staticmethod
    def contract_scene() -> Any:
        """The default scene (a box before a wall); the toy model of :attr:`contract_params` answers its rotation."""
        from posekit.testing.scenes import default_scene

        return default_scene()

    contract_params = LazyParams(
        lambda: {"model_path": str(_contract_model())}
    )  # the toy model, written on first access


@functools.cache
def _contract_model() -> Path:
    """A toy RotationCNN folder answering the default scene's box rotation in its box crop (built once)."""
    from posekit.learn.rotation import ray_rotation
    from posekit.testing.scenes import default_scene
    from posekit.testing.toy_models import contract_dir, write_rotation_folder

    scene = default_scene()
    R_ray = ray_rotation(scene.frame.intrinsics.K, np.array(box_centre_px(scene.detections[0].bbox_xyxy)))
    R_virtual = R_ray.T @ scene.poses[0].cam_from_obj[:3, :3]
    return write_rotation_folder(contract_dir("rotation"), rotations=R_virtual[None], classes=[("box", 1)])
