"""Training of the YOLO-style detector and keypoint model (torch, CPU), resumable and seeded.

- **data**: epoch ``e`` trains on the samples ``e·n .. (e+1)·n − 1`` (n images per epoch, in a
  seeded random order) of a sampler (:class:`posekit.learn.data.DetectionSampler`, or anything
  whose ``.sample(index)`` gives an image, boxes, classes and keypoints), produced ahead of the
  trainer by DataLoader worker processes; a sample is a function of (seed, index) alone;
- **optimiser**: AdamW (no weight decay on norms and biases), linear warm-up then cosine decay,
  stepped per batch; an exponential moving average (EMA) of the weights is what is validated and
  exported;
- **checkpoint** every epoch (``OUT/checkpoint.pt``: model, EMA, optimiser, scheduler, epoch,
  history and the torch / numpy / python RNG states), written atomically; ``resume`` continues
  from it and ends with the same weights as an uninterrupted run;
- **validation** each epoch: mAP@0.5 (``posekit.metrics.detection``) on a :class:`ValSet`,
  rendered full scenes of the scenario (:func:`posekit.learn.validate.scenario_valset`);
- **outputs** (:func:`finish`): ``model.onnx``, ``model.json``, ``curve.png``.
"""

from __future__ import annotations

import math
import os
import random
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from posekit.errors import ConfigError
from posekit.geometry.keypoints import KeypointMirror, keypoint_mirror
from posekit.learn.crops import crop_fill_mid
from posekit.learn.loss import LossConfig, Targets, YoloLoss
from posekit.learn.models import PRESETS, YoloNet, build_model, count_parameters
from posekit.learn.runtime import letterbox
from posekit.learn.validate import ValSet, crop_valset, evaluate, plot_curve, sampler_valset, scenario_valset
from posekit.types import ObjectModel

__all__ = [
    "CHECKPOINT",
    "ClassTable",
    "ModelEMA",
    "TrainConfig",
    "TrainResult",
    "Trainer",
    "build_sampler",
    "class_table",
    "collate",
    "prepare_sample",
    "resolve_source",
    "run_training",
]

