"""Depth-sensor noise models and the camera presets of the papers.

A :class:`SensorModel` turns a noise-free rendered depth image (metres, 0 = nothing) into what a
real RGB-D camera delivers; :data:`CAMERA_PRESETS` pairs each paper's camera with its model.
Randomness comes only from the ``rng`` argument: the same inputs and seed give the same image.
"""

from __future__ import annotations

from posekit.datasets.sensors.base import SensorModel
from posekit.datasets.sensors.disparity import ActiveStereo, StructuredLight
from posekit.datasets.sensors.images import occlusion_shadow
from posekit.datasets.sensors.presets import CAMERA_PRESETS, CameraPreset, get_preset
from posekit.datasets.sensors.sampling import fast_rounded_normal, fast_standard_normal, table_standard_normal
from posekit.datasets.sensors.tof import TimeOfFlight

__all__ = [
    "CAMERA_PRESETS",
    "ActiveStereo",
    "CameraPreset",
    "SensorModel",
    "StructuredLight",
    "TimeOfFlight",
    "fast_rounded_normal",
    "fast_standard_normal",
    "get_preset",
    "occlusion_shadow",
    "table_standard_normal",
]
