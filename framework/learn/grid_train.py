"""Training of paper 003's grid network: the loss, a seeded resumable run, the ONNX export and model.json.

The loss sums the rotation term of paper 001's RotationCNN (the L2 distance of the nine outputs
to the label, least over the object's symmetries, so that a bowl is not pulled towards the mean
of its equivalent poses), a smooth-L1 translation term in centimetres, an L1 size term in
centimetres and the category cross-entropy. The samples (:mod:`posekit.learn.grid_data`) are
rendered once and cached; each batch gets paper 003 §4's random grid masking.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional as nnf

from posekit.errors import ConfigError
from posekit.learn.checkpoints import load_checkpoint, save_checkpoint
from posekit.learn.export import OPSET, _sha256, posekit_version
from posekit.learn.grid_data import GridDataConfig, GridSamples, mask_cells, render_grid_samples
from posekit.learn.grid_model import CONFIGS, GridPoseNet, parameter_count
from posekit.learn.rotation_train import symmetric_l2, symmetry_rotations
from posekit.learn.runtime import MODEL_JSON
from posekit.learn.train import _progress_bar
from posekit.types import ObjectModel

__all__ = ["GridTrainConfig", "GridTrainer", "export_grid_onnx", "grid_errors", "grid_loss", "train_grid_transformer"]

#: Loss gains: translation and size are in centimetres.
_GAINS = {"rotation": 1.0, "translation": 1.0, "size": 0.5, "category": 0.5}


@dataclass
class GridTrainConfig:
    """A run's settings (recorded in the checkpoint and model.json)."""

    size: str = "small"
    epochs: int = 40
    train_frames: int = 1200
    val_frames: int = 80
    batch: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0
    workers: int = 2
    threads: int | None = None
    mask_fraction: float = 0.3  # §4 random grid masking: up to this share of each grid's cells zeroed
    mask_probability: float = 0.5  # share of the batch's samples masked
    data: dict[str, Any] = field(default_factory=dict)

    def data_config(self) -> GridDataConfig:
        return GridDataConfig(**self.data)

    def __post_init__(self) -> None:
        if self.size not in CONFIGS:
            raise ConfigError(f"expected one of {list(CONFIGS)}, got {self.size!r}", field="size")


def grid_loss(
    net_out: tuple[torch.Tensor, ...], batch: dict[str, torch.Tensor], syms: torch.Tensor
) -> tuple[torch.Tensor, dict[str, float]]:
    """The total loss and its parts: symmetric rotation L2, translation and size (cm), category CE."""
    rot, trans, size, logits = net_out
    parts = {
        "rotation": symmetric_l2(rot, batch["rotations"], batch["classes"], syms),
        "translation": nnf.smooth_l1_loss(trans * 100.0, batch["translations"] * 100.0),
        "size": nnf.l1_loss(size * 100.0, batch["sizes"] * 100.0),
        "category": nnf.cross_entropy(logits, batch["classes"]),
    }
    total = sum(_GAINS[k] * v for k, v in parts.items())
    return total, {k: float(v.detach()) for k, v in parts.items()}  # type: ignore[return-value]


def _tensors(s: GridSamples, index: np.ndarray) -> dict[str, torch.Tensor]:
    return {
        "grids": torch.as_tensor(s.grids[index]),
        "rims": torch.as_tensor(s.rims[index]),
        "classes": torch.as_tensor(s.classes[index]),
        "rotations": torch.as_tensor(s.rotations[index]),
        "translations": torch.as_tensor(s.translations[index]),
        "sizes": torch.as_tensor(s.sizes[index]),
    }


@torch.no_grad()
def grid_errors(net: GridPoseNet, samples: GridSamples, syms: torch.Tensor) -> dict[str, np.ndarray]:
    """Per sample: rotation error (deg, least over the GT class's symmetries, projected by SVD),
    translation error (mm), size error (mm, mean over axes) and whether the category is right."""
    from posekit.geometry.se3 import project_to_rotation

    net.eval()
    rots, trans, sizes, cats = [], [], [], []
    for i in range(0, len(samples), 256):
        idx = np.arange(i, min(i + 256, len(samples)))
        r, t, s, logits = net(torch.as_tensor(samples.grids[idx]), torch.as_tensor(samples.rims[idx]))
        rots.append(r.numpy()[np.arange(len(idx)), samples.classes[idx]])
        trans.append(t.numpy())
        sizes.append(s.numpy())
        cats.append(logits.argmax(dim=1).numpy())
    pred = project_to_rotation(np.concatenate(rots).reshape(-1, 3, 3).astype(np.float64))
    targets = samples.rotations[:, None].astype(np.float64) @ syms.numpy()[samples.classes]
    cos = (np.einsum("nij,nmij->nm", pred, targets) - 1.0) / 2.0
    return {
        "rotation_deg": np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).min(axis=1),
        "translation_mm": 1e3 * np.linalg.norm(np.concatenate(trans) - samples.translations, axis=1),
        "size_mm": 1e3 * np.abs(np.concatenate(sizes) - samples.sizes).mean(axis=1),
        "category_ok": np.concatenate(cats) == samples.classes,
    }


