"""Model-free pose from a mask and depth: the depth-normal grid and a transformer (paper 003 §3).

Each detection's mask ∧ depth gives the surface vertices; a fixed G × G grid over them gives
per-cell centroids and SVD normals, and the mask's outer contour the rim points
(:mod:`posekit.features.grid`). The transformer (:mod:`posekit.learn.grid_model`, run here by
ONNX Runtime) regresses the rotation, the translation, the box size and the category of every
object of the frame in one batch. No mesh is needed: the category names the object, and the
harness scores the pose against the ground truth as any other.

A mask with no depth at all (black ware under a LiDAR; the paper's §5 failure) gets, with
``depthless: silhouette``, an upright pose from its silhouette on the support plane round it
(:mod:`posekit.geometry.silhouette`) and the category whose box is nearest the measured diameter
and height. It is a posekit addition; ``depthless: none`` is the paper's behaviour.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from posekit.errors import ConfigError, InputError
from posekit.features.grid import grid_features
from posekit.geometry.silhouette import upright_from_silhouette
from posekit.learn.grid_runtime import GridSession
from posekit.learn.runtime import ModelInfo
from posekit.registration import support_around_box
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
        depthless: Literal["none", "silhouette"] = Field(
            "silhouette",
            description="a mask without depth: an upright pose from its silhouette on the support, or none",
        )
        min_silhouette_iou: float = Field(
            0.85, ge=0, le=1, description="silhouette poses whose frustum overlaps the mask less get no pose"
        )
        max_size_error: float = Field(
            0.35, gt=0, description="silhouette poses: the largest |log| ratio of diameter or height to the class's"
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
        kept, grids, rims, out = [], [], [], []
        for i, det in enumerate(detections):
            assert det.mask is not None
            n = int((det.mask & (frame.depth > 0)).sum())
            if n == 0 and p.depthless == "silhouette" and det.mask.sum() >= p.min_pixels:
                pose = silhouette_pose(frame, det, session.info, p, index=i)
                out.extend([pose] if pose is not None else [])
                continue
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
            return out
        pred = session.predict(np.stack(grids), np.stack(rims))
        obj_ids = session.info.class_obj_ids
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


def silhouette_pose(frame: Frame, det: Detection, info: ModelInfo, p: Any, *, index: int) -> PoseHypothesis | None:
    """An upright pose of a depthless mask from its silhouette on the support plane, or None (with the reason logged).

    The frame is box-centred as the network's: z up the axis, x towards a seen handle (else away
    from the camera), the origin half the height up and, for a class whose box is wider along x
    (a cup's handle), half that excess towards the handle.
    """
    assert det.mask is not None and frame.depth is not None
    why = "no support plane round the box"
    plane = support_around_box(frame, det.bbox_xyxy, np.random.default_rng(index))
    solid = None if plane is None else upright_from_silhouette(det.mask, plane, frame.intrinsics)
    if plane is not None:
        why = "no base circle on the outline" if solid is None else f"silhouette IoU {solid.iou:.2f}"
    if solid is None or solid.iou < p.min_silhouette_iou:
        _log.info("grid_transformer: detection %d: no depth and no silhouette pose: %s", index, why)
        return None
    diameter = 2.0 * max(solid.radius_bottom_m, solid.radius_top_m)
    sizes = np.array([c.get("bbox_size", [np.nan] * 3) for c in info.raw.get("classes", [])], dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        error = np.maximum(np.abs(np.log(diameter / sizes[:, 1])), np.abs(np.log(solid.height_m / sizes[:, 2])))
    error = np.where(np.isfinite(error), error, np.inf)
    k = int(np.argmin(error)) if len(error) else -1
    if k < 0 or error[k] > p.max_size_error:
        _log.info("grid_transformer: detection %d: no depth; a %.0f x %.0f mm silhouette fits no class's box",
                  index, 1e3 * diameter, 1e3 * solid.height_m)  # fmt: skip
        return None
    x, z = solid.away, solid.up
    cam_from_obj = np.eye(4)
    cam_from_obj[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    offset = 0.5 * (sizes[k, 0] - sizes[k, 1])
    cam_from_obj[:3, 3] = solid.base_centre + 0.5 * solid.height_m * z + offset * x
    extra = {"category": info.class_names[k], "silhouette_iou": round(solid.iou, 3), "source": "silhouette",
             "size_m": [round(diameter + 2 * offset, 4), round(diameter, 4), round(solid.height_m, 4)]}  # fmt: skip
    return PoseHypothesis(obj_id=int(info.class_obj_ids[k]), cam_from_obj=cam_from_obj,
                          score=float(det.score * solid.iou), detection=det,
                          diagnostics=PoseDiagnostics(extra=extra))  # fmt: skip


@functools.cache
def _contract_model() -> Path:
    """A toy grid-model folder answering the default scene's box rotation (built once)."""
    from posekit.testing.scenes import default_scene
    from posekit.testing.toy_models import contract_dir, write_grid_folder

    R = default_scene().poses[0].cam_from_obj[:3, :3]
    return write_grid_folder(contract_dir("grid"), rotations=R[None], classes=[("box", 1)])