CHECKPOINT = "checkpoint.pt"
_KINDS = ("detector", "keypoints")
#: Detector heads: YOLOv8-style (:mod:`posekit.learn.models`) or SSD (:mod:`posekit.learn.ssd`, paper 001).
ARCHS = ("yolo", "ssd")


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a training run (recorded in model.json and checked on resume).

    Attributes:
        kind: "detector" or "keypoints"; size: a preset of :data:`~posekit.learn.models.PRESETS`.
        epochs, images_per_epoch, batch: schedule (the last batch of an epoch may be smaller).
        imgsz: square training input, px.
        seed: seeds the weights, the data (sample index → image) and the loaders.
        threads: torch intra-op threads (None: torch's default); workers: data processes (0: inline),
            spawned: a script that trains with workers needs the ``if __name__ == "__main__":`` guard.
        lr, weight_decay, warmup_steps, final_lr: AdamW and the schedule (final lr as a fraction).
        ema_decay, ema_tau: EMA decay, ramped up as 1 − exp(−updates / tau).
        loss: the loss gains and assigner settings.
        crop_fill: crop mode, the second keypoint pass (:mod:`posekit.learn.crops`): images are
            ``imgsz`` squares around one target whose box's longest side is this share (low, high)
            of the side, and the network has the heatmap keypoint head; None: whole frames.
        arch: the detector head, one of :data:`ARCHS` (ssd: detectors only).
    """

    kind: str = "detector"
    size: str = "nano"
    epochs: int = 20
    images_per_epoch: int = 2000
    batch: int = 16
    imgsz: int = 416
    seed: int = 0
    threads: int | None = None
    workers: int = 2
    lr: float = 2e-3
    weight_decay: float = 5e-4
    warmup_steps: int = 100
    final_lr: float = 0.05
    ema_decay: float = 0.9999
    ema_tau: float = 500.0
    loss: LossConfig = field(default_factory=LossConfig)
    crop_fill: tuple[float, float] | None = None
    arch: str = "yolo"

    def __post_init__(self) -> None:
        if self.crop_fill is not None:
            object.__setattr__(self, "crop_fill", (float(self.crop_fill[0]), float(self.crop_fill[1])))
        checks = [
            ("kind", self.kind in _KINDS, f"one of {list(_KINDS)}"),
            ("size", self.size in PRESETS, f"one of {list(PRESETS)}"),
            ("epochs", self.epochs >= 1, "≥ 1"),
            ("images_per_epoch", self.images_per_epoch >= 1, "≥ 1"),
            ("batch", self.batch >= 1, "≥ 1"),
            ("imgsz", self.imgsz >= 32 and self.imgsz % 32 == 0, "a multiple of 32, ≥ 32"),
            ("workers", self.workers >= 0, "≥ 0"),
            ("threads", self.threads is None or self.threads >= 1, "≥ 1"),
            (
                "crop_fill",
                self.crop_fill is None or 0 < self.crop_fill[0] <= self.crop_fill[1] <= 1,
                "(low, high) with 0 < low ≤ high ≤ 1",
            ),
            ("crop_fill", self.crop_fill is None or self.kind == "keypoints", "None for a detector"),
            ("arch", self.arch in ARCHS, f"one of {list(ARCHS)}"),
            ("arch", self.arch == "yolo" or self.kind == "detector", "'yolo' for a keypoint model"),
        ]
        for name, ok, want in checks:
            if not ok:
                raise ConfigError(f"expected {want}, got {getattr(self, name)!r}", field=name)

    @property
    def steps_per_epoch(self) -> int:
        return math.ceil(self.images_per_epoch / self.batch)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# -- data ----------------------------------------------------------------------------------------


def prepare_sample(sample: Any, imgsz: int, num_keypoints: int) -> tuple[np.ndarray, ...]:
    """A sample letterboxed to ``imgsz`` (when it has another size), with its labels mapped alike.

    Returns:
        image (S, S, 3) uint8; boxes (M, 4) float32 xyxy px; classes (M,) int64; keypoints
        (M, K, 3) float32 (K = ``num_keypoints``; zeros when the sample has none). Boxes under
        1 px are dropped.
    """
    image = np.asarray(sample.image)
    boxes = np.asarray(sample.boxes_xyxy, dtype=np.float32).reshape(-1, 4)
    classes = np.asarray(sample.classes, dtype=np.int64).reshape(-1)
    kp = getattr(sample, "keypoints", None)
    kpts = np.zeros((len(boxes), num_keypoints, 3), np.float32)
    if num_keypoints and kp is not None:
        kpts = np.asarray(kp, dtype=np.float32).reshape(len(boxes), num_keypoints, 3).copy()
    if image.shape[:2] != (imgsz, imgsz):
        image, r, (left, top) = letterbox(image, imgsz)
        off = np.array([left, top], np.float32)
        boxes = (boxes.reshape(-1, 2, 2) * r + off).reshape(-1, 4)  # pixel edges
        kpts[..., :2] = (kpts[..., :2] + 0.5) * r - 0.5 + off  # pixel centres
    keep = ((boxes[:, 2] - boxes[:, 0]) >= 1) & ((boxes[:, 3] - boxes[:, 1]) >= 1)
    return np.ascontiguousarray(image, dtype=np.uint8), boxes[keep], classes[keep], kpts[keep]


class SampleDataset(Dataset):
    """Sample ``index`` of a sampler, prepared for the network (this runs in the data workers)."""

    def __init__(self, sampler: Any, imgsz: int, num_keypoints: int) -> None:
        self.sampler, self.imgsz, self.nk = sampler, imgsz, num_keypoints

    def __getitem__(self, index: int) -> tuple[np.ndarray, ...]:
        return prepare_sample(self.sampler.sample(int(index)), self.imgsz, self.nk)


class EpochBatches(torch.utils.data.Sampler):
    """The index batches of the current epoch (set by the trainer before each): one persistent
    DataLoader then serves every epoch, and its worker processes start once."""

    def __init__(self, batch: int) -> None:
        self.batch = batch
        self.order = np.zeros(0, np.int64)

    def __iter__(self) -> Any:
        for i in range(0, len(self.order), self.batch):
            yield self.order[i : i + self.batch].tolist()

    def __len__(self) -> int:
        return math.ceil(len(self.order) / self.batch)


def collate(items: Sequence[tuple[np.ndarray, ...]]) -> tuple[torch.Tensor, Targets]:
    """Stack a batch: images (B, 3, S, S) float32 in 0..1 and the labels padded to the batch's most boxes."""
    images = torch.from_numpy(np.stack([it[0] for it in items])).permute(0, 3, 1, 2).float().div_(255.0)
    b, m = len(items), max(len(it[1]) for it in items)
    k = items[0][3].shape[1]
    boxes, classes = torch.zeros(b, m, 4), torch.zeros(b, m, dtype=torch.long)
    mask, kpts = torch.zeros(b, m, dtype=torch.bool), torch.zeros(b, m, k, 3)
    for i, (_, bx, cl, kp) in enumerate(items):
        n = len(bx)
        boxes[i, :n], classes[i, :n], mask[i, :n] = torch.from_numpy(bx), torch.from_numpy(cl), True
        kpts[i, :n] = torch.from_numpy(kp)
    return images, Targets(boxes, classes, mask, kpts if k else None)


def _worker_init(_: int) -> None:
    """Data workers: one thread each (the trainer has the cores)."""
    import cv2

    torch.set_num_threads(1)
    cv2.setNumThreads(1)


# -- optimisation --------------------------------------------------------------------------------


class ModelEMA:
    """Exponential moving average of a model's weights (floating buffers averaged too, others copied)."""

    def __init__(self, model: torch.nn.Module, decay: float, tau: float) -> None:
        import copy

        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)
        self.decay, self.tau, self.updates = decay, tau, 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1.0 - math.exp(-self.updates / self.tau))
        src = model.state_dict()
        for name, value in self.module.state_dict().items():
            if value.dtype.is_floating_point:
                value.mul_(d).add_(src[name].detach(), alpha=1.0 - d)
            else:
                value.copy_(src[name])


