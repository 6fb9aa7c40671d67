"""Settings of the cut-and-paste generator: the paper's four steps as switches, and every random range.

Each field's description gives its meaning, its unit, and the paper's value and section where
paper 000 §III-A states one ("posekit" marks a choice of ours). Ranges are ``(low, high)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from posekit.datasets.textures import TEXTURES

__all__ = ["CutPasteConfig", "DistractorConfig", "DomainConfig", "ShotConfig", "TransformConfig"]


def _ordered(value: tuple[float, float]) -> tuple[float, float]:
    if value[0] > value[1]:
        raise ValueError(f"expected (low, high) with low <= high, got {value}")
    return value


def _known_textures(value: tuple[str, ...]) -> tuple[str, ...]:
    unknown = [k for k in value if k not in TEXTURES]
    if unknown or not value:
        raise ValueError(f"expected some of {', '.join(TEXTURES)}, got {list(value)}")
    return value


def _fractions(value: tuple[float, float]) -> tuple[float, float]:
    if not 0.0 < value[0] <= value[1] <= 1.0:
        raise ValueError(f"expected 0 < low <= high <= 1, got {value}")
    return value


Range = Annotated[tuple[float, float], AfterValidator(_ordered)]
Fractions = Annotated[tuple[float, float], AfterValidator(_fractions)]
IntRange = Annotated[tuple[int, int], AfterValidator(_ordered)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ShotConfig(_Section):
    """Step 1, isolated objects: the shots rendered from each mesh (or cut out of photos)."""

    per_object: int = Field(48, ge=1, description="shots rendered per class (random view, light, distance); posekit")
    size_px: int = Field(256, ge=16, le=2048, description="a shot's render size, px (the object spans 90 %); posekit")
    distance_m: Range = Field(
        (0.5, 1.2), description="camera distance of a shot, m: the object's size in the target camera; posekit"
    )
    max_tilt_deg: float = Field(
        180.0, ge=0.0, le=180.0, description="largest angle view ↔ model up axis, degrees (180 = any view); posekit"
    )
    photo_size: float = Field(
        0.3, gt=0.0, le=1.0, description="a photo cut-out's longest side / the image's shorter side; posekit"
    )


class TransformConfig(_Section):
    """Step 3, random transformations of each pasted object (§III-A lists rotation, translation,
    hue, saturation, lightness, contrast, brightness and blur)."""

    scale: Range = Field((0.75, 1.35), description="factor on the shot's natural size; posekit (§III-A: none)")
    rotation_deg: float = Field(180.0, ge=0.0, le=180.0, description="in-plane rotation ±, degrees (§III-A: rotation)")
    flip: float = Field(
        0.5, ge=0.0, le=1.0, description="probability of a horizontal mirror, never for keypoint models; posekit"
    )
    hue_deg: float = Field(
        5.0, ge=0.0, le=180.0, description="hue shift ±, degrees; small: classes may differ by colour (§III-A: hue)"
    )
    saturation: float = Field(0.25, ge=0.0, le=1.0, description="saturation gain ±, fraction (§III-A: saturation)")
    lightness: float = Field(0.2, ge=0.0, le=1.0, description="HSV value gain ±, fraction (§III-A: lightness)")
    contrast: float = Field(0.25, ge=0.0, le=1.0, description="contrast gain ± about the mean, fraction (§III-A)")
    brightness: float = Field(0.12, ge=0.0, le=1.0, description="brightness offset ±, fraction of full scale (§III-A)")
    blur: float = Field(0.25, ge=0.0, le=1.0, description="probability of a Gaussian blur of the object (§III-A: blur)")
    blur_sigma_px: Range = Field((0.4, 1.4), description="σ of that blur, px of the pasted object; posekit")


class DistractorConfig(_Section):
    """Step 4, random objects pasted "before and after the targeted object" (§III-A)."""

    count: IntRange = Field((1, 5), description="distractors per image (§III-A: 'several random isolated objects')")
    before: float = Field(0.5, ge=0.0, le=1.0, description="share pasted under the targets, the rest over (§III-A)")
    scale: Range = Field((0.4, 1.3), description="distractor size / the mean target size; posekit")
    shots: int = Field(48, ge=1, description="distractor shots pre-rendered: library objects and primitives; posekit")
    library: bool = Field(True, description="use posekit library objects that are not classes as distractors; posekit")


class DomainConfig(_Section):
    """Domain randomisation for the gap between renders and real cameras (posekit; §III-A relies on
    its photos for realism)."""

    lighting: bool = Field(True, description="random lights per shot and an illumination gradient per image")
    gradient: float = Field(0.3, ge=0.0, le=1.0, description="largest brightness change across the image, fraction")
    noise: Range = Field((0.0, 1.5), description="sensor noise scale (1 = an RGB-D colour camera: shot + read noise)")
    jpeg: float = Field(0.5, ge=0.0, le=1.0, description="probability of JPEG artefacts (re-encoding)")
    jpeg_quality: IntRange = Field((30, 90), description="JPEG quality of that re-encoding, 0..100")
    motion_blur: float = Field(0.15, ge=0.0, le=1.0, description="probability of a linear motion blur")
    motion_blur_px: Range = Field((3.0, 11.0), description="motion blur length, px at 640 px width")
    defocus: float = Field(0.1, ge=0.0, le=1.0, description="probability of a defocus (disc) blur")
    defocus_px: Range = Field((1.0, 2.5), description="defocus disc radius, px at 640 px width")
    occlusion: float = Field(0.3, ge=0.0, le=1.0, description="probability that a target gets an occluder patch")
    occlusion_size: Range = Field((0.2, 0.6), description="occluder patch size / the target's box size")


class CutPasteConfig(_Section):
    """Paper 000 §III-A's cut-and-paste dataset: isolated objects (always); + random backgrounds;
    + random transformations; + random pasted objects; then a final blur (Table I's rows)."""

    backgrounds: bool = Field(True, description="step 2: random backgrounds, else a plain one (Table I row 2)")
    transforms: bool = Field(True, description="step 3: random transformations of the objects (Table I row 3)")
    distractors: bool = Field(True, description="step 4: random pasted distractor objects (Table I row 4)")
    final_blur: bool = Field(True, description="final step: Gaussian blur of the image 'to blend' (§III-A)")
    domain_randomisation: bool = Field(True, description="posekit's randomisation (DomainConfig); off = the paper's")
    objects_per_image: IntRange = Field((1, 3), description="targets per image (§III-A: one; posekit pastes several)")
    min_visible: float = Field(0.4, ge=0.0, le=1.0, description="least visible fraction of a target; posekit")
    max_truncation: float = Field(0.3, ge=0.0, le=0.9, description="share of a target allowed off the image; posekit")
    box: Literal["visible", "full"] = Field(
        "visible", description="box of the visible pixels, or of the whole silhouette"
    )
    plain_colour: tuple[int, int, int] = Field(
        (128, 128, 128), description="RGB background without step 2 (§III-A: a uniform background)"
    )
    textures: Annotated[tuple[str, ...], AfterValidator(_known_textures)] = Field(
        tuple(TEXTURES), description="procedural textures of the backgrounds; posekit"
    )
    background_images: float = Field(
        0.6, ge=0.0, le=1.0, description="share of backgrounds from background_dir when given (§III-A: ImageNet)"
    )
    background_dir: Path | None = Field(None, description="a folder of background images (any, e.g. ImageNet)")
    photos_dir: Path | None = Field(None, description="photos on a plain background: DIR/<class name or id>/*.jpg")
    final_blur_sigma_px: Range = Field((0.3, 0.8), description="σ of the final Gaussian blur, px (§III-A: none given)")
    crop_fill: Fractions | None = Field(
        None, description="crop mode: one centred target, box's longest side this share of the image side; posekit"
    )
    crop_jitter: float = Field(
        0.05, ge=0.0, le=0.5, description="crop mode: target centre offset ±, share of the image side; posekit"
    )
    crop_resample: Range = Field(
        (1.0, 2.0), description="crop mode: down- then up-sampling factor, as a crop upsampled from a frame; posekit"
    )
    shots: ShotConfig = Field(default_factory=ShotConfig, description="step 1: the object shots")
    transform: TransformConfig = Field(default_factory=TransformConfig, description="step 3's ranges")
    distractor: DistractorConfig = Field(default_factory=DistractorConfig, description="step 4's ranges")
    domain: DomainConfig = Field(default_factory=DomainConfig, description="domain randomisation ranges")
