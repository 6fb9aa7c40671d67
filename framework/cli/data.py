"""``posekit synth`` and ``synth-detection``: synthetic BOP datasets and cut-and-paste detection training data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from posekit.cli.app import app, err_console, out_console

# ---------------------------------------------------------------------------------------------
# synth
# ---------------------------------------------------------------------------------------------


@app.command("synth")
def synth_cmd(
    scenario: Annotated[
        str, typer.Argument(metavar="SCENARIO", help="retail-fallen, tools-table, brake-plates, tableware, ...")
    ],
    out: Annotated[Path, typer.Option(help="output dataset root (BOP layout)")],
    scenes: Annotated[int, typer.Option(min=1, help="number of scenes")] = 1,
    frames: Annotated[int, typer.Option(min=1, help="frames per scene")] = 5,
    seed: Annotated[int, typer.Option(help="random seed: the same seed gives the same bytes")] = 0,
    objects: Annotated[int | None, typer.Option(min=1, help="objects per scene (scenario default if unset)")] = None,
    occlusion: Annotated[float | None, typer.Option(min=0, max=1, help="clutter and occluders, 0..1")] = None,
    noise: Annotated[float, typer.Option(min=0, help="sensor noise scale: 0 clean, 1 the camera preset")] = 1.0,
    mesh: Annotated[list[Path] | None, typer.Option(help="user meshes to place (repeatable)")] = None,
    width: Annotated[int | None, typer.Option(min=16, help="image width (scenario camera if unset)")] = None,
    height: Annotated[int | None, typer.Option(min=16, help="image height")] = None,
    workers: Annotated[int, typer.Option(min=1, help="worker processes (whole scenes each; same bytes)")] = 1,
) -> None:
    """Render a synthetic BOP-format RGB-D dataset of one of the papers' scenarios."""
    from rich.progress import Progress

    from posekit.datasets.synth import generate

    with Progress(disable=not err_console.is_terminal, console=err_console) as bar:
        task = bar.add_task(f"synth {scenario}", total=scenes * frames)
        root = generate(
            scenario, out, scenes=scenes, frames=frames, seed=seed, objects=objects, occlusion=occlusion, noise=noise,
            meshes=tuple(mesh or ()), width=width, height=height, workers=workers,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
        )  # fmt: skip
    out_console.print(f"wrote {scenes * frames} frames of {scenario} to {root}", highlight=False)


# ---------------------------------------------------------------------------------------------
# synth-detection
# ---------------------------------------------------------------------------------------------


@app.command("synth-detection")
def synth_detection_cmd(
    out: Annotated[Path, typer.Option(help="output folder: images/, labels/ (YOLO), annotations/ (COCO), ...")],
    models: Annotated[Path | None, typer.Option(help="a BOP models folder, a folder of meshes or one mesh")] = None,
    scenario: Annotated[str | None, typer.Option(help="a scenario's objects and camera (retail-fallen, ...)")] = None,
    train: Annotated[int, typer.Option(min=0, help="training images")] = 1000,
    val: Annotated[int, typer.Option(min=0, help="validation images")] = 100,
    seed: Annotated[int, typer.Option(min=0, help="random seed: the same seed gives the same bytes")] = 0,
    size: Annotated[str | None, typer.Option(help="image size WxH (default: the scenario's, else 640x480)")] = None,
    backgrounds: Annotated[Path | None, typer.Option(help="a folder of background images, mixed with textures")] = None,
    photos: Annotated[Path | None, typer.Option(help="photos on a plain background: DIR/<class>/*.jpg")] = None,
    no_backgrounds: Annotated[bool, typer.Option("--no-backgrounds", help="step 2 off: a plain background")] = False,
    no_transforms: Annotated[bool, typer.Option("--no-transforms", help="step 3 off: no random transforms")] = False,
    no_distractors: Annotated[bool, typer.Option("--no-distractors", help="step 4 off: no distractor objects")] = False,
    no_blur: Annotated[bool, typer.Option("--no-blur", help="no final Gaussian blur")] = False,
    no_randomisation: Annotated[bool, typer.Option("--no-randomisation", help="no domain randomisation")] = False,
    shots: Annotated[int, typer.Option(min=1, help="object shots rendered per class")] = 48,
    workers: Annotated[int, typer.Option(min=1, help="worker processes (the files do not depend on it)")] = 1,
) -> None:
    """Write cut-and-paste detection training data (paper 000 §III-A) from meshes or photos."""
    from posekit.learn.data.command import synth_detection

    off = {"backgrounds": no_backgrounds, "transforms": no_transforms, "distractors": no_distractors,
           "final_blur": no_blur, "domain_randomisation": no_randomisation}  # fmt: skip
    root, sampler = synth_detection(
        out=out, models=models, scenario=scenario, photos=photos, backgrounds=backgrounds, counts=(train, val),
        seed=seed, size=size, steps_off=off, shots=shots, workers=workers, console=err_console,
    )  # fmt: skip
    names = ", ".join(sampler.names)
    out_console.print(f"wrote {train} training and {val} validation images ({names}) to {root}", highlight=False)