def _param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """Conv weights decay; norm weights and all biases do not."""
    decay: list[torch.nn.Parameter] = []
    no_decay: list[torch.nn.Parameter] = []
    for module in model.modules():
        for name, p in module.named_parameters(recurse=False):
            is_norm = isinstance(module, torch.nn.modules.batchnorm._BatchNorm)
            (no_decay if name == "bias" or is_norm else decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def _lr_lambda(total: int, warmup: int, final: float) -> Callable[[int], float]:
    """Linear warm-up from 10 % then cosine decay to ``final`` over ``total`` steps."""

    def factor(step: int) -> float:
        if step < warmup:
            return 0.1 + 0.9 * step / max(1, warmup)
        t = min(1.0, (step - warmup) / max(1, total - warmup))
        return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * t))

    return factor


@dataclass
class TrainResult:
    """What a run produced: the EMA model, the per-epoch history, the folder."""

    model: YoloNet
    history: list[dict[str, Any]]
    out_dir: Path
    resumed_from: int = 0


class Trainer:
    """Model, loss, optimiser, schedule and EMA of one run; :meth:`fit` trains, checkpointing every epoch.

    Args:
        config: the run's settings.
        num_classes: nc; num_keypoints: K (keypoint models).
        sampler: the training data (``.sample(index)``).
        out_dir: where the checkpoint is written.
        val: the validation set (None: no validation).
        class_obj_ids: obj_id per class index (labels of the validation matches).
        keypoint_mirror: the keypoints' mirror symmetry, for the heatmap head's loss and validation.
    """

    def __init__(
        self,
        config: TrainConfig,
        *,
        num_classes: int,
        num_keypoints: int,
        sampler: Any,
        out_dir: str | os.PathLike[str],
        val: ValSet | None = None,
        class_obj_ids: Sequence[int] | None = None,
        keypoint_mirror: KeypointMirror | None = None,
    ) -> None:
        self.cfg = config
        self.sampler, self.val = sampler, val
        self.out_dir = Path(out_dir)
        self.class_obj_ids = list(class_obj_ids or range(1, num_classes + 1))
        self.nk = num_keypoints
        if config.threads is not None:
            torch.set_num_threads(config.threads)
        torch.manual_seed(config.seed)
        random.seed(config.seed)
        self.np_rng = np.random.default_rng(config.seed)  # the sample order within each epoch
        head = "heatmap" if config.crop_fill is not None else "anchor"  # the crop model sees one central object
        self.model: Any
        if config.arch == "ssd":
            from posekit.learn.ssd import SsdLoss, build_ssd

            self.model = build_ssd(num_classes, config.size, seed=config.seed)
            self.loss: Any = SsdLoss(self.model, box_balance=config.loss.ssd_box_balance)
        else:
            self.model = build_model(num_classes, config.size, num_keypoints, seed=config.seed, keypoint_head=head)
            self.loss = YoloLoss(self.model, config.loss)
        self.model.keypoint_mirror = keypoint_mirror  # the EMA copy below carries it
        self.model.reset_head_bias(config.imgsz)
        self.opt = torch.optim.AdamW(_param_groups(self.model, config.weight_decay), lr=config.lr, betas=(0.937, 0.999))
        total = config.epochs * config.steps_per_epoch
        self.sched = torch.optim.lr_scheduler.LambdaLR(
            self.opt, _lr_lambda(total, config.warmup_steps, config.final_lr)
        )
        self.ema = ModelEMA(self.model, config.ema_decay, config.ema_tau)
        self.epoch = 0  # epochs completed
        self.history: list[dict[str, Any]] = []
        self._batches = EpochBatches(config.batch)
        self._data: DataLoader | None = None

    # -- checkpoint ------------------------------------------------------------------------------

    def _fingerprint(self) -> dict[str, Any]:
        c = self.cfg
        out = {"kind": c.kind, "size": c.size, "epochs": c.epochs, "images_per_epoch": c.images_per_epoch,
               "batch": c.batch, "imgsz": c.imgsz, "seed": c.seed, "nc": self.model.nc, "nk": self.nk,
               "arch": c.arch}  # fmt: skip
        data = getattr(self.sampler, "config", None)  # the generator's settings: other data is another run
        if hasattr(data, "model_dump"):
            out["data"] = data.model_dump(mode="json")
        return out

    def state_dict(self) -> dict[str, Any]:
        return {
            "fingerprint": self._fingerprint(),
            "config": self.cfg.to_dict(),
            "epoch": self.epoch,
            "model": self.model.state_dict(),
            "ema": self.ema.module.state_dict(),
            "ema_updates": self.ema.updates,
            "optimizer": self.opt.state_dict(),
            "scheduler": self.sched.state_dict(),
            "history": self.history,
            "rng": {
                "torch": torch.get_rng_state(),
                "numpy": self.np_rng.bit_generator.state,
                "python": random.getstate(),
            },
        }

    def save(self) -> Path:
        """Write the checkpoint atomically (a kill while writing leaves the previous one)."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        path = self.out_dir / CHECKPOINT
        tmp = path.with_suffix(".tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)
        return path

    def load(self, path: str | os.PathLike[str]) -> None:
        """Restore a checkpoint of the same run; another run's raises ConfigError naming what differs."""
        state = torch.load(path, map_location="cpu", weights_only=False)
        theirs, ours = state.get("fingerprint", {}), self._fingerprint()
        diff = [_difference(k, theirs[k], v) for k, v in ours.items() if k in theirs and theirs[k] != v]
        if diff:
            raise ConfigError(f"{path}: the checkpoint is of another run ({'; '.join(diff)})", field="resume")
        self.model.load_state_dict(state["model"])
        self.ema.module.load_state_dict(state["ema"])
        self.ema.updates = int(state["ema_updates"])
        self.opt.load_state_dict(state["optimizer"])
        self.sched.load_state_dict(state["scheduler"])
        self.epoch, self.history = int(state["epoch"]), list(state["history"])
        rng = state["rng"]
        torch.set_rng_state(rng["torch"])
        self.np_rng.bit_generator.state = rng["numpy"]
        random.setstate(rng["python"])

    # -- training --------------------------------------------------------------------------------

    def _loader(self, epoch: int) -> DataLoader:
        """The (persistent) loader, set to epoch ``epoch``'s samples in a seeded random order.

        Workers are spawned, not forked: a fork after OpenMP, OpenCV or Open3D threads have run in
        the trainer can deadlock the child.
        """
        c = self.cfg
        self._batches.order = epoch * c.images_per_epoch + self.np_rng.permutation(c.images_per_epoch)
        if self._data is None:
            kwargs: dict[str, Any] = {}
            if c.workers:
                kwargs = {"num_workers": c.workers, "worker_init_fn": _worker_init, "prefetch_factor": 4,
                          "persistent_workers": True, "multiprocessing_context": "spawn"}  # fmt: skip
            self._data = DataLoader(
                SampleDataset(self.sampler, c.imgsz, self.nk), batch_sampler=self._batches, collate_fn=collate,
                generator=torch.Generator().manual_seed(c.seed), **kwargs,
            )  # fmt: skip
        return self._data

    def close(self) -> None:
        """Stop the data workers."""
        self._data = None

    def train_epoch(self, on_step: Callable[[int, dict[str, float]], None] | None = None) -> dict[str, Any]:
        """One epoch (the next one); returns its mean loss parts and throughput."""
        self.model.train()
        sums: dict[str, float] = {}
        n_steps, n_images, t0 = 0, 0, time.perf_counter()
        for images, targets in self._loader(self.epoch):
            total, parts = self.loss(self.model(images), targets)
            self.opt.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), 10.0)
            self.opt.step()
            self.sched.step()
            self.ema.update(self.model)
            parts["total"] = float(total.detach())
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            n_steps, n_images = n_steps + 1, n_images + len(images)
            if on_step is not None:
                on_step(n_steps, parts)
        seconds = time.perf_counter() - t0
        out: dict[str, Any] = {f"loss_{k}": v / max(1, n_steps) for k, v in sums.items()}
        out.update(train_seconds=seconds, images_per_s=n_images / max(seconds, 1e-9), lr=self.sched.get_last_lr()[0])
        return out

    def fit(
        self,
        *,
        resume: bool = False,
        on_step: Callable[[int, dict[str, float]], None] | None = None,
        on_epoch: Callable[[dict[str, Any]], None] | None = None,
    ) -> TrainResult:
        """Train the remaining epochs, validating and checkpointing after each."""
        ckpt = self.out_dir / CHECKPOINT
        if resume and ckpt.is_file():
            self.load(ckpt)
        elif ckpt.is_file():
            raise ConfigError(
                f"{ckpt}: the folder holds the checkpoint of an earlier run: pass --resume to continue it, "
                "or choose another --out",
                field="out",
            )
        resumed_from = self.epoch
        try:
            while self.epoch < self.cfg.epochs:
                record = {"epoch": self.epoch + 1, **self.train_epoch(on_step)}
                if self.val is not None:
                    record.update(evaluate(self.ema.module, self.val, self.class_obj_ids, self.cfg.imgsz))
                self.epoch += 1
                self.history.append(record)
                self.save()
                if on_epoch is not None:
                    on_epoch(record)
        finally:
            self.close()
        return TrainResult(self.ema.module, self.history, self.out_dir, resumed_from)

    def describe(self) -> dict[str, Any]:
        return {"parameters": count_parameters(self.model), "steps_per_epoch": self.cfg.steps_per_epoch}


