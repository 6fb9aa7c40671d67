"""Toy ONNX models for tests: YOLOv8-pose with known detections; a RotationCNN folder with known rotations."""

from __future__ import annotations

import atexit
import functools
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from posekit.errors import InputError

__all__ = [
    "LazyParams",
    "contract_dir",
    "letterboxed_xyxy",
    "write_grid_folder",
    "write_openvocab_model",
    "write_rotation_folder",
    "write_sam_pair",
    "write_toy_pose_model",
]


def _save_graph(graph: Any, path: str | os.PathLike[str]) -> None:
    """An opset-17 model of ``graph``, checked and written to ``path``."""
    import onnx
    from onnx import helper

    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


class LazyParams:
    """A class attribute that builds a plugin's contract params (and its toy model) on first access.

    ``contract_params = LazyParams(lambda: {"model_path": str(_contract_model())})``: importing the
    plugin writes nothing; the contract test reads the attribute and gets the dict.
    """

    def __init__(self, build: Callable[[], dict[str, Any]]) -> None:
        self._build = build

    def __get__(self, obj: Any, owner: Any) -> dict[str, Any]:
        return self._build()


@functools.cache
def contract_dir(name: str) -> Path:
    """A temporary folder for the toy model of ``name``'s contract check: made once per process, removed at exit."""
    path = Path(tempfile.mkdtemp(prefix=f"posekit-{name}-contract-"))
    atexit.register(shutil.rmtree, path, True)
    return path


def letterboxed_xyxy(bbox_xyxy: Sequence[float], frame_hw: tuple[int, int], size: int) -> np.ndarray:
    """(4,) a frame box (pixel edges) in the ``size`` × ``size`` letterboxed network input
    (:func:`posekit.learn.runtime.letterbox`'s scale and centring), px."""
    h, w = frame_hw
    r = min(size / w, size / h)
    left, top = (size - max(1, round(w * r))) // 2, (size - max(1, round(h * r))) // 2
    return np.asarray(bbox_xyxy, dtype=float) * r + np.array([left, top, left, top], dtype=float)


