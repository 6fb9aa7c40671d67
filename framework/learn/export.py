"""Export of a trained :class:`~posekit.learn.models.YoloNet`: ``model.onnx`` in the YOLOv8 layout and ``model.json``.

The ONNX graph (opset 17, traced with ``torch.onnx.export(..., dynamo=False)``) takes ``images``
(1, 3, H, W) float32 RGB in 0..1 and returns ``output0``: (1, 4 + nc, N) for a detector or
(1, 4 + nc + 3K, N) for a keypoint model; see :mod:`posekit.learn.runtime`. It carries the
Ultralytics-style metadata (``names``, ``kpt_shape``, ``imgsz``, ``stride``, ``task``), so tools
that read those (and ``detectors.onnx_keypoints``) need no model.json. ``model.json`` adds what
posekit needs: the class map to obj_ids, keypoint names, normalisation, provenance and metrics.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from posekit.geometry.keypoints import KeypointMirror
from posekit.learn.crops import crop_fill_mid
from posekit.learn.models import STRIDES, ExportWrapper, YoloNet, count_parameters
from posekit.learn.runtime import MODEL_JSON, PAD_VALUE, expected_anchors

__all__ = ["OPSET", "export_onnx", "onnx_parity", "posekit_version", "write_model_json"]

#: The ONNX opset of posekit's exports.
OPSET = 17


def posekit_version() -> str:
    """The installed posekit distribution's version ("unknown" when it is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("posekit")
    except PackageNotFoundError:
        return "unknown"


def export_onnx(
    net: YoloNet,
    path: str | os.PathLike[str],
    *,
    input_size: tuple[int, int],
    class_names: Sequence[str],
) -> Path:
    """Write ``net`` (a copy in eval mode) as ONNX at ``input_size`` (W, H), with Ultralytics-style metadata.

    Returns:
        The path written.
    """
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    wrapper = ExportWrapper(copy.deepcopy(net).cpu().eval())
    w, h = int(input_size[0]), int(input_size[1])
    dummy = torch.zeros(1, 3, h, w)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer warnings: shapes are fixed on purpose
        torch.onnx.export(
            wrapper,
            (dummy,),
            str(path),
            dynamo=False,
            opset_version=OPSET,
            input_names=["images"],
            output_names=["output0"],
            do_constant_folding=True,
        )
    model = onnx.load(str(path))
    meta = {
        "names": str(dict(enumerate(str(n) for n in class_names))),
        "imgsz": str([h, w]),
        "stride": str(max(STRIDES)),
        "task": "pose" if net.nk else "detect",
        "batch": "1",
        "author": "posekit",
        "description": f"posekit YOLO-style {net.size} {'keypoint model' if net.nk else 'detector'}",
    }
    if net.nk:
        meta["kpt_shape"] = str([net.nk, 3])
    onnx.helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def onnx_parity(net: YoloNet, path: str | os.PathLike[str], blob: np.ndarray) -> dict[str, float]:
    """Largest absolute differences between torch (eval) and ONNX Runtime outputs on ``blob: (1, 3, H, W)``.

    Returns:
        {"max_abs": over the whole output, "scores": over the class scores (0..1), "coords_px": over
        the box and keypoint coordinates (input px; float32 spacing alone is 3e-5 at 400 px)}.
    """
    from posekit.learn.runtime import create_session

    session = create_session(path, threads=1)
    ort_out = session.run(None, {session.get_inputs()[0].name: blob.astype(np.float32)})[0][0]
    model = copy.deepcopy(net).cpu().eval()
    with torch.no_grad():
        torch_out = model.inference(torch.from_numpy(blob.astype(np.float32)))[0].numpy()
    diff = np.abs(ort_out - torch_out)
    nc = net.nc
    coords = np.concatenate([diff[:4], diff[4 + nc :][(np.arange(3 * net.nk) % 3) < 2]])
    scores = np.concatenate([diff[4 : 4 + nc], diff[4 + nc :][(np.arange(3 * net.nk) % 3) == 2]])
    return {"max_abs": float(diff.max()), "scores": float(scores.max()), "coords_px": float(coords.max())}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_model_json(
    folder: str | os.PathLike[str],
    *,
    net: YoloNet,
    kind: str,
    input_size: tuple[int, int],
    classes: Sequence[tuple[str, int]],
    keypoint_names: Sequence[str] = (),
    training: Mapping[str, Any] | None = None,
    metrics: Mapping[str, Any] | None = None,
    crop_fill: tuple[float, float] | None = None,
    keypoint_mirror: KeypointMirror | None = None,
    output: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``folder/model.json`` describing ``folder/model.onnx``.

    Args:
        kind: "detector" or "keypoints".
        input_size: (W, H) of the network input.
        classes: (name, obj_id) per class index.
        keypoint_names: one per keypoint (keypoint models).
        training: the command, config and seed of the run; metrics: the validation metrics.
        crop_fill: the (low, high) fill of a crop-mode model (the second keypoint pass).
        keypoint_mirror: the keypoints' mirror symmetry, when the model was trained modulo it
            (its keypoints are relabelled by their winding at inference).
        output: the ``output`` section of another layout (the SSD head's); None: the YOLOv8 layout.
    """
    folder = Path(folder)
    w, h = int(input_size[0]), int(input_size[1])
    onnx_path = folder / "model.onnx"
    channels = 4 + net.nc + 3 * net.nk
    doc: dict[str, Any] = {
        "format": "posekit-model/1",
        "kind": kind,
        "arch": net.arch(),
        "size": net.size,
        "parameters": count_parameters(net),
        "input": {
            "name": "images",
            "width": w,
            "height": h,
            "layout": "NCHW",
            "dtype": "float32",
            "channels": "RGB",
            "scale": 1.0 / 255.0,
            "letterbox": "scale to fit, centred",
            "pad_value": PAD_VALUE,
        },
        "output": {
            "name": "output0",
            "layout": "yolov8-pose" if net.nk else "yolov8-detect",
            "shape": [1, channels, expected_anchors(w, h, STRIDES)],
            "rows": "cx, cy, w, h (input px); nc class scores (sigmoid)"
            + ("; x, y (input px), visibility (sigmoid) per keypoint" if net.nk else ""),
        },
        "classes": [{"index": i, "name": str(n), "obj_id": int(o)} for i, (n, o) in enumerate(classes)],
        "keypoints": {
            "names": [str(n) for n in keypoint_names],
            **({"mirror": keypoint_mirror.to_json()} if keypoint_mirror else {}),
        }
        if net.nk
        else None,
        "onnx": {"file": onnx_path.name, "opset": OPSET, "sha256": _sha256(onnx_path) if onnx_path.is_file() else None},
        "crop": None
        if crop_fill is None
        else {
            "fill": crop_fill_mid(crop_fill),
            "trained_fill": [float(f) for f in crop_fill],
            "use": "second pass: the square crop around a first-pass box, side = the box's longest side / fill",
        },
        "training": dict(training or {}),
        "metrics": dict(metrics or {}),
        "posekit_version": posekit_version(),
    }
    if output is not None:
        doc["output"] = dict(output)
    out = folder / MODEL_JSON
    out.write_text(json.dumps(doc, indent=2, default=_json_default) + "\n")
    return out


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    if isinstance(value, (Path, tuple, set)):
        return str(value) if isinstance(value, Path) else list(value)
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")
