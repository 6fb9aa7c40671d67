"""Model-free pose from a mask and depth: the depth-normal grid and a transformer (paper 003 §3).

Each detection's mask ∧ depth gives the surface vertices; a fixed G × G grid over them gives
per-cell centroids and SVD normals, and the mask's outer contour the rim points
(:mod:`posekit.features.grid`). The transformer (:mod:`posekit.learn.grid_model`, run here by
ONNX Runtime) regresses the rotation, the translation, the box size and the category of every
object of the frame in one batch. No mesh is needed: the category names the object, and the
harness scores the pose against the ground truth as any other.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from posekit.errors import ConfigError, InputError
from posekit.features.grid import grid_features
from posekit.learn.grid_runtime import GridSession
from posekit.stages import Estimator, Models, StageParams
from posekit.testing.toy_models import LazyParams
from posekit.types import Detection, Frame, PoseDiagnostics, PoseHypothesis

__all__ = ["GridTransformerEstimator"]

_log = logging.getLogger(__name__)


class GridTransformerEstimator(Estimator):
    """Rotation, translation, size and category of each masked object from its grid features."""

    class Params(StageParams):
        model_path: str = Field(
            "models/tableware/grid-transformer", description="model folder (model.onnx + model.json of kind grid)"
        )
        threads: int | None = Field(None, ge=1, le=256, description="ONNX Runtime intra-op threads (None: its choice)")
        min_pixels: int = Field(
            60, ge=3, le=1_000_000, description="fewest mask pixels with valid depth; fewer: no pose (with the reason)"
        )
        min_cell_points: int = Field(3, ge=3, le=10_000, description="vertices a grid cell needs for its normal")
        rim_window_px: int = Field(7, ge=3, le=63, description="odd side of the rim points' normal window, px")
        min_probability: float = Field(
            0.0, ge=0, le=1, description="objects whose category probability is lower get no pose"
        )
        keep_detector_class: bool = Field(
            False, description="use the detection's obj_id when it has one (else the network's category)"
        )

    requires = frozenset({"depth", "mask"})

    def __init__(self, params: Any = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        if self.params.rim_window_px % 2 == 0:
            raise ConfigError(
                f"expected an odd side, got {self.params.rim_window_px}",
                node=type(self).__name__,
                field="params.rim_window_px",
            )
        self._session: GridSession | None = self._load()  # at build time: `posekit validate` fails on a bad model

    def _load(self) -> GridSession:
        try:
            return GridSession(self.params.model_path, threads=self.params.threads)
        except ConfigError as err:
            raise ConfigError(err.message, node=type(self).__name__, field="params.model_path") from err

    def __getstate__(self) -> dict[str, Any]:
        """Picklable (for process executors): the onnxruntime session is re-created where it is used."""
        return {**self.__dict__, "_session": None}

    def estimate(self, *, frame: Frame, detections: list[Detection], models: Models) -> list[PoseHypothesis]:
        if self._session is None:
            self._session = self._load()
        session, p = self._session, self.params
        assert frame.depth is not None
        kept, grids, rims = [], [], []
        for i, det in enumerate(detections):
            assert det.mask is not None
            n = int((det.mask & (frame.depth > 0)).sum())
            if n < p.min_pixels:
                _log.info("grid_transformer: detection %d: no pose: %d mask pixels with depth < min_pixels %d",
                          i, n, p.min_pixels)  # fmt: skip
                continue
            try:
                feats = grid_features(frame.depth, det.mask, frame.intrinsics, grid=session.grid,
                                      min_points=p.min_cell_points, rim_window_px=p.rim_window_px)  # fmt: skip
            except InputError as err:
                _log.info("grid_transformer: detection %d: no pose: %s", i, err)
                continue
            assert feats.rim is not None
            kept.append(det)
            grids.append(feats.tensor)
            rims.append(feats.rim.vector())
        if not kept:
            return []
        pred = session.predict(np.stack(grids), np.stack(rims))
        obj_ids = session.info.class_obj_ids
        out = []
        for k, det in enumerate(kept):
            if pred.probability[k] < p.min_probability:
                _log.info("grid_transformer: no pose: category probability %.2f < %.2f", pred.probability[k],
                          p.min_probability)  # fmt: skip
                continue
            obj_id = det.obj_id if (p.keep_detector_class and det.obj_id is not None) else obj_ids[pred.classes[k]]
            cam_from_obj = np.eye(4)
            cam_from_obj[:3, :3], cam_from_obj[:3, 3] = pred.rotation[k], pred.translation[k]
            extra = {"category": session.info.class_names[pred.classes[k]], "probability": float(pred.probability[k]),
                     "size_m": pred.size[k].round(4).tolist()}  # fmt: skip
            out.append(
                PoseHypothesis(
                    obj_id=int(obj_id),
                    cam_from_obj=cam_from_obj,
                    score=float(det.score * pred.probability[k]),
                    detection=det,
                    diagnostics=PoseDiagnostics(extra=extra),
                )
            )
        return out

    @staticmethod
    def contract_scene() -> Any:
        """The default scene (a box before a wall, its detection with a mask)."""
        from posekit.testing.scenes import default_scene

        return default_scene()

    contract_params = LazyParams(
        lambda: {"model_path": str(_contract_model())}
    )  # the toy model, written on first access


@functools.cache
def _contract_model() -> Path:
    """A toy grid-model folder answering the default scene's box rotation (built once)."""
    from posekit.testing.scenes import default_scene
    from posekit.testing.toy_models import contract_dir, write_grid_folder

    R = default_scene().poses[0].cam_from_obj[:3, :3]
    return write_grid_folder(contract_dir("grid"), rotations=R[None], classes=[("box", 1)])
