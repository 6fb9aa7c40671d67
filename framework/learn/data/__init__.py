"""Training data for posekit's detectors: paper 000 §III-A's cut-and-paste generator.

Object shots (rendered from the meshes, or cut out of photos on a plain background) are pasted
on random backgrounds with random transformations, among random distractor objects, then
blurred; posekit adds domain randomisation (lighting, sensor noise, JPEG artefacts, motion and
defocus blur, occluders). Each step is a switch of :class:`CutPasteConfig`, so the four rows of
the paper's Table I are four configs. :class:`DetectionSampler` streams images from memory;
:func:`write_detection_dataset` writes YOLO labels, COCO JSON and an ultralytics dataset YAML.
See ``docs/methods/000.md`` ("Cut-and-paste training data").
"""

from __future__ import annotations

from posekit.learn.data.config import CutPasteConfig, DistractorConfig, DomainConfig, ShotConfig, TransformConfig
from posekit.learn.data.photos import cut_out
from posekit.learn.data.sampler import DEFAULT_HFOV_DEG, DetectionSample, DetectionSampler
from posekit.learn.data.shots import Shot, render_shots
from posekit.learn.data.sources import SCENARIO_SHOTS, DetectionSource, detection_source, parse_size
from posekit.learn.data.writer import JPEG_QUALITY, VAL_INDEX_OFFSET, write_detection_dataset

__all__ = [
    "DEFAULT_HFOV_DEG",
    "JPEG_QUALITY",
    "SCENARIO_SHOTS",
    "VAL_INDEX_OFFSET",
    "CutPasteConfig",
    "DetectionSample",
    "DetectionSampler",
    "DetectionSource",
    "DistractorConfig",
    "DomainConfig",
    "Shot",
    "ShotConfig",
    "TransformConfig",
    "cut_out",
    "detection_source",
    "parse_size",
    "render_shots",
    "write_detection_dataset",
]
