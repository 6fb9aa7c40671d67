"""Keypoint detector that runs a YOLOv8-pose model exported to ONNX, through onnxruntime on the CPU (paper 002, § 5.1).

posekit ships no weights; any model in the Ultralytics YOLOv8-pose layout plugs in: input
(1, 3, S, S) float32 RGB in 0..1, letterboxed on grey 114; output (1, 4 + nc + 3K, N), per anchor
the box (cx, cy, w, h), nc class scores and (x, y, visibility) of K keypoints, in letterboxed px.
Decoding: best class per anchor, score threshold, per-class NMS, then back to image px (keypoints
below ``min_keypoint_visibility`` become NaN). A missing or malformed model, or an output of
another layout, raises :class:`ConfigError` naming the path. Details: docs/methods/002.md,
``detectors.onnx_keypoints``.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from pydantic import Field

from posekit.errors import ConfigError, InputError
from posekit.learn.runtime import letterbox
from posekit.stages import Detector, Models, StageParams
from posekit.types import Detection, Frame

__all__ = ["OnnxKeypointDetector", "decode_yolo_pose", "letterbox"]


def decode_yolo_pose(
    output: np.ndarray,
    *,
    num_classes: int,
    conf_threshold: float,
    iou_threshold: float,
    max_detections: int,
) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
    """Detections from one YOLOv8-pose output ``(4 + nc + 3K, N)``, in letterboxed pixels.

    Returns:
        [(class index, score, box xyxy (4,), keypoints (K, 3) x, y, visibility)] after the score
        threshold and per-class NMS, best first.
    """
    pred = np.asarray(output, dtype=np.float32).T  # (N, C)
    scores_all = pred[:, 4 : 4 + num_classes]
    cls = np.argmax(scores_all, axis=1)
    score = scores_all[np.arange(len(pred)), cls]
    keep = np.flatnonzero(score > conf_threshold)
    if len(keep) == 0:
        return []
    cx, cy, bw, bh = pred[keep, :4].T
    xywh = np.stack([cx - bw / 2, cy - bh / 2, bw, bh], axis=1)
    picked = cv2.dnn.NMSBoxesBatched(
        xywh.tolist(), score[keep].tolist(), cls[keep].tolist(), conf_threshold, iou_threshold
    )
    picked = np.asarray(picked, dtype=int).ravel()
    picked = picked[np.argsort(-score[keep][picked], kind="stable")][:max_detections]
    kpts = pred[keep][:, 4 + num_classes :].reshape(len(keep), -1, 3)
    out = []
    for i in picked:
        x0, y0, w, h = xywh[i]
        out.append((int(cls[keep][i]), float(score[keep][i]), np.array([x0, y0, x0 + w, y0 + h]), kpts[i]))
    return out


class OnnxKeypointDetector(Detector):
    """YOLOv8-pose ONNX model (onnxruntime, CPU): boxes, classes and keypoints."""

    class Params(StageParams):
        model_path: str | None = Field(
            None, description="the .onnx file (Ultralytics YOLOv8-pose export); required, none is shipped"
        )
        input_size: int = Field(640, ge=32, le=4096, description="letterbox size S (Ultralytics' default imgsz)")
        conf_threshold: float = Field(0.25, ge=0, lt=1, description="class score threshold (Ultralytics' default)")
        iou_threshold: float = Field(0.7, gt=0, le=1, description="NMS IoU threshold (Ultralytics' default)")
        max_detections: int = Field(
            300, ge=1, le=10_000, description="detections kept per image (Ultralytics' max_det)"
        )
        class_to_obj_id: dict[int, int] | None = Field(
            None, description="class index → obj_id; None: obj_id = class index + 1"
        )
        num_classes: int | None = Field(
            None, ge=1, le=10_000, description="nc; None: from the model's metadata, else len(class_to_obj_id), else 1"
        )
        min_keypoint_visibility: float = Field(
            0.0, ge=0, le=1, description="keypoints less visible than this are NaN (0: keep all, as paper 002)"
        )

    requires = frozenset({"rgb"})

    def __init__(self, params: Any = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._session: Any = None
        self._check_model_path()  # fail when the pipeline is built (posekit validate), not at the first frame

    def _check_model_path(self) -> Path:
        p = self.params
        node = type(self).__name__
        if p.model_path is None:
            raise ConfigError(
                "a YOLOv8-pose .onnx model is required (none is shipped)", node=node, field="params.model_path"
            )
        path = Path(p.model_path).expanduser()
        if not path.is_file():
            raise ConfigError(f"model file not found: {path}", node=node, field="params.model_path")
        return path

    def __getstate__(self) -> dict[str, Any]:
        """Picklable (for process executors): the onnxruntime session is re-created where it is used."""
        return {**self.__dict__, "_session": None}

    # -- model -------------------------------------------------------------------------------

    def _load(self) -> tuple[Any, str, int, int | None]:
        """(session, input name, nc, K or None), created on the first call and cached."""
        if self._session is None:
            self._session = self._open()
        return self._session

    def _open(self) -> tuple[Any, str, int, int | None]:
        p = self.params
        node = type(self).__name__
        path = self._check_model_path()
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
        if all(isinstance(s, int) for s in shape[2:]) and tuple(shape[2:]) != (p.input_size, p.input_size):
            raise ConfigError(
                f"{path}: the model takes {shape[2]}×{shape[3]} images but input_size is {p.input_size}",
                node=node,
                field="params.input_size",
            )
        meta = session.get_modelmeta().custom_metadata_map or {}
        num_kpts = None
        if "kpt_shape" in meta:
            try:
                num_kpts = int(ast.literal_eval(meta["kpt_shape"])[0])
            except (ValueError, SyntaxError, TypeError, IndexError):
                num_kpts = None
        nc = p.num_classes
        if nc is None and "names" in meta:
            try:
                nc = len(ast.literal_eval(meta["names"]))
            except (ValueError, SyntaxError, TypeError):
                nc = None
        if nc is None:
            nc = len(p.class_to_obj_id) if p.class_to_obj_id else 1
        return session, inputs[0].name, nc, num_kpts

    # -- detection ---------------------------------------------------------------------------

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        p = self.params
        session, input_name, nc, num_kpts = self._load()
        assert frame.rgb is not None
        image, r, (left, top) = letterbox(frame.rgb, p.input_size)
        blob = np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0
        try:
            (output, *_) = session.run(None, {input_name: blob})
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
        found = decode_yolo_pose(
            output[0],
            num_classes=nc,
            conf_threshold=p.conf_threshold,
            iou_threshold=p.iou_threshold,
            max_detections=p.max_detections,
        )
        height, width = frame.shape
        offset = np.array([left, top], dtype=np.float64)
        out = []
        for cls, score, box_lb, kpts_lb in found:
            obj_id = p.class_to_obj_id.get(cls) if p.class_to_obj_id is not None else cls + 1
            box = (box_lb.reshape(2, 2) - offset) / r
            box = np.clip(box, 0.0, [width, height]).ravel()
            keypoints = (kpts_lb[:, :2].astype(np.float64) - offset) / r
            visibility = kpts_lb[:, 2].astype(np.float64)
            keypoints[visibility < p.min_keypoint_visibility] = np.nan
            out.append(
                Detection(
                    obj_id=obj_id,
                    label=None if obj_id is not None else f"class_{cls}",
                    score=score,
                    bbox_xyxy=box,
                    keypoints=keypoints,
                    extra={"class_index": cls, "keypoint_visibility": visibility.round(4).tolist()},
                )
            )
        return out

    @staticmethod
    def contract_scene() -> Any:
        """The brake-plate scene; the toy model of :attr:`contract_params` finds the plate's box and keypoints."""
        from posekit.testing.scenes import toy_pose_model_scene

        return toy_pose_model_scene()[0]

    class _ContractParams:
        """A descriptor: the params of the contract test, building the toy model on first access."""

        def __get__(self, obj: Any, owner: Any) -> dict[str, Any]:
            from posekit.testing.scenes import toy_pose_model_scene

            return {"model_path": str(toy_pose_model_scene()[1]), "input_size": 320, "conf_threshold": 0.5}

    contract_params = _ContractParams()
