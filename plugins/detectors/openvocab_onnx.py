"""Boxes named by text from a user's open-vocabulary detector export (paper 003 §3.1: YOLO-World, Grounding DINO).

The text side of an open-vocabulary detector (OWL-ViT, YOLO-World) is run once, offline: the
embeddings of the class prompts ("plate", "bowl", "cup") go into a side file, so that inference
needs only the image side's ONNX graph and no text model. The adapter reads:

- **the graph** (``model_path``): inputs ``image_input`` (1, 3, S, S) float32 and ``text_input``
  (1, C, D) float32 (the prompts' embeddings); outputs ``boxes_output`` (1, N, 4) and
  ``logits_output`` (1, N, C), one score per box and prompt. ``box_format``: ``cxcywh`` in 0..1
  (OWL-ViT's ``pred_boxes``) or ``xyxy`` in input pixels (YOLO-World exports);
- **the side file** (``embeddings_path``, ``.npz``): ``embeddings`` (C, D) float32 and ``labels``
  (C,) the prompts' text.

Scores go through a sigmoid (``activation``), then class-wise NMS; a prompt listed in
``label_obj_ids`` names that object (``obj_id``), the others come out with their label only.
posekit ships no such model and fetches none.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from posekit.errors import ConfigError, InputError
from posekit.learn.runtime import to_blob
from posekit.learn.ssd_runtime import SsdLayout, decode_ssd, resize_input, unmap_boxes
from posekit.stages import Detector, Models, StageParams
from posekit.testing.toy_models import LazyParams
from posekit.types import Detection, Frame

__all__ = ["OpenVocabOnnxDetector", "read_text_embeddings"]

#: Pixel normalisations: CLIP's (OWL-ViT) and plain 0..1 (YOLO-World).
_NORMALISE = {
    "clip": ((0.48145466, 0.4578275, 0.40821073), (0.26862954, 0.26130258, 0.27577711)),
    "unit": ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
}


def read_text_embeddings(path: str | os.PathLike[str]) -> tuple[np.ndarray, tuple[str, ...]]:
    """(embeddings (C, D) float32, labels) of a side file; ConfigError naming the file and key when malformed."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"text embeddings file not found: {path}")
    try:
        data = np.load(path, allow_pickle=False)
        emb, labels = np.asarray(data["embeddings"], np.float32), tuple(str(s) for s in data["labels"])
    except (KeyError, ValueError, OSError) as err:
        raise ConfigError(f"{path}: expected an .npz with 'embeddings' (C, D) and 'labels' (C,): {err}") from err
    if emb.ndim != 2 or len(labels) != len(emb) or len(emb) == 0:
        raise ConfigError(f"{path}: embeddings of shape {emb.shape} and {len(labels)} labels do not match")
    return emb, labels


