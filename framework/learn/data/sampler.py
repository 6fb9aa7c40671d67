"""The in-memory cut-and-paste sampler: image ``index`` → image and labels, deterministic in (seed, index).

:class:`DetectionSampler` renders each class's shots once (a seeded cache) and then composes
images from them (:func:`~posekit.learn.data.compose.compose`) with numpy and OpenCV only, so a
trainer can stream images without touching the disk; the sampler pickles (for worker processes).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from posekit.datasets.sensors import table_standard_normal
from posekit.errors import ConfigError, InputError
from posekit.geometry.render import ModelRenderer
from posekit.learn.data.backgrounds import BackgroundBank
from posekit.learn.data.compose import compose, streams
from posekit.learn.data.config import CutPasteConfig
from posekit.learn.data.photos import photo_classes, photo_shots
from posekit.learn.data.shots import Shot, distractor_models, render_shots
from posekit.types import CameraIntrinsics, ObjectModel

__all__ = ["DEFAULT_HFOV_DEG", "DetectionSample", "DetectionSampler"]

#: Horizontal field of view assumed without intrinsics, degrees (a typical RGB-D colour camera).
DEFAULT_HFOV_DEG = 60.0
_SHOT_STREAM = 1 << 40  # spawn-key root of the shot caches, far from the image indices
_NOISE_PAD = 64  # the sensor-noise field is this much larger than the image; images take random windows


@dataclass(frozen=True, eq=False)
class DetectionSample:
    """One training image and its labels.

    Boxes are the pixel-edge bounds of the object's pixels (visible ones, or its whole silhouette
    with ``config.box = "full"``), as in BOP ground truth; keypoints are in posekit's image frame
    (:func:`posekit.geometry.camera.project`: pixel centres at integers).

    Attributes:
        image: (H, W, 3) uint8 RGB.
        boxes_xyxy: (M, 4) float32 px.
        classes: (M,) int64 class indices (into ``DetectionSampler.class_ids``).
        keypoints: (M, K, 3) float32 ``(x px, y px, v)``, v = 2 visible, 1 occluded, 0 outside
            the image (or not annotated for that class); None when no class has keypoints.
        areas: (M,) float32 visible pixels of each object.
    """

    image: np.ndarray
    boxes_xyxy: np.ndarray
    classes: np.ndarray
    keypoints: np.ndarray | None
    areas: np.ndarray


def _check_size(image_size: Sequence[int]) -> tuple[int, int]:
    size = tuple(image_size)
    if len(size) != 2 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in size):
        raise ConfigError(f"expected (W, H) integers, got {image_size!r}", field="image_size")
    if min(size) < 32 or max(size) > 8192:
        raise ConfigError(f"expected 32..8192 px per side, got {size[0]}x{size[1]}", field="image_size")
    return int(size[0]), int(size[1])


class DetectionSampler:
    """Cut-and-paste training images of some object models (paper 000 §III-A).

    Args:
        models: obj_id → model; its meshes are rendered into shots (keypoints come from
            ``annotations["keypoints"]``).
        config: the generator's settings (defaults: every step on).
        seed: integer ≥ 0; the shots and every image follow from it.
        image_size: ``(W, H)`` px.
        class_ids: the obj_ids to learn, in class-index order (default: every model, and every
            class of ``config.photos_dir``, sorted).
        intrinsics: the target camera; objects are pasted at the size they have in it at the
            shots' distances (default: a 60° horizontal field of view).

    Attributes:
        class_ids: class index → obj_id.
        names: class index → name.
        n_keypoints: K of the keypoint labels (0 = none).
        keypoint_names: the K keypoint names, or None.

    Raises:
        ConfigError: no classes, an unknown class id, a bad image size, a bad photo folder.
        InputError: a mesh that cannot be rendered (the message names the model).
    """

    def __init__(
        self,
        models: Mapping[int, ObjectModel],
        config: CutPasteConfig | None = None,
        *,
        seed: int = 0,
        image_size: tuple[int, int] = (640, 480),
        class_ids: Sequence[int] | None = None,
        intrinsics: CameraIntrinsics | None = None,
    ) -> None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f"expected an integer >= 0, got {seed!r}", field="seed")
        for obj_id, model in models.items():
            if not isinstance(model, ObjectModel):
                raise InputError(f"models[{obj_id}]: expected ObjectModel, got {type(model).__name__}")
        self.config = config or CutPasteConfig()
        self.seed = int(seed)
        self.image_size = _check_size(image_size)
        photos = photo_classes(self.config.photos_dir, models) if self.config.photos_dir is not None else {}
        available = sorted(set(models) | set(photos))
        if not available:
            raise ConfigError("no classes: give object models or a photos folder", field="models")
        self.class_ids = [int(c) for c in (available if class_ids is None else class_ids)]
        if len(set(self.class_ids)) != len(self.class_ids):
            raise ConfigError(f"an obj_id appears twice: {self.class_ids}", field="class_ids")
        for c in self.class_ids:
            if c not in available:
                raise ConfigError(f"obj_id {c} has no model and no photos; known: {available}", field="class_ids")
        self.names = [models[c].name if c in models else photos[c][0] for c in self.class_ids]
        self.n_keypoints, self.keypoint_names = self._keypoint_layout(models)
        w = self.image_size[0]
        focal = intrinsics.fx * w / intrinsics.width if intrinsics else 0.5 * w / math.tan(math.radians(30.0))
        renderer = ModelRenderer()
        self._shots = [self._class_shots(c, models.get(c), photos.get(c, ("", []))[1], focal, renderer)
                       for c in self.class_ids]  # fmt: skip
        self._distractors = self._distractor_shots(renderer) if self.config.distractors else []
        self._bank = BackgroundBank(self.config, self.image_size)
        noise_rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(_SHOT_STREAM + 1,)))
        h_pad, w_pad = self.image_size[1] + _NOISE_PAD, self.image_size[0] + _NOISE_PAD
        self._noise = table_standard_normal(noise_rng, (h_pad, w_pad, 3))

    def _keypoint_layout(self, models: Mapping[int, ObjectModel]) -> tuple[int, list[str] | None]:
        """K (the most any class has) and the names of the class that has them."""
        best: tuple[int, list[str] | None] = (0, None)
        for c in self.class_ids:
            kps = models[c].annotations.get("keypoints") if c in models else None
            k = 0 if kps is None else len(np.asarray(kps).reshape(-1, 3))
            if k > best[0]:
                names = models[c].annotations.get("keypoint_names") or [f"kp{i}" for i in range(k)]
                best = (k, [str(n) for n in names])
        return best

    def _class_shots(
        self, obj_id: int, model: ObjectModel | None, photos: Sequence, focal: float, renderer: ModelRenderer
    ) -> list[Shot]:
        """The class's rendered shots (seeded by obj_id) and its photo cut-outs."""
        shots: list[Shot] = []
        if model is not None:
            rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(_SHOT_STREAM, obj_id)))
            lighting = self.config.domain_randomisation and self.config.domain.lighting
            shots += render_shots(
                model, self.config.shots.per_object, rng, self.config.shots, lighting=lighting, target_f_px=focal,
                renderer=renderer,
            )  # fmt: skip
        shots += photo_shots(photos)
        if not shots:
            raise InputError(f"model {obj_id}: no shot shows the object (an empty or degenerate mesh?)")
        return shots

    def _distractor_shots(self, renderer: ModelRenderer) -> list[Shot]:
        """One shot of each of ``distractor.shots`` random distractor models (seeded)."""
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(_SHOT_STREAM, 0)))
        d = self.config.distractor
        lighting = self.config.domain_randomisation and self.config.domain.lighting  # as the targets' shots
        shots: list[Shot] = []
        for model in distractor_models(self.names, rng, library=d.library, n=d.shots):
            shots += render_shots(model, 1, rng, self.config.shots, lighting=lighting, renderer=renderer)
        return shots

    def sample(self, index: int) -> DetectionSample:
        """Image ``index`` (any integer ≥ 0) and its labels; the same (seed, index) gives the same sample."""
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
            raise InputError(f"index: expected an integer >= 0, got {index!r}")
        out = compose(streams(self.seed, int(index)), self._shots, self._distractors, self._bank, self.config,
                      self.n_keypoints, self._noise)  # fmt: skip
        return DetectionSample(out.image, out.boxes_xyxy, out.classes, out.keypoints, out.areas)
