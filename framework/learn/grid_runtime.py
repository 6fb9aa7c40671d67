"""Paper 003's grid network without torch: the ONNX session and its outputs as poses.

:class:`GridSession` runs a ``model.onnx`` + ``model.json`` of kind "grid-transformer" (written
by ``posekit train grid-transformer``) on grid features (:mod:`posekit.features.grid`); the
predicted class's nine rotation numbers become a rotation by the SVD polar decomposition with
the determinant fixed to +1, as for paper 001's RotationCNN.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from posekit.errors import ConfigError
from posekit.geometry.se3 import project_to_rotation
from posekit.learn.runtime import MODEL_JSON, ModelInfo, create_session, resolve_model

__all__ = ["GridPrediction", "GridSession"]

_OUTPUTS = ("rotation", "translation", "size", "logits")


@dataclass(frozen=True)
class GridPrediction:
    """Per object: class (B,) int64, probability (B,) of that class, rotation (B, 3, 3) and translation (B, 3) m
    of cam_from_obj, size (B, 3) m."""

    classes: np.ndarray
    probability: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    size: np.ndarray


class GridSession:
    """A grid-transformer model folder on ONNX Runtime.

    Raises:
        ConfigError: a missing folder or file, a model.json of another kind, or an ONNX graph whose
            inputs or outputs do not match it (each named with the path).
    """

    def __init__(self, path: str | os.PathLike[str], *, threads: int | None = None) -> None:
        onnx_path, info = resolve_model(path)
        folder = onnx_path.parent
        if info is None:
            raise ConfigError(f"{folder}: a grid-transformer model needs its {MODEL_JSON} (grid size, classes)")
        if info.kind != "grid-transformer":
            raise ConfigError(f"{folder / MODEL_JSON}: kind: expected 'grid-transformer', got {info.kind!r}")
        self.path: Path = folder
        self.info: ModelInfo = info
        self.grid = info.input_width
        self.session: Any = create_session(onnx_path, threads=threads)
        self._check()

    def _check(self) -> None:
        names = {i.name: tuple(i.shape) for i in self.session.get_inputs()}
        g = self.grid
        if set(names) != {"grid", "rim"} or names["grid"][1:] != (g, g, 7) or names["rim"][1:] != (21,):
            raise ConfigError(f"{self.path}: inputs {names}, model.json says grid (N, {g}, {g}, 7) and rim (N, 21)")
        outs = [o.name for o in self.session.get_outputs()]
        if tuple(outs) != _OUTPUTS:
            raise ConfigError(f"{self.path}: outputs {outs}, expected {list(_OUTPUTS)}")

    def predict(self, grids: np.ndarray, rims: np.ndarray) -> GridPrediction:
        """Poses of B objects from grids (B, G, G, 7) and rims (B, 21) (float32, camera frame)."""
        rot, trans, size, logits = self.session.run(
            None, {"grid": np.ascontiguousarray(grids, np.float32), "rim": np.ascontiguousarray(rims, np.float32)}
        )
        z = logits - logits.max(axis=1, keepdims=True)
        prob = np.exp(z) / np.exp(z).sum(axis=1, keepdims=True)
        cls = prob.argmax(axis=1)
        picked = rot[np.arange(len(cls)), cls].reshape(-1, 3, 3).astype(np.float64)
        return GridPrediction(cls, prob[np.arange(len(cls)), cls], project_to_rotation(picked),
                              trans.astype(np.float64), size.astype(np.float64))  # fmt: skip