def write_toy_pose_model(
    path: str | Path,
    *,
    input_size: int,
    boxes_cxcywh: np.ndarray,
    class_ids: np.ndarray,
    scores: np.ndarray,
    keypoints: np.ndarray,
    num_classes: int,
    num_anchors: int = 64,
    brightness_anchor: bool = True,
) -> Path:
    """Write a tiny ONNX graph with the YOLOv8-pose input and output layout and known detections.

    The output is a constant (1, 4 + nc + 3K, N) holding the given M detections in anchors 0..M−1
    (letterboxed px; the other anchors score 0), plus, when ``brightness_anchor``, one more anchor
    (a box at the centre of the image) whose class-0 score is the mean of the input image: so the
    output depends on the input, and a white image yields one more detection than a black one.

    Args:
        boxes_cxcywh: (M, 4) letterboxed px; class_ids: (M,); scores: (M,) in 0..1;
        keypoints: (M, K, 3) letterboxed x, y and visibility.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    boxes = np.asarray(boxes_cxcywh, dtype=np.float32).reshape(-1, 4)
    kpts = np.asarray(keypoints, dtype=np.float32)
    m, k = len(boxes), kpts.shape[1]
    channels = 4 + num_classes + 3 * k
    if num_anchors < m + 1:
        raise InputError(f"num_anchors: {num_anchors} is too few for {m} detections")
    const = np.zeros((1, channels, num_anchors), np.float32)
    const[0, :4, :m] = boxes.T
    const[0, 4 + np.asarray(class_ids, dtype=int), np.arange(m)] = np.asarray(scores, dtype=np.float32)
    const[0, 4 + num_classes :, :m] = kpts.reshape(m, 3 * k).T
    gain = np.zeros_like(const)
    if brightness_anchor:
        s = float(input_size)
        const[0, :4, m] = [s / 2, s / 2, s / 4, s / 4]
        const[0, 4 + num_classes :, m] = np.tile([s / 2, s / 2, 1.0], k)
        gain[0, 4, m] = 1.0
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
        helper.make_node("Mul", ["gain", "mean"], ["scaled"]),
        helper.make_node("Add", ["base", "scaled"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes,
        "toy_yolov8_pose",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, input_size, input_size])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, channels, num_anchors])],
        initializer=[numpy_helper.from_array(const, "base"), numpy_helper.from_array(gain, "gain")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="posekit-test")
    model.ir_version = 8
    helper.set_model_props(model, {"kpt_shape": f"[{k}, 3]", "names": str({i: f"c{i}" for i in range(num_classes)})})
    onnx.checker.check_model(model)
    out = Path(path)
    onnx.save(model, str(out))
    return out


def write_rotation_folder(
    folder: str | os.PathLike[str],
    *,
    rotations: np.ndarray,
    classes: Sequence[tuple[str, int]],
    size_px: int = 64,
    margin: float = 1.2,
) -> Path:
    """``folder/model.onnx`` + ``model.json`` of kind "rotation" whose output is ``rotations`` for every crop.

    Args:
        rotations: (C, 3, 3) the nine numbers answered for each class (any 3×3, not only rotations).
        classes: (name, obj_id) per class index.
        size_px: the input side S; margin: the crop margin written to model.json.

    Returns:
        The folder.
    """
    from onnx import TensorProto, helper, numpy_helper

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    c = len(classes)
    table = np.asarray(rotations, dtype=np.float32).reshape(1, c * 9)
    nodes = [  # (N, 3, S, S) → 0 · mean → (N, 1) + table → (N, C, 9): the output depends on the batch only
        helper.make_node("ReduceMean", ["images"], ["mean"], axes=[2, 3], keepdims=0),
        helper.make_node("ReduceMean", ["mean"], ["mean1"], axes=[1], keepdims=1),
        helper.make_node("Mul", ["mean1", "zero"], ["zeros"]),
        helper.make_node("Add", ["zeros", "table"], ["flat"]),
        helper.make_node("Reshape", ["flat", "shape"], ["rotations"]),
    ]
    inits = [
        numpy_helper.from_array(np.zeros((1, 1), np.float32), "zero"),
        numpy_helper.from_array(table, "table"),
        numpy_helper.from_array(np.array([-1, c, 9], np.int64), "shape"),
    ]
    graph = helper.make_graph(
        nodes,
        "toy_rotation",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, ["N", 3, size_px, size_px])],
        [helper.make_tensor_value_info("rotations", TensorProto.FLOAT, ["N", c, 9])],
        initializer=inits,
    )
    _save_graph(graph, folder / "model.onnx")
    doc = {
        "format": "posekit-model/1",
        "kind": "rotation",
        "input": {"name": "images", "width": size_px, "height": size_px, "scale": 1.0 / 255.0},
        "output": {"name": "rotations", "shape": ["N", c, 9]},
        "crop": {"margin": float(margin), "size": size_px},
        "classes": [{"index": i, "name": n, "obj_id": int(o)} for i, (n, o) in enumerate(classes)],
    }
    (folder / "model.json").write_text(json.dumps(doc, indent=2) + "\n")
    return folder


def write_grid_folder(
    folder: str | os.PathLike[str],
    *,
    rotations: np.ndarray,
    classes: Sequence[tuple[str, int]],
    grid: int = 16,
    size_m: Sequence[float] = (0.1, 0.1, 0.1),
) -> Path:
    """``folder/model.onnx`` + ``model.json`` of kind "grid-transformer" answering fixed rotations.

    The graph's translation is the occupancy-weighted mean of the grid's cell centroids (the
    visible surface's centre), its size ``size_m``, its logits favour class 0.

    Args:
        rotations: (C, 3, 3) the nine numbers answered for each class; classes: (name, obj_id) per class index.
    """
    from onnx import TensorProto, helper, numpy_helper

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    c = len(classes)
    nodes = [
        helper.make_node("Reshape", ["grid", "cells_shape"], ["cells"]),  # (N, G², 7)
        helper.make_node("Slice", ["cells", "xyz_lo", "xyz_hi", "last"], ["xyz"]),
        helper.make_node("Slice", ["cells", "occ_lo", "occ_hi", "last"], ["occ"]),
        helper.make_node("Mul", ["xyz", "occ"], ["weighted"]),
        helper.make_node("ReduceSum", ["weighted", "axis1"], ["sum_xyz"], keepdims=0),
        helper.make_node("ReduceSum", ["occ", "axis1"], ["sum_occ"], keepdims=0),
        helper.make_node("Max", ["sum_occ", "one"], ["den"]),
        helper.make_node("Div", ["sum_xyz", "den"], ["translation"]),
        helper.make_node("Mul", ["sum_occ", "zero"], ["zeros"]),  # (N, 1) zeros: the batch size
        helper.make_node("Add", ["zeros", "table"], ["flat"]),
        helper.make_node("Reshape", ["flat", "rot_shape"], ["rotation"]),
        helper.make_node("Add", ["zeros", "size_row"], ["size"]),
        helper.make_node("Add", ["zeros", "logit_row"], ["logits"]),
    ]
    inits = [
        numpy_helper.from_array(np.array([-1, grid * grid, 7], np.int64), "cells_shape"),
        numpy_helper.from_array(np.array([3], np.int64), "xyz_lo"),
        numpy_helper.from_array(np.array([6], np.int64), "xyz_hi"),
        numpy_helper.from_array(np.array([6], np.int64), "occ_lo"),
        numpy_helper.from_array(np.array([7], np.int64), "occ_hi"),
        numpy_helper.from_array(np.array([2], np.int64), "last"),
        numpy_helper.from_array(np.array([1], np.int64), "axis1"),
        numpy_helper.from_array(np.ones((1, 1), np.float32), "one"),
        numpy_helper.from_array(np.zeros((1, 1), np.float32), "zero"),
        numpy_helper.from_array(np.asarray(rotations, np.float32).reshape(1, c * 9), "table"),
        numpy_helper.from_array(np.array([-1, c, 9], np.int64), "rot_shape"),
        numpy_helper.from_array(np.asarray(size_m, np.float32).reshape(1, 3), "size_row"),
        numpy_helper.from_array(np.linspace(2.0, 0.0, c, dtype=np.float32).reshape(1, c), "logit_row"),
    ]
    f = TensorProto.FLOAT
    graph = helper.make_graph(
        nodes,
        "toy_grid",
        [helper.make_tensor_value_info(n, f, ["N", *shape])
         for n, shape in (("grid", (grid, grid, 7)), ("rim", (21,)))],
        [helper.make_tensor_value_info(n, f, ["N", *shape])
         for n, shape in (("rotation", (c, 9)), ("translation", (3,)), ("size", (3,)), ("logits", (c,)))],
        initializer=inits,
    )  # fmt: skip
    _save_graph(graph, folder / "model.onnx")
    doc = {
        "format": "posekit-model/1",
        "kind": "grid-transformer",
        "input": {"width": grid, "height": grid},
        "classes": [{"index": i, "name": n, "obj_id": int(o)} for i, (n, o) in enumerate(classes)],
    }
    (folder / "model.json").write_text(json.dumps(doc, indent=2) + "\n")
    return folder


def write_sam_pair(folder: str | os.PathLike[str], *, image_size: int = 64) -> tuple[Path, Path]:
    """A toy Segment Anything export: ``encoder.onnx`` and ``decoder.onnx`` in segment-anything's layout.

    The encoder maps the image to (1, 256, 4, 4) embeddings (its mean, broadcast). The decoder's
    mask logits are positive exactly inside the prompt box (points labelled 2 and 3, in the
    resized image's pixels, mapped back by ``image_size`` / max(orig_im_size)), at the original
    size; its IoU prediction is 0.9.
    """
    from onnx import TensorProto, helper, numpy_helper

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    f = TensorProto.FLOAT

    def const(name: str, value: Any, dtype: Any = np.float32) -> Any:
        return numpy_helper.from_array(np.asarray(value, dtype=dtype), name)

    enc_nodes = [
        helper.make_node("ReduceMean", ["image"], ["m"], keepdims=1),  # (1, 1, 1, 1)
        helper.make_node("Expand", ["m", "emb_shape"], ["image_embeddings"]),
    ]
    enc = helper.make_graph(enc_nodes, "toy_sam_encoder",
                            [helper.make_tensor_value_info("image", f, [1, 3, image_size, image_size])],
                            [helper.make_tensor_value_info("image_embeddings", f, [1, 256, 4, 4])],
                            initializer=[const("emb_shape", [1, 256, 4, 4], np.int64)])  # fmt: skip
    nodes = [
        helper.make_node("ReduceMax", ["orig_im_size"], ["long"], keepdims=1),  # (1,)
        helper.make_node("Div", ["size", "long"], ["scale"]),
        helper.make_node("Div", ["point_coords", "scale"], ["pts"]),  # (1, P, 2) original px
        helper.make_node("Gather", ["pts", "i0"], ["p0"], axis=1),  # (1, 2) top-left
        helper.make_node("Gather", ["pts", "i1"], ["p1"], axis=1),  # (1, 2) bottom-right
        helper.make_node("Gather", ["p0", "i0"], ["x0"], axis=1),
        helper.make_node("Gather", ["p0", "i1"], ["y0"], axis=1),
        helper.make_node("Gather", ["p1", "i0"], ["x1"], axis=1),
        helper.make_node("Gather", ["p1", "i1"], ["y1"], axis=1),
        helper.make_node("Gather", ["orig_im_size", "i0"], ["h"], axis=0),
        helper.make_node("Gather", ["orig_im_size", "i1"], ["w"], axis=0),
        helper.make_node("Range", ["zero", "h", "one"], ["ys"]),  # (H,)
        helper.make_node("Range", ["zero", "w", "one"], ["xs"]),  # (W,)
        helper.make_node("Sub", ["xs", "x0"], ["ax"]), helper.make_node("Sub", ["x1", "xs"], ["bx"]),
        helper.make_node("Min", ["ax", "bx"], ["lx"]),  # (W,): ≥ 0 inside the box's columns
        helper.make_node("Sub", ["ys", "y0"], ["ay"]), helper.make_node("Sub", ["y1", "ys"], ["by"]),
        helper.make_node("Min", ["ay", "by"], ["ly0"]),  # (H,)
        helper.make_node("Unsqueeze", ["ly0", "axis1"], ["ly"]),  # (H, 1)
        helper.make_node("Min", ["lx", "ly"], ["l"]),  # (H, W)
        helper.make_node("Add", ["l", "half"], ["logit"]),
        helper.make_node("Unsqueeze", ["logit", "axes01"], ["masks"]),  # (1, 1, H, W)
        helper.make_node("ReduceSum", ["point_labels"], ["lab"], keepdims=1),  # uses the labels: (1, 1)
        helper.make_node("Mul", ["lab", "zero2"], ["z"]),
        helper.make_node("Add", ["z", "iou"], ["iou_predictions"]),
    ]  # fmt: skip
    inits = [const("size", [float(image_size)]), const("i0", 0, np.int64), const("i1", 1, np.int64),
             const("zero", 0.0), const("one", 1.0), const("half", 0.5), const("axes01", [0, 1], np.int64),
             const("axis1", [1], np.int64),
             const("zero2", [[0.0]]), const("iou", [[0.9]])]  # fmt: skip
    ins = [helper.make_tensor_value_info("image_embeddings", f, [1, 256, 4, 4]),
           helper.make_tensor_value_info("point_coords", f, [1, "P", 2]),
           helper.make_tensor_value_info("point_labels", f, [1, "P"]),
           helper.make_tensor_value_info("mask_input", f, [1, 1, 256, 256]),
           helper.make_tensor_value_info("has_mask_input", f, [1]),
           helper.make_tensor_value_info("orig_im_size", f, [2])]  # fmt: skip
    outs = [helper.make_tensor_value_info("masks", f, [1, 1, "H", "W"]),
            helper.make_tensor_value_info("iou_predictions", f, [1, 1])]  # fmt: skip
    dec = helper.make_graph(nodes, "toy_sam_decoder", ins, outs, initializer=inits)
    paths = []
    for graph, name in ((enc, "encoder.onnx"), (dec, "decoder.onnx")):
        _save_graph(graph, folder / name)
        paths.append(folder / name)
    return paths[0], paths[1]


def write_openvocab_model(
    folder: str | os.PathLike[str], *, boxes: Sequence[Sequence[float]], labels: Sequence[str], size: int = 64,
    dim: int = 8,
) -> tuple[Path, Path]:  # fmt: skip
    """A toy open-vocabulary detector: ``model.onnx`` (OWL-ViT's layout) and ``prompts.npz`` (its text embeddings).

    Box n (normalised cx, cy, w, h) carries the visual embedding of prompt n; each prompt's
    embedding is a unit vector, and the logit of box n for prompt c is 10 (v_n · t_c) − 5: box n
    scores high for prompt n only, through the embeddings given at run time.
    """
    from onnx import TensorProto, helper, numpy_helper

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n, c = len(boxes), len(labels)
    text = np.eye(c, dim, dtype=np.float32)
    visual = np.eye(n, dim, dtype=np.float32)[None]  # (1, N, D)
    nodes = [
        helper.make_node("ReduceMean", ["pixel_values"], ["m"], keepdims=0),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["boxes", "z"], ["pred_boxes"]),
        helper.make_node("Transpose", ["text_embeddings"], ["tt"], perm=[0, 2, 1]),  # (1, D, C)
        helper.make_node("MatMul", ["visual", "tt"], ["dot"]),  # (1, N, C)
        helper.make_node("Mul", ["dot", "ten"], ["scaled"]),
        helper.make_node("Sub", ["scaled", "five"], ["logits0"]),
        helper.make_node("Add", ["logits0", "z"], ["logits"]),
    ]
    consts = {"boxes": np.asarray(boxes, np.float32)[None], "visual": visual, "zero": np.float32(0.0),
              "ten": np.float32(10.0), "five": np.float32(5.0)}  # fmt: skip
    inits = [numpy_helper.from_array(v, k) for k, v in consts.items()]
    f = TensorProto.FLOAT
    graph = helper.make_graph(
        nodes, "toy_openvocab",
        [helper.make_tensor_value_info("pixel_values", f, [1, 3, size, size]),
         helper.make_tensor_value_info("text_embeddings", f, [1, "C", dim])],
        [helper.make_tensor_value_info("pred_boxes", f, [1, n, 4]),
         helper.make_tensor_value_info("logits", f, [1, n, "C"])],
        initializer=inits,
    )  # fmt: skip
    _save_graph(graph, folder / "model.onnx")
    np.savez(folder / "prompts.npz", embeddings=text, labels=np.array(list(labels)))
    return folder / "model.onnx", folder / "prompts.npz"
