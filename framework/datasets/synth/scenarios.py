"""The registry of scenarios, one module per paper set-up."""

from __future__ import annotations

from posekit.datasets.synth import (
    brake_plates,
    chair_parts,
    cluttered_table,
    retail_boxes,
    retail_fallen,
    small_parts,
    tableware,
    tools_table,
)
from posekit.datasets.synth.scene import Scenario
from posekit.errors import InputError

#: The scenarios by CLI name, in paper order.
SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        retail_fallen.SCENARIO,
        tools_table.SCENARIO,
        brake_plates.SCENARIO,
        tableware.SCENARIO,
        chair_parts.SCENARIO,
        small_parts.SCENARIO,
        cluttered_table.SCENARIO,
        retail_boxes.SCENARIO,
    )
}


def get_scenario(name: str | Scenario) -> Scenario:
    """The scenario called ``name``; an unknown name raises :class:`InputError` listing the known ones."""
    if isinstance(name, Scenario):
        return name
    if name not in SCENARIOS:
        raise InputError(f"scenario {name!r} is unknown; known: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]
