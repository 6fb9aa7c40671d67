"""A hand-built ONNX graph with the input, output and metadata of an Ultralytics YOLOv8 export, with known detections.

Used by the contract test of ``detectors.yolo_onnx`` and by tests of the runtime: it needs the
``onnx`` package (the ``learn`` extra), not torch.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from posekit.learn.runtime import expected_anchors

__all__ = ["write_ssd_graph", "write_yolo_graph"]


def write_yolo_graph(
    path: str | os.PathLike[str],
    *,
    input_size: tuple[int, int],
    boxes_cxcywh: np.ndarray,
    class_ids: np.ndarray,
    scores: np.ndarray,
    num_classes: int,
    keypoints: np.ndarray | None = None,
    names: bool = True,
    transpose: bool = False,
    brightness_anchor: bool = True,
) -> Path:
    """A hand-built ONNX graph with the Ultralytics YOLOv8 export's input, output and metadata.

    The output ``output0`` (1, 4 + nc [+ 3K], N), N for strides 8/16/32 of ``input_size`` (W, H),
    holds the given detections in anchors 0..M−1 (boxes cx, cy, w, h and keypoints in input px);
    with ``brightness_anchor`` one more anchor, a box at the centre, scores the input's mean for
    class 0 (so the output depends on the image). ``names``: write the ``names`` metadata;
    ``transpose``: emit (1, N, C), a layout other than YOLOv8's.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    w, h = input_size
    n = expected_anchors(w, h)
    m = len(boxes_cxcywh)
    k = 0 if keypoints is None else keypoints.shape[1]
    c = 4 + num_classes + 3 * k
    base = np.zeros((1, c, n), np.float32)
    base[0, :4, :m] = np.asarray(boxes_cxcywh, np.float32).T
    base[0, 4 + np.asarray(class_ids), np.arange(m)] = scores
    if k:
        base[0, 4 + num_classes :, :m] = np.asarray(keypoints, np.float32).reshape(m, 3 * k).T
    gain = np.zeros_like(base)
    if brightness_anchor:
        base[0, :4, m] = [w / 2, h / 2, w / 4, h / 4]
        gain[0, 4, m] = 1.0
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
        helper.make_node("Mul", ["gain", "mean"], ["scaled"]),
        helper.make_node("Add", ["base", "scaled"], ["raw"]),
        helper.make_node("Transpose", ["raw"], ["output0"], perm=[0, 2, 1] if transpose else [0, 1, 2]),
    ]
    out_shape = [1, n, c] if transpose else [1, c, n]
    graph = helper.make_graph(
        nodes,
        "ultralytics_like",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, h, w])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, out_shape)],
        initializer=[numpy_helper.from_array(base, "base"), numpy_helper.from_array(gain, "gain")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="ultralytics-like")
    model.ir_version = 8
    meta = {"task": "pose" if k else "detect", "imgsz": str([h, w]), "stride": "32"}
    if names:
        meta["names"] = str({i: f"c{i}" for i in range(num_classes)})
    if k:
        meta["kpt_shape"] = str([k, 3])
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return Path(path)


def write_ssd_graph(
    path: str | os.PathLike[str],
    *,
    input_size: tuple[int, int],
    boxes: np.ndarray,
    class_ids: np.ndarray,
    scores: np.ndarray,
    num_classes: int,
    num_priors: int = 100,
    background_index: int | None = 0,
    output_names: tuple[str, str] = ("boxes", "scores"),
    brightness_prior: bool = True,
) -> Path:
    """A hand-built ONNX graph in the SSD layout: ``images`` (1, 3, H, W) → boxes (1, N, 4), scores (1, N, C).

    Rows 0..M−1 hold ``boxes: (M, 4)`` as given (decoded boxes or offsets, the caller's layout) and
    ``scores`` at their classes; with a background column (C = nc + 1) it takes 1 − score there and
    1 on the other rows. With ``brightness_prior`` row M, a centred box, scores the input's mean for
    class 0 (so the output depends on the image).
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    w, h = input_size
    m, bg = len(boxes), background_index
    c = num_classes + (bg is not None)
    columns = np.array([i + (bg is not None and i >= bg) for i in range(num_classes)])  # class index → column
    base_boxes = np.zeros((1, num_priors, 4), np.float32)
    base_boxes[0, :m] = np.asarray(boxes, np.float32)
    base_scores = np.zeros((1, num_priors, c), np.float32)
    base_scores[0, np.arange(m), columns[np.asarray(class_ids)]] = scores
    if bg is not None:
        base_scores[0, :, bg] = 1.0 - base_scores[0].sum(axis=1)
    gain = np.zeros_like(base_scores)
    if brightness_prior:
        base_boxes[0, m] = [0.375, 0.375, 0.625, 0.625]
        gain[0, m, columns[0]] = 1.0
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
        helper.make_node("Mul", ["gain", "mean"], ["scaled"]),
        helper.make_node("Add", ["base_scores", "scaled"], [output_names[1]]),
        helper.make_node("Identity", ["base_boxes"], [output_names[0]]),
    ]
    graph = helper.make_graph(
        nodes,
        "ssd_like",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, h, w])],
        [helper.make_tensor_value_info(output_names[0], TensorProto.FLOAT, [1, num_priors, 4]),
         helper.make_tensor_value_info(output_names[1], TensorProto.FLOAT, [1, num_priors, c])],
        initializer=[numpy_helper.from_array(base_boxes, "base_boxes"), numpy_helper.from_array(base_scores,
                     "base_scores"), numpy_helper.from_array(gain, "gain")],
    )  # fmt: skip
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="ssd-like")
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return Path(path)
