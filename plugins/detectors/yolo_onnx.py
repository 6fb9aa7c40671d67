"""YOLO detector (paper 000 §III-A) running a YOLOv8-layout ONNX model through ONNX Runtime on the CPU.

The model is posekit's own (``posekit train detector``: a folder with ``model.onnx`` and
``model.json``) or a user's Ultralytics export, unchanged: input (1, 3, H, W) RGB in 0..1
letterboxed on grey 114, output (1, 4 + nc, N) of boxes cx, cy, w, h and class scores (a pose
model's (1, 4 + nc + 3K, N) also works: its keypoints are passed on). Decoding: best class per
anchor, score threshold, class-aware NMS (``cv2.dnn.NMSBoxesBatched``), boxes back to image
pixels (:mod:`posekit.learn.runtime`). The class map comes from ``model.json``, else from
``class_obj_ids``. The model is loaded and checked when the node is built, so ``posekit validate``
fails on a missing file, another output layout, a wrong input size or a missing class map, with a
:class:`ConfigError` naming the expected and the actual shapes. The layout and the decoding:
:mod:`posekit.learn.runtime`.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from posekit.errors import ConfigError
from posekit.learn.runtime import YoloSession, load_yolo
from posekit.stages import Detector, Models, StageParams
from posekit.testing.toy_models import LazyParams
from posekit.types import Detection, Frame

__all__ = ["YoloOnnxDetector"]


class YoloOnnxDetector(Detector):
    """Boxes (and keypoints of a pose model) from a YOLOv8-layout ONNX model, per class → obj_id."""

    class Params(StageParams):
        model_path: str | None = Field(
            None,
            description="model folder (model.onnx + model.json, as posekit train writes) or an .onnx file "
            "(YOLOv8 export layout); required",
        )
        class_obj_ids: list[int] | None = Field(
            None, description="obj_id of each class index; needed without a model.json beside the model (overrides it)"
        )
        input_size: int | None = Field(
            None, ge=32, le=4096, description="square network input S, px; None: the model's own (checked when given)"
        )
        conf_threshold: float = Field(
            0.25, ge=0, lt=1, description="class score threshold (Ultralytics' default, paper 000 §III-A runs YOLOv8)"
        )
        iou_threshold: float = Field(
            0.7, gt=0, le=1, description="class-aware NMS IoU threshold (Ultralytics' default)"
        )
        max_detections: int = Field(
            300, ge=1, le=10_000, description="detections kept per image (Ultralytics' max_det)"
        )
        threads: int | None = Field(None, ge=1, le=256, description="ONNX Runtime intra-op threads; None: its default")
        min_keypoint_visibility: float = Field(
            0.0, ge=0, le=1, description="pose models: keypoints less visible than this are NaN (0: keep all)"
        )

    requires = frozenset({"rgb"})

    def __init__(self, params: Any = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._model: YoloSession | None = None
        self._model = self._load()  # at build time: `posekit validate` fails on a bad model

    def _load(self) -> YoloSession:
        p = self.params
        node = type(self).__name__
        if p.model_path is None:
            raise ConfigError(
                "a YOLOv8-layout model is required (a posekit model folder or an .onnx export)",
                node=node,
                field="params.model_path",
            )
        try:
            return load_yolo(p.model_path, class_obj_ids=p.class_obj_ids, input_size=p.input_size, threads=p.threads)
        except ConfigError as err:  # located at the param at fault (the model file unless said otherwise)
            raise ConfigError(err.message, node=node, field=f"params.{err.field or 'model_path'}") from err

    def __getstate__(self) -> dict[str, Any]:
        """Picklable (for process executors): the onnxruntime session is re-created where it is used."""
        return {**self.__dict__, "_model": None}

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        p = self.params
        if self._model is None:
            self._model = self._load()
        model = self._model
        assert frame.rgb is not None
        found = model.predict(
            frame.rgb,
            conf_threshold=p.conf_threshold,
            iou_threshold=p.iou_threshold,
            max_detections=p.max_detections,
        )
        out = []
        for i in range(len(found)):
            cls = int(found.classes[i])
            keypoints, extra = None, {"class_index": cls, "class_name": model.class_names[cls]}
            if found.keypoints is not None:
                keypoints = found.keypoints[i, :, :2].astype(np.float64)
                visibility = found.keypoints[i, :, 2].astype(np.float64)
                keypoints[visibility < p.min_keypoint_visibility] = np.nan
                extra["keypoint_visibility"] = visibility.round(4).tolist()
            out.append(
                Detection(
                    obj_id=model.class_obj_ids[cls],
                    score=float(found.scores[i]),
                    bbox_xyxy=found.boxes_xyxy[i].astype(np.float64),
                    keypoints=keypoints,
                    extra=extra,
                )
            )
        return out

    @staticmethod
    def contract_scene() -> Any:
        """The default scene (a box before a wall); the toy model of :attr:`contract_params` finds its box."""
        from posekit.testing.scenes import default_scene

        return default_scene()

    contract_params = LazyParams(
        lambda: {"model_path": str(_contract_model()), "class_obj_ids": [1, 2]}
    )  # the toy model, written on first access


@functools.cache
def _contract_model() -> Path:
    """A toy YOLOv8-layout graph (320×320, nc = 2) holding the default scene's box as class 0 (built once)."""
    from posekit.learn.toy import write_yolo_graph
    from posekit.testing.scenes import default_scene
    from posekit.testing.toy_models import contract_dir, letterboxed_xyxy

    scene = default_scene()
    x0, y0, x1, y1 = letterboxed_xyxy(scene.detections[0].bbox_xyxy, scene.frame.shape, 320)
    box = [(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0]
    return write_yolo_graph(
        contract_dir("yolo") / "toy_yolo.onnx", input_size=(320, 320), boxes_cxcywh=np.array([box]),
        class_ids=np.array([0]), scores=np.array([0.9]), num_classes=2,
    )  # fmt: skip
