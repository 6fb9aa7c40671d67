"""SSD detector (paper 001 §IV-C) running an SSD-layout ONNX model through ONNX Runtime on the CPU.

The model is posekit's own (``posekit train detector --arch ssd``: a folder with ``model.onnx``
and ``model.json``) or another SSD export with outputs boxes (1, N, 4) and scores (1, N, C).
``model.json`` says how they read; without it the params do: decoded boxes (xyxy or cx, cy, w, h;
normalised or input px) or offsets against priors (a ``.npy`` of (N, 4) normalised cx, cy, w, h,
variances 0.1 / 0.2), the background column, and whether the image is letterboxed or stretched
to the input (the paper resizes to 300 × 300). Decoding: every class above the score threshold,
class-wise NMS (``cv2.dnn.NMSBoxesBatched``, as ``detectors.yolo_onnx``), the best
``max_detections``, boxes back to image pixels (:mod:`posekit.learn.ssd_runtime`). The model is
loaded and checked when the node is built, so ``posekit validate`` fails on a missing file or a
layout that does not fit, with a :class:`ConfigError` naming the expected and the actual shapes.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from posekit.errors import ConfigError
from posekit.learn.ssd_runtime import (
    VARIANCES,
    SsdLayout,
    SsdSession,
    layout_from_json,
    load_ssd,
    merge_decoded,
    mirror_boxes,
)
from posekit.stages import Detector, Models, StageParams
from posekit.testing.toy_models import LazyParams
from posekit.types import Detection, Frame

__all__ = ["SsdOnnxDetector"]


class SsdOnnxDetector(Detector):
    """Boxes from an SSD-layout ONNX model (boxes (1, N, 4), scores (1, N, C)), per class → obj_id."""

    class Params(StageParams):
        model_path: str = Field(
            "models/tools-table/ssd",
            description="model folder (model.onnx + model.json, as posekit train --arch ssd writes) or an .onnx file",
        )
        class_obj_ids: list[int] | None = Field(
            None, description="obj_id of each class index (background excluded); needed without model.json"
        )
        layout: Literal["auto", "decoded", "priors"] = Field(
            "auto", description="outputs: auto (model.json's), decoded boxes, or offsets against priors"
        )
        priors_path: str | None = Field(
            None, description="priors layout without model.json: .npy of (N, 4) normalised cx, cy, w, h"
        )
        variances: tuple[float, float] = Field(
            VARIANCES, description="offset variances (centre, size) of the priors layout (SSD's 0.1, 0.2)"
        )
        box_format: Literal["xyxy", "cxcywh"] = Field("xyxy", description="decoded boxes without model.json")
        box_normalized: bool = Field(True, description="decoded boxes in 0..1 of the input (False: input px)")
        background_index: int | None = Field(
            0, ge=0, le=10_000, description="score column of the background class without model.json; None: none"
        )
        resize: Literal["auto", "letterbox", "stretch"] = Field(
            "auto", description="auto: model.json's (else stretch, the paper's 300×300 resize), or letterbox/stretch"
        )
        conf_threshold: float = Field(
            0.25, ge=0, lt=1, description="class score threshold (a pipeline's working point; SSD's 0.01 is for mAP)"
        )
        iou_threshold: float = Field(0.45, gt=0, le=1, description="class-wise NMS IoU threshold (SSD's 0.45)")
        max_detections: int = Field(200, ge=1, le=10_000, description="detections kept per image (SSD's top 200)")
        threads: int | None = Field(None, ge=1, le=256, description="ONNX Runtime intra-op threads; None: its default")
        flip_test: bool = Field(
            False, description="also run on the mirrored image and merge both by NMS (test-time flip: twice the time)"
        )

    requires = frozenset({"rgb"})

    def __init__(self, params: Any = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._model: SsdSession | None = None
        self._model = self._load()  # at build time: `posekit validate` fails on a bad model

    def _layout(self, json_layout: SsdLayout | None, json_resize: str | None) -> SsdLayout:
        """The layout: model.json's (``layout`` auto) or the params', the resize as given or model.json's."""
        p = self.params
        if p.layout == "auto" and json_layout is not None:
            resize = json_layout.resize if p.resize == "auto" else p.resize
            return SsdLayout(**{**json_layout.__dict__, "resize": resize})
        priors = None
        if p.layout == "priors":
            priors = _read_priors(p.priors_path)
        resize = (json_resize or "stretch") if p.resize == "auto" else p.resize
        return SsdLayout(decoded=p.layout != "priors", box_format=p.box_format, normalized=p.box_normalized,
                         background_index=p.background_index, priors=priors, variances=tuple(p.variances),
                         resize=resize)  # fmt: skip

    def _load(self) -> SsdSession:
        p = self.params
        node = type(self).__name__
        try:
            json_layout, json_resize = _json_layout(p.model_path, p.layout == "auto")
            return load_ssd(p.model_path, layout=self._layout(json_layout, json_resize), class_obj_ids=p.class_obj_ids,
                            threads=p.threads)  # fmt: skip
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
        found = model.predict(frame.rgb, conf_threshold=p.conf_threshold, iou_threshold=p.iou_threshold,
                              max_detections=p.max_detections)  # fmt: skip
        if p.flip_test:
            mirrored = model.predict(np.ascontiguousarray(frame.rgb[:, ::-1]), conf_threshold=p.conf_threshold,
                                     iou_threshold=p.iou_threshold, max_detections=p.max_detections)  # fmt: skip
            found = merge_decoded(found, mirror_boxes(mirrored, frame.shape[1]), p.iou_threshold, p.max_detections)
        return [
            Detection(
                obj_id=model.class_obj_ids[int(c)],
                score=float(s),
                bbox_xyxy=b.astype(np.float64),
                extra={"class_index": int(c), "class_name": model.class_names[int(c)]},
            )
            for b, s, c in zip(found.boxes_xyxy, found.scores, found.classes, strict=True)
        ]

    @staticmethod
    def contract_scene() -> Any:
        """The default scene (a box before a wall); the toy model of :attr:`contract_params` finds its box."""
        from posekit.testing.scenes import default_scene

        return default_scene()

    contract_params = LazyParams(
        lambda: {"model_path": str(_contract_model()), "class_obj_ids": [1, 2], "resize": "letterbox"}
    )  # the toy model, written on first access


