"""``posekit train pape``: paper 004's PAPE view sets rendered from the meshes (no torch needed)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from rich.progress import Progress

from posekit.cli.app import err_console, out_console
from posekit.errors import ConfigError

__all__ = ["run_pape_training"]


def run_pape_training(
    *,
    out: Path,
    models: Path | None,
    scenario: str | None,
    azimuth_step_deg: float = 10.0,
    elevation_step_deg: float = 10.0,
    distance_m: float = 1.2,
) -> dict[str, Any]:
    """Render every object's training views into ``out`` (one ``obj_XXXXXX.npz`` each, and model.json)."""
    from posekit import load_models
    from posekit.datasets.synth import Synthesizer
    from posekit.features.pape_model import write_view_sets
    from posekit.features.pape_views import ViewGrid, planned_views

    if models is not None:
        chosen = load_models(models)
    else:
        try:
            chosen = Synthesizer(scenario or "chair-parts").models
        except Exception as err:
            raise ConfigError(str(err), field="scenario") from err
    grid = ViewGrid(azimuth_step_deg=azimuth_step_deg, elevation_step_deg=elevation_step_deg, distance_m=distance_m)
    total = sum(planned_views(m, grid) for m in chosen.values())
    start = time.perf_counter()
    with Progress(disable=not err_console.is_terminal, console=err_console) as bar:
        task = bar.add_task("rendering PAPE views", total=total)
        info = write_view_sets(chosen, out, grid, on_view=lambda: bar.advance(task))
    seconds = time.perf_counter() - start
    out_console.print(
        f"{len(chosen)} objects, {sum(e['views'] for e in info['objects'])} views in {seconds:.0f} s "  # type: ignore[index, union-attr]
        f"({seconds / max(len(chosen), 1):.1f} s per object)",
        highlight=False,
    )
    return info
