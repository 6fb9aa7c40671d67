"""RotationCNN inference without torch (paper 001 §IV-A): crops, the ONNX session, the rotation.

A detection box is cropped as the view of a virtual camera turned to look along the ray through
the box centre (a perspective warp, :func:`box_crop`), the crop the network was trained on
(:mod:`posekit.learn.rotation_data`). The network regresses nine numbers per class; the class's
nine become a rotation by the SVD polar decomposition with the determinant fixed to +1 (§IV-A,
:func:`posekit.geometry.se3.project_to_rotation`), and the ray's rotation takes it back to the
camera frame (:func:`camera_rotation`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from posekit.errors import ConfigError
from posekit.geometry.boxes import box_centre_px
from posekit.geometry.camera import optical_axis_to_ray
from posekit.geometry.se3 import project_to_rotation
from posekit.lazy import lazy_module
from posekit.learn.runtime import MODEL_JSON, ModelInfo, create_session, resolve_model

cv2 = lazy_module("cv2")

__all__ = ["RotationSession", "box_crop", "camera_rotation", "ray_rotation"]


def ray_rotation(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking the optical axis to the ray through pixel ``uv`` (2,)."""
    return optical_axis_to_ray(np.linalg.solve(np.asarray(K, dtype=np.float64), np.array([uv[0], uv[1], 1.0])))


def box_crop(
    rgb: np.ndarray, K: np.ndarray, bbox_xyxy: np.ndarray, *, size_px: int, margin: float
) -> tuple[np.ndarray, np.ndarray]:
    """The crop of a box as seen by a virtual camera looking along the ray through its centre.

    Args:
        rgb: (H, W, 3) uint8 image.
        K: (3, 3) its camera matrix.
        bbox_xyxy: (4,) pixel-edge box, px.
        size_px: crop side S.
        margin: crop side / the box's longest side (in the virtual view's scale).

    Returns:
        ((S, S, 3) uint8 crop, (3, 3) ray rotation ``cam_from_virtual``).
    """
    x0, y0, x1, y1 = (float(v) for v in bbox_xyxy)
    R_ray = ray_rotation(K, np.array(box_centre_px(bbox_xyxy)))
    f = 0.5 * (K[0, 0] + K[1, 1])
    f_virtual = f * size_px / (margin * max(x1 - x0, y1 - y0, 1.0))
    c = (size_px - 1) / 2.0
    K_virtual = np.array([[f_virtual, 0.0, c], [0.0, f_virtual, c], [0.0, 0.0, 1.0]])
    H = K_virtual @ R_ray.T @ np.linalg.inv(K)
    flags = cv2.INTER_AREA if f_virtual < f else cv2.INTER_LINEAR
    crop = cv2.warpPerspective(np.ascontiguousarray(rgb), H, (size_px, size_px), flags=flags,
                               borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
    return crop, R_ray


def camera_rotation(R_virtual: np.ndarray, R_ray: np.ndarray) -> np.ndarray:
    """(…, 3, 3) cam_from_obj rotations from the crop's (virtual camera's) ones."""
    return R_ray @ R_virtual


class RotationSession:
    """A RotationCNN model folder (``model.onnx`` + ``model.json`` of kind "rotation") on ONNX Runtime.

    Raises:
        ConfigError: a missing folder or file, a model.json of another kind, or an ONNX graph whose
            input or output does not match it (each named with the path).
    """

    def __init__(self, path: str | os.PathLike[str], *, threads: int | None = None) -> None:
        onnx_path, info = resolve_model(path)
        folder = onnx_path.parent
        if info is None:
            raise ConfigError(f"{folder}: a rotation model needs its {MODEL_JSON} (crop size, margin, classes)")
        if info.kind != "rotation":
            raise ConfigError(f"{folder / MODEL_JSON}: kind: expected 'rotation', got {info.kind!r}")
        self.path: Path = folder
        self.info: ModelInfo = info
        crop = info.raw.get("crop") or {}
        margin = crop.get("margin")
        if not isinstance(margin, (int, float)) or isinstance(margin, bool) or not 1.0 <= margin <= 4.0:
            raise ConfigError(f"{folder / MODEL_JSON}: crop.margin: expected a number in [1, 4], got {margin!r}")
        self.margin = float(margin)
        self.size_px = info.input_width
        self.session: Any = create_session(onnx_path, threads=threads)
        self._check()

    def _check(self) -> None:
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        shape = tuple(inputs[0].shape)
        if len(shape) != 4 or tuple(shape[1:]) != (3, self.size_px, self.size_px):
            raise ConfigError(f"{self.path}: input of shape {shape}, model.json says (N, 3, {self.size_px}, "
                              f"{self.size_px})")  # fmt: skip
        out = tuple(outputs[0].shape)
        if len(out) != 3 or out[1] != self.info.num_classes or out[2] != 9:
            raise ConfigError(f"{self.path}: output of shape {out}, expected (N, {self.info.num_classes}, 9)")

    def predict(self, crops: np.ndarray, class_index: np.ndarray) -> np.ndarray:
        """(B, 3, 3) rotations in the crops' virtual cameras.

        Args:
            crops: (B, S, S, 3) uint8 RGB crops (:func:`box_crop`).
            class_index: (B,) the class of each crop.
        """
        blob = np.ascontiguousarray(crops.transpose(0, 3, 1, 2), dtype=np.float32) * np.float32(self.info.scale)
        raw = self.session.run(None, {self.session.get_inputs()[0].name: blob})[0]  # (B, C, 9)
        picked = raw[np.arange(len(crops)), np.asarray(class_index, dtype=np.int64)]
        return project_to_rotation(picked.reshape(-1, 3, 3).astype(np.float64))
