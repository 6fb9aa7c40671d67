"""Synthetic RGB-D scenes of the papers' set-ups, written as BOP datasets.

One module per scenario (``retail_fallen``, ``tools_table``, ``brake_plates``, ``tableware``,
``chair_parts``, ``small_parts``) composes its scene from :mod:`~posekit.datasets.synth.composer`;
:class:`Synthesizer` renders frames and :func:`generate` writes them. The scenarios, the
rendering model and the determinism rules are described in ``docs/methods/synthetic-data.md``.
"""

from __future__ import annotations

from posekit.datasets.synth.brake_plates import BRAKE_TABLE2
from posekit.datasets.synth.camera import scale_sensor, scaled_intrinsics
from posekit.datasets.synth.resting import RestingPose, footprint_circles, resting_poses, stable_facets
from posekit.datasets.synth.scenarios import SCENARIOS, get_scenario
from posekit.datasets.synth.scene import (
    FrameSetup,
    Placement,
    PoseWeights,
    Scenario,
    SceneContext,
    SceneLayout,
    Support,
    Surface,
)
from posekit.datasets.synth.synthesizer import Synthesizer, SynthFrame, render_frame
from posekit.datasets.synth.writer import DEPTH_SCALE_MM, generate
from posekit.datasets.synth.writer import _write_scenes as _write_scenes  # the per-process worker, for tests

__all__ = [
    "BRAKE_TABLE2",
    "DEPTH_SCALE_MM",
    "SCENARIOS",
    "FrameSetup",
    "Placement",
    "PoseWeights",
    "RestingPose",
    "Scenario",
    "SceneContext",
    "SceneLayout",
    "Support",
    "Surface",
    "SynthFrame",
    "Synthesizer",
    "footprint_circles",
    "generate",
    "get_scenario",
    "render_frame",
    "resting_poses",
    "scale_sensor",
    "scaled_intrinsics",
    "stable_facets",
]
