"""An SSD-style head (Liu et al. 2016; the detector of paper 001 §IV-C) on the YOLO-style backbone and neck.

- **priors**: default boxes on the neck's three maps (strides 8, 16, 32), per cell the scales
  s_l and sqrt(s_l·s_{l+1}) at ratio 1 and s_l at ratios r and 1/r (:func:`~posekit.learn.ssd_runtime.make_priors`);
- **head**: per level a box branch (4 offsets per prior) and a class branch (nc + 1 logits per
  prior, the background in column 0); offsets are encoded against the priors with the variances (0.1, 0.2);
- **matching**: each prior takes the ground-truth box it overlaps most when that IoU ≥ 0.5, and
  each ground-truth box takes its best prior whatever the IoU;
- **loss**: softmax cross-entropy over positives and the hardest negatives (3 per positive, ranked
  by their background loss) plus smooth L1 of the positives' offsets, divided by the positives.

:meth:`SsdNet.inference` gives the export layout: boxes (B, N, 4) normalised xyxy of the input
(clipped to 0..1) and scores (B, N, nc + 1) after the softmax, background included in column 0.
"""

from __future__ import annotations

import copy
import os
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as nnf

from posekit.errors import ConfigError
from posekit.learn.loss import Targets, bbox_iou
from posekit.learn.models import PRESETS, STRIDES, Backbone, Neck, _branch
from posekit.learn.ssd_runtime import (
    SSD_LAYOUT,
    VARIANCES,
    SsdLayout,
    decode_ssd,
    make_priors,
    resize_input,
    unmap_boxes,
)

__all__ = ["PriorConfig", "SsdLoss", "SsdNet", "build_ssd", "export_ssd", "match_priors", "ssd_output_json",
           "ssd_parity"]  # fmt: skip


@dataclass(frozen=True)
class PriorConfig:
    """Default boxes of the three levels (SSD §2.2: s from 0.2 to 0.9, the first map finer at 0.1).

    Attributes:
        scales: 4 sizes as fractions of the input side (levels at strides 8, 16, 32, and the last's companion).
        aspect_ratios: ratios r per level (each adds r and 1/r): 6 priors per cell with (2, 3).
        variances: offset variances (centre, size).
    """

    scales: tuple[float, ...] = (0.1, 0.25, 0.5, 0.9)
    aspect_ratios: tuple[tuple[float, ...], ...] = ((2.0, 3.0), (2.0, 3.0), (2.0, 3.0))
    variances: tuple[float, float] = VARIANCES

    @property
    def per_cell(self) -> tuple[int, ...]:
        return tuple(2 + 2 * len(r) for r in self.aspect_ratios)


def priors_for(shapes: list[tuple[int, int]], cfg: PriorConfig) -> np.ndarray:
    """(N, 4) normalised cx, cy, w, h of maps ``shapes`` (H_l, W_l) at :data:`STRIDES`."""
    h, w = shapes[0][0] * STRIDES[0], shapes[0][1] * STRIDES[0]
    return make_priors(shapes, (w, h), cfg.scales, cfg.aspect_ratios)


