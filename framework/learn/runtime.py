"""Inference of YOLO-style ONNX models through ONNX Runtime (numpy, OpenCV and onnxruntime; no torch).

The model layout is YOLOv8's export (posekit's own exports and users' Ultralytics exports alike):

- input ``images``: (1, 3, H, W) float32 RGB in 0..1, the image letterboxed (scaled to fit,
  centred, padded with grey 114);
- output: (1, 4 + nc, N) for a detector, (1, 4 + nc + 3K, N) for a pose model: per anchor the box
  cx, cy, w, h in input px, nc class scores after the sigmoid, then x, y (input px) and the
  visibility (after the sigmoid) of each of the K keypoints.

Decoding keeps the best class per anchor above the score threshold, runs class-aware NMS
(``cv2.dnn.NMSBoxesBatched``, the per-class form of ``cv2.dnn.NMSBoxes``) and maps the boxes back
to the image's pixels. The class map (class index → obj_id) comes from the ``model.json`` beside
the ONNX file, or else from the caller. A model that does not fit (another output layout, an
input size other than asked, no class map) raises :class:`ConfigError` naming the expected and
the actual shapes.
"""

from __future__ import annotations

import ast
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posekit.errors import ConfigError, InputError
from posekit.geometry.keypoints import KeypointMirror
from posekit.lazy import lazy_module

cv2 = lazy_module("cv2")

__all__ = [
    "MODEL_JSON",
    "MODEL_ONNX",
    "PAD_VALUE",
    "Decoded",
    "ModelInfo",
    "YoloSession",
    "create_session",
    "decode_output",
    "expected_anchors",
    "letterbox",
    "load_yolo",
    "onnx_metadata",
    "read_model_json",
    "resolve_model",
    "resolve_model_path",
    "shipped_models_dir",
    "to_blob",
]

MODEL_ONNX, MODEL_JSON = "model.onnx", "model.json"
#: Letterbox grey, as Ultralytics pads.
PAD_VALUE = 114
_KINDS = ("detector", "keypoints", "rotation", "grid-transformer")


@dataclass(frozen=True)
class ModelInfo:
    """What posekit's ``model.json`` says about a model (the parts inference needs).

    Attributes:
        kind: "detector", "keypoints", "rotation" or "grid-transformer".
        input_width, input_height: the network input size, px (a grid model: cells per side).
        class_names: name of each class index; class_obj_ids: obj_id of each class index.
        keypoint_names: name of each keypoint (empty for a detector).
        pad_value: letterbox grey; scale: factor from uint8 to the network's input.
        crop_fill: a second-pass (crop) model's fill (:mod:`posekit.learn.crops`), None otherwise.
        keypoint_mirror: the mirror symmetry the keypoints are labelled modulo (relabel them by
            :func:`posekit.geometry.keypoints.relabel_by_winding`), None otherwise.
        raw: the whole JSON document.
    """

    kind: str
    input_width: int
    input_height: int
    class_names: tuple[str, ...]
    class_obj_ids: tuple[int, ...]
    keypoint_names: tuple[str, ...] = ()
    pad_value: int = PAD_VALUE
    scale: float = 1.0 / 255.0
    crop_fill: float | None = None
    keypoint_mirror: KeypointMirror | None = None
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def num_classes(self) -> int:
        return len(self.class_obj_ids)

    @property
    def num_keypoints(self) -> int:
        return len(self.keypoint_names)


def _get(doc: dict[str, Any], key: str, kind: type | tuple[type, ...], path: Path) -> Any:
    value = doc.get(key)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise ConfigError(f"{path}: {key}: expected {getattr(kind, '__name__', kind)}, got {value!r}")
    return value