class OpenVocabOnnxDetector(Detector):
    """Boxes of the prompts in a side file, from an open-vocabulary detector's image graph."""

    class Params(StageParams):
        model_path: str = Field("models/openvocab/model.onnx", description="your export of the image-side graph")
        embeddings_path: str = Field(
            "models/openvocab/prompts.npz", description="the prompts' text embeddings (.npz: embeddings, labels)"
        )
        label_obj_ids: dict[str, int] = Field(default_factory=dict, description="prompt text → obj_id of its model")
        input_size: int = Field(
            768, ge=32, le=4096, description="the graph's square input side, px (OWL-ViT B/32: 768)"
        )
        resize: Literal["stretch", "letterbox"] = Field("stretch", description="how the frame becomes the input")
        normalise: Literal["clip", "unit"] = Field("clip", description="pixel normalisation: CLIP's or 0..1")
        box_format: Literal["cxcywh", "xyxy"] = Field("cxcywh", description="cxcywh in 0..1, or xyxy in input px")
        activation: Literal["sigmoid", "none"] = Field("sigmoid", description="applied to the logits")
        image_input: str = Field("pixel_values", description="the graph's image input name")
        text_input: str = Field("text_embeddings", description="the graph's text-embedding input name")
        boxes_output: str = Field("pred_boxes", description="the graph's box output name")
        logits_output: str = Field("logits", description="the graph's per-prompt score output name")
        conf_threshold: float = Field(0.1, ge=0, lt=1, description="score threshold (OWL-ViT's examples: 0.1)")
        iou_threshold: float = Field(0.5, gt=0, le=1, description="class-wise NMS IoU")
        max_detections: int = Field(100, ge=1, le=10_000, description="detections kept per frame")
        threads: int | None = Field(None, ge=1, le=256, description="ONNX Runtime intra-op threads (None: its choice)")

    requires = frozenset({"rgb"})

    def __init__(self, params: Any = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._session: Any = None
        self._embeddings, self._labels = self._read_embeddings()
        self._session = self._load()

    def _read_embeddings(self) -> tuple[np.ndarray, tuple[str, ...]]:
        try:
            return read_text_embeddings(self.params.embeddings_path)
        except ConfigError as err:
            raise ConfigError(err.message, node=type(self).__name__, field="params.embeddings_path") from err

    def _load(self) -> Any:
        from posekit.learn.runtime import create_session

        p = self.params
        try:
            session = create_session(p.model_path, threads=p.threads)
        except ConfigError as err:
            raise ConfigError(err.message, node=type(self).__name__, field="params.model_path") from err
        ins, outs = {i.name for i in session.get_inputs()}, {o.name for o in session.get_outputs()}
        for field, name, names in (
            ("image_input", p.image_input, ins),
            ("text_input", p.text_input, ins),
            ("boxes_output", p.boxes_output, outs),
            ("logits_output", p.logits_output, outs),
        ):
            if name not in names:
                raise ConfigError(f"{p.model_path}: no {field.split('_')[1]} named {name!r} (the graph has "
                                  f"{sorted(names)})", node=type(self).__name__, field=f"params.{field}")  # fmt: skip
        return session

    def __getstate__(self) -> dict[str, Any]:
        """Picklable (for process executors): the onnxruntime session is re-created where it is used."""
        return {**self.__dict__, "_session": None}

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        if self._session is None:
            self._session = self._load()
        p = self.params
        assert frame.rgb is not None
        size = (p.input_size, p.input_size)
        image, scale, offset = resize_input(frame.rgb, size, p.resize)
        mean, std = (np.array(v, np.float32).reshape(1, 3, 1, 1) for v in _NORMALISE[p.normalise])
        blob = (to_blob(image) - mean) / std
        try:
            boxes, logits = self._session.run([p.boxes_output, p.logits_output],
                                              {p.image_input: blob, p.text_input: self._embeddings[None]})  # fmt: skip
        except Exception as err:  # onnxruntime raises its own exception types
            raise InputError(f"{p.model_path}: onnxruntime failed: {err}") from err
        scores = 1.0 / (1.0 + np.exp(-logits[0])) if p.activation == "sigmoid" else logits[0]
        layout = SsdLayout(decoded=True, box_format=p.box_format, normalized=p.box_format == "cxcywh",
                           background_index=None, resize=p.resize)  # fmt: skip
        decoded = decode_ssd(boxes[0], scores, layout, input_size=size, conf_threshold=p.conf_threshold,
                             iou_threshold=p.iou_threshold, max_detections=p.max_detections)  # fmt: skip
        found = unmap_boxes(decoded, scale, offset, (frame.shape[1], frame.shape[0]))
        out = []
        for b, s, c in zip(found.boxes_xyxy, found.scores, found.classes, strict=True):
            label = self._labels[int(c)]
            out.append(Detection(obj_id=p.label_obj_ids.get(label), label=label, score=float(s),
                                 bbox_xyxy=b.astype(np.float64), extra={"prompt_index": int(c)}))  # fmt: skip
        return out

    @staticmethod
    def contract_scene() -> Any:
        """The default scene; the toy graph answers its box for the prompt "box"."""
        from posekit.testing.scenes import default_scene

        return default_scene()

    #: the contract test's params; the toy graph and side file are written on first access
    contract_params = LazyParams(lambda: _contract_params())


@functools.cache
def _contract_params() -> dict[str, Any]:
    from posekit.testing.scenes import default_scene
    from posekit.testing.toy_models import contract_dir, write_openvocab_model

    scene = default_scene()
    h, w = scene.frame.shape
    x0, y0, x1, y1 = scene.detections[0].bbox_xyxy
    box = [(x0 + x1) / 2 / w, (y0 + y1) / 2 / h, (x1 - x0) / w, (y1 - y0) / h]  # stretch: normalised cxcywh
    model, prompts = write_openvocab_model(contract_dir("openvocab"), boxes=[box], labels=["box", "wall"], size=64)
    return {"model_path": os.fspath(model), "embeddings_path": os.fspath(prompts), "input_size": 64,
            "label_obj_ids": {"box": 1}}  # fmt: skip