# -- a whole run: data, validation, training, export ---------------------------------------------


@dataclass(frozen=True)
class ClassTable:
    """The classes of a run: obj_id and name per class index, and the keypoints (keypoint models)."""

    obj_ids: tuple[int, ...]
    names: tuple[str, ...]
    keypoint_names: tuple[str, ...] = ()

    @property
    def num_keypoints(self) -> int:
        return len(self.keypoint_names)


def _difference(key: str, theirs: Any, ours: Any) -> str:
    """``key: checkpoint X, now Y``, for nested settings only the fields that differ."""
    if isinstance(theirs, dict) and isinstance(ours, dict):
        keys = sorted(set(theirs) | set(ours))
        return "; ".join(
            _difference(f"{key}.{k}", theirs.get(k), ours.get(k)) for k in keys if theirs.get(k) != ours.get(k)
        )
    return f"{key}: checkpoint {theirs!r}, now {ours!r}"


def class_table(models: Mapping[int, ObjectModel], kind: str) -> ClassTable:
    """Every model is a class (sorted by obj_id); a keypoint run keeps the models with keypoints, which
    must all have the same number of them.

    Raises:
        ConfigError: no models, or no (or inconsistent) keypoint annotations for a keypoint run.
    """
    chosen = sorted(models)
    if kind == "keypoints":
        chosen = [o for o in chosen if models[o].annotations.get("keypoints") is not None]
    if not chosen:
        what = "models with keypoint annotations (models_info posekit.keypoints)" if kind == "keypoints" else "models"
        raise ConfigError(f"no {what} to train on", field="models")
    names = tuple(models[o].name or f"obj_{o:06d}" for o in chosen)
    if kind != "keypoints":
        return ClassTable(tuple(chosen), names)
    counts = {o: len(np.asarray(models[o].annotations["keypoints"]).reshape(-1, 3)) for o in chosen}
    if len(set(counts.values())) != 1:
        raise ConfigError(f"the models have different numbers of keypoints: {counts}", field="models")
    k = next(iter(counts.values()))
    kp_names = models[chosen[0]].annotations.get("keypoint_names") or [f"kp{i}" for i in range(k)]
    return ClassTable(tuple(chosen), names, tuple(str(n) for n in kp_names))


