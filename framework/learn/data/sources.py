"""What a detection dataset is made of: the classes' models and the target camera, from a scenario or a folder.

A scenario gives its library objects (obj_ids 1, 2, ... in the scenario's order, as
:class:`~posekit.datasets.synth.Synthesizer` numbers them, so that its rendered scenes validate
a detector trained here), its camera preset, and the view and distance ranges of its set-up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from posekit.datasets.objects import get_object
from posekit.datasets.sensors import get_preset
from posekit.datasets.synth import get_scenario, scaled_intrinsics
from posekit.errors import ConfigError, InputError
from posekit.learn.data.config import CutPasteConfig
from posekit.learn.data.sampler import DEFAULT_HFOV_DEG
from posekit.types import CameraIntrinsics, ObjectModel

__all__ = ["SCENARIO_SHOTS", "DetectionSource", "detection_source", "parse_size"]

#: Shot settings of each scenario's set-up: camera distances (m) and the largest view tilt off the
#: objects' up axis (degrees); the others keep :class:`~posekit.learn.data.config.ShotConfig`'s defaults.
SCENARIO_SHOTS: dict[str, dict[str, Any]] = {
    "retail-fallen": {"distance_m": (0.6, 1.4)},  # camera 0.75–1.05 m away, cups on a shelf and the floor
    "brake-plates": {"distance_m": (0.65, 0.85), "max_tilt_deg": 60.0},  # 750 mm above, slopes up to 46.5°
}


@dataclass(frozen=True, eq=False)
class DetectionSource:
    """The classes' models, the target camera and the shot settings of a dataset.

    Attributes:
        models: obj_id → model (may be empty when photos give every class).
        intrinsics: the target camera (its size is the image size).
        shots: :class:`ShotConfig` fields that the scenario sets.
        scenario: the scenario's name, or None.
    """

    models: dict[int, ObjectModel]
    intrinsics: CameraIntrinsics
    shots: dict[str, Any] = field(default_factory=dict)
    scenario: str | None = None

    @property
    def image_size(self) -> tuple[int, int]:
        return self.intrinsics.width, self.intrinsics.height

    def config(self, base: CutPasteConfig | None = None) -> CutPasteConfig:
        """``base`` (default settings when None) with this source's shot settings."""
        base = base or CutPasteConfig()
        return base.model_copy(update={"shots": base.shots.model_copy(update=self.shots)})


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` → (640, 480); :class:`ConfigError` naming ``--size`` otherwise."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ConfigError(f"expected WxH such as 640x480, got {text!r}", field="--size")
    w, h = (int(p) for p in parts)
    if min(w, h) < 32 or max(w, h) > 8192:
        raise ConfigError(f"expected 32..8192 px per side, got {text!r}", field="--size")
    return w, h


def _default_camera(size: tuple[int, int]) -> CameraIntrinsics:
    import math

    w, h = size
    f = 0.5 * w / math.tan(math.radians(DEFAULT_HFOV_DEG / 2))
    return CameraIntrinsics(fx=f, fy=f, cx=(w - 1) / 2.0, cy=(h - 1) / 2.0, width=w, height=h)


def detection_source(
    *, scenario: str | None = None, models: str | Path | None = None, size: tuple[int, int] | None = None
) -> DetectionSource:
    """The models and camera of a dataset.

    Args:
        scenario: a scenario name: its objects (unless ``models`` is given), camera and shot settings.
        models: a BOP models folder, a folder of meshes or one mesh (:func:`posekit.load_models`).
        size: ``(W, H)``; default the scenario camera's, else 640 × 480 with a 60° field of view.

    Raises:
        ConfigError: an unknown scenario.
        DatasetError, InputError: a missing models folder or a mesh that does not load (named).
    """
    from posekit.datasets.models import load_models

    loaded = load_models(models) if models is not None else None
    if scenario is None:
        return DetectionSource(loaded or {}, _default_camera(size or (640, 480)))
    try:
        spec = get_scenario(scenario)
    except InputError as err:
        raise ConfigError(str(err), field="--scenario") from err
    if loaded is None:
        loaded = {i: get_object(name, i) for i, name in enumerate(dict.fromkeys(spec.objects), start=1)}
    base = get_preset(spec.preset).intrinsics
    intr = scaled_intrinsics(base, *size) if size is not None else base
    return DetectionSource(loaded, intr, dict(SCENARIO_SHOTS.get(spec.name, {})), spec.name)
