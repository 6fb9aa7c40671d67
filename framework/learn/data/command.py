"""The work of ``posekit synth-detection``: check the options, build the sampler, write the dataset."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from rich.console import Console

from posekit.errors import ConfigError
from posekit.learn.data.photos import image_files
from posekit.learn.data.sampler import DetectionSampler
from posekit.learn.data.sources import detection_source, parse_size
from posekit.learn.data.writer import write_detection_dataset

__all__ = ["synth_detection"]


def synth_detection(
    *,
    out: Path,
    models: Path | None,
    scenario: str | None,
    photos: Path | None,
    backgrounds: Path | None,
    counts: tuple[int, int],
    seed: int,
    size: str | None,
    steps_off: Mapping[str, bool],
    shots: int,
    workers: int,
    console: Console,
) -> tuple[Path, DetectionSampler]:
    """Write a cut-and-paste dataset as the CLI asks: ``counts`` = (train, val) images, ``steps_off``
    = the :class:`CutPasteConfig` switches turned off; a progress bar on ``console`` when it is a terminal.

    Raises:
        ConfigError: no object source, a missing or image-less folder (named by its option).
    """
    from rich.progress import Progress

    if models is None and scenario is None and photos is None:
        raise ConfigError("give --models DIR, --scenario NAME or --photos DIR", field="--models")
    if backgrounds is not None:
        image_files(backgrounds, "--backgrounds")
    if photos is not None and not photos.is_dir():
        raise ConfigError("folder not found", file=str(photos), field="--photos")
    source = detection_source(scenario=scenario, models=models, size=parse_size(size) if size else None)
    base = source.config()
    settings = base.model_dump()
    settings["shots"]["per_object"] = shots
    settings.update({name: not off for name, off in steps_off.items()})
    settings.update({"background_dir": backgrounds, "photos_dir": photos})
    config = type(base).model_validate(settings)
    with Progress(disable=not console.is_terminal, console=console) as bar:
        prep = bar.add_task("rendering object shots", total=None)
        sampler = DetectionSampler(
            source.models, config, seed=seed, image_size=source.image_size, intrinsics=source.intrinsics
        )
        bar.remove_task(prep)
        task = bar.add_task("synth-detection", total=sum(counts))
        root = write_detection_dataset(
            sampler, out, counts[0], counts[1], workers=workers,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
        )  # fmt: skip
    return root, sampler
