"""``posekit train``: learned detectors, keypoint and rotation models, trained with torch and exported to ONNX."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from posekit.cli.app import EXIT_INPUT, app, err_console, out_console
from posekit.errors import ConfigError

# ---------------------------------------------------------------------------------------------
# train
# ---------------------------------------------------------------------------------------------

#: The shipped models' recipes (models/*/*/model.json), ≤ 30 min each on 2 CPU cores: detector
#: 18 × 800 images at 320 px (boxes of cups in 640×480 frames); keypoints 12 × 800 at 480 px
#: (sub-pixel corners in 1280×720 frames need the finer input).
_RECIPES = {"detector": {"epochs": 18, "imgsz": 320}, "keypoints": {"epochs": 12, "imgsz": 480}}
#: ``--arch ssd``: 30 × 800 images at 384 px (paper 001 §IV-C resizes to 300 px; the thin screwdriver
#: needs the finer input: AP 0.16 at 288 px after 18 epochs; every box weighs the same in the class term, for
#: the thin screwdriver), tools-table in about 25 min on 2 CPU cores.
_SSD_RECIPE = {"epochs": 30, "imgsz": 384, "box_balance": True}
#: The second keypoint pass (``--crop``): 256 px crops in which the box's longest side is 50–70 %;
#: the heatmap keypoint head (its terms weighted up: the boxes of centred crops teach the network
#: little), its aggregated keypoints trained with the L1 term, 8 images per step.
_CROP_RECIPE = {"epochs": 24, "imgsz": 256, "batch": 8, "fill": (0.5, 0.7), "kpt_l1": 10.0, "heat": 10.0}


#: What ``posekit train`` trains.
TRAIN_KINDS = ("detector", "keypoints", "rotation", "grid-transformer", "pape")


@app.command("train")
def train_cmd(
    kind: Annotated[
        str, typer.Argument(metavar="KIND", help="detector, keypoints, rotation, grid-transformer or pape")
    ],
    out: Annotated[Path, typer.Option(help="model folder: model.onnx, model.json, curve.png, checkpoint.pt")],
    models: Annotated[Path | None, typer.Option(help="BOP models folder or meshes (default: the scenario's)")] = None,
    scenario: Annotated[str | None, typer.Option(help="validate on rendered scenes of it, e.g. retail-fallen")] = None,
    epochs: Annotated[
        int | None,
        typer.Option(
            min=1, help="epochs (default: detector 18, keypoints 12, --crop 24, ssd 30, rotation 16, grid 40)"
        ),
    ] = None,
    size: Annotated[
        str | None, typer.Option(help="size preset: detectors nano (default) or small; grid-transformer small or paper")
    ] = None,
    seed: Annotated[int, typer.Option(min=0, help="seed of the weights, the data and the order")] = 0,
    resume: Annotated[bool, typer.Option(help="continue the run in OUT from its last checkpoint")] = False,
    threads: Annotated[int | None, typer.Option(min=1, help="torch threads (default: torch's choice)")] = None,
    images_per_epoch: Annotated[int, typer.Option(min=1, help="generated training images per epoch")] = 800,
    imgsz: Annotated[
        int | None,
        typer.Option(
            min=32, help="square input, px, multiple of 32 (default: detector 320, keypoints 480, --crop 256, ssd 384)"
        ),
    ] = None,
    batch: Annotated[int | None, typer.Option(min=1, help="images per optimiser step (default 16, --crop 8)")] = None,
    backgrounds: Annotated[
        Path | None, typer.Option(help="a folder of background images (photos of your work cell), mixed with textures")
    ] = None,
    workers: Annotated[
        int, typer.Option(min=0, help="data-generating processes (0: in the trainer); one outpaces training")
    ] = 1,
    crop: Annotated[
        bool, typer.Option(help="keypoints: train the second pass, run on a crop around each first-pass box")
    ] = False,
    arch: Annotated[str, typer.Option(help="detector head: yolo (YOLOv8-style) or ssd (paper 001's SSD)")] = "yolo",
    crops: Annotated[
        int | None, typer.Option(min=1, help="rotation: rendered training crops (default 20000, --pretrain 12000)")
    ] = None,
    init: Annotated[Path | None, typer.Option(help="rotation: start from this checkpoint.pt (pre-training)")] = None,
    pretrain: Annotated[
        bool, typer.Option(help="rotation: train on the object library's other shapes (ImageNet's stand-in)")
    ] = False,
    frames: Annotated[
        int | None, typer.Option(min=1, help="grid-transformer: rendered training frames (default 1200)")
    ] = None,
    data_variant: Annotated[
        str, typer.Option(help="rotation: renders (plain grey), backgrounds (+ random backgrounds) or full (+ augment)")
    ] = "full",
) -> None:
    """Train a detector, keypoint, rotation or grid-transformer model on the CPU; write model.onnx + model.json.

    ``pape`` renders paper 004's PAPE view sets instead (obj_XXXXXX.npz + model.json; no torch needed).
    """
    if kind == "pape":
        from posekit.cli.train_pape import run_pape_training

        info = run_pape_training(out=out, models=models, scenario=scenario)
        return _print_written(out, ("model.json", *(f"obj_{e['obj_id']:06d}.npz" for e in info["objects"])))
    _require_learn(kind)
    if kind == "rotation":
        from posekit.cli.train_rotation import run_rotation_training

        run_rotation_training(out=out, models=models, scenario=scenario, epochs=epochs, seed=seed, resume=resume,
                              batch=batch, crops=crops, workers=workers, init=init, pretrain=pretrain,
                              variant=data_variant, threads=threads, progress=err_console.is_terminal)  # fmt: skip
        return _print_written(out)
    if kind == "grid-transformer":
        from posekit.cli.train_grid import run_grid_training

        run_grid_training(out=out, scenario=scenario, size=size, epochs=epochs, frames=frames, batch=batch, seed=seed,
                          resume=resume, workers=workers, threads=threads,
                          progress=err_console.is_terminal)  # fmt: skip
        return _print_written(out)
    _train_detector(kind=kind, out=out, models=models, scenario=scenario, epochs=epochs, size=size or "nano",
                    seed=seed, resume=resume, threads=threads, images_per_epoch=images_per_epoch, imgsz=imgsz,
                    batch=batch, backgrounds=backgrounds, workers=workers, crop=crop, arch=arch)  # fmt: skip


def _train_detector(
    *, kind: str, out: Path, models: Path | None, scenario: str | None, epochs: int | None, size: str, seed: int,
    resume: bool, threads: int | None, images_per_epoch: int, imgsz: int | None, batch: int | None,
    backgrounds: Path | None, workers: int, crop: bool, arch: str,
) -> None:  # fmt: skip
    """``posekit train detector`` and ``keypoints``: the YOLO-style (or SSD) run on cut-and-paste data."""
    from posekit.learn.loss import LossConfig
    from posekit.learn.train import TrainConfig, resolve_source, run_training

    recipe = _CROP_RECIPE if crop else _RECIPES.get(kind, _RECIPES["detector"])  # a bad kind fails in TrainConfig
    recipe = _SSD_RECIPE if arch == "ssd" else recipe
    epochs = epochs if epochs is not None else recipe["epochs"]
    imgsz = imgsz if imgsz is not None else recipe["imgsz"]
    batch = batch if batch is not None else recipe.get("batch", 16)
    extra: dict[str, Any] = {}
    if arch == "ssd":
        extra = {"loss": LossConfig(ssd_box_balance=recipe["box_balance"])}
    if crop:
        extra = {"crop_fill": recipe["fill"], "loss": LossConfig(kpt_l1=recipe["kpt_l1"], heat=recipe["heat"])}
    config = TrainConfig(kind=kind, size=size, epochs=epochs, images_per_epoch=images_per_epoch, batch=batch,
                         imgsz=imgsz, seed=seed, threads=threads, workers=workers, arch=arch, **extra)  # fmt: skip
    command = " ".join(
        ["posekit", "train", kind] + (["--crop"] if crop else []) + (["--arch", arch] if arch != "yolo" else [])
        + ["--out", str(out)]
        + (["--models", str(models)] if models else [])
        + (["--scenario", scenario] if scenario else []) + (["--backgrounds", str(backgrounds)] if backgrounds else [])
        + [f"--epochs={epochs}", f"--size={size}", f"--seed={seed}",
        f"--images-per-epoch={images_per_epoch}", f"--imgsz={imgsz}", f"--batch={batch}"]
    )  # fmt: skip
    result = run_training(config, source=resolve_source(models, scenario), out_dir=out, scenario=scenario,
                          resume=resume, progress=err_console.is_terminal, command=command,
                          background_dir=backgrounds)  # fmt: skip
    last = result.history[-1] if result.history else {}
    if last.get("val_map50") is not None:
        out_console.print(f"validation mAP@0.5 {last['val_map50']:.3f} after {len(result.history)} epochs",
                          highlight=False)  # fmt: skip
    _print_written(out)


def _require_learn(kind: str) -> None:
    """Refuse an unknown ``kind``; exit with a clear message when torch or onnx (the ``learn`` extra) is missing."""
    if kind not in TRAIN_KINDS:
        raise ConfigError(f"expected one of {list(TRAIN_KINDS)}, got {kind!r}", field="kind")
    try:
        import onnx  # noqa: F401
        import torch  # noqa: F401
    except ImportError as err:
        err_console.print(f"error: posekit train needs torch and onnx ({err.name} is missing): install the learn "
                          "extra, pip install 'posekit[learn]'", highlight=False, markup=False)  # fmt: skip
        raise typer.Exit(EXIT_INPUT) from err


def _print_written(out: Path, names: tuple[str, ...] = ("model.onnx", "model.json", "curve.png")) -> None:
    for name in names:
        out_console.print(f"wrote {out / name}", highlight=False)