def resolve_source(models_dir: str | os.PathLike[str] | None, scenario: str | None) -> Any:
    """The objects and target camera (:func:`posekit.learn.data.detection_source`): ``models_dir`` (a BOP
    models folder or meshes), else the scenario's objects; the scenario's camera and shot settings."""
    from posekit.learn.data import detection_source

    if models_dir is None and scenario is None:
        raise ConfigError("give --models (a models folder or meshes) or --scenario", field="models")
    return detection_source(scenario=scenario, models=models_dir)


def build_sampler(
    source: Any,
    table: ClassTable,
    *,
    seed: int,
    imgsz: int,
    background_dir: str | os.PathLike[str] | None = None,
    crop_fill: tuple[float, float] | None = None,
) -> Any:
    """The cut-and-paste generator of paper 000 §III-A (:mod:`posekit.learn.data`) for a run;
    ``background_dir``: a folder of background images (photos of the work cell), mixed with textures.

    Its images have the size of the target camera's frame letterboxed into ``imgsz`` (and
    :func:`prepare_sample` pads them to the square), with the camera scaled alike: objects and
    grey bands then look as they will at inference. With ``crop_fill`` (crop mode) they are
    ``imgsz`` squares around one target, as :mod:`posekit.learn.crops` cuts them from frames.
    """
    from posekit.datasets.synth import scaled_intrinsics
    from posekit.learn.data import DetectionSampler
    from posekit.learn.data.config import CutPasteConfig

    intr = source.intrinsics
    r = min(imgsz / intr.width, imgsz / intr.height)
    w, h = max(32, round(intr.width * r)), max(32, round(intr.height * r))
    fields: dict[str, Any] = {}
    if background_dir is not None:
        fields["background_dir"] = Path(background_dir)
    if crop_fill is not None:
        fields["crop_fill"] = tuple(crop_fill)
        w = h = imgsz
    base = CutPasteConfig(**fields) if fields else None
    return DetectionSampler(source.models, source.config(base), seed=seed, image_size=(w, h),
                            class_ids=list(table.obj_ids), intrinsics=scaled_intrinsics(intr, w, h))  # fmt: skip