def _json_layout(model_path: str, read_layout: bool) -> tuple[SsdLayout | None, str | None]:
    """(the layout the model.json records when ``read_layout``, its input resize), Nones without one."""
    from posekit.learn.runtime import resolve_model

    onnx_path, info = resolve_model(model_path)
    if info is None:
        return None, None
    resize = str(info.raw.get("input", {}).get("resize", "letterbox"))  # posekit's exports letterbox
    return (layout_from_json(info, onnx_path.with_suffix(".json")) if read_layout else None), resize


def _read_priors(path: str | None) -> np.ndarray:
    """(N, 4) priors from a .npy file."""
    if path is None:
        raise ConfigError(
            "layout 'priors' without model.json needs priors_path (a .npy of (N, 4))", field="priors_path"
        )
    try:
        priors = np.load(Path(path).expanduser(), allow_pickle=False)
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path}: cannot read the priors: {err}", field="priors_path") from err
    if priors.ndim != 2 or priors.shape[1] != 4 or not np.issubdtype(priors.dtype, np.floating):
        raise ConfigError(f"{path}: expected priors of shape (N, 4) float, got {priors.shape} {priors.dtype}",
                          field="priors_path")  # fmt: skip
    return priors.astype(np.float32)


@functools.cache
def _contract_model() -> Path:
    """A toy decoded SSD graph (320×320, nc = 2) holding the default scene's box as class 0 (built once)."""
    from posekit.learn.toy import write_ssd_graph
    from posekit.testing.scenes import default_scene
    from posekit.testing.toy_models import contract_dir, letterboxed_xyxy

    scene = default_scene()
    box = letterboxed_xyxy(scene.detections[0].bbox_xyxy, scene.frame.shape, 320)[None] / 320.0
    return write_ssd_graph(contract_dir("ssd") / "toy_ssd.onnx", input_size=(320, 320), boxes=box,
                           class_ids=np.array([0]), scores=np.array([0.9]), num_classes=2)  # fmt: skip
