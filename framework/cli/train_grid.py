"""``posekit train grid-transformer``: paper 003's grid network, trained on a scenario's synthetic frames."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from posekit.cli.app import out_console
from posekit.errors import ConfigError

__all__ = ["GRID_RECIPE", "run_grid_training"]

#: The shipped model's recipe (models/tableware/grid-transformer): the small network, 1200 training
#: frames of ``tableware`` (about 11 000 samples with the noisy copies) × 40 epochs.
GRID_RECIPE = {"size": "small", "epochs": 40, "frames": 1200, "batch": 64}


def run_grid_training(
    *,
    out: Path,
    scenario: str | None,
    size: str | None,
    epochs: int | None,
    frames: int | None,
    batch: int | None,
    seed: int,
    resume: bool,
    workers: int,
    threads: int | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Train and export; the classes are the scenario's objects (``tableware``: paper 003's ten)."""
    from posekit.datasets.synth import Synthesizer
    from posekit.learn.grid_train import GridTrainConfig, train_grid_transformer

    scenario = scenario or "tableware"
    try:
        synth = Synthesizer(scenario)
    except Exception as err:
        raise ConfigError(str(err), field="scenario") from err
    models = [synth.models[o] for o in sorted(synth.models)]
    size = size or GRID_RECIPE["size"]
    epochs = epochs if epochs is not None else GRID_RECIPE["epochs"]
    frames = frames if frames is not None else GRID_RECIPE["frames"]
    batch = batch if batch is not None else GRID_RECIPE["batch"]
    config = GridTrainConfig(size=size, epochs=epochs, train_frames=frames, batch=batch, seed=seed,
                             workers=max(1, workers), threads=threads, data={"scenario": scenario})  # fmt: skip
    command = " ".join(["posekit", "train", "grid-transformer", "--out", str(out), "--scenario", scenario,
                        f"--size={size}", f"--epochs={epochs}", f"--frames={frames}", f"--batch={batch}",
                        f"--seed={seed}"])  # fmt: skip
    result = train_grid_transformer(models, config, out, resume=resume, progress=progress, command=command)
    out_console.print(
        f"validation median rotation {result.get('val_rotation_median_deg', float('nan')):.1f} deg, translation "
        f"{result.get('val_translation_median_mm', float('nan')):.1f} mm, category accuracy "
        f"{result.get('val_category_accuracy', float('nan')):.2f}", highlight=False)  # fmt: skip
    return result
