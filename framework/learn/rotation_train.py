"""RotationCNN training (paper 001 §IV-A): the network, the symmetric L2 loss, the run, the export.

The network is AlexNet's plan (five convolutions, three fully connected layers) at CPU size: a
128 px input and 32–96 channels instead of 227 px and 96–384. It regresses nine numbers per
class, the rows of the rotation matrix, with the L2 loss against the label (§IV-A), taken as the
least over the model's symmetries (:func:`posekit.metrics.symmetry.symmetry_transforms`) so that
a symmetric tool is not pulled towards the mean of its equivalent poses. The crops
(:mod:`posekit.learn.rotation_data`) are rendered once, in worker processes, and reused for
every epoch; a run is seeded, checkpointed every epoch and resumable.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as nnf

from posekit.errors import ConfigError
from posekit.learn.checkpoints import load_checkpoint, save_checkpoint
from posekit.learn.export import OPSET, _sha256, posekit_version
from posekit.learn.rotation_data import RotationDataConfig, RotationSampler
from posekit.learn.runtime import MODEL_JSON
from posekit.metrics.symmetry import symmetry_transforms
from posekit.types import ObjectModel

__all__ = ["RotationNet", "RotationTrainConfig", "render_crops", "symmetric_l2", "train_rotation"]

_MAX_SYMMETRIES = 64  # continuous symmetries are discretised to at most this many rotations for the loss


class RotationNet(nn.Module):
    """Five conv + three FC layers (AlexNet's plan, §IV-A) → (B, C, 9) per-class rotation rows.

    Args:
        num_classes: C, one 9-vector per class.
        width: channels of the first convolution (the others scale with it).
        size_px: input side S (divisible by 32).
    """

    def __init__(self, num_classes: int, width: int = 32, size_px: int = 128) -> None:
        super().__init__()
        if size_px % 32:
            raise ConfigError(f"RotationNet: size_px: expected a multiple of 32, got {size_px}")
        w = width

        def block(c_in: int, c_out: int, k: int, s: int = 1) -> list[nn.Module]:
            return [nn.Conv2d(c_in, c_out, k, s, k // 2, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]

        self.features = nn.Sequential(
            *block(3, w, 5, 2), nn.MaxPool2d(2),  # S/4
            *block(w, 2 * w, 3), nn.MaxPool2d(2),  # S/8
            *block(2 * w, 3 * w, 3), *block(3 * w, 3 * w, 3), *block(3 * w, 2 * w, 3), nn.MaxPool2d(4),  # S/32
        )  # fmt: skip
        flat = 2 * w * (size_px // 32) ** 2  # 4 × 4 cells at 128 px (AlexNet: 6 × 6 at 227 px)
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(flat, 256), nn.ReLU(inplace=True), nn.Dropout(0.2),
            nn.Linear(256, 256), nn.ReLU(inplace=True), nn.Linear(256, 9 * num_classes),
        )  # fmt: skip
        self.num_classes, self.width, self.size_px = num_classes, width, size_px

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) RGB in 0..1 → (B, C, 9)."""
        return self.head(self.features(images - 0.5)).view(-1, self.num_classes, 9)


def symmetry_rotations(models: Sequence[ObjectModel]) -> torch.Tensor:
    """(C, M, 3, 3) each class's symmetry rotations, padded with the identity to a common M."""
    sets = []
    for model in models:
        rots = symmetry_transforms(model, max_sym_disc_step=math.pi / (_MAX_SYMMETRIES // 2))[:, :3, :3]
        sets.append(rots[:_MAX_SYMMETRIES])
    m = max(len(s) for s in sets)
    out = np.tile(np.eye(3), (len(sets), m, 1, 1))
    for k, rots in enumerate(sets):
        out[k, : len(rots)] = rots
    return torch.as_tensor(out, dtype=torch.float32)


def symmetric_l2(pred: torch.Tensor, rotation: torch.Tensor, classes: torch.Tensor, syms: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of min over symmetries S of ‖P − R S‖²_F (the class's nine outputs P).

    Args:
        pred: (B, C, 9) network outputs; rotation: (B, 3, 3) labels; classes: (B,) int64;
        syms: (C, M, 3, 3) from :func:`symmetry_rotations`.
    """
    picked = pred[torch.arange(len(pred)), classes].view(-1, 1, 3, 3)
    targets = rotation[:, None] @ syms[classes]  # (B, M, 3, 3)
    return ((picked - targets) ** 2).sum(dim=(2, 3)).min(dim=1).values.mean()


@dataclass
class RotationTrainConfig:
    """A run's settings (recorded in the checkpoint and model.json)."""

    epochs: int = 30
    train_crops: int = 12000
    val_crops: int = 600
    batch: int = 64
    lr: float = 2e-3
    weight_decay: float = 5e-4
    width: int = 32
    seed: int = 0
    workers: int = 2
    threads: int | None = None
    max_roll_deg: float = 30.0  # online turn of each crop about its centre (the label turns with it)
    jitter: float = 0.06  # online shift (fraction of the side) and scale (1 ± it) of each crop
    data: dict[str, Any] = field(default_factory=dict)

    def data_config(self) -> RotationDataConfig:
        return RotationDataConfig(**self.data)


def _render_range(args: tuple[RotationSampler, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    sampler, start, stop = args
    crops = [sampler.sample(i) for i in range(start, stop)]
    return (np.stack([c.image for c in crops]), np.stack([c.rotation for c in crops]),
            np.array([c.class_index for c in crops], dtype=np.int64))  # fmt: skip


def render_crops(
    sampler: RotationSampler, start: int, count: int, *, workers: int, on_chunk: Callable[[int], None] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Crops ``start .. start + count`` of ``sampler``.

    Returns:
        (images (N, S, S, 3) uint8, rotations (N, 3, 3) float32, classes (N,) int64).
    """
    chunk = 100
    jobs = [(sampler, i, min(i + chunk, start + count)) for i in range(start, start + count, chunk)]
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    if workers > 1 and len(jobs) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # spawn: Open3D's renderer does not survive a fork; the executor raises if a worker dies
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            for part in pool.map(_render_range, jobs):
                parts.append(part)
                if on_chunk:
                    on_chunk(len(part[2]))
    else:
        for job in jobs:
            parts.append(_render_range(job))
            if on_chunk:
                on_chunk(len(parts[-1][2]))
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))  # type: ignore[return-value]


def _cached_crops(
    folder: Path, name: str, sampler: RotationSampler, start: int, count: int, workers: int, bar: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`render_crops`, stored in ``folder/name`` (reused when the settings match)."""
    path = folder / f"{name}.npz"
    settings = {"data": sampler.config.model_dump(), "seed": sampler.seed, "start": start, "count": count,
                "models": [m.name for m in sampler.models], "sampler": sampler.VERSION}  # fmt: skip
    key = json.dumps(settings, sort_keys=True)
    if path.is_file():
        stored = np.load(path)
        if str(stored["key"]) == key:
            return stored["images"], stored["rotations"], stored["classes"]
    task = bar.add_task(f"rendering {name} crops", total=count, info="")
    images, rotations, classes = render_crops(sampler, start, count, workers=workers,
                                              on_chunk=lambda n: bar.advance(task, n))  # fmt: skip
    bar.remove_task(task)
    np.savez(path, images=images, rotations=rotations, classes=classes, key=np.array(key))
    return images, rotations, classes


@torch.no_grad()
def rotation_errors_deg(
    net: RotationNet, images: np.ndarray, rotations: np.ndarray, classes: np.ndarray, syms: torch.Tensor
) -> np.ndarray:
    """(N,) geodesic error, degrees, of the projected predictions, least over the class's symmetries."""
    from posekit.geometry.se3 import project_to_rotation

    net.eval()
    out = []
    for i in range(0, len(images), 128):
        blob = torch.as_tensor(images[i : i + 128]).permute(0, 3, 1, 2).float() / 255.0
        out.append(net(blob).numpy())
    raw = np.concatenate(out)[np.arange(len(images)), classes].reshape(-1, 3, 3)
    pred = project_to_rotation(raw.astype(np.float64))
    targets = rotations[:, None].astype(np.float64) @ syms.numpy()[classes]  # (N, M, 3, 3)
    cos = (np.einsum("nij,nmij->nm", pred, targets) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).min(axis=1)


def augment_batch(images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Per-image brightness, contrast and channel gains on a (B, 3, S, S) 0..1 batch (the cached crops
    are fixed, so each epoch sees them under other photometric conditions)."""
    b = len(images)
    gain = 1.0 + 0.25 * (2.0 * torch.rand(b, 1, 1, 1, generator=generator) - 1.0)
    channel = 1.0 + 0.08 * (2.0 * torch.rand(b, 3, 1, 1, generator=generator) - 1.0)
    contrast = 1.0 + 0.2 * (2.0 * torch.rand(b, 1, 1, 1, generator=generator) - 1.0)
    mean = images.mean(dim=(1, 2, 3), keepdim=True)
    return ((images - mean) * contrast + mean * gain).mul(channel).clamp(0.0, 1.0)


def turn_batch(
    images: torch.Tensor, rotations: torch.Tensor, generator: torch.Generator, *, max_roll_deg: float, jitter: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Turn each crop about its centre by a random roll and shift/scale it by up to ``jitter``; the label follows.

    Turning the image by θ about its centre is turning the virtual camera about its optical axis,
    so the label becomes ``Rz(θ) R``; a small shift or scale changes the rotation negligibly.

    Args:
        images: (B, 3, S, S); rotations: (B, 3, 3) labels.
        max_roll_deg: rolls are uniform in ± this; jitter: shifts in ± this fraction of the side,
            scales in 1 ± it.
    """
    b = len(images)
    theta = torch.deg2rad(max_roll_deg * (2.0 * torch.rand(b, generator=generator) - 1.0))
    scale = 1.0 + jitter * (2.0 * torch.rand(b, generator=generator) - 1.0)
    shift = 2.0 * jitter * (2.0 * torch.rand(b, 2, generator=generator) - 1.0)  # normalised coords span 2
    c, s = torch.cos(theta), torch.sin(theta)
    # affine_grid maps output to input coordinates: the inverse turn, so content turns by +θ
    inverse = torch.stack([torch.stack([c, s], -1), torch.stack([-s, c], -1)], 1) / scale[:, None, None]
    grid = nnf.affine_grid(torch.cat([inverse, shift[..., None]], 2), list(images.shape), align_corners=False)
    turned = nnf.grid_sample(images, grid, mode="bilinear", padding_mode="border", align_corners=False)
    rz = torch.zeros(b, 3, 3)
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = c, -s, s, c, 1.0
    return turned, rz @ rotations


def _as_batch(images: np.ndarray) -> torch.Tensor:
    """(B, S, S, 3) uint8 → (B, 3, S, S) float32 0..1."""
    return torch.as_tensor(images).permute(0, 3, 1, 2).float().div_(255.0)


class RotationTrainer:
    """A seeded, checkpointed RotationCNN run over fixed crops (``checkpoint.pt`` in ``out_dir`` every epoch).

    Args:
        config: the run's settings; num_classes: C.
        train, val: (images (N, S, S, 3) uint8, rotations (N, 3, 3), classes (N,)).
        syms: (C, M, 3, 3) :func:`symmetry_rotations`.
        init: a state dict to start from (pre-training), its head rows are dropped when C differs.
    """

    def __init__(
        self,
        config: RotationTrainConfig,
        num_classes: int,
        train: tuple[np.ndarray, np.ndarray, np.ndarray],
        val: tuple[np.ndarray, np.ndarray, np.ndarray],
        syms: torch.Tensor,
        out_dir: Path,
        init: dict[str, torch.Tensor] | None = None,
    ) -> None:
        torch.manual_seed(config.seed)
        self.cfg, self.out_dir, self.syms = config, Path(out_dir), syms
        self.train, self.val = train, val
        size = int(train[0].shape[1])
        self.net = RotationNet(num_classes, config.width, size)
        if init is not None:
            own = self.net.state_dict()
            self.net.load_state_dict({k: v for k, v in init.items() if k in own and own[k].shape == v.shape},
                                     strict=False)  # fmt: skip
        self.steps = max(1, len(train[0]) // config.batch)
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        total = config.epochs * self.steps
        self.sched = torch.optim.lr_scheduler.OneCycleLR(self.opt, max_lr=config.lr, total_steps=total, pct_start=0.15)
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
        """Continue from ``checkpoint.pt``.

        Raises:
            ConfigError: no checkpoint, or one of a run with other settings (the differing field named;
                epochs too: the schedule spans them).
        """
        state = load_checkpoint(self.checkpoint_path, asdict(self.cfg))
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["opt"])
        self.sched.load_state_dict(state["sched"])
        self.epoch, self.history = int(state["epoch"]), list(state["history"])

    def train_epoch(self, on_step: Callable[[int, float], None] | None = None) -> float:
        """One pass over the crops in the epoch's seeded order; returns the mean loss."""
        gen = torch.Generator().manual_seed(self.cfg.seed * 1000 + self.epoch)
        order = torch.randperm(len(self.train[0]), generator=gen).numpy()
        images, rotations, classes = self.train
        self.net.train()
        total = 0.0
        for i in range(self.steps):
            idx = np.sort(order[i * self.cfg.batch : (i + 1) * self.cfg.batch])
            batch, labels = _as_batch(images[idx]), torch.as_tensor(rotations[idx])
            cfg = self.cfg
            if cfg.max_roll_deg > 0 or cfg.jitter > 0:
                batch, labels = turn_batch(batch, labels, gen, max_roll_deg=cfg.max_roll_deg, jitter=cfg.jitter)
            batch = augment_batch(batch, gen)
            loss = symmetric_l2(self.net(batch), labels, torch.as_tensor(classes[idx]), self.syms)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            self.sched.step()
            total += loss.item()
            if on_step is not None:
                on_step(i + 1, loss.item())
        return total / self.steps

    def evaluate(self, class_names: Sequence[str]) -> dict[str, Any]:
        """Validation rotation error, degrees: mean and median overall and per class."""
        errors = rotation_errors_deg(self.net, *self.val, self.syms)
        classes = self.val[2]
        per = {name: float(errors[classes == k].mean()) for k, name in enumerate(class_names) if (classes == k).any()}
        return {"val_mean_deg": float(errors.mean()), "val_median_deg": float(np.median(errors)),
                "val_mean_deg_by_class": per}  # fmt: skip

    def fit(
        self,
        class_names: Sequence[str],
        *,
        on_step: Callable[[int, float], None] | None = None,
        on_epoch: Callable[[dict[str, Any]], None] | None = None,
    ) -> list[dict[str, Any]]:
        """Train up to ``config.epochs``, checkpointing and validating after each epoch."""
        while self.epoch < self.cfg.epochs:
            start = time.perf_counter()
            loss = self.train_epoch(on_step)
            seconds = time.perf_counter() - start
            self.epoch += 1
            record = {"epoch": self.epoch, "loss": loss, "train_seconds": seconds,
                      "crops_per_s": self.steps * self.cfg.batch / seconds, **self.evaluate(class_names)}  # fmt: skip
            self.history.append(record)
            self.save()
            if on_epoch is not None:
                on_epoch(record)
        return self.history


def export_rotation_onnx(net: RotationNet, path: Path) -> Path:
    """Write ``net`` (eval copy) as ONNX: input ``images`` (N, 3, S, S) RGB 0..1, output ``rotations`` (N, C, 9)."""
    import copy
    import warnings

    import onnx

    model = copy.deepcopy(net).cpu().eval()
    dummy = torch.zeros(1, 3, net.size_px, net.size_px)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (dummy,), str(path), dynamo=False, opset_version=OPSET, input_names=["images"],
                          output_names=["rotations"], dynamic_axes={"images": {0: "N"}, "rotations": {0: "N"}},
                          do_constant_folding=True)  # fmt: skip
    doc = onnx.load(str(path))
    onnx.helper.set_model_props(doc, {"author": "posekit", "description": "posekit RotationCNN (paper 001 §IV-A)"})
    onnx.checker.check_model(doc)
    onnx.save(doc, str(path))
    return path


def rotation_parity(net: RotationNet, path: Path, images: np.ndarray) -> float:
    """Largest |torch − ONNX Runtime| over the outputs of ``images`` (B, S, S, 3) uint8."""
    from posekit.learn.runtime import create_session

    session = create_session(path, threads=1)
    blob = _as_batch(images)
    ort_out = session.run(None, {"images": blob.numpy()})[0]
    net.eval()
    with torch.no_grad():
        torch_out = net(blob).numpy()
    return float(np.abs(ort_out - torch_out).max())


def write_rotation_json(
    folder: Path,
    net: RotationNet,
    *,
    classes: Sequence[tuple[str, int]],
    margin: float,
    training: dict[str, Any],
    metrics: dict[str, Any],
) -> Path:
    """``folder/model.json`` (kind "rotation") describing ``folder/model.onnx``."""
    onnx_path = folder / "model.onnx"
    s = net.size_px
    doc = {
        "format": "posekit-model/1",
        "kind": "rotation",
        "arch": {"name": "RotationNet", "conv": 5, "fc": 3, "width": net.width},
        "parameters": int(sum(p.numel() for p in net.parameters())),
        "input": {
            "name": "images",
            "width": s,
            "height": s,
            "layout": "NCHW",
            "dtype": "float32",
            "channels": "RGB",
            "scale": 1.0 / 255.0,
        },
        "output": {
            "name": "rotations",
            "shape": ["N", net.num_classes, 9],
            "rows": "per class, the row-major 3x3 cam_from_obj rotation in the crop's virtual camera "
            "(not orthonormal: project by SVD)",
        },
        "crop": {
            "margin": float(margin),
            "size": s,
            "use": "posekit.learn.rotation.box_crop: the view along the ray through the box centre, "
            "side = margin x the box's longest side",
        },
        "classes": [{"index": i, "name": str(n), "obj_id": int(o)} for i, (n, o) in enumerate(classes)],
        "onnx": {"file": onnx_path.name, "opset": OPSET, "sha256": _sha256(onnx_path)},
        "training": training,
        "metrics": metrics,
        "posekit_version": posekit_version(),
    }
    out = folder / MODEL_JSON
    out.write_text(json.dumps(doc, indent=2) + "\n")
    return out


def plot_rotation_curve(history: Sequence[dict[str, Any]], path: Path, title: str = "") -> Path:
    """Training loss (left) and the validation mean rotation error per class (right), as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, (ax_loss, ax_err) = plt.subplots(1, 2, figsize=(10, 4))
    ax_loss.plot(epochs, [h["loss"] for h in history], marker="o")
    ax_loss.set(xlabel="epoch", ylabel="symmetric L2 loss", yscale="log")
    names = sorted({k for h in history for k in h.get("val_mean_deg_by_class", {})})
    for name in names:
        ax_err.plot(epochs, [h["val_mean_deg_by_class"].get(name) for h in history], marker="o", label=name)
    ax_err.plot(epochs, [h["val_mean_deg"] for h in history], color="black", lw=2, label="all")
    ax_err.set(xlabel="epoch", ylabel="validation mean rotation error, deg", ylim=(0, None))
    ax_err.grid(alpha=0.3)
    ax_err.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def train_rotation(
    models: Sequence[ObjectModel],
    config: RotationTrainConfig,
    out_dir: str | os.PathLike[str],
    *,
    resume: bool = False,
    progress: bool = False,
    command: str | None = None,
    init_checkpoint: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """A whole run: render (or reuse) the crops, train, export ``model.onnx`` + ``model.json`` + ``curve.png``.

    Args:
        models: the classes, in class-index order.
        init_checkpoint: a ``checkpoint.pt`` to start from (pre-training, e.g. on other shapes).

    Returns:
        The last epoch's record, with ``paths`` of the files written.
    """
    from posekit.learn.train import _progress_bar

    out = Path(out_dir)
    (out / "crops").mkdir(parents=True, exist_ok=True)
    data = config.data_config()
    names = [m.name or f"obj_{m.obj_id:06d}" for m in models]
    syms = symmetry_rotations(models)
    init = None
    if init_checkpoint is not None:
        path = Path(init_checkpoint)
        if not path.is_file():
            raise ConfigError(f"{path}: no such checkpoint", field="init")
        init = torch.load(path, map_location="cpu", weights_only=False)["net"]
    torch.set_num_threads(config.threads or max(1, os.cpu_count() or 1))
    with _progress_bar(progress) as bar:
        train = _cached_crops(out / "crops", "train", RotationSampler(models, data, config.seed), 0,
                              config.train_crops, config.workers, bar)  # fmt: skip
        val = _cached_crops(out / "crops", "val", RotationSampler(models, data, config.seed + 1), 0,
                            config.val_crops, config.workers, bar)  # fmt: skip
        trainer = RotationTrainer(config, len(models), train, val, syms, out, init=init)
        if resume:
            trainer.load()
        task = bar.add_task("epoch", total=config.epochs * trainer.steps, completed=trainer.epoch * trainer.steps,
                            info="")  # fmt: skip

        def step(i: int, loss: float) -> None:
            bar.update(task, completed=trainer.epoch * trainer.steps + i, info=f"loss {loss:.3f}",
                       description=f"epoch {trainer.epoch + 1}/{config.epochs}")  # fmt: skip

        def epoch_done(r: dict[str, Any]) -> None:
            per = ", ".join(f"{k} {v:.1f}" for k, v in r["val_mean_deg_by_class"].items())
            line = (
                f"epoch {r['epoch']}/{config.epochs}: loss {r['loss']:.3f}, val mean error {r['val_mean_deg']:.1f} deg"
            )
            bar.console.print(f"{line} ({per}), {r['crops_per_s']:.0f} crops/s", highlight=False)

        history = trainer.fit(names, on_step=step, on_epoch=epoch_done)
    onnx_path = export_rotation_onnx(trainer.net, out / "model.onnx")
    parity = rotation_parity(trainer.net, onnx_path, val[0][:8])
    last = dict(history[-1]) if history else {}
    training = {"command": command, "config": asdict(config), "seed": config.seed,
                "init_checkpoint": None if init_checkpoint is None else str(init_checkpoint),
                "train_seconds": sum(h["train_seconds"] for h in history), "history": history}  # fmt: skip
    metrics = {k: last.get(k) for k in ("val_mean_deg", "val_median_deg", "val_mean_deg_by_class")}
    metrics["onnx_parity_max_abs"] = parity
    json_path = write_rotation_json(out, trainer.net, classes=list(zip(names, [m.obj_id for m in models], strict=True)),
                                    margin=data.margin, training=training, metrics=metrics)  # fmt: skip
    curve = plot_rotation_curve(history, out / "curve.png", title=f"RotationCNN width {config.width}")
    return {**last, "onnx_parity_max_abs": parity, "paths": {"onnx": onnx_path, "json": json_path, "curve": curve}}
