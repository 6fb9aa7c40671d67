"""posekit: plugin-based 6-DoF pose estimation and grasping for robot pick-and-place.

Robot code loads a pipeline once and calls it per frame::

    import posekit
    pipe = posekit.load_pipeline("pipelines/paper000_fibonacci_icp.yaml")
    models = posekit.load_models("path/to/models")
    result = pipe(frame, models)   # FrameResult: detections, poses, grasps, node_seconds, errors
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from posekit.errors import ConfigError, DatasetError, InputError, PluginError, PosekitError

if TYPE_CHECKING:
    from posekit.hookspecs import hookimpl
    from posekit.registry import get_registry
    from posekit.runner import FrameResult, Pipeline, load_pipeline
    from posekit.stages import Detector, Estimator, Grasper, Refiner, Selector, StageParams
    from posekit.types import (
        CameraIntrinsics,
        Detection,
        Frame,
        FrameId,
        Grasp,
        GroundTruthInstance,
        ObjectModel,
        PoseDiagnostics,
        PoseHypothesis,
    )

#: Where each lazily bound public name lives: ``import posekit`` stays cheap for the CLI (no numpy,
#: pydantic or pluggy until a name is used; PEP 562).
_LAZY = {
    "hookimpl": "posekit.hookspecs",
    "get_registry": "posekit.registry",
    **dict.fromkeys(("FrameResult", "Pipeline", "load_pipeline"), "posekit.runner"),
    **dict.fromkeys(("Detector", "Estimator", "Grasper", "Refiner", "Selector", "StageParams"), "posekit.stages"),
    **dict.fromkeys(
        (
            "CameraIntrinsics", "Detection", "Frame", "FrameId", "Grasp", "GroundTruthInstance", "ObjectModel",
            "PoseDiagnostics", "PoseHypothesis",
        ),
        "posekit.types",
    ),
}  # fmt: skip


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'posekit' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__version__ = "0.1.0"

__all__ = [
    "CameraIntrinsics",
    "ConfigError",
    "DatasetError",
    "Detection",
    "Detector",
    "Estimator",
    "Frame",
    "FrameId",
    "FrameResult",
    "Grasp",
    "Grasper",
    "GroundTruthInstance",
    "InputError",
    "ObjectModel",
    "Pipeline",
    "PluginError",
    "PoseDiagnostics",
    "PoseHypothesis",
    "PosekitError",
    "Refiner",
    "Selector",
    "StageParams",
    "get_registry",
    "hookimpl",
    "load_models",
    "load_pipeline",
    "read_frame",
]


def read_frame(
    dataset: str | Path, scene_id: int, im_id: int, *, split: str = "test", split_type: str | None = None
) -> Frame:
    """One frame of a BOP dataset, as pipelines take it: RGB order, depth in metres, K from ``scene_camera.json``.

    Depth is the 16-bit PNG times ``depth_scale`` (mm per unit) / 1000; the ground truth, when the split has
    it, is attached (``frame.without_gt()`` drops it).

    Raises:
        DatasetError: no such split, scene or image, or a malformed file (named in the message).
    """
    from posekit.datasets.bop import BopDataset
    from posekit.types import FrameId

    data = BopDataset(dataset, split=split, split_type=split_type, scene_ids=[int(scene_id)])
    key = FrameId(int(scene_id), int(im_id))
    if key not in data:
        ims = [k.im_id for k in data.keys()]
        raise DatasetError(
            f"no im_id {im_id} in scene {scene_id} (im_ids {ims[0]}..{ims[-1]})", path=str(data.split_dir)
        )
    return data.frame(key)


def load_models(path: str | Path, **kwargs: Any) -> dict[int, ObjectModel]:
    """Object models from a BOP ``models/`` folder, a folder of meshes, or one mesh file."""
    from posekit.datasets.models import load_models as _load_models

    return _load_models(path, **kwargs)
