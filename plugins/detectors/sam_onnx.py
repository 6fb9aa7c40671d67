"""Masks for upstream boxes from a user's Segment Anything export (paper 003 §3.1's SAM step).

A prompted detector: its node takes the boxes of any detector (or a selector's fan-in), runs the
image encoder once per frame and the prompt decoder once per box, and passes each detection on
with SAM's mask (and the mask's box). It reads the common export layout of Segment Anything
(Kirillov et al. 2023):

- **encoder** (``encoder_path``): one input, the image resized so that its longest side is
  ``image_size`` (1024), normalised by SAM's pixel mean and std, zero-padded at the bottom and
  right to a square, NCHW float32; one output, the embeddings (1, 256, 64, 64);
- **decoder** (``decoder_path``, the layout of segment-anything's ``scripts/export_onnx_model.py``):
  inputs ``image_embeddings``, ``point_coords`` (1, P, 2) in the resized image's pixels,
  ``point_labels`` (1, P) (a box is two points labelled 2 and 3), ``mask_input`` (1, 1, 256, 256),
  ``has_mask_input`` (1,) and ``orig_im_size`` (2,); outputs ``masks`` (1, M, H, W) logits at the
  original size and ``iou_predictions`` (1, M). With M > 1 (multimask) the best-predicted is kept.

posekit ships no SAM weights and fetches none: export your own (the encoder with any of the
public export scripts, the decoder with segment-anything's) and give the two paths.
"""

from __future__ import annotations

import functools
import os
from typing import Any

import numpy as np
from pydantic import Field

from posekit.errors import ConfigError
from posekit.lazy import lazy_module
from posekit.stages import Detector, Models, StageParams
from posekit.testing.toy_models import LazyParams
from posekit.types import Detection, Frame

cv2 = lazy_module("cv2")

__all__ = ["SamOnnxDetector", "sam_box_prompt", "sam_preprocess"]

#: SAM's pixel normalisation (RGB, 0..255).
PIXEL_MEAN = (123.675, 116.28, 103.53)
PIXEL_STD = (58.395, 57.12, 57.375)
_DECODER_INPUTS = ("image_embeddings", "point_coords", "point_labels", "mask_input", "has_mask_input", "orig_im_size")


def sam_preprocess(rgb: np.ndarray, image_size: int) -> tuple[np.ndarray, float]:
    """(1, 3, S, S) float32 encoder input of an (H, W, 3) uint8 RGB image, and the resize scale S / max(H, W)."""
    h, w = rgb.shape[:2]
    scale = image_size / max(h, w)
    nh, nw = round(h * scale), round(w * scale)
    resized = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR).astype(np.float32)
    norm = (resized - np.array(PIXEL_MEAN, np.float32)) / np.array(PIXEL_STD, np.float32)
    blob = np.zeros((image_size, image_size, 3), np.float32)
    blob[:nh, :nw] = norm
    return np.ascontiguousarray(blob.transpose(2, 0, 1)[None]), scale