def _same_objects(models: Mapping[int, ObjectModel], scenario: str, obj_ids: Sequence[int]) -> bool:
    """Whether the classes are the scenario's own objects (same obj_id, same name): its scenes can validate them."""
    from posekit.learn.data import detection_source

    own = detection_source(scenario=scenario).models
    return all(o in own and own[o].name == models[o].name for o in obj_ids)


def _progress_bar(enabled: bool) -> Any:
    """A rich progress bar on stderr (disabled: silent) with a free ``info`` field for the loss."""
    from rich import progress as rp
    from rich.console import Console

    return rp.Progress(
        rp.TextColumn("{task.description}"), rp.BarColumn(), rp.MofNCompleteColumn(),
        rp.TextColumn("{task.fields[info]}"), rp.TimeElapsedColumn(), rp.TextColumn("ETA"), rp.TimeRemainingColumn(),
        console=Console(stderr=True), disable=not enabled,
    )  # fmt: skip


def run_training(
    config: TrainConfig,
    *,
    source: Any,
    out_dir: str | os.PathLike[str],
    scenario: str | None = None,
    resume: bool = False,
    progress: bool = False,
    command: str | None = None,
    sampler: Any = None,
    val: ValSet | None = None,
    val_frames: tuple[int, int] = (2, 4),
    on_step: Callable[[int, dict[str, float]], None] | None = None,
    background_dir: str | os.PathLike[str] | None = None,
) -> TrainResult:
    """A whole run: classes, data, validation set, training with a progress bar, then :func:`finish`.

    Args:
        source: the objects and camera (:func:`resolve_source`); each object is a class (keypoint
            runs keep those with keypoints).
        scenario: validate on rendered full scenes of it (``OUT/val``) when the classes are its
            objects; else (and without it) on held-out generated images.
        sampler: the training data (None: :func:`build_sampler`); val: a ready validation set.
        val_frames: (scenes, frames per scene) rendered for validation.
        background_dir: background images for :func:`build_sampler` (with ``sampler=None``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = class_table(source.models, config.kind)
    steps = config.steps_per_epoch
    with _progress_bar(progress) as bar:
        if sampler is None:
            shots = bar.add_task("rendering the object shots", total=None, info="")
            sampler = build_sampler(source, table, seed=config.seed, imgsz=config.imgsz, background_dir=background_dir,
                                    crop_fill=config.crop_fill)  # fmt: skip
            bar.remove_task(shots)
        if val is None:
            val = _validation_set(source.models, scenario, table, sampler, out, config, val_frames, bar)
        mirror = table_mirror(source.models, table) if config.crop_fill is not None else None  # the heatmap head's
        trainer = Trainer(config, num_classes=len(table.obj_ids), num_keypoints=table.num_keypoints, sampler=sampler,
                          out_dir=out, val=val, class_obj_ids=table.obj_ids, keypoint_mirror=mirror)  # fmt: skip
        task = bar.add_task("epoch", total=config.epochs * steps, info="")

        def step(i: int, parts: dict[str, float]) -> None:
            bar.update(task, completed=trainer.epoch * steps + i, info=f"loss {parts['total']:.3f}",
                       description=f"epoch {trainer.epoch + 1}/{config.epochs}")  # fmt: skip
            if on_step is not None:
                on_step(i, parts)

        def epoch_done(record: dict[str, Any]) -> None:
            m = record.get("val_map50")  # a line per epoch, also when stderr is a log file (no live bar)
            val = f", val mAP@0.5 {m:.3f}" if m is not None else ""
            if record.get("val_kpt_median_px") is not None:
                val += f", keypoints {record['val_kpt_median_px']:.2f} px (median)"
            bar.console.print(f"epoch {record['epoch']}/{config.epochs}: loss {record['loss_total']:.3f}{val}, "
                              f"{record['images_per_s']:.1f} img/s", highlight=False)  # fmt: skip

        result = trainer.fit(resume=resume, on_step=step, on_epoch=epoch_done)
    finish(trainer, result, table, val, scenario=scenario, command=command, mirror=mirror)
    return result


#: heat temperatures tried for the export of a heatmap model (1: as trained)
HEAT_TEMPERATURES = (1.0, 2.0, 3.0, 5.0, 10.0)


def choose_heat_temperature(
    model: YoloNet, val: ValSet, class_obj_ids: Sequence[int], imgsz: int
) -> dict[str, float | None]:
    """Set ``model.heat_temperature`` to the one of :data:`HEAT_TEMPERATURES` with the least validation
    keypoint median (ties and no keypoints: the lowest); returns the median of each."""
    medians: dict[str, float | None] = {}
    for t in HEAT_TEMPERATURES:
        model.heat_temperature = t
        medians[str(t)] = evaluate(model, val, class_obj_ids, imgsz).get("val_kpt_median_px")
    scored = [(m, t) for t, m in zip(HEAT_TEMPERATURES, medians.values(), strict=True) if m is not None]
    model.heat_temperature = min(scored)[1] if scored else 1.0
    return medians


def table_mirror(models: Mapping[int, ObjectModel], table: ClassTable) -> KeypointMirror | None:
    """The keypoints' mirror symmetry when every class has the same one (:func:`keypoint_mirror`)."""
    found = set()
    for o in table.obj_ids:
        keypoints = np.asarray(models[o].annotations["keypoints"]).reshape(-1, 3)
        found.add(keypoint_mirror(keypoints, models[o].annotations.get("up_axis")))
    return found.pop() if len(found) == 1 else None