class SsdNet(nn.Module):
    """Backbone and neck of :class:`~posekit.learn.models.YoloNet`, SSD heads per level.

    Args:
        num_classes: nc ≥ 1 (the head has nc + 1 classes: background first).
        size: a key of :data:`~posekit.learn.models.PRESETS`.
        priors: the default boxes.
    """

    nk = 0  # no keypoints (the trainer and validation ask)
    heatmap = False

    def __init__(self, num_classes: int, size: str = "nano", priors: PriorConfig | None = None) -> None:
        super().__init__()
        if size not in PRESETS:
            raise ConfigError(f"unknown size preset {size!r}; known: {', '.join(PRESETS)}", field="size")
        if num_classes < 1:
            raise ConfigError(f"need nc ≥ 1, got nc = {num_classes}", field="model")
        self.preset, self.size, self.nc = PRESETS[size], size, int(num_classes)
        self.priors = priors or PriorConfig()
        self.keypoint_mirror: Any = None
        self.backbone = Backbone(self.preset)
        self.neck = Neck(self.preset)
        chans = self.preset.widths[2:]
        c_cls = max(self.preset.head_width, chans[0] // 2)
        per = self.priors.per_cell
        self.box_head = nn.ModuleList(_branch(c, self.preset.box_width, 4 * a) for c, a in zip(chans, per, strict=True))
        self.cls_head = nn.ModuleList(_branch(c, c_cls, (self.nc + 1) * a) for c, a in zip(chans, per, strict=True))
        self._prior_cache: dict[tuple[tuple[int, int], ...], torch.Tensor] = {}
        self.reset_head_bias(320)

    def reset_head_bias(self, imgsz: int) -> None:
        """Class biases giving background a probability of 0.99 at the start (the rest share 0.01)."""
        del imgsz  # the prior is per default box, whatever the input size
        for cls, a in zip(self.cls_head, self.priors.per_cell, strict=True):
            bias = torch.full((a, self.nc + 1), float(np.log(0.01 / self.nc)))
            bias[:, 0] = float(np.log(0.99))
            cls[-1].bias.data.copy_(bias.reshape(-1))  # type: ignore[index]

    def arch(self) -> dict[str, object]:
        """The architecture as JSON (for model.json)."""
        return {"name": "ssd", "family": "posekit-ssd", "size": self.size, "strides": list(STRIDES),
                **asdict(self.preset), "priors": asdict(self.priors)}  # fmt: skip

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Raw per-level maps ``(B, A_l·(4 + nc + 1), H_l, W_l)``: A_l·4 offsets, then A_l·(nc + 1) logits."""
        feats = self.neck(self.backbone(x))
        return [torch.cat([self.box_head[i](f), self.cls_head[i](f)], dim=1) for i, f in enumerate(feats)]

    def prior_tensor(self, shapes: list[tuple[int, int]]) -> torch.Tensor:
        key = tuple(shapes)
        if key not in self._prior_cache:
            self._prior_cache[key] = torch.from_numpy(priors_for(shapes, self.priors))
        return self._prior_cache[key]

    def flatten(self, maps: list[torch.Tensor]) -> dict[str, torch.Tensor]:
        """Per-prior tensors: loc (B, N, 4) offsets, conf (B, N, nc + 1) logits, priors (N, 4) cx, cy, w, h (0..1)."""
        b, c1 = maps[0].shape[0], self.nc + 1
        locs, confs = [], []
        for m, a in zip(maps, self.priors.per_cell, strict=True):
            h, w = m.shape[2], m.shape[3]
            loc, conf = m[:, : 4 * a], m[:, 4 * a :]
            locs.append(loc.permute(0, 2, 3, 1).reshape(b, h * w * a, 4))  # cells row-major, priors of a cell together
            confs.append(conf.permute(0, 2, 3, 1).reshape(b, h * w * a, c1))
        shapes = [(int(m.shape[2]), int(m.shape[3])) for m in maps]
        return {"loc": torch.cat(locs, 1), "conf": torch.cat(confs, 1), "priors": self.prior_tensor(shapes).to(maps[0])}

    def inference(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The export layout: boxes (B, N, 4) normalised xyxy (clipped), scores (B, N, nc + 1) softmax."""
        p = self.flatten(self.forward(x))
        boxes = decode_torch(p["loc"], p["priors"], self.priors.variances).clamp(0.0, 1.0)
        return boxes, p["conf"].softmax(dim=-1)

    @torch.no_grad()
    def predict_image(self, rgb: np.ndarray, imgsz: int, conf: float, iou: float) -> Any:
        """Detections of one image (image px) through the export's decoding (for validation)."""
        image, scale, offset = resize_input(rgb, (imgsz, imgsz), "letterbox")
        blob = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)[None], np.float32) / 255.0)
        boxes, scores = self.inference(blob)
        decoded = decode_ssd(boxes[0].numpy(), scores[0].numpy(), SsdLayout(), input_size=(imgsz, imgsz),
                             conf_threshold=conf, iou_threshold=iou, max_detections=300)  # fmt: skip
        return unmap_boxes(decoded, scale, offset, (rgb.shape[1], rgb.shape[0]))


