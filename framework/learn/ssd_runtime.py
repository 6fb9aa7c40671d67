"""SSD-layout detectors through ONNX Runtime (numpy, OpenCV and onnxruntime; no torch).

The SSD facts (Liu et al. 2016, the detector of paper 001 §IV-C): default boxes ("priors") tile
several feature maps, a few scales and aspect ratios per cell; the network predicts, per prior,
box offsets against it and a softmax over the classes plus a background class. An offset
``(tx, ty, tw, th)`` decodes with the variances ``(0.1, 0.2)`` as
``cx = px + tx·0.1·pw``, ``w = pw·exp(tw·0.2)`` (likewise in y).

The export layout (posekit's own and the common one): input ``images`` (1, 3, H, W) float32
RGB in 0..1; outputs ``boxes`` (1, N, 4) and ``scores`` (1, N, C). posekit's exports are
*decoded*: boxes are normalised xyxy of the network input, scores are softmax probabilities
with the background in column 0 (C = nc + 1). A *with-priors* export gives the raw offsets
instead; its priors (N, 4) normalised cx, cy, w, h come from a ``.npy`` file or ``model.json``.

Decoding (:func:`decode_ssd`): every (prior, class) pair above the score threshold is a
candidate (SSD scores each class on its own), then class-wise NMS (``cv2.dnn.NMSBoxesBatched``,
as ``detectors.yolo_onnx``) and the top ``max_detections``, mapped back to image pixels.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posekit.errors import ConfigError, InputError
from posekit.lazy import lazy_module
from posekit.learn.runtime import (
    PAD_VALUE,
    Decoded,
    ModelInfo,
    create_session,
    letterbox,
    resolve_model,
    to_blob,
)

cv2 = lazy_module("cv2")

__all__ = [
    "SSD_LAYOUT",
    "VARIANCES",
    "SsdLayout",
    "SsdSession",
    "decode_offsets",
    "decode_ssd",
    "encode_offsets",
    "load_ssd",
    "make_priors",
    "merge_decoded",
    "mirror_boxes",
    "resize_input",
]

#: ``output.layout`` of an SSD model.json.
SSD_LAYOUT = "ssd"
#: The SSD paper's offset variances (centre, size).
VARIANCES = (0.1, 0.2)
_RESIZES = ("letterbox", "stretch")


def make_priors(
    feature_shapes: Sequence[tuple[int, int]],
    input_size: tuple[int, int],
    scales: Sequence[float],
    aspect_ratios: Sequence[Sequence[float]],
) -> np.ndarray:
    """SSD default boxes, level by level, cells row-major, the priors of a cell together.

    Args:
        feature_shapes: (H_l, W_l) of each level; input_size: (W, H) of the network input.
        scales: L + 1 sizes as fractions of the input side: level l has s_l and sqrt(s_l·s_{l+1}) at ratio 1.
        aspect_ratios: per level, the ratios r (each adds r and 1/r, w = s·√r, h = s/√r).

    Returns:
        priors: (N, 4) cx, cy, w, h normalised to the input, clipped to 0..1.
    """
    if len(scales) != len(feature_shapes) + 1 or len(aspect_ratios) != len(feature_shapes):
        raise ConfigError(f"priors: need L + 1 scales and L ratio lists for L = {len(feature_shapes)} levels, got "
                          f"{len(scales)} scales and {len(aspect_ratios)} lists", field="scales")  # fmt: skip
    out = []
    for lvl, (h, w) in enumerate(feature_shapes):
        s, s_next = float(scales[lvl]), float(scales[lvl + 1])
        wh = [(s, s), (np.sqrt(s * s_next),) * 2]
        for r in aspect_ratios[lvl]:
            q = np.sqrt(float(r))
            wh += [(s * q, s / q), (s / q, s * q)]
        sizes = np.array(wh, np.float64)  # (A, 2) fractions of the input's width and height alike
        gy, gx = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
        centres = np.stack([gx.ravel(), gy.ravel()], axis=1)  # (H·W, 2)
        a = len(sizes)
        cells = np.concatenate([np.repeat(centres, a, axis=0), np.tile(sizes, (h * w, 1))], axis=1)
        out.append(cells)
    del input_size  # square fractions of each side: the same priors whatever the input's aspect
    return np.clip(np.concatenate(out), 0.0, 1.0).astype(np.float32)


def encode_offsets(
    boxes_xyxy: np.ndarray, priors: np.ndarray, variances: tuple[float, float] = VARIANCES
) -> np.ndarray:
    """Offsets of boxes against priors: ``boxes_xyxy: (N, 4)`` normalised, ``priors: (N, 4)`` cx, cy, w, h → (N, 4)."""
    wh = np.maximum(boxes_xyxy[:, 2:] - boxes_xyxy[:, :2], 1e-9)
    centre = 0.5 * (boxes_xyxy[:, :2] + boxes_xyxy[:, 2:])
    t_xy = (centre - priors[:, :2]) / (variances[0] * priors[:, 2:])
    t_wh = np.log(wh / priors[:, 2:]) / variances[1]
    return np.concatenate([t_xy, t_wh], axis=1)


def decode_offsets(offsets: np.ndarray, priors: np.ndarray, variances: tuple[float, float] = VARIANCES) -> np.ndarray:
    """The inverse of :func:`encode_offsets`: ``offsets: (N, 4)``, ``priors: (N, 4)`` → boxes (N, 4) xyxy normalised."""
    centre = priors[:, :2] + offsets[:, :2] * variances[0] * priors[:, 2:]
    wh = priors[:, 2:] * np.exp(np.clip(offsets[:, 2:] * variances[1], -20.0, 20.0))
    return np.concatenate([centre - wh / 2, centre + wh / 2], axis=1)


@dataclass(frozen=True)
class SsdLayout:
    """How an SSD export's outputs read.

    Attributes:
        decoded: boxes are boxes (True) or offsets against ``priors`` (False).
        box_format: "xyxy" or "cxcywh" (decoded boxes); normalized: in 0..1 of the input (else input px).
        background_index: the score column of the background (None: there is none).
        priors: (N, 4) normalised cx, cy, w, h (with-priors layout); variances: of the offsets.
        resize: "letterbox" (scale to fit, centred on grey) or "stretch" (resize to the input, the SSD paper's).
        boxes_output, scores_output: output names (None: by shape, boxes being the (1, N, 4) one).
    """

    decoded: bool = True
    box_format: str = "xyxy"
    normalized: bool = True
    background_index: int | None = 0
    priors: np.ndarray | None = field(default=None, compare=False)
    variances: tuple[float, float] = VARIANCES
    resize: str = "letterbox"
    boxes_output: str | None = None
    scores_output: str | None = None


def decode_ssd(
    boxes: np.ndarray,
    scores: np.ndarray,
    layout: SsdLayout,
    *,
    input_size: tuple[int, int],
    conf_threshold: float = 0.25,
    iou_threshold: float = 0.45,
    max_detections: int = 200,
    pre_nms_top_k: int = 4000,
) -> Decoded:
    """Detections in input px from one SSD output pair ``boxes: (N, 4)``, ``scores: (N, C)`` (batch axis optional).

    Class indices skip the background column. Every (prior, class) pair above ``conf_threshold``
    is a candidate; the ``pre_nms_top_k`` best go to class-wise NMS; sorted by score (stable), truncated.
    """
    boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
    scores = np.asarray(scores, np.float32)
    scores = scores.reshape(-1, scores.shape[-1])
    if len(scores) != len(boxes):
        raise InputError(f"decode_ssd: boxes give N = {len(boxes)}, scores N = {len(scores)}")
    if not layout.decoded:
        if layout.priors is None or len(layout.priors) != len(boxes):
            n = None if layout.priors is None else len(layout.priors)
            raise InputError(f"decode_ssd: offsets of N = {len(boxes)} priors need as many priors, got {n}")
        xyxy = decode_offsets(boxes, layout.priors, layout.variances)
    elif layout.box_format == "cxcywh":
        xyxy = np.concatenate([boxes[:, :2] - boxes[:, 2:] / 2, boxes[:, :2] + boxes[:, 2:] / 2], axis=1)
    else:
        xyxy = boxes
    if layout.normalized or not layout.decoded:
        xyxy = xyxy * np.tile(np.asarray(input_size, np.float32), 2)
    classes_all = np.arange(scores.shape[1])
    if layout.background_index is not None:
        keep_cols = classes_all != layout.background_index
        scores, classes_all = scores[:, keep_cols], np.arange(int(keep_cols.sum()))
    prior_idx, cls = np.nonzero(scores > conf_threshold)
    cand = scores[prior_idx, cls]
    empty = Decoded(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64))
    if len(cand) == 0:
        return empty
    top = np.argsort(-cand, kind="stable")[:pre_nms_top_k]
    prior_idx, cls, cand = prior_idx[top], cls[top], cand[top]
    bx = xyxy[prior_idx].astype(np.float32)
    xywh = np.concatenate([bx[:, :2], bx[:, 2:] - bx[:, :2]], axis=1)
    picked = cv2.dnn.NMSBoxesBatched(xywh.tolist(), cand.tolist(), cls.tolist(), float(conf_threshold),
                                     float(iou_threshold))  # fmt: skip
    picked = np.asarray(picked, dtype=np.int64).reshape(-1)
    if len(picked) == 0:
        return empty
    picked = picked[np.argsort(-cand[picked], kind="stable")][:max_detections]
    return Decoded(bx[picked], cand[picked], classes_all[cls[picked]].astype(np.int64))


def resize_input(
    rgb: np.ndarray, size: tuple[int, int], resize: str, pad_value: int = PAD_VALUE
) -> tuple[np.ndarray, tuple[float, float], tuple[int, int]]:
    """``rgb: (H, W, 3)`` as the network takes it: letterboxed or stretched to ``size`` (W, H).

    Returns:
        (image (H_in, W_in, 3) uint8, (rx, ry) scales, (left, top) padding): an image x lands at x·rx + left.
    """
    if resize == "letterbox":
        image, r, offset = letterbox(rgb, size, pad_value)
        return image, (r, r), offset
    h, w = rgb.shape[:2]
    image = cv2.resize(rgb, (int(size[0]), int(size[1])), interpolation=cv2.INTER_LINEAR)
    return image, (size[0] / w, size[1] / h), (0, 0)


def unmap_boxes(
    decoded: Decoded, scale: tuple[float, float], offset: tuple[int, int], image_size: tuple[int, int]
) -> Decoded:
    """Boxes in input px back to the image (W, H), the inverse of :func:`resize_input`, clipped to it."""
    s = np.tile(np.asarray(scale, np.float32), 2)
    off = np.tile(np.asarray(offset, np.float32), 2)
    boxes = (decoded.boxes_xyxy - off) / s
    boxes = np.clip(boxes, 0.0, np.tile(np.asarray(image_size, np.float32), 2))
    return Decoded(boxes, decoded.scores, decoded.classes)


def mirror_boxes(decoded: Decoded, width: int) -> Decoded:
    """Boxes found on the left-right mirrored image, in the original image (pixel edges, width ``width``)."""
    b = decoded.boxes_xyxy
    mirrored = np.stack([width - b[:, 2], b[:, 1], width - b[:, 0], b[:, 3]], axis=1) if len(b) else b
    return Decoded(mirrored.astype(np.float32), decoded.scores, decoded.classes)


def merge_decoded(a: Decoded, b: Decoded, iou_threshold: float, max_detections: int) -> Decoded:
    """Two detection sets of one image merged by class-wise NMS (the best-scored box of each overlap kept)."""
    boxes = np.concatenate([a.boxes_xyxy, b.boxes_xyxy]).astype(np.float32)
    scores = np.concatenate([a.scores, b.scores]).astype(np.float32)
    classes = np.concatenate([a.classes, b.classes]).astype(np.int64)
    if len(boxes) == 0:
        return Decoded(boxes.reshape(0, 4), scores, classes)
    xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)
    picked = cv2.dnn.NMSBoxesBatched(xywh.tolist(), scores.tolist(), classes.tolist(), 0.0, float(iou_threshold))
    picked = np.asarray(picked, dtype=np.int64).reshape(-1)
    picked = picked[np.argsort(-scores[picked], kind="stable")][:max_detections]
    return Decoded(boxes[picked], scores[picked], classes[picked])


class SsdSession:
    """A loaded SSD-layout model, checked against its class map and layout: ``predict(rgb)``.

    Build it with :func:`load_ssd`. Attributes: ``path``, ``layout``, ``num_classes``,
    ``class_obj_ids``, ``class_names``, ``input_size`` (W, H), ``info`` (the model.json, or None).
    """

    def __init__(self, session: Any, path: Path, layout: SsdLayout, classes: tuple[tuple[int, str], ...],
                 input_size: tuple[int, int], info: ModelInfo | None, scale: float) -> None:  # fmt: skip
        self.session, self.path, self.layout, self.info = session, path, layout, info
        self.input_name = session.get_inputs()[0].name
        self.class_obj_ids = tuple(o for o, _ in classes)
        self.class_names = tuple(n for _, n in classes)
        self.num_classes = len(classes)
        self.input_size = input_size
        self.pad_value = info.pad_value if info else PAD_VALUE
        self.scale = scale
        names = [o.name for o in session.get_outputs()]
        self._order = [names.index(layout.boxes_output or names[0]), names.index(layout.scores_output or names[1])]

    def run(self, blob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The raw (boxes (N, 4), scores (N, C)) of one (1, 3, H, W) blob."""
        outputs = self.session.run(None, {self.input_name: blob})
        return np.asarray(outputs[self._order[0]])[0], np.asarray(outputs[self._order[1]])[0]

    def predict(self, rgb: np.ndarray, *, conf_threshold: float = 0.25, iou_threshold: float = 0.45,
                max_detections: int = 200) -> Decoded:  # fmt: skip
        """Detections of ``rgb: (H, W, 3)`` uint8 in its own pixels (resize, run, decode, NMS, map back)."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(f"{self.path}: expected an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        image, scale, offset = resize_input(rgb, self.input_size, self.layout.resize, self.pad_value)
        try:
            boxes, scores = self.run(to_blob(image, self.scale))
        except Exception as err:  # onnxruntime raises its own exception types
            raise InputError(f"{self.path}: onnxruntime failed: {err}") from err
        decoded = decode_ssd(boxes, scores, self.layout, input_size=self.input_size, conf_threshold=conf_threshold,
                             iou_threshold=iou_threshold, max_detections=max_detections)  # fmt: skip
        return unmap_boxes(decoded, scale, offset, (rgb.shape[1], rgb.shape[0]))


def layout_from_json(info: ModelInfo, path: Path) -> SsdLayout:
    """The :class:`SsdLayout` an SSD model.json records (``output`` with layout "ssd")."""
    out = info.raw.get("output")
    if not isinstance(out, dict) or out.get("layout") != SSD_LAYOUT:
        got = out.get("layout") if isinstance(out, dict) else out
        raise ConfigError(f"{path}: output.layout: expected {SSD_LAYOUT!r} (an SSD export), got {got!r}")
    boxes, scores = out.get("boxes") or {}, out.get("scores") or {}
    priors = out.get("priors")
    if not out.get("decoded", True) and priors is None:
        raise ConfigError(f"{path}: output.priors: a with-priors layout (decoded false) needs its priors")
    resize = info.raw.get("input", {}).get("resize", "letterbox")
    if resize not in _RESIZES:
        raise ConfigError(f"{path}: input.resize: expected one of {list(_RESIZES)}, got {resize!r}")
    variances = tuple(float(v) for v in out.get("variances", VARIANCES))
    return SsdLayout(
        decoded=bool(out.get("decoded", True)),
        box_format=str(boxes.get("format", "xyxy")),
        normalized=bool(boxes.get("normalized", True)),
        background_index=scores.get("background_index", 0),
        priors=None if priors is None else np.asarray(priors, np.float32).reshape(-1, 4),
        variances=(variances[0], variances[1]),
        resize=resize,
        boxes_output=boxes.get("name"),
        scores_output=scores.get("name"),
    )


def _output_shapes(session: Any, path: Path, size: tuple[int, int]) -> dict[str, tuple[int, ...]]:
    """Every output's shape, found by running a grey image (exports may leave N symbolic)."""
    blob = np.full((1, 3, size[1], size[0]), PAD_VALUE / 255.0, np.float32)
    try:
        outs = session.run(None, {session.get_inputs()[0].name: blob})
    except Exception as err:
        raise ConfigError(f"{path}: the model does not run on a (1, 3, {size[1]}, {size[0]}) input: {err}") from err
    return {o.name: tuple(np.asarray(v).shape) for o, v in zip(session.get_outputs(), outs, strict=True)}


def _check_outputs(path: Path, shapes: dict[str, tuple[int, ...]], layout: SsdLayout, nc: int) -> SsdLayout:
    """Pick the boxes and scores outputs and check them: (1, N, 4) and (1, N, nc [+ 1 background])."""
    names = list(shapes)
    want_c = nc + (layout.background_index is not None)
    expected = f"boxes (1, N, 4) and scores (1, N, {want_c}) (nc = {nc}" + (
        ", with a background column)" if layout.background_index is not None else ", no background)"
    )
    if len(names) < 2:
        raise ConfigError(f"{path}: expected two SSD outputs, {expected}; got {shapes}")
    b_name = layout.boxes_output or next((n for n in names if shapes[n][-1:] == (4,)), names[0])
    s_name = layout.scores_output or next(n for n in names if n != b_name)
    for name in (b_name, s_name):
        if name not in shapes:
            raise ConfigError(f"{path}: no output named {name!r}; the model has {names}")
    b, s = shapes[b_name], shapes[s_name]
    ok = len(b) == 3 and len(s) == 3 and b[0] == s[0] == 1 and b[2] == 4 and s[2] == want_c and b[1] == s[1]
    if not ok:
        raise ConfigError(f"{path}: expected the SSD outputs {expected}; got {b_name} {b}, {s_name} {s}")
    if layout.background_index is not None and not 0 <= layout.background_index < want_c:
        raise ConfigError(f"{path}: background_index {layout.background_index} is not a column of the {want_c} scores")
    if not layout.decoded and (layout.priors is None or layout.priors.shape != (b[1], 4)):
        got = None if layout.priors is None else layout.priors.shape
        raise ConfigError(f"{path}: the with-priors layout needs priors of shape ({b[1]}, 4), got {got}",
                          field="priors_path")  # fmt: skip
    return SsdLayout(**{**layout.__dict__, "boxes_output": b_name, "scores_output": s_name})


def load_ssd(
    path: str | os.PathLike[str],
    *,
    layout: SsdLayout | None = None,
    class_obj_ids: Sequence[int] | None = None,
    threads: int | None = None,
    input_scale: float = 1.0 / 255.0,
) -> SsdSession:
    """Load an SSD-layout ONNX model and check it (at build time, so a bad model fails early).

    Args:
        path: a model folder (``model.onnx`` + ``model.json``) or an ``.onnx`` file (its ``.json``
            sibling is read when present); a shipped model by ``models/<scenario>/<kind>``.
        layout: how the outputs read (None: from model.json, which then must say it).
        class_obj_ids: obj_id per class index (needed without model.json; overrides it when given).
        input_scale: uint8 → input factor, without model.json.

    Raises:
        ConfigError: missing or unloadable file, no layout or class map, outputs of other shapes.
    """
    onnx_path, info = resolve_model(path)
    session = create_session(onnx_path, threads=threads)
    if layout is None:
        if info is None:
            raise ConfigError(f"{onnx_path}: no model.json beside it: give the layout (decoded, box format, ...)",
                              field="layout")  # fmt: skip
        layout = layout_from_json(info, onnx_path.with_suffix(".json"))
    shape = session.get_inputs()[0].shape
    if len(shape) != 4 or not all(isinstance(d, int) for d in shape[2:]):
        raise ConfigError(f"{onnx_path}: expected a fixed input of shape (1, 3, H, W), got {shape}")
    size = (int(shape[3]), int(shape[2]))
    shapes = _output_shapes(session, onnx_path, size)
    if info is not None and class_obj_ids is None:
        classes = tuple(zip(info.class_obj_ids, info.class_names, strict=True))
    elif class_obj_ids is not None:
        names = info.class_names if info is not None and len(info.class_names) == len(class_obj_ids) else ()
        classes = tuple((int(o), names[i] if names else f"class_{i}") for i, o in enumerate(class_obj_ids))
    else:
        raise ConfigError(f"{onnx_path}: no class map: no model.json beside it and no class_obj_ids",
                          field="class_obj_ids")  # fmt: skip
    layout = _check_outputs(onnx_path, shapes, layout, len(classes))
    return SsdSession(session, onnx_path, layout, classes, size, info, info.scale if info else input_scale)