def _validation_set(
    models: Mapping[int, ObjectModel],
    scenario: str | None,
    table: ClassTable,
    sampler: Any,
    out: Path,
    config: TrainConfig,
    val_frames: tuple[int, int],
    bar: Any,
) -> ValSet:
    """Rendered scenes of the scenario when the classes are its objects (in crop mode, the crops
    around their boxes), else held-out generated images (crops already in crop mode)."""
    if scenario is None or not _same_objects(models, scenario, table.obj_ids):
        return sampler_valset(sampler, range(_HELD_OUT, _HELD_OUT + 16), table.obj_ids)
    scenes, frames = val_frames
    task = bar.add_task("rendering the validation scenes", total=scenes * frames, info="")
    val = scenario_valset(scenario, out / "val", class_obj_ids=table.obj_ids, models=models, scenes=scenes,
                          frames=frames, seed=_VAL_SEED + config.seed,
                          progress=lambda done, total: bar.update(task, completed=done, total=total))  # fmt: skip
    bar.remove_task(task)
    if config.crop_fill is not None:
        val = crop_valset(val, config.imgsz, crop_fill_mid(config.crop_fill))
    return val


_VAL_SEED = 900_000  # validation scenes use seeds far from the usual test seeds (0, 1, ...)
_HELD_OUT = 1 << 40  # sampler indices of the held-out validation samples (training never reaches them)