def build_ssd(num_classes: int, size: str = "nano", *, seed: int = 0, priors: PriorConfig | None = None) -> SsdNet:
    """A freshly initialised :class:`SsdNet`, the weights a function of ``seed`` alone."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return SsdNet(num_classes, size, priors)


def _cxcywh_to_xyxy(b: torch.Tensor) -> torch.Tensor:
    return torch.cat([b[..., :2] - b[..., 2:] / 2, b[..., :2] + b[..., 2:] / 2], dim=-1)


def encode_torch(boxes_xyxy: torch.Tensor, priors: torch.Tensor, variances: tuple[float, float]) -> torch.Tensor:
    """Offsets ``(..., N, 4)`` of boxes xyxy ``(..., N, 4)`` against priors ``(N, 4)`` cx, cy, w, h (all normalised)."""
    wh = (boxes_xyxy[..., 2:] - boxes_xyxy[..., :2]).clamp(min=1e-6)
    centre = 0.5 * (boxes_xyxy[..., :2] + boxes_xyxy[..., 2:])
    return torch.cat([(centre - priors[:, :2]) / (variances[0] * priors[:, 2:]),
                      (wh / priors[:, 2:]).log() / variances[1]], dim=-1)  # fmt: skip


def decode_torch(offsets: torch.Tensor, priors: torch.Tensor, variances: tuple[float, float]) -> torch.Tensor:
    """Boxes xyxy ``(..., N, 4)`` normalised from offsets ``(..., N, 4)`` and priors ``(N, 4)``."""
    centre = priors[:, :2] + offsets[..., :2] * variances[0] * priors[:, 2:]
    wh = priors[:, 2:] * (offsets[..., 2:] * variances[1]).clamp(-20.0, 20.0).exp()
    return torch.cat([centre - wh / 2, centre + wh / 2], dim=-1)


@torch.no_grad()
def match_priors(
    priors: torch.Tensor, gt_xyxy: torch.Tensor, mask: torch.Tensor, threshold: float = 0.5
) -> tuple[torch.Tensor, torch.Tensor]:
    """SSD matching: IoU ≥ ``threshold`` with the best box, plus the best prior of every real box.

    Args:
        priors: (N, 4) cx, cy, w, h; gt_xyxy: (B, M, 4) in the same units; mask: (B, M) real boxes.

    Returns:
        gt_index: (B, N) the box each prior is matched to (0 for unmatched); positive: (B, N) bool.
    """
    b, m = mask.shape
    n = priors.shape[0]
    if m == 0:
        return torch.zeros(b, n, dtype=torch.long), torch.zeros(b, n, dtype=torch.bool)
    iou = bbox_iou(gt_xyxy[:, :, None, :], _cxcywh_to_xyxy(priors)[None, None])  # (B, M, N)
    iou = iou.masked_fill(~mask[..., None], -1.0)
    best_prior = iou.argmax(dim=2)  # (B, M)
    forced = torch.zeros_like(iou, dtype=torch.bool).scatter_(2, best_prior[..., None], True) & mask[..., None]
    iou = torch.where(forced, torch.full_like(iou, 2.0), iou)  # every box keeps its best prior
    best_iou, gt_index = iou.max(dim=1)
    return gt_index, best_iou >= threshold


def _box_balance_weights(gt_index: torch.Tensor, pos: torch.Tensor, boxes: int) -> torch.Tensor:
    """(B, N) weights: 1 for negatives; for a positive, the mean positives per matched box over its box's."""
    per_box = torch.zeros(pos.shape[0], boxes, dtype=torch.float32).scatter_add_(1, gt_index, pos.float())
    matched = (per_box > 0).sum().clamp(min=1)
    mine = per_box.gather(1, gt_index).clamp(min=1.0)
    return torch.where(pos, pos.sum() / matched / mine, torch.ones_like(mine))


class SsdLoss:
    """The SSD training loss of an :class:`SsdNet`: ``loss(maps, targets) -> (total, parts)``.

    Args:
        model: the network; neg_pos_ratio: hard negatives per positive (3); alpha: weight of the box term (1);
        iou_threshold: matching IoU (0.5); box_balance: weight each positive by (positives per box on
            average) / (positives of its box) in the class term, so every box weighs the same.
    """

    def __init__(self, model: SsdNet, neg_pos_ratio: float = 3.0, alpha: float = 1.0, iou_threshold: float = 0.5,
                 box_balance: bool = False) -> None:  # fmt: skip
        self.model, self.neg_pos_ratio, self.alpha, self.iou_threshold = model, neg_pos_ratio, alpha, iou_threshold
        self.box_balance = box_balance

    def __call__(self, maps: list[torch.Tensor], targets: Targets) -> tuple[torch.Tensor, dict[str, float]]:
        """(cross-entropy + alpha · smooth L1) / positives, and each part (detached floats)."""
        p = self.model.flatten(maps)
        priors, loc, conf = p["priors"], p["loc"], p["conf"]
        h, w = maps[0].shape[2] * STRIDES[0], maps[0].shape[3] * STRIDES[0]
        gt = targets.boxes / torch.tensor([w, h, w, h], dtype=targets.boxes.dtype)  # input px → normalised
        gt_index, pos = match_priors(priors, gt, targets.mask, self.iou_threshold)
        b, n = pos.shape
        labels = targets.classes.gather(1, gt_index) + 1 if targets.classes.shape[1] else gt_index
        labels = torch.where(pos, labels, torch.zeros_like(labels))  # 0: background
        ce = nnf.cross_entropy(conf.reshape(-1, conf.shape[-1]), labels.reshape(-1), reduction="none").reshape(b, n)
        n_pos = pos.sum(dim=1, keepdim=True)
        n_neg = (self.neg_pos_ratio * n_pos).clamp(max=n - 1)
        ranked = ce.detach().masked_fill(pos, -1.0)  # negatives ranked by their loss, positives last
        rank = ranked.argsort(dim=1, descending=True).argsort(dim=1)
        hard = rank < n_neg
        total_pos = n_pos.sum().clamp(min=1).float()
        if self.box_balance:
            ce = ce * _box_balance_weights(gt_index, pos, targets.mask.shape[1])
        loss_cls = ce[pos | hard].sum() / total_pos
        loss_box = loc.sum() * 0.0
        if pos.any():
            matched = gt.gather(1, gt_index[..., None].expand(b, n, 4))
            target = encode_torch(matched, priors, self.model.priors.variances)
            loss_box = nnf.smooth_l1_loss(loc[pos], target[pos], reduction="sum", beta=1.0) / total_pos
        total = loss_cls + self.alpha * loss_box
        return total, {"cls": float(loss_cls.detach()), "box": float(loss_box.detach())}