def sam_box_prompt(bbox_xyxy: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The decoder's point_coords (1, 2, 2) and point_labels (1, 2) of a box (pixel edges) in the resized image.

    SAM takes a box as its top-left and bottom-right corners, labelled 2 and 3, in pixel
    coordinates of the resized image; posekit's pixel-edge box is moved to corner pixel centres.
    """
    x0, y0, x1, y1 = np.asarray(bbox_xyxy, dtype=np.float64)
    corners = np.array([[x0, y0], [x1 - 1.0, y1 - 1.0]]) * scale
    return corners[None].astype(np.float32), np.array([[2.0, 3.0]], np.float32)


class SamOnnxDetector(Detector):
    """Each upstream detection with the mask a Segment Anything export draws in its box."""

    class Params(StageParams):
        encoder_path: str = Field(
            "models/sam/encoder.onnx", description="your export of SAM's image encoder (one input, one output)"
        )
        decoder_path: str = Field(
            "models/sam/decoder.onnx", description="your export of SAM's prompt decoder (segment-anything's layout)"
        )
        image_size: int = Field(1024, ge=32, le=4096, description="the encoder's square input side, px (SAM: 1024)")
        mask_threshold: float = Field(0.0, description="mask logit threshold (SAM's 0)")
        min_mask_px: int = Field(20, ge=0, le=10_000_000, description="detections whose mask is smaller are dropped")
        threads: int | None = Field(None, ge=1, le=256, description="ONNX Runtime intra-op threads (None: its choice)")

    requires = frozenset({"rgb"})
    consumes = "detections"

    def __init__(self, params: Any = None, *, seed: int = 0) -> None:
        super().__init__(params, seed=seed)
        self._sessions: tuple[Any, Any] | None = self._load()  # at build time: `posekit validate` checks the files

    def _load(self) -> tuple[Any, Any]:
        from posekit.learn.runtime import create_session

        p = self.params
        out = []
        for field, path in (("encoder_path", p.encoder_path), ("decoder_path", p.decoder_path)):
            try:
                out.append(create_session(path, threads=p.threads))
            except ConfigError as err:
                raise ConfigError(err.message, node=type(self).__name__, field=f"params.{field}") from err
        names = {i.name for i in out[1].get_inputs()}
        missing = [n for n in _DECODER_INPUTS if n not in names]
        if missing:
            raise ConfigError(f"{p.decoder_path}: decoder inputs {sorted(names)} lack {missing} (segment-anything's "
                              "export layout)", node=type(self).__name__, field="params.decoder_path")  # fmt: skip
        return out[0], out[1]

    def __getstate__(self) -> dict[str, Any]:
        """Picklable (for process executors): the sessions are re-created where they are used."""
        return {**self.__dict__, "_sessions": None}

    def detect(self, *, frame: Frame, models: Models, detections: list[Detection]) -> list[Detection]:  # type: ignore[override]
        if not detections:
            return []
        if self._sessions is None:
            self._sessions = self._load()
        encoder, decoder = self._sessions
        p = self.params
        assert frame.rgb is not None
        blob, scale = sam_preprocess(frame.rgb, p.image_size)
        embeddings = encoder.run(None, {encoder.get_inputs()[0].name: blob})[0]
        h, w = frame.shape
        feed = {"image_embeddings": embeddings, "mask_input": np.zeros((1, 1, 256, 256), np.float32),
                "has_mask_input": np.zeros(1, np.float32), "orig_im_size": np.array([h, w], np.float32)}  # fmt: skip
        out = []
        for det in detections:
            coords, labels = sam_box_prompt(det.bbox_xyxy, scale)
            masks, iou = decoder.run(["masks", "iou_predictions"], {**feed, "point_coords": coords,
                                                                    "point_labels": labels})  # fmt: skip
            best = int(np.argmax(iou[0]))
            mask = masks[0, best] > p.mask_threshold
            if mask.shape != (h, w):
                raise ConfigError(f"{p.decoder_path}: masks of shape {mask.shape}, the frame is {(h, w)}",
                                  node=type(self).__name__, field="params.decoder_path")  # fmt: skip
            ys, xs = np.nonzero(mask)
            if len(xs) < max(1, p.min_mask_px):
                continue
            box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=np.float64)
            extra = {**det.extra, "sam_iou": float(iou[0, best]), "prompt_box": det.bbox_xyxy.tolist()}
            out.append(Detection(obj_id=det.obj_id, label=det.label, score=det.score, bbox_xyxy=box, mask=mask,
                                 keypoints=det.keypoints, angle_rad=det.angle_rad, extra=extra))  # fmt: skip
        return out

    @staticmethod
    def contract_scene() -> Any:
        """The default scene: its box prompts the toy SAM pair, whose mask is the box."""
        from posekit.testing.scenes import default_scene

        return default_scene()

    #: the contract test's params; the toy pair is written on first access
    contract_params = LazyParams(lambda: _contract_params())


@functools.cache
def _contract_params() -> dict[str, Any]:
    from posekit.testing.toy_models import contract_dir, write_sam_pair

    folder = contract_dir("sam")
    encoder, decoder = write_sam_pair(folder, image_size=64)
    return {"encoder_path": os.fspath(encoder), "decoder_path": os.fspath(decoder), "image_size": 64}
