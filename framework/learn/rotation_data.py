"""Training crops for a RotationCNN (paper 001 §IV-A, §V): a model rendered in one of its resting
poses, seen from the scenario's camera elevations, on a random background, randomly cropped, and
labelled with its rotation in the crop's virtual camera.

The crop's virtual camera looks straight at the object (the object's centre on its optical axis),
so the label is the "allocentric" rotation: at inference the detection box's crop is warped to the
view along the ray through the box centre (:func:`posekit.learn.rotation.box_crop`) and the
rotation is turned back into the real camera by that ray's rotation. Without this, a crop taken
at the image border would look rotated by up to half the field of view (paper 001 regresses the
camera-frame rotation directly; this is posekit's).

Paper 001's dataset: tools standing and lying on their sides, never upside down (§V-B), taken
"from around 360 degrees" at desk height; augmentation by random cropping "to train partial parts
of the objects" (§V-A). Backgrounds and the other augmentations are posekit's stand-ins for the
webcam, 3D MFP and Random datasets (Table II).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from posekit.datasets.shaded import shade_render, shot_lights
from posekit.datasets.synth.resting import choose_resting_pose, resting_poses
from posekit.datasets.textures import TEXTURES, sensor_rgb
from posekit.errors import InputError
from posekit.geometry.render import ModelRenderer
from posekit.learn.data.backgrounds import BackgroundBank
from posekit.learn.data.config import CutPasteConfig
from posekit.types import CameraIntrinsics, ObjectModel

__all__ = ["RotationCrop", "RotationDataConfig", "RotationSampler", "resting_rotation"]

Range = tuple[float, float]


def _ordered(value: Range) -> Range:
    if not value[0] <= value[1]:
        raise ValueError(f"expected low <= high, got {value}")
    return value


def _kinds(value: Mapping[str, float]) -> Mapping[str, float]:
    bad = set(value) - {"standing", "lying", "upside_down"}
    if bad or not value or any(not w >= 0 for w in value.values()) or not sum(value.values()) > 0:
        raise ValueError(f"expected weights >= 0 of standing, lying, upside_down (some > 0), got {dict(value)}")
    return value


class RotationDataConfig(BaseModel):
    """How the training crops are made; defaults follow paper 001 and the ``tools-table`` scenario."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    size_px: int = Field(
        128, ge=32, le=512, multiple_of=32, description="crop side fed to the network, px (AlexNet's 227, reduced)"
    )
    margin: float = Field(1.2, ge=1.0, le=2.0, description="crop side / the box's longest side")
    poses: Annotated[dict[str, float], AfterValidator(_kinds)] = Field(
        default_factory=lambda: {"standing": 0.25, "lying": 0.75},
        description="resting-pose kinds and weights (§V-B: standing and lying, no upside-down)",
    )
    elevation_deg: Annotated[Range, AfterValidator(_ordered)] = Field(
        (35.0, 80.0), description="camera elevation above the support, degrees (tools-table's camera)"
    )
    distance_m: Annotated[Range, AfterValidator(_ordered)] = Field(
        (0.65, 1.0), description="camera distance, m (tools-table's camera)"
    )
    roll_deg: float = Field(8.0, ge=0.0, le=180.0, description="camera roll about its axis, ± degrees")
    focal_px: float = Field(525.0, gt=0, description="focal length of the rendering camera, px (Kinect v1)")
    random_crop: float = Field(0.5, ge=0.0, le=1.0, description="probability of a random sub-window (§V-A)")
    crop_keep: Annotated[Range, AfterValidator(_ordered)] = Field(
        (0.6, 1.0), description="side of that sub-window / the crop's side"
    )
    backgrounds: bool = Field(True, description="random textured backgrounds, else plain grey (Table II's 'Random')")
    augment: bool = Field(True, description="occluders, colour, blur and noise (Table II's augmentation row)")
    occlusion: float = Field(0.3, ge=0.0, le=1.0, description="probability of an occluding patch (augment)")
    textures: tuple[str, ...] = Field(tuple(TEXTURES), min_length=1, description="procedural background textures")


def resting_rotation(
    model: ObjectModel, config: RotationDataConfig, rng: np.random.Generator
) -> tuple[np.ndarray, float]:
    """(cam_from_obj rotation (3, 3), distance m) of a random view of ``model`` at rest.

    A resting pose drawn as the synthetic scenes draw them (a kind by ``config.poses``' weight, then a
    pose of that kind, :func:`~posekit.datasets.synth.resting.choose_resting_pose`), a
    uniform turn about the vertical, a camera at ``elevation_deg`` above the support and ``roll_deg``
    about its axis, looking at the object's centre.
    """
    if not any(config.poses.get(r.kind, 0.0) > 0 for r in resting_poses(model)):
        raise InputError(f"model {model.obj_id} ({model.name}): no resting pose of the kinds {sorted(config.poses)}")
    rest = choose_resting_pose(model, rng, config.poses)
    yaw = rng.uniform(0.0, 2.0 * math.pi)
    c, s = math.cos(yaw), math.sin(yaw)
    world_from_obj = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ rest.rotation
    e = math.radians(rng.uniform(*config.elevation_deg))
    z = np.array([math.cos(e), 0.0, -math.sin(e)])  # the optical axis, down towards the object
    x = np.array([0.0, -1.0, 0.0])
    y = np.cross(z, x)  # image down: has a negative world-z component
    roll = math.radians(rng.uniform(-config.roll_deg, config.roll_deg))
    cam_from_world = np.stack([math.cos(roll) * x + math.sin(roll) * y, -math.sin(roll) * x + math.cos(roll) * y, z])
    return cam_from_world @ world_from_obj, float(rng.uniform(*config.distance_m))


