"""``posekit train rotation``: a RotationCNN (paper 001 §IV-A) trained on rendered crops of the models."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from posekit.cli.app import out_console
from posekit.errors import ConfigError

__all__ = ["DATA_VARIANTS", "PRETRAIN_RECIPE", "ROTATION_RECIPE", "pretraining_models", "run_rotation_training"]

#: The shipped model's recipe (models/tools-table/rotation): fine-tuned from the ``--pretrain`` run's
#: checkpoint, 20 000 crops × 16 epochs; the pre-training run: 12 000 crops × 12 epochs.
ROTATION_RECIPE = {"epochs": 16, "crops": 20000, "batch": 64}
PRETRAIN_RECIPE = {"epochs": 12, "crops": 12000, "batch": 64}
#: Table II's data rows: renders on plain grey; + random backgrounds; + augmentation (occluders, colour, blur, noise).
DATA_VARIANTS = {
    "renders": {"backgrounds": False, "augment": False},
    "backgrounds": {"backgrounds": True, "augment": False},
    "full": {"backgrounds": True, "augment": True},
}


def pretraining_models(exclude_names: set[str]) -> list[Any]:
    """The object library's models other than ``exclude_names``: posekit's stand-in for ImageNet pre-training
    (§IV-A fine-tunes an ImageNet AlexNet), many shapes rendered the same way as the target objects."""
    from posekit.datasets.objects.library import get_object, object_names

    names = [n for n in object_names() if n not in exclude_names]
    return [get_object(n, obj_id=i + 1) for i, n in enumerate(names)]


def run_rotation_training(
    *,
    out: Path,
    models: Path | None,
    scenario: str | None,
    epochs: int | None,
    seed: int,
    resume: bool,
    batch: int | None,
    crops: int | None,
    workers: int,
    init: Path | None,
    pretrain: bool,
    variant: str = "full",
    threads: int | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Train and export; ``pretrain``: on the library's other objects instead (its checkpoint feeds ``init``);
    ``variant``: the data of Table II's rows (:data:`DATA_VARIANTS`)."""
    from posekit.learn.rotation_train import RotationTrainConfig, train_rotation
    from posekit.learn.train import resolve_source

    if variant not in DATA_VARIANTS:
        raise ConfigError(f"expected one of {list(DATA_VARIANTS)}, got {variant!r}", field="data_variant")
    if init is not None and not Path(init).is_file():
        raise ConfigError(f"{init}: no such checkpoint (a checkpoint.pt of posekit train rotation)", field="init")

    source = resolve_source(models, scenario)
    targets = [source.models[o] for o in sorted(source.models)]
    chosen = pretraining_models({m.name for m in targets}) if pretrain else targets
    if not chosen:
        raise ConfigError("no models to train on", field="models")
    recipe = PRETRAIN_RECIPE if pretrain else ROTATION_RECIPE
    epochs = epochs if epochs is not None else recipe["epochs"]
    crops = crops if crops is not None else recipe["crops"]
    batch = batch if batch is not None else recipe["batch"]
    config = RotationTrainConfig(epochs=epochs, train_crops=crops, batch=batch, seed=seed, workers=max(1, workers),
                                 threads=threads, data=dict(DATA_VARIANTS[variant]))  # fmt: skip
    command = " ".join(
        ["posekit", "train", "rotation", "--out", str(out)]
        + (["--models", str(models)] if models else []) + (["--scenario", scenario] if scenario else [])
        + (["--pretrain"] if pretrain else []) + (["--init", str(init)] if init else [])
        + ([] if variant == "full" else [f"--data-variant={variant}"])
        + [f"--epochs={epochs}", f"--crops={crops}", f"--batch={batch}", f"--seed={seed}"]
    )  # fmt: skip
    result = train_rotation(chosen, config, out, resume=resume, progress=progress, command=command,
                            init_checkpoint=init)  # fmt: skip
    per = ", ".join(f"{k} {v:.1f}" for k, v in (result.get("val_mean_deg_by_class") or {}).items())
    out_console.print(f"validation mean rotation error {result.get('val_mean_deg', float('nan')):.1f} deg ({per})",
                      highlight=False)  # fmt: skip
    return result