class GridTrainer:
    """A seeded, checkpointed run over fixed samples (``checkpoint.pt`` in ``out_dir`` every epoch)."""

    def __init__(
        self, config: GridTrainConfig, num_classes: int, train: GridSamples, val: GridSamples, syms: torch.Tensor,
        out_dir: Path,
    ) -> None:  # fmt: skip
        torch.manual_seed(config.seed)
        self.cfg, self.out_dir, self.syms, self.train, self.val = config, Path(out_dir), syms, train, val
        self.net = GridPoseNet(num_classes, CONFIGS[config.size])
        self.steps = max(1, len(train) // config.batch)
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.sched = torch.optim.lr_scheduler.OneCycleLR(
            self.opt, max_lr=config.lr, total_steps=config.epochs * self.steps, pct_start=0.1
        )
        self.epoch = 0
        self.history: list[dict[str, Any]] = []

    @property
    def checkpoint_path(self) -> Path:
        return self.out_dir / "checkpoint.pt"

    def save(self) -> None:
        save_checkpoint(self.checkpoint_path, {"net": self.net.state_dict(), "opt": self.opt.state_dict(),
                                               "sched": self.sched.state_dict(), "epoch": self.epoch,
                                               "history": self.history, "config": asdict(self.cfg)})  # fmt: skip

    def load(self) -> None:
        """Continue from ``checkpoint.pt``; ConfigError without one or for one of other settings."""
        state = load_checkpoint(self.checkpoint_path, asdict(self.cfg))
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["opt"])
        self.sched.load_state_dict(state["sched"])
        self.epoch, self.history = int(state["epoch"]), list(state["history"])

    def train_epoch(self, on_step: Callable[[int, float], None] | None = None) -> dict[str, float]:
        """One pass in the epoch's seeded order, each batch grid-masked; the mean loss parts."""
        rng = np.random.default_rng([self.cfg.seed, self.epoch])
        order = rng.permutation(len(self.train))
        self.net.train()
        sums: dict[str, float] = {}
        for i in range(self.steps):
            idx = np.sort(order[i * self.cfg.batch : (i + 1) * self.cfg.batch])
            batch = _tensors(self.train, idx)
            chosen = rng.random(len(idx)) < self.cfg.mask_probability
            grids = batch["grids"].numpy().copy()
            grids[chosen] = mask_cells(grids[chosen], rng, self.cfg.mask_fraction)
            batch["grids"] = torch.as_tensor(grids)
            loss, parts = grid_loss(self.net(batch["grids"], batch["rims"]), batch, self.syms)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            self.sched.step()
            for k, v in {"loss": float(loss.detach()), **parts}.items():
                sums[k] = sums.get(k, 0.0) + v
            if on_step is not None:
                on_step(i + 1, float(loss.detach()))
        return {k: v / self.steps for k, v in sums.items()}

    def evaluate(self) -> dict[str, Any]:
        err = grid_errors(self.net, self.val, self.syms)
        return {"val_rotation_median_deg": float(np.median(err["rotation_deg"])),
                "val_translation_median_mm": float(np.median(err["translation_mm"])),
                "val_size_median_mm": float(np.median(err["size_mm"])),
                "val_category_accuracy": float(err["category_ok"].mean())}  # fmt: skip

    def fit(self, on_step: Callable[[int, float], None] | None = None,
            on_epoch: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:  # fmt: skip
        while self.epoch < self.cfg.epochs:
            start = time.perf_counter()
            parts = self.train_epoch(on_step)
            seconds = time.perf_counter() - start
            self.epoch += 1
            record = {"epoch": self.epoch, **parts, "train_seconds": seconds, **self.evaluate()}
            self.history.append(record)
            self.save()
            if on_epoch is not None:
                on_epoch(record)
        return self.history


class _Export(torch.nn.Module):
    def __init__(self, net: GridPoseNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, grid: torch.Tensor, rim: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.net(grid, rim)


def export_grid_onnx(net: GridPoseNet, path: Path) -> Path:
    """``net`` as ONNX: inputs ``grid`` (N, G, G, 7), ``rim`` (N, 21); outputs ``rotation`` (N, C, 9),
    ``translation`` (N, 3) m, ``size`` (N, 3) m, ``logits`` (N, C)."""
    import copy
    import warnings

    import onnx

    model = _Export(copy.deepcopy(net).cpu().eval())
    g = net.cfg.grid
    dummy = (torch.zeros(2, g, g, 7), torch.zeros(2, 21))
    names = ["rotation", "translation", "size", "logits"]
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, dummy, str(path), dynamo=False, opset_version=OPSET, input_names=["grid", "rim"],
                          output_names=names, dynamic_axes={n: {0: "N"} for n in ["grid", "rim", *names]},
                          do_constant_folding=True)  # fmt: skip
    doc = onnx.load(str(path))
    onnx.helper.set_model_props(doc, {"author": "posekit", "description": "posekit grid transformer (paper 003)"})
    onnx.checker.check_model(doc)
    onnx.save(doc, str(path))
    return path


def grid_parity(net: GridPoseNet, path: Path, samples: GridSamples) -> float:
    """Largest |torch − ONNX Runtime| over the four outputs of up to 16 samples."""
    from posekit.learn.runtime import create_session

    idx = np.arange(min(16, len(samples)))
    session = create_session(path, threads=1)
    ort = session.run(None, {"grid": samples.grids[idx], "rim": samples.rims[idx]})
    net.eval()
    with torch.no_grad():
        ours = net(torch.as_tensor(samples.grids[idx]), torch.as_tensor(samples.rims[idx]))
    return float(max(np.abs(a - b.numpy()).max() for a, b in zip(ort, ours, strict=True)))


def _class_entry(index: int, m: ObjectModel) -> dict[str, Any]:
    """A class of model.json: its object and the symmetries the rotation error is taken over."""
    continuous = [{"axis": c["axis"].tolist(), "offset": c["offset"].tolist()} for c in m.symmetries_continuous]
    discrete = [np.asarray(d).tolist() for d in m.symmetries_discrete]
    return {"index": index, "name": m.name, "obj_id": int(m.obj_id), "bbox_size": m.bbox_size.tolist(),
            "symmetries_continuous": continuous, "symmetries_discrete": discrete}  # fmt: skip


def _write_json(out: Path, net: GridPoseNet, models: Sequence[ObjectModel], training: dict, metrics: dict) -> Path:
    onnx_path = out / "model.onnx"
    g = net.cfg.grid
    channels = ["nx", "ny", "nz", "x", "y", "z", "occupancy"]
    features = ("posekit.features.grid.grid_features(depth_m, mask, intrinsics, grid=G): tensor and rim.vector(), "
                "camera frame, metres")  # fmt: skip
    outputs = {
        "rotation": "(N, C, 9) per class, the row-major cam_from_obj rotation (project by SVD)",
        "translation": "(N, 3) cam_from_obj translation, m",
        "size": "(N, 3) the object's box size, m",
        "logits": "(N, C) category logits",
    }
    doc = {
        "format": "posekit-model/1",
        "kind": "grid-transformer",
        "arch": net.arch(),
        "parameters": parameter_count(net),
        "input": {
            "width": g,
            "height": g,
            "grid": {"name": "grid", "shape": ["N", g, g, 7], "channels": channels},
            "rim": {"name": "rim", "shape": ["N", 21]},
            "features": features,
        },
        "output": outputs,
        "classes": [_class_entry(i, m) for i, m in enumerate(models)],
        "onnx": {"file": onnx_path.name, "opset": OPSET, "sha256": _sha256(onnx_path)},
        "training": training,
        "metrics": metrics,
        "posekit_version": posekit_version(),
    }
    path = out / MODEL_JSON
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def _plot(history: Sequence[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    axes[0].plot(epochs, [h["loss"] for h in history], marker="o")
    axes[0].set(xlabel="epoch", ylabel="training loss", yscale="log")
    axes[1].plot(epochs, [h["val_rotation_median_deg"] for h in history], marker="o", label="rotation, deg")
    axes[1].plot(epochs, [h["val_translation_median_mm"] for h in history], marker="o", label="translation, mm")
    axes[1].set(xlabel="epoch", ylabel="validation median error", ylim=(0, None))
    axes[1].legend()
    axes[2].plot(epochs, [h["val_category_accuracy"] for h in history], marker="o")
    axes[2].set(xlabel="epoch", ylabel="validation category accuracy", ylim=(0, 1.02))
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _cached_samples(path: Path, cfg: GridDataConfig, seed: int, frames: int, models: Sequence[ObjectModel],
                    workers: int, bar: Any, name: str) -> GridSamples:  # fmt: skip
    """:func:`render_grid_samples`, stored in ``path`` and reused when the settings match."""
    key = json.dumps({"data": asdict(cfg), "seed": seed, "frames": frames, "models": [m.name for m in models]},
                     sort_keys=True)  # fmt: skip
    if path.is_file():
        stored = np.load(path)
        if str(stored["key"]) == key:
            return GridSamples(**{k: stored[k] for k in GridSamples.__dataclass_fields__})
    task = bar.add_task(f"rendering {name} frames", total=frames, info="")
    samples = render_grid_samples(cfg, seed=seed, frames=frames, obj_ids=[m.obj_id for m in models], workers=workers,
                                  on_chunk=lambda n: bar.advance(task, n))  # fmt: skip
    bar.remove_task(task)
    np.savez(path, key=np.array(key), **asdict(samples))
    return samples


def train_grid_transformer(
    models: Sequence[ObjectModel],
    config: GridTrainConfig,
    out_dir: str | os.PathLike[str],
    *,
    resume: bool = False,
    progress: bool = False,
    command: str | None = None,
) -> dict[str, Any]:
    """A whole run: render (or reuse) the samples, train, export ``model.onnx`` + ``model.json`` + ``curve.png``.

    Args:
        models: the scenario's objects, in class-index order (their obj_ids as in the scenario).
    """
    out = Path(out_dir)
    (out / "samples").mkdir(parents=True, exist_ok=True)
    data = config.data_config()
    syms = symmetry_rotations(models)
    torch.set_num_threads(config.threads or max(1, os.cpu_count() or 1))
    with _progress_bar(progress) as bar:
        train = _cached_samples(out / "samples" / "train.npz", data, config.seed, config.train_frames, models,
                                config.workers, bar, "training")  # fmt: skip
        val = _cached_samples(out / "samples" / "val.npz", data, config.seed + 1_000_003, config.val_frames, models,
                              config.workers, bar, "validation")  # fmt: skip
        if len(train) < config.batch or len(val) == 0:
            raise ConfigError(f"only {len(train)} training and {len(val)} validation samples", field="train_frames")
        trainer = GridTrainer(config, len(models), train, val, syms, out)
        if resume:
            trainer.load()
        task = bar.add_task("epoch", total=config.epochs * trainer.steps, completed=trainer.epoch * trainer.steps,
                            info="")  # fmt: skip

        def step(i: int, loss: float) -> None:
            bar.update(task, completed=trainer.epoch * trainer.steps + i, info=f"loss {loss:.3f}",
                       description=f"epoch {trainer.epoch + 1}/{config.epochs}")  # fmt: skip

        def epoch_done(r: dict[str, Any]) -> None:
            bar.console.print(
                f"epoch {r['epoch']}/{config.epochs}: loss {r['loss']:.3f}, val median rotation "
                f"{r['val_rotation_median_deg']:.1f} deg, translation {r['val_translation_median_mm']:.1f} mm, "
                f"category {r['val_category_accuracy']:.2f}", highlight=False)  # fmt: skip

        history = trainer.fit(step, epoch_done)
    onnx_path = export_grid_onnx(trainer.net, out / "model.onnx")
    parity = grid_parity(trainer.net, onnx_path, val)
    last = dict(history[-1]) if history else {}
    training = {"command": command, "config": asdict(config), "seed": config.seed, "train_samples": len(train),
                "val_samples": len(val), "train_seconds": sum(h["train_seconds"] for h in history),
                "history": history}  # fmt: skip
    metrics = {k: v for k, v in last.items() if k.startswith("val_")}
    metrics["onnx_parity_max_abs"] = parity
    json_path = _write_json(out, trainer.net, models, training, metrics)
    curve = _plot(history, out / "curve.png")
    return {**last, "onnx_parity_max_abs": parity, "paths": {"onnx": onnx_path, "json": json_path, "curve": curve}}
