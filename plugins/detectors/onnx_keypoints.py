"""Keypoint detector that runs a YOLOv8-pose model exported to ONNX, through onnxruntime on the CPU (paper 002, § 5.1).

posekit's keypoint export (``posekit train keypoints``, a folder with ``model.onnx`` and
``model.json``; shipped: ``models/brake-plates/keypoints``) and any model in the Ultralytics
YOLOv8-pose layout plug in: input
(1, 3, S, S) float32 RGB in 0..1, letterboxed on grey 114; output (1, 4 + nc + 3K, N), per anchor
the box (cx, cy, w, h), nc class scores and (x, y, visibility) of K keypoints, in letterboxed px.
Decoding (:mod:`posekit.learn.runtime`): best class per anchor, score threshold, per-class NMS,
then back to image px, keypoints as pixel centres (those below ``min_keypoint_visibility`` become
NaN). With ``refine_model_path`` a second pass (:func:`posekit.learn.crops.refine_keypoints`) runs a
crop model (``posekit train keypoints --crop``; shipped: ``models/brake-plates/keypoints-crop``) on
the full-resolution square around each box and takes its keypoints. A missing or malformed model,
or an output of another layout, raises :class:`ConfigError` naming the path. Details: docs/methods/002.md,
``detectors.onnx_keypoints``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, field_validator

from posekit.errors import ConfigError, InputError
from posekit.geometry.plate import PlateTemplates, fit_keypoints_to_edges
from posekit.lazy import lazy_module
from posekit.learn.crops import refine_keypoints
from posekit.learn.runtime import (
    ModelInfo,
    decode_output,
    letterbox,
    load_yolo,
    onnx_metadata,
    resolve_model,
    to_blob,
    unletterbox,
)
from posekit.stages import Detector, Models, StageParams
from posekit.testing.toy_models import LazyParams
from posekit.types import Detection, Frame

cv2 = lazy_module("cv2")

__all__ = ["OnnxKeypointDetector", "letterbox"]

_DEFAULT_SIZE = 640  # Ultralytics' default imgsz, for a model with a dynamic input and no model.json


class OnnxKeypointDetector(Detector):
    """YOLOv8-pose ONNX model (onnxruntime, CPU): boxes, classes and keypoints."""

    class Params(StageParams):
        model_path: str | None = Field(
            None,
            description="a YOLOv8-pose .onnx file or a posekit model folder (shipped: models/brake-plates/keypoints)",
        )
        input_size: int | None = Field(
            None, ge=32, le=4096,
            description="letterbox size S; None: the model's own (model.json, a fixed input), else 640 (Ultralytics')",
        )  # fmt: skip
        conf_threshold: float = Field(0.25, ge=0, lt=1, description="class score threshold (Ultralytics' default)")
        iou_threshold: float = Field(0.7, gt=0, le=1, description="NMS IoU threshold (Ultralytics' default)")
        max_detections: int = Field(
            300, ge=1, le=10_000, description="detections kept per image (Ultralytics' max_det)"
        )
        class_to_obj_id: dict[int, int] | None = Field(
            None, description="class index → obj_id; None: model.json's class map, else obj_id = class index + 1"
        )
        num_classes: int | None = Field(
            None, ge=1, le=10_000, description="nc; None: from the model's metadata, else len(class_to_obj_id), else 1"
        )
        min_keypoint_visibility: float = Field(
            0.0, ge=0, le=1, description="keypoints less visible than this are NaN (0: keep all, as paper 002)"
        )
        refine_model_path: str | None = Field(
            None,
            description="second pass: a crop keypoint model run around each box (models/brake-plates/keypoints-crop)",
        )
        refine_conf_threshold: float = Field(
            0.1, ge=0, lt=1, description="least score of the second pass's detection in a crop; else the first pass's"
        )
        refine_rotations: int = Field(
            4,
            ge=1,
            le=4,
            description="second pass: quarter-turn views of each crop (1, 2 or 4), keypoints their median",
        )

        edge_refine: bool = Field(
            False, description="last pass: fit the face's pose to the image edges of its outline (posekit's, not 002's)"
        )
        edge_radii_px: tuple[float, ...] = Field(
            (4.0, 2.0, 1.5), min_length=1, description="edge search half-widths, coarse to fine, px"
        )
        edge_blur_px: float = Field(1.0, ge=0, description="Gaussian sigma of the grey image before edge search, px")
        edge_min_inliers: float = Field(
            0.5, ge=0, le=1, description="least share of outline samples on an edge for the fit to be kept"
        )
        edge_max_shift_px: float = Field(
            16.0, gt=0, description="a fit that moves a keypoint farther than this is dropped, px"
        )
        edge_max_side_band_px: float = Field(
            3.0,
            ge=0,
            description="outline samples where the plate's side face shows wider than this are not searched, px",
        )

        @field_validator("edge_radii_px")
        @classmethod
        def _radii(cls, value: tuple[float, ...]) -> tuple[float, ...]:
            if any(not r > 0 for r in value):
                raise ValueError(f"expected positive radii, got {value}")
            return value

        @field_validator("refine_rotations")
        @classmethod
        def _rotations(cls, value: int) -> int:
            if value not in (1, 2, 4):
                raise ValueError(f"expected 1, 2 or 4, got {value}")
            return value

    requires = frozenset({"rgb"})

    def __init__(self, params: Any = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._session: Any = None
        self._refiner: Any = None
        self._templates = PlateTemplates()
        self._check_model_path()  # fail when the pipeline is built (posekit validate), not at the first frame
        if self.params.refine_model_path is not None:
            self._refiner = self._load_refiner()

    def _check_model_path(self) -> tuple[Path, ModelInfo | None]:
        """(ONNX file, its model.json or None) of ``model_path`` (a folder, a file or a shipped model)."""
        p = self.params
        node = type(self).__name__
        if p.model_path is None:
            raise ConfigError(
                "a YOLOv8-pose model is required (an .onnx file or a posekit model folder, e.g. "
                "models/brake-plates/keypoints)",
                node=node,
                field="params.model_path",
            )
        try:
            return resolve_model(p.model_path)
        except ConfigError as err:
            raise ConfigError(err.message, node=node, field="params.model_path") from err

    def _load_refiner(self) -> Any:
        """The second pass's crop model (:func:`posekit.learn.runtime.load_yolo`), checked to be one."""
        p = self.params
        node, field = type(self).__name__, "params.refine_model_path"
        try:
            refiner = load_yolo(p.refine_model_path)
        except ConfigError as err:
            raise ConfigError(err.message, node=node, field=field) from err
        if refiner.info is None or refiner.info.crop_fill is None or not refiner.num_keypoints:
            raise ConfigError(f"{refiner.path}: not a crop keypoint model (posekit train keypoints --crop writes one: "
                              "its model.json has crop.fill)", node=node, field=field)  # fmt: skip
        return refiner

    def __getstate__(self) -> dict[str, Any]:
        """Picklable (for process executors): the onnxruntime sessions are re-created where they are used."""
        return {**self.__dict__, "_session": None, "_refiner": None}

    # -- model -------------------------------------------------------------------------------

    def _load(self) -> tuple[Any, str, int, int | None, dict[int, int | None], int]:
        """:meth:`_open`'s tuple, created on the first call and cached."""
        if self._session is None:
            self._session = self._open()
        return self._session

    def _open(self) -> tuple[Any, str, int, int | None, dict[int, int | None], int]:
        """(session, input name, nc, K or None, class index → obj_id, input size S)."""
        p = self.params
        node = type(self).__name__
        path, info = self._check_model_path()
        import onnxruntime as ort

        try:
            session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime raises its own exception types
            raise ConfigError(f"cannot load ONNX model {path}: {err}", node=node, field="params.model_path") from err
        inputs = session.get_inputs()
        shape = list(inputs[0].shape)
        if len(shape) != 4 or (isinstance(shape[1], int) and shape[1] != 3):
            raise ConfigError(
                f"{path}: expected an input (1, 3, S, S), got {shape}", node=node, field="params.model_path"
            )
        static = shape[2] if all(isinstance(s, int) for s in shape[2:]) else None
        size = p.input_size or static or (info.input_width if info else None) or _DEFAULT_SIZE
        if static is not None and tuple(shape[2:]) != (size, size):
            raise ConfigError(
                f"{path}: the model takes {shape[2]}×{shape[3]} images but input_size is {size}",
                node=node,
                field="params.input_size",
            )
        meta = onnx_metadata(session)  # Ultralytics' names and kpt_shape, when an export has them
        kpt_shape, names = meta.get("kpt_shape"), meta.get("names")
        num_kpts = info.num_keypoints if info else None
        if num_kpts is None and isinstance(kpt_shape, (list, tuple)) and kpt_shape:
            num_kpts = int(kpt_shape[0])
        nc = p.num_classes or (info.num_classes if info else None)
        if nc is None and isinstance(names, (dict, list, tuple)):
            nc = len(names)
        if nc is None:
            nc = len(p.class_to_obj_id) if p.class_to_obj_id else 1
        if p.class_to_obj_id is not None:
            class_map: dict[int, int | None] = {c: p.class_to_obj_id.get(c) for c in range(nc)}
        elif info is not None:
            class_map = dict(enumerate(info.class_obj_ids))
        else:
            class_map = {c: c + 1 for c in range(nc)}
        return session, inputs[0].name, nc, num_kpts, class_map, int(size)

    # -- detection ---------------------------------------------------------------------------

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        p = self.params
        session, input_name, nc, num_kpts, class_map, size = self._load()
        assert frame.rgb is not None
        image, r, offset = letterbox(frame.rgb, size)
        try:
            (output, *_) = session.run(None, {input_name: to_blob(image)})
        except Exception as err:
            raise InputError(f"{type(self).__name__}: onnxruntime failed on frame {frame.frame_id}: {err}") from err
        output = np.asarray(output)
        channels = output.shape[1] if output.ndim == 3 else -1
        k = (channels - 4 - nc) / 3
        if output.ndim != 3 or output.shape[0] != 1 or k < 1 or k != int(k) or (num_kpts and int(k) != num_kpts):
            raise ConfigError(
                f"{p.model_path}: output of shape {output.shape} is not the YOLOv8-pose layout (1, 4 + nc + 3K, N) "
                f"with nc = {nc}" + (f" and K = {num_kpts}" if num_kpts else ""),
                node=type(self).__name__,
                field="params.model_path",
            )
        found = decode_output(
            output,
            num_classes=nc,
            num_keypoints=int(k),
            conf_threshold=p.conf_threshold,
            iou_threshold=p.iou_threshold,
            max_detections=p.max_detections,
        )
        height, width = frame.shape
        found = unletterbox(found, r, offset, (width, height))  # keypoints are pixel centres: the exact inverse
        assert found.keypoints is not None
        refined = np.zeros(len(found), dtype=bool)
        if p.refine_model_path is not None and len(found):
            found, refined = self._refine(frame, found, int(k))
        grey = _smoothed_grey(frame.rgb, p.edge_blur_px) if p.edge_refine and len(found) else None
        out = []
        for i in range(len(found)):
            cls = int(found.classes[i])
            obj_id = class_map.get(cls)
            keypoints = found.keypoints[i, :, :2].astype(np.float64)
            visibility = found.keypoints[i, :, 2].astype(np.float64)
            keypoints[visibility < p.min_keypoint_visibility] = np.nan
            edge: dict[str, Any] = {}
            if grey is not None and obj_id in models:
                keypoints, edge = self._fit_edges(grey, keypoints, models[obj_id], frame.intrinsics.K)
            out.append(
                Detection(
                    obj_id=obj_id,
                    label=None if obj_id is not None else f"class_{cls}",
                    score=float(found.scores[i]),
                    bbox_xyxy=found.boxes_xyxy[i].astype(np.float64),
                    keypoints=keypoints,
                    extra={
                        "class_index": cls,
                        "keypoint_visibility": visibility.round(4).tolist(),
                        "refined": bool(refined[i]),
                        **edge,
                    },
                )
            )
        return out

    def _refine(self, frame: Frame, found: Any, num_kpts: int) -> tuple[Any, np.ndarray]:
        """``found`` with the second pass's keypoints where a crop detection qualifies; which did."""
        if self._refiner is None:
            self._refiner = self._load_refiner()
        if self._refiner.num_keypoints != num_kpts:
            raise ConfigError(
                f"{self._refiner.path}: the crop model has {self._refiner.num_keypoints} keypoints, the "
                f"first pass {num_kpts}",
                node=type(self).__name__,
                field="params.refine_model_path",
            )
        assert frame.rgb is not None
        p = self.params
        kps, ok = refine_keypoints(self._refiner, frame.rgb, found.boxes_xyxy, conf_threshold=p.refine_conf_threshold,
                                   rotations=p.refine_rotations)  # fmt: skip
        merged = np.where(ok[:, None, None], kps, found.keypoints).astype(np.float32)
        return replace(found, keypoints=merged), ok

    def _fit_edges(
        self, grey: np.ndarray, keypoints: np.ndarray, model: Any, K: np.ndarray
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """:func:`posekit.geometry.plate.fit_keypoints_to_edges` (the pose fit, camera matrix ``K``) with the
        node's params on the frame's ``grey`` image, already smoothed by ``edge_blur_px``."""
        p = self.params
        try:
            template = self._templates(model)
        except InputError as err:
            raise InputError(f"{type(self).__name__}: params.edge_refine needs a flat face: {err}") from err
        return fit_keypoints_to_edges(grey, keypoints, template, K, min_inliers=p.edge_min_inliers,
                                      max_shift_px=p.edge_max_shift_px, radii_px=p.edge_radii_px,
                                      blur_px=0.0, max_side_band_px=p.edge_max_side_band_px)  # fmt: skip

    @staticmethod
    def contract_scene() -> Any:
        """The brake-plate scene; the toy model of :attr:`contract_params` finds the plate's box and keypoints."""
        from posekit.testing.scenes import toy_pose_model_scene

        return toy_pose_model_scene()[0]

    #: the contract test's params; the toy model is written on first access
    contract_params = LazyParams(lambda: _contract_params())


def _smoothed_grey(rgb: np.ndarray, sigma_px: float) -> np.ndarray:
    """(H, W) float32 grey of ``rgb``, Gaussian-smoothed once per frame for every detection's edge fit."""
    grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float32)
    return cv2.GaussianBlur(grey, (0, 0), sigma_px) if sigma_px > 0 else grey


def _contract_params() -> dict[str, Any]:
    from posekit.testing.scenes import toy_pose_model_scene

    return {"model_path": str(toy_pose_model_scene()[1]), "input_size": 320, "conf_threshold": 0.5}