def read_model_json(path: str | os.PathLike[str]) -> ModelInfo:
    """Read a posekit ``model.json``.

    Raises:
        ConfigError: unreadable JSON, or a missing or malformed field (named, with its value).
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path}: cannot read model.json: {err}") from err
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a JSON object, got {type(doc).__name__}")
    kind = doc.get("kind")
    if kind not in _KINDS:
        raise ConfigError(f"{path}: kind: expected one of {list(_KINDS)}, got {kind!r}")
    inp = _get(doc, "input", dict, path)
    width, height = _get(inp, "width", int, path), _get(inp, "height", int, path)
    classes = _get(doc, "classes", list, path)
    if not classes:
        raise ConfigError(f"{path}: classes: the class map is empty")
    names, obj_ids = [], []
    for i, entry in enumerate(classes):
        if not isinstance(entry, dict) or entry.get("index") != i or not isinstance(entry.get("obj_id"), int):
            raise ConfigError(
                f"{path}: classes[{i}]: expected {{'index': {i}, 'name': ..., 'obj_id': int}}, got {entry!r}"
            )
        names.append(str(entry.get("name", f"class_{i}")))
        obj_ids.append(int(entry["obj_id"]))
    kpts = doc.get("keypoints") or {}
    kpt_names = tuple(str(n) for n in kpts.get("names", ())) if isinstance(kpts, dict) else ()
    if kind == "keypoints" and not kpt_names:
        raise ConfigError(f"{path}: keypoints.names: a keypoint model needs its keypoint names")
    mirror = _mirror(kpts.get("mirror") if isinstance(kpts, dict) else None, len(kpt_names), path)
    crop = doc.get("crop") if kind != "rotation" else None  # a rotation model's crop is its margin (learn.rotation)
    fill = crop.get("fill") if isinstance(crop, dict) else None
    if crop is not None and (not isinstance(fill, (int, float)) or isinstance(fill, bool) or not 0 < fill <= 1):
        raise ConfigError(f"{path}: crop.fill: expected a number in (0, 1], got {fill!r}")
    return ModelInfo(
        kind=kind,
        input_width=width,
        input_height=height,
        class_names=tuple(names),
        class_obj_ids=tuple(obj_ids),
        keypoint_names=kpt_names,
        pad_value=int(inp.get("pad_value", PAD_VALUE)),
        scale=float(inp.get("scale", 1.0 / 255.0)),
        crop_fill=None if fill is None else float(fill),
        keypoint_mirror=mirror,
        raw=doc,
    )


def _mirror(doc: Any, k: int, path: Path) -> KeypointMirror | None:
    """``keypoints.mirror`` of a model.json, checked (a permutation of the K keypoints)."""
    if doc is None:
        return None
    try:
        perm = tuple(int(i) for i in doc["permutation"])
        polygon = tuple(int(i) for i in doc["polygon"])
        sign = int(doc["image_sign"])
    except (KeyError, TypeError, ValueError) as err:
        raise ConfigError(
            f"{path}: keypoints.mirror: expected permutation, polygon and image_sign, got {doc!r}"
        ) from err
    if sorted(perm) != list(range(k)) or not set(polygon) <= set(range(k)) or len(polygon) < 3 or sign not in (-1, 1):
        raise ConfigError(f"{path}: keypoints.mirror: not a mirror of {k} keypoints: {doc!r}")
    return KeypointMirror(perm, polygon, sign)


def create_session(path: str | os.PathLike[str], *, threads: int | None = None) -> Any:
    """An ONNX Runtime CPU session of ``path`` (``threads``: intra-op threads, None: onnxruntime's choice).

    Raises:
        ConfigError: the file is missing or is not a model onnxruntime can load.
    """
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"model file not found: {path}")
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.inter_op_num_threads = 1
    if threads is not None:
        opts.intra_op_num_threads = int(threads)
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own exception types
        raise ConfigError(f"cannot load ONNX model {path}: {err}") from err


def letterbox(
    rgb: np.ndarray, size: int | tuple[int, int], pad_value: int = PAD_VALUE
) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Scale ``rgb: (H, W, 3)`` to fit ``size`` (S or (W, H)), centred on grey ``pad_value``.

    Returns:
        (letterboxed (H_in, W_in, 3) uint8, scale r, (left, top) padding in px). A pixel-edge
        coordinate x (boxes) lands at x·r + left; a pixel-centre coordinate u (keypoints, centres
        at integers) at (u + 0.5)·r − 0.5 + left, and likewise in y.
    """
    out_w, out_h = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
    h, w = rgb.shape[:2]
    r = min(out_w / w, out_h / h)
    new_w, new_h = max(1, round(w * r)), max(1, round(h * r))
    resized = rgb if (new_w, new_h) == (w, h) else cv2.resize(rgb, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    left, top = (out_w - new_w) // 2, (out_h - new_h) // 2
    out = np.full((out_h, out_w, 3), pad_value, np.uint8)
    out[top : top + new_h, left : left + new_w] = resized
    return out, r, (left, top)


def to_blob(image: np.ndarray, scale: float = 1.0 / 255.0) -> np.ndarray:
    """(H, W, 3) uint8 RGB → (1, 3, H, W) float32 × ``scale``."""
    return np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32) * np.float32(scale)


def expected_anchors(width: int, height: int, strides: tuple[int, ...] = (8, 16, 32)) -> int:
    """N of a YOLOv8 output for a ``width`` × ``height`` input: the cells of every level."""
    return sum(-(-height // s) * -(-width // s) for s in strides)


@dataclass(frozen=True)
class Decoded:
    """Detections of one image.

    Attributes:
        boxes_xyxy: (D, 4) px; scores: (D,); classes: (D,) int class indices;
        keypoints: (D, K, 3) x, y (px) and visibility, or None for a detector.
    """

    boxes_xyxy: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    keypoints: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.scores)


def decode_output(
    output: np.ndarray,
    *,
    num_classes: int,
    num_keypoints: int = 0,
    conf_threshold: float = 0.25,
    iou_threshold: float = 0.7,
    max_detections: int = 300,
) -> Decoded:
    """Detections from one YOLOv8 output ``(C, N)`` or ``(1, C, N)``, C = 4 + nc + 3K, in input pixels.

    Keeps the best class per anchor when its score exceeds ``conf_threshold``, then class-aware
    NMS at ``iou_threshold``; the result is sorted by decreasing score (stable) and truncated.
    """
    pred = np.asarray(output, dtype=np.float32)
    pred = pred[0] if pred.ndim == 3 else pred
    c = 4 + num_classes + 3 * num_keypoints
    if pred.ndim != 2 or pred.shape[0] != c:
        raise InputError(
            f"decode_output: expected ({c}, N) for nc = {num_classes}, K = {num_keypoints}, got {pred.shape}"
        )
    scores_all = pred[4 : 4 + num_classes]
    cls = scores_all.argmax(axis=0)
    score = np.take_along_axis(scores_all, cls[None], axis=0)[0]
    keep = np.flatnonzero(score > conf_threshold)
    k = num_keypoints
    empty = Decoded(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64),
                    np.zeros((0, k, 3), np.float32) if k else None)  # fmt: skip
    if len(keep) == 0:
        return empty
    cx, cy, w, h = pred[:4, keep]
    xyxy = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    xywh = np.stack([xyxy[:, 0], xyxy[:, 1], w, h], axis=1)
    nms = cv2.dnn.NMSBoxesBatched(
        xywh.tolist(), score[keep].tolist(), cls[keep].tolist(), float(conf_threshold), float(iou_threshold)
    )
    picked = np.asarray(nms, dtype=np.int64).reshape(-1)
    if len(picked) == 0:
        return empty
    picked = picked[np.argsort(-score[keep][picked], kind="stable")][:max_detections]
    sel = keep[picked]
    kpts = pred[4 + num_classes :, sel].T.reshape(len(sel), k, 3) if k else None
    return Decoded(xyxy[picked], score[sel], cls[sel].astype(np.int64), kpts)


def unletterbox(decoded: Decoded, r: float, offset: tuple[int, int], image_size: tuple[int, int]) -> Decoded:
    """Map letterboxed detections back to the original image (W, H): the inverse of :func:`letterbox`'s
    maps (pixel edges for boxes, clipped to the image; pixel centres for keypoints)."""
    off = np.array(offset, dtype=np.float32)
    boxes = (decoded.boxes_xyxy.reshape(-1, 2, 2) - off) / r
    boxes = np.clip(boxes, 0.0, np.array(image_size, dtype=np.float32)).reshape(-1, 4)
    kpts = decoded.keypoints
    if kpts is not None:
        kpts = np.concatenate([(kpts[..., :2] - off + 0.5) / r - 0.5, kpts[..., 2:]], axis=-1)
    return Decoded(boxes, decoded.scores, decoded.classes, kpts)


def onnx_metadata(session: Any) -> dict[str, Any]:
    """Ultralytics-style custom metadata: names (dict), kpt_shape (list), imgsz, ... when present."""
    meta = session.get_modelmeta().custom_metadata_map or {}
    out: dict[str, Any] = {}
    for key in ("names", "kpt_shape", "imgsz", "task"):
        if key in meta:
            try:
                out[key] = ast.literal_eval(meta[key])
            except (ValueError, SyntaxError):
                out[key] = meta[key]
    return out


class YoloSession:
    """A loaded model in the YOLOv8 layout, checked against its class map: ``predict(rgb)``.

    Build it with :func:`load_yolo`. Attributes: ``path``, ``num_classes``, ``num_keypoints``,
    ``class_obj_ids`` and ``class_names`` (per class index), ``input_size`` (W, H), ``info``
    (the model.json, or None).
    """

    def __init__(
        self, session: Any, path: Path, classes: _ClassMap, input_size: tuple[int, int], info: ModelInfo | None
    ):
        self.session = session
        self.path = path
        self.input_name = session.get_inputs()[0].name
        self.num_classes, self.num_keypoints = classes.num_classes, classes.num_keypoints
        self.class_obj_ids, self.class_names = classes.obj_ids, classes.names
        self.input_size = input_size
        self.info = info
        self.pad_value = info.pad_value if info else PAD_VALUE
        self.scale = info.scale if info else 1.0 / 255.0

    def run(self, blob: np.ndarray) -> np.ndarray:
        """The raw output (C, N) of one (1, 3, H, W) blob."""
        (output, *_) = self.session.run(None, {self.input_name: blob})
        return np.asarray(output)[0]

    def predict(
        self, rgb: np.ndarray, *, conf_threshold: float = 0.25, iou_threshold: float = 0.7, max_detections: int = 300
    ) -> Decoded:
        """Detections of ``rgb: (H, W, 3)`` uint8 in its own pixels (letterbox, run, decode, NMS, map back)."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(f"{self.path}: expected an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        image, r, offset = letterbox(rgb, self.input_size, self.pad_value)
        try:
            output = self.run(to_blob(image, self.scale))
        except Exception as err:  # onnxruntime raises its own exception types
            raise InputError(f"{self.path}: onnxruntime failed: {err}") from err
        decoded = decode_output(
            output,
            num_classes=self.num_classes,
            num_keypoints=self.num_keypoints,
            conf_threshold=conf_threshold,
            iou_threshold=iou_threshold,
            max_detections=max_detections,
        )
        return unletterbox(decoded, r, offset, (rgb.shape[1], rgb.shape[0]))


@dataclass(frozen=True)
class _ClassMap:
    num_classes: int
    num_keypoints: int
    obj_ids: tuple[int, ...]
    names: tuple[str, ...]


def shipped_models_dir() -> Path:
    """The folder of posekit's shipped models (``models/`` of the source tree, the ``posekit.models`` package)."""
    import importlib.resources

    return Path(str(importlib.resources.files("posekit.models")))


def resolve_model_path(path: str | os.PathLike[str]) -> Path:
    """A model path as given (absolute, or relative to the working directory) when it exists, else a
    shipped model: ``models/<scenario>/<kind>`` (or ``<scenario>/<kind>``) under :func:`shipped_models_dir`.

    Raises:
        ConfigError: neither exists (the message names both places looked at).
    """
    given = Path(path).expanduser()
    if given.exists() or given.is_absolute():
        return given
    parts = given.parts[1:] if given.parts[:1] == ("models",) else given.parts
    shipped = shipped_models_dir().joinpath(*parts)
    if shipped.exists():
        return shipped
    raise ConfigError(f"model not found: {given} (looked in {Path.cwd()} and in the shipped models, {shipped})")


def resolve_model(path: str | os.PathLike[str]) -> tuple[Path, ModelInfo | None]:
    """(ONNX file, model.json or None): a model folder holds model.onnx [+ model.json]; a file's JSON is its sibling."""
    path = resolve_model_path(path)  # raises ConfigError when neither the path nor a shipped model exists
    onnx_path = path / MODEL_ONNX if path.is_dir() else path
    json_path = onnx_path.with_suffix(".json")
    if not onnx_path.is_file():
        raise ConfigError(f"model file not found: {onnx_path}")
    return onnx_path, read_model_json(json_path) if json_path.is_file() else None


def _shape(dims: Any) -> tuple[Any, ...]:
    return tuple(d if isinstance(d, int) else (d or "?") for d in dims)


def _check_input(session: Any, path: Path, info: ModelInfo | None, input_size: int | None) -> tuple[int, int]:
    """The (W, H) the model takes, checked against model.json and the caller's ``input_size``."""
    shape = _shape(session.get_inputs()[0].shape)
    if len(shape) != 4 or shape[1] not in (3, "?"):
        raise ConfigError(f"{path}: expected an input of shape (1, 3, H, W), got {shape}")
    static = all(isinstance(d, int) for d in shape[2:])
    if info is not None and static and (shape[3], shape[2]) != (info.input_width, info.input_height):
        raise ConfigError(
            f"{path}: model.json gives input {info.input_width}×{info.input_height}, the ONNX input is {shape}"
        )
    want = (input_size, input_size) if input_size is not None else None
    if static:
        size = (int(shape[3]), int(shape[2]))
        if want is not None and want != size:
            raise ConfigError(
                f"{path}: expected input (1, 3, {input_size}, {input_size}), the model takes {shape}",
                field="input_size",
            )
        return size
    given = want or ((info.input_width, info.input_height) if info else None)
    if given is None:
        raise ConfigError(f"{path}: the model's input {shape} has no fixed size: give input_size", field="input_size")
    return given


def _class_map(path: Path, info: ModelInfo | None, meta: dict[str, Any], class_obj_ids: Any) -> _ClassMap:
    """nc, K, obj_ids and names from model.json, else from ``class_obj_ids`` and the ONNX metadata."""
    meta_names = meta.get("names")
    names = [str(meta_names[i]) for i in sorted(meta_names)] if isinstance(meta_names, dict) else []
    if info is not None:
        n_model, k, names, obj_ids = info.num_classes, info.num_keypoints, list(info.class_names), info.class_obj_ids
    elif class_obj_ids is None:
        count = f"{len(names)} " if names else ""
        raise ConfigError(
            f"{path}: no class map: no model.json beside it and no class_obj_ids "
            f"(expected {count}obj_ids, one per class index)",
            field="class_obj_ids",
        )
    else:
        n_model, obj_ids = len(names) or len(class_obj_ids), ()
        kpt_shape = meta.get("kpt_shape")
        k = int(kpt_shape[0]) if isinstance(kpt_shape, (list, tuple)) and kpt_shape else 0
    if class_obj_ids is not None:
        if len(class_obj_ids) != n_model:
            got = len(class_obj_ids)
            raise ConfigError(f"{path}: {got} entries, the model has {n_model} classes", field="class_obj_ids")
        obj_ids = tuple(int(o) for o in class_obj_ids)
    if len(names) != n_model:
        names = [f"class_{i}" for i in range(n_model)]
    return _ClassMap(n_model, k, tuple(obj_ids), tuple(names))


def _check_output(session: Any, path: Path, classes: _ClassMap, size: tuple[int, int]) -> None:
    """The output is (1, 4 + nc [+ 3K], N); a symbolic shape is found by running a grey image."""
    shape = _shape(session.get_outputs()[0].shape)
    if not all(isinstance(d, int) for d in shape):
        blob = np.full((1, 3, size[1], size[0]), PAD_VALUE / 255.0, np.float32)
        try:
            shape = np.asarray(session.run(None, {session.get_inputs()[0].name: blob})[0]).shape
        except Exception as err:
            raise ConfigError(f"{path}: the model does not run on a (1, 3, {size[1]}, {size[0]}) input: {err}") from err
    nc, k = classes.num_classes, classes.num_keypoints
    c = 4 + nc + 3 * k
    if len(shape) == 3 and shape[0] == 1 and shape[1] == c:
        return
    layout = (
        f"(1, 4 + nc + 3K, N) = (1, {c}, N) with nc = {nc}, K = {k}"
        if k
        else f"(1, 4 + nc, N) = (1, {c}, N) with nc = {nc}"
    )
    hint = ""
    if len(shape) == 3 and shape[2] == c:
        hint = " (it looks transposed, (1, N, C): export it in the YOLOv8 layout)"
    elif len(shape) == 3 and shape[1] > c and (shape[1] - 4 - nc) % 3 == 0 and k == 0:
        hint = (
            f" (a pose model with K = {(shape[1] - 4 - nc) // 3} keypoints? then it needs its model.json or kpt_shape)"
        )
    kind = "pose" if k else "detection"
    raise ConfigError(f"{path}: expected the YOLOv8 {kind} output {layout}, got {tuple(shape)}{hint}")


def load_yolo(
    path: str | os.PathLike[str],
    *,
    class_obj_ids: Any = None,
    input_size: int | None = None,
    threads: int | None = None,
) -> YoloSession:
    """Load a YOLOv8-layout ONNX model and check it (at build time, so a bad model fails early).

    Args:
        path: a model folder (``model.onnx`` + ``model.json``) or an ``.onnx`` file (its ``.json``
            sibling is read when present); a shipped model by ``models/<scenario>/<kind>``
            (:func:`resolve_model_path`).
        class_obj_ids: obj_id per class index, needed without model.json (overrides it when given).
        input_size: the square input size S the caller expects (None: the model's own).
        threads: ONNX Runtime intra-op threads (None: its default).

    Raises:
        ConfigError: missing or unloadable file, malformed model.json, no class map, or an input
            or output of another shape (the message names the expected and the actual shape).
    """
    onnx_path, info = resolve_model(path)
    session = create_session(onnx_path, threads=threads)
    size = _check_input(session, onnx_path, info, input_size)
    classes = _class_map(onnx_path, info, onnx_metadata(session), class_obj_ids)
    _check_output(session, onnx_path, classes, size)
    return YoloSession(session, onnx_path, classes, size, info)