@dataclass(frozen=True)
class RotationCrop:
    """One training sample.

    Attributes:
        image: (S, S, 3) uint8 RGB crop.
        rotation: (3, 3) float32 cam_from_obj rotation in the crop's virtual camera.
        class_index: the model's class index.
    """

    image: np.ndarray
    rotation: np.ndarray
    class_index: int


class RotationSampler:
    """Seeded training crops of ``models`` (class index = position in the sequence).

    Sample ``i`` depends only on ``(seed, i)``, so a resumed run sees the same data. ``VERSION``
    changes whenever the same ``(config, seed, i)`` starts giving a different crop.
    """

    VERSION = 2

    def __init__(self, models: Sequence[ObjectModel], config: RotationDataConfig, seed: int) -> None:
        if not models:
            raise InputError("rotation training needs at least one model")
        self.models = list(models)
        self.config = config
        self.seed = int(seed)
        size = (config.size_px, config.size_px)
        bank_config = CutPasteConfig(backgrounds=config.backgrounds, textures=config.textures)
        self._bank = BackgroundBank(bank_config, size)
        self._renderer: ModelRenderer | None = None

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_renderer"] = None  # Open3D scenes stay in their process
        return state

    def sample(self, index: int) -> RotationCrop:
        """Crop ``index`` (the class cycles through the models)."""
        rng = np.random.default_rng([self.seed, int(index)])
        k = int(index) % len(self.models)
        model = self.models[k]
        for _ in range(20):
            crop = self._try(model, rng)
            if crop is not None:
                image, rotation = crop
                return RotationCrop(image, rotation.astype(np.float32), k)
        raise InputError(f"model {model.obj_id} ({model.name}): renders empty from every sampled view")

    def _try(self, model: ObjectModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
        """(crop, rotation) of one random view, or None when the render is empty."""
        cfg = self.config
        rot, distance = resting_rotation(model, cfg, rng)
        radius = 0.5 * model.diameter
        side = math.ceil(2.2 * radius * cfg.focal_px / max(distance - radius, 1e-3)) + 8
        intr = CameraIntrinsics(
            fx=cfg.focal_px, fy=cfg.focal_px, cx=(side - 1) / 2, cy=(side - 1) / 2, width=side, height=side
        )
        pose = np.eye(4)
        pose[:3, :3] = rot
        pose[:3, 3] = np.array([0.0, 0.0, distance]) - rot @ model.center
        if self._renderer is None:
            self._renderer = ModelRenderer()
        out = self._renderer.render_scene(intr, [(model, pose)], uvs=True)
        mask = out.depth > 0
        if mask.sum() < 16:
            return None
        lights, ambient = shot_lights(rng, cfg.augment)
        linear = shade_render(model, out, intr, rot, lights, ambient)
        return self._compose(linear, mask, rng), rot

    def _compose(self, linear: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The render on a background, square-cropped around its box (maybe a random sub-window)."""
        cfg = self.config
        size = cfg.size_px
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        centre = np.array([cols[0] + cols[-1], rows[0] + rows[-1]]) / 2.0
        span = cfg.margin * max(cols[-1] - cols[0] + 1, rows[-1] - rows[0] + 1)
        if rng.random() < cfg.random_crop:
            keep = rng.uniform(*cfg.crop_keep)
            centre = centre + rng.uniform(-0.5, 0.5, 2) * (1.0 - keep) * span
            span *= keep
        scale = size / span
        warp = np.array([[scale, 0.0, size / 2 - scale * centre[0]], [0.0, scale, size / 2 - scale * centre[1]]])
        flags = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        obj = cv2.warpAffine(linear, warp, (size, size), flags=flags)
        alpha = cv2.warpAffine(mask.astype(np.float32), warp, (size, size), flags=flags)[..., None]
        ground = self._bank.draw(rng) if cfg.backgrounds else self._bank.plain_image()
        image = obj * alpha + ground * (1.0 - alpha)
        if cfg.augment:
            image = self._augment(image, rng)
        noise = float(rng.uniform(0.0, 1.5)) if cfg.augment else 0.0
        blur = float(rng.uniform(0.0, 1.0)) if cfg.augment else 0.0
        return sensor_rgb(image, rng, noise=noise, blur_sigma_px=blur)

    def _augment(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """An occluding background patch (maybe), and per-channel gain and gamma."""
        size = image.shape[0]
        if rng.random() < self.config.occlusion:
            w, h = (rng.uniform(0.2, 0.5, 2) * size).astype(int) + 1
            x0, y0 = int(rng.integers(0, size - w + 1)), int(rng.integers(0, size - h + 1))
            image = image.copy()
            image[y0 : y0 + h, x0 : x0 + w] = self._bank.draw(rng)[:h, :w]
        gain = rng.uniform(0.75, 1.25, 3).astype(np.float32)
        gamma = np.float32(rng.uniform(0.8, 1.25))
        return np.clip(image * gain, 0.0, 1.0) ** gamma
