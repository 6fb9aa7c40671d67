"""Object models: mesh loading, BOP ``models_info.json``, symmetries and surface sampling.

Everything returned is in metres; BOP model folders store millimetres and are converted at the
I/O boundary (:mod:`~posekit.datasets.models.info` lists the ``posekit`` annotations it carries).
"""

from __future__ import annotations

from posekit.datasets.models.bop_json import _numbers as _numbers  # shared by the BOP reader
from posekit.datasets.models.bop_json import _read_json as _read_json  # shared by the BOP and calibration readers
from posekit.datasets.models.bop_json import format_bop_json
from posekit.datasets.models.info import MODELS_INFO, compute_models_info, write_models
from posekit.datasets.models.loading import (
    MESH_SUFFIXES,
    PLAUSIBLE_DIAMETER_M,
    TextureWarning,
    Units,
    UnitsWarning,
    load_mesh,
    load_models,
)
from posekit.datasets.models.surface import MeshWarning, sample_points, solidity, surface_centroid, volume_centroid
from posekit.datasets.models.symmetry import detect_symmetries

__all__ = [
    "MESH_SUFFIXES",
    "MODELS_INFO",
    "PLAUSIBLE_DIAMETER_M",
    "MeshWarning",
    "TextureWarning",
    "Units",
    "UnitsWarning",
    "compute_models_info",
    "detect_symmetries",
    "format_bop_json",
    "load_mesh",
    "load_models",
    "sample_points",
    "solidity",
    "surface_centroid",
    "volume_centroid",
    "write_models",
]
