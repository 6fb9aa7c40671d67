"""A toy ONNX model in the YOLOv8-pose layout with known detections, for tests of ONNX keypoint detectors."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from posekit.errors import InputError

__all__ = ["write_toy_pose_model"]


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