# -- export ----------------------------------------------------------------------------------------


class _Export(nn.Module):
    def __init__(self, net: SsdNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.net.inference(images)


def export_ssd(net: SsdNet, path: str | os.PathLike[str], *, input_size: tuple[int, int], class_names: Any) -> Path:
    """Write ``net`` (a copy in eval mode) as ONNX (opset 17) at ``input_size`` (W, H): images → boxes, scores."""
    import onnx

    from posekit.learn.export import OPSET

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    w, h = int(input_size[0]), int(input_size[1])
    wrapper = _Export(copy.deepcopy(net).cpu().eval())
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer warnings: shapes are fixed on purpose
        torch.onnx.export(wrapper, (torch.zeros(1, 3, h, w),), str(path), dynamo=False, opset_version=OPSET,
                          input_names=["images"], output_names=["boxes", "scores"],
                          do_constant_folding=True)  # fmt: skip
    model = onnx.load(str(path))
    meta = {"names": str(dict(enumerate(str(c) for c in class_names))), "imgsz": str([h, w]), "task": "detect",
            "batch": "1", "author": "posekit", "description": f"posekit SSD {net.size} detector",
            "background_index": "0"}  # fmt: skip
    onnx.helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def ssd_parity(net: SsdNet, path: str | os.PathLike[str], blob: np.ndarray) -> dict[str, float]:
    """Largest absolute torch (eval) vs ONNX Runtime differences on ``blob: (1, 3, H, W)``.

    Returns:
        {"max_abs": over both outputs, "scores": softmax scores, "coords_px": boxes in input px}.
    """
    from posekit.learn.runtime import create_session

    session = create_session(path, threads=1)
    ort_boxes, ort_scores = session.run(["boxes", "scores"], {session.get_inputs()[0].name: blob.astype(np.float32)})
    model = copy.deepcopy(net).cpu().eval()
    with torch.no_grad():
        boxes, scores = (t[0].numpy() for t in model.inference(torch.from_numpy(blob.astype(np.float32))))
    side = float(max(blob.shape[2:]))
    coords = float(np.abs(ort_boxes[0] - boxes).max()) * side
    score = float(np.abs(ort_scores[0] - scores).max())
    return {"max_abs": max(coords / side, score), "scores": score, "coords_px": coords}


def ssd_output_json(net: SsdNet, input_size: tuple[int, int]) -> dict[str, Any]:
    """The ``output`` section of an SSD model.json (decoded layout; the priors config is in ``arch``)."""
    w, h = int(input_size[0]), int(input_size[1])
    shapes = [(-(-h // s), -(-w // s)) for s in STRIDES]
    n = int(sum(hh * ww * a for (hh, ww), a in zip(shapes, net.priors.per_cell, strict=True)))
    return {
        "layout": SSD_LAYOUT,
        "decoded": True,
        "boxes": {"name": "boxes", "shape": [1, n, 4], "format": "xyxy", "normalized": True},
        "scores": {
            "name": "scores",
            "shape": [1, n, net.nc + 1],
            "activation": "softmax",
            "background_index": 0,
            "background": "included: column 0; class index i is column i + 1",
        },
        "priors": None,
        "variances": list(net.priors.variances),
    }