def finish(
    trainer: Trainer,
    result: TrainResult,
    table: ClassTable,
    val: ValSet,
    *,
    scenario: str | None,
    command: str | None,
    mirror: KeypointMirror | None = None,
) -> dict[str, Path]:
    """Write ``model.onnx`` (the EMA weights), ``model.json`` and ``curve.png`` into the run's folder."""
    from posekit.learn.export import export_onnx, onnx_parity, write_model_json
    from posekit.learn.runtime import letterbox, to_blob

    cfg, out = trainer.cfg, result.out_dir
    size = (cfg.imgsz, cfg.imgsz)
    temperatures = choose_heat_temperature(result.model, val, table.obj_ids, cfg.imgsz) if result.model.heatmap else {}
    probe = letterbox(val.images[0], cfg.imgsz)[0] if len(val) else np.full((*size, 3), 114, np.uint8)
    output = None
    if cfg.arch == "ssd":
        from posekit.learn.ssd import export_ssd, ssd_output_json, ssd_parity

        onnx_path = export_ssd(result.model, out / "model.onnx", input_size=size, class_names=table.names)
        parity, output = ssd_parity(result.model, onnx_path, to_blob(probe)), ssd_output_json(result.model, size)
    else:
        onnx_path = export_onnx(result.model, out / "model.onnx", input_size=size, class_names=table.names)
        parity = onnx_parity(result.model, onnx_path, to_blob(probe))
    last = result.history[-1] if result.history else {}
    names = dict(zip(table.obj_ids, table.names, strict=True))
    metrics = {
        "map50": last.get("val_map50"),
        "ap50": {names[o]: ap for o, ap in (last.get("val_ap50") or {}).items()},
        "val_set": val.source,
        "epochs": len(result.history),
        "onnx_parity_max_abs": parity,  # torch vs onnxruntime on a validation image
    }
    if table.num_keypoints:
        metrics["kpt_median_px"] = last.get("val_kpt_median_px")
    if temperatures:  # the validation keypoint median (px) at each heat temperature tried
        metrics["kpt_median_px_by_heat_temperature"] = temperatures
        metrics["kpt_median_px"] = temperatures[str(result.model.heat_temperature)]
    training = {
        "command": command,
        "config": cfg.to_dict(),
        "seed": cfg.seed,
        "scenario": scenario,
        "train_seconds": sum(h.get("train_seconds", 0.0) for h in result.history),
        "images_per_s": float(np.mean([h["images_per_s"] for h in result.history])) if result.history else None,
        "history": result.history,
    }
    json_path = write_model_json(out, net=result.model, kind=cfg.kind, input_size=size,
                                 classes=list(zip(table.names, table.obj_ids, strict=True)),
                                 keypoint_names=table.keypoint_names, training=training, metrics=metrics,
                                 crop_fill=cfg.crop_fill, keypoint_mirror=mirror, output=output)  # fmt: skip
    title = f"{cfg.kind} {cfg.arch + ' ' if cfg.arch != 'yolo' else ''}{cfg.size} {cfg.imgsz}px"
    curve = plot_curve(result.history, out / "curve.png", title=title)
    return {"onnx": onnx_path, "json": json_path, "curve": curve}
