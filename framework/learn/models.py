"""A small one-stage, anchor-free detector in the YOLOv8 style, in pure torch (no torchvision).

Layout (described in docs, written from the YOLOv8 documentation's description, not its code):

- **backbone**: a stride-2 3×3 conv stem, then four stages of (stride-2 3×3 conv, C2f block),
  ending in SPPF (three chained 5×5 max-pools, concatenated); it yields P3, P4 and P5 at
  strides 8, 16 and 32;
- **neck**: an FPN top-down path (upsample, concat, C2f) then a PAN bottom-up path (stride-2 conv,
  concat, C2f), giving one feature map per stride;
- **head**: decoupled per level: a box branch regressing the four distances left, top, right,
  bottom from the anchor point as distributions over ``reg_max`` bins (distribution focal loss,
  DFL: the distance is the expectation of a softmax), a class branch of ``nc`` logits and, for
  the pose model, a keypoint branch of (x, y, visibility) per keypoint.

Anchor points are the cell centres ``(i + 0.5, j + 0.5)`` in stride units. A keypoint decodes as
``(anchor + 2 · raw − 0.5) · stride``.

The **heatmap keypoint head** (``keypoint_head="heatmap"``, the crop model of the second pass,
:mod:`posekit.learn.crops`) replaces the per-anchor keypoint branches: one branch on the stride-8
map gives, per cell and keypoint, a heat logit, a position (decoded as above: a vote from that
cell) and a visibility logit. The keypoint is the softmax-weighted mean of the cells' votes
(integral regression), so it is sub-pixel and learnt from local appearance; it describes the
image's one central object and every anchor carries it in the export.

:meth:`YoloNet.inference` gives the export layout of YOLOv8: ``(B, 4 + nc, N)`` with boxes as cx,
cy, w, h in input pixels and class scores after the sigmoid, plus ``3K`` rows of keypoint x, y
(px) and visibility (after the sigmoid) for the pose model: ``(B, 4 + nc + 3K, N)``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from posekit.errors import ConfigError

__all__ = [
    "KEYPOINT_HEADS",
    "PRESETS",
    "STRIDES",
    "ArchPreset",
    "YoloNet",
    "build_model",
    "count_parameters",
    "make_anchors",
]

#: The output strides of the three detection levels (P3, P4, P5).
STRIDES = (8, 16, 32)
#: Keypoint heads: per-anchor regression (YOLOv8-pose) or a stride-8 heatmap (one object per image).
KEYPOINT_HEADS = ("anchor", "heatmap")


@dataclass(frozen=True)
class ArchPreset:
    """Widths and depths of a size preset.

    Attributes:
        widths: channels of the stem and the four stages (strides 2, 4, 8, 16, 32).
        depths: bottlenecks in the C2f block of each stage (strides 4, 8, 16, 32).
        neck_depth: bottlenecks in each C2f block of the neck.
        head_width: minimum channels of the class and keypoint branches.
        box_width: channels of the box branches.
        reg_max: DFL bins per box side (distances 0 .. reg_max − 1 strides).
    """

    widths: tuple[int, int, int, int, int]
    depths: tuple[int, int, int, int]
    neck_depth: int
    head_width: int
    box_width: int
    reg_max: int = 16


#: ``nano`` trains on 2 CPU cores in minutes; ``small`` is for users with time (or a GPU).
PRESETS: dict[str, ArchPreset] = {
    "nano": ArchPreset(widths=(16, 32, 48, 96, 128), depths=(1, 1, 1, 1), neck_depth=1, head_width=32, box_width=48),
    "small": ArchPreset(widths=(32, 64, 128, 256, 384), depths=(1, 2, 2, 1), neck_depth=1, head_width=64, box_width=64),
}


class ConvBNAct(nn.Sequential):
    """Conv (no bias) → BatchNorm → SiLU, 'same' padding."""

    def __init__(self, c_in: int, c_out: int, k: int = 1, s: int = 1) -> None:
        super().__init__(
            nn.Conv2d(c_in, c_out, k, s, k // 2, bias=False),
            nn.BatchNorm2d(c_out, eps=1e-3, momentum=0.1),
            nn.SiLU(inplace=True),
        )


class Bottleneck(nn.Module):
    """Two 3×3 convs with an optional residual connection."""

    def __init__(self, c: int, shortcut: bool = True) -> None:
        super().__init__()
        self.cv1 = ConvBNAct(c, c, 3)
        self.cv2 = ConvBNAct(c, c, 3)
        self.add = shortcut

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C2f(nn.Module):
    """CSP block: a 1×1 conv split in two halves, n bottlenecks chained on the second, every
    intermediate output concatenated and fused by a 1×1 conv (the gradient takes many paths)."""

    def __init__(self, c_in: int, c_out: int, n: int = 1, shortcut: bool = True) -> None:
        super().__init__()
        self.hidden = c_out // 2
        self.cv1 = ConvBNAct(c_in, 2 * self.hidden, 1)
        self.blocks = nn.ModuleList(Bottleneck(self.hidden, shortcut) for _ in range(n))
        self.cv2 = ConvBNAct((2 + n) * self.hidden, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = list(self.cv1(x).split((self.hidden, self.hidden), dim=1))
        for block in self.blocks:
            y.append(block(y[-1]))
        return self.cv2(torch.cat(y, dim=1))


class SPPF(nn.Module):
    """Spatial pyramid pooling, fast: three chained k×k max-pools (receptive fields k, 2k−1, 3k−2)."""

    def __init__(self, c_in: int, c_out: int, k: int = 5) -> None:
        super().__init__()
        hidden = c_in // 2
        self.cv1 = ConvBNAct(c_in, hidden, 1)
        self.pool = nn.MaxPool2d(k, 1, k // 2)
        self.cv2 = ConvBNAct(4 * hidden, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = [self.cv1(x)]
        for _ in range(3):
            y.append(self.pool(y[-1]))
        return self.cv2(torch.cat(y, dim=1))


class Backbone(nn.Module):
    """Stem and four (stride-2 conv, C2f) stages, SPPF at the end; returns (P3, P4, P5)."""

    def __init__(self, preset: ArchPreset) -> None:
        super().__init__()
        w, d = preset.widths, preset.depths
        self.stem = ConvBNAct(3, w[0], 3, 2)
        self.stage2 = nn.Sequential(ConvBNAct(w[0], w[1], 3, 2), C2f(w[1], w[1], d[0]))
        self.stage3 = nn.Sequential(ConvBNAct(w[1], w[2], 3, 2), C2f(w[2], w[2], d[1]))
        self.stage4 = nn.Sequential(ConvBNAct(w[2], w[3], 3, 2), C2f(w[3], w[3], d[2]))
        self.stage5 = nn.Sequential(ConvBNAct(w[3], w[4], 3, 2), C2f(w[4], w[4], d[3]), SPPF(w[4], w[4]))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        p3 = self.stage3(self.stage2(self.stem(x)))
        p4 = self.stage4(p3)
        return p3, p4, self.stage5(p4)


class Neck(nn.Module):
    """FPN (top-down) then PAN (bottom-up) over (P3, P4, P5); the channels stay those of the backbone."""

    def __init__(self, preset: ArchPreset) -> None:
        super().__init__()
        _, _, c3, c4, c5 = preset.widths
        n = preset.neck_depth
        self.up = nn.Upsample(scale_factor=2.0, mode="nearest")
        self.top4 = C2f(c5 + c4, c4, n, shortcut=False)
        self.top3 = C2f(c4 + c3, c3, n, shortcut=False)
        self.down3 = ConvBNAct(c3, c3, 3, 2)
        self.bottom4 = C2f(c3 + c4, c4, n, shortcut=False)
        self.down4 = ConvBNAct(c4, c4, 3, 2)
        self.bottom5 = C2f(c4 + c5, c5, n, shortcut=False)

    def forward(self, feats: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> list[torch.Tensor]:
        p3, p4, p5 = feats
        t4 = self.top4(torch.cat([self.up(p5), p4], dim=1))
        n3 = self.top3(torch.cat([self.up(t4), p3], dim=1))
        n4 = self.bottom4(torch.cat([self.down3(n3), t4], dim=1))
        n5 = self.bottom5(torch.cat([self.down4(n4), p5], dim=1))
        return [n3, n4, n5]


def _branch(c_in: int, hidden: int, c_out: int) -> nn.Sequential:
    """Two 3×3 ConvBNAct then a 1×1 conv with bias: one head branch of one level."""
    return nn.Sequential(ConvBNAct(c_in, hidden, 3), ConvBNAct(hidden, hidden, 3), nn.Conv2d(hidden, c_out, 1))


def make_anchors(shapes: list[tuple[int, int]], strides: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """Anchor points of every level, row-major per level, levels concatenated.

    Args:
        shapes: (H_l, W_l) of each level's feature map.
        strides: the stride of each level.

    Returns:
        anchors: (N, 2) x, y in stride units (cell centres); stride_per_anchor: (N, 1).
    """
    points, stride_list = [], []
    for (h, w), s in zip(shapes, strides, strict=True):
        ys = torch.arange(h, dtype=torch.float32) + 0.5
        xs = torch.arange(w, dtype=torch.float32) + 0.5
        gy, gx = torch.meshgrid(ys, xs, indexing="ij")
        points.append(torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=1))
        stride_list.append(torch.full((h * w, 1), float(s)))
    return torch.cat(points), torch.cat(stride_list)


class YoloNet(nn.Module):
    """Backbone, neck and decoupled heads; ``num_keypoints > 0`` adds the keypoint head (pose model).

    Args:
        num_classes: nc ≥ 1.
        size: a key of :data:`PRESETS`.
        num_keypoints: K (0: a plain detector).
    """

    bins: torch.Tensor  # the DFL bin values 0 .. reg_max − 1 (a buffer)

    def __init__(
        self, num_classes: int, size: str = "nano", num_keypoints: int = 0, keypoint_head: str = "anchor"
    ) -> None:
        super().__init__()
        if keypoint_head not in KEYPOINT_HEADS:
            raise ConfigError(f"keypoint_head: expected one of {list(KEYPOINT_HEADS)}, got {keypoint_head!r}",
                              field="keypoint_head")  # fmt: skip
        self.keypoint_head = keypoint_head
        #: the mirror symmetry of the keypoint layout (:func:`posekit.geometry.keypoints.keypoint_mirror`):
        #: the heatmap loss takes each image's cheaper labelling, predictions are relabelled by winding
        self.keypoint_mirror: Any = None
        #: sharpness of the heat softmax that weighs the cells' votes: 1 in training; the export's is
        #: chosen on the validation crops (a sharper weighting trusts the cells nearest the point)
        self.heat_temperature = 1.0
        if size not in PRESETS:
            raise ConfigError(f"unknown size preset {size!r}; known: {', '.join(PRESETS)}", field="size")
        if num_classes < 1 or num_keypoints < 0:
            raise ConfigError(f"need nc ≥ 1 and K ≥ 0, got nc = {num_classes}, K = {num_keypoints}", field="model")
        self.preset = PRESETS[size]
        self.size = size
        self.nc, self.nk = int(num_classes), int(num_keypoints)
        self.reg_max = self.preset.reg_max
        self.backbone = Backbone(self.preset)
        self.neck = Neck(self.preset)
        chans = self.preset.widths[2:]
        c_box = self.preset.box_width
        c_cls = max(self.preset.head_width, chans[0] // 2, min(self.nc, 100))
        self.box_head = nn.ModuleList(_branch(c, c_box, 4 * self.reg_max) for c in chans)
        self.cls_head = nn.ModuleList(_branch(c, c_cls, self.nc) for c in chans)
        if self.nk and keypoint_head == "heatmap":
            self.heat_head = _branch(chans[0], max(self.preset.head_width, 4 * self.nk), 4 * self.nk)
        elif self.nk:
            c_kpt = max(self.preset.head_width, chans[0] // 4, 3 * self.nk)
            self.kpt_head = nn.ModuleList(_branch(c, c_kpt, 3 * self.nk) for c in chans)
        self.register_buffer("bins", torch.arange(self.reg_max, dtype=torch.float32), persistent=False)
        self.reset_head_bias(640)

    def reset_head_bias(self, imgsz: int) -> None:
        """Prior biases: box logits 1, class logits for about 5 objects per image of ``imgsz``² px."""
        for box, cls, s in zip(self.box_head, self.cls_head, STRIDES, strict=True):
            nn.init.constant_(box[-1].bias, 1.0)  # type: ignore[index]
            nn.init.constant_(cls[-1].bias, math.log(5.0 / self.nc / (imgsz / s) ** 2))  # type: ignore[index]

    def arch(self) -> dict[str, object]:
        """The architecture as JSON (for model.json)."""
        out = {"family": "posekit-yolo", "size": self.size, "strides": list(STRIDES), **asdict(self.preset)}
        if self.nk:
            out["keypoint_head"] = self.keypoint_head
        if self.heatmap:
            out["heat_temperature"] = self.heat_temperature
        return out

    @property
    def heatmap(self) -> bool:
        return bool(self.nk) and self.keypoint_head == "heatmap"

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Raw per-level maps ``(B, 4·reg_max + nc + 3K, H_l, W_l)``: DFL logits, class logits, keypoints;
        with the heatmap head the levels have no keypoint rows and a last map ``(B, 4K, H_0, W_0)`` follows."""
        feats = self.neck(self.backbone(x))
        out = []
        for i, f in enumerate(feats):
            parts = [self.box_head[i](f), self.cls_head[i](f)]
            if self.nk and not self.heatmap:
                parts.append(self.kpt_head[i](f))
            out.append(torch.cat(parts, dim=1))
        if self.heatmap:
            out.append(self.heat_head(feats[0]))
        return out

    def flatten(self, maps: list[torch.Tensor]) -> dict[str, torch.Tensor]:
        """The per-level maps as per-anchor tensors (for the loss and the decoder).

        Returns:
            dist: (B, N, 4, reg_max) DFL logits; cls: (B, N, nc) logits; kpt: (B, N, K, 3) raw
            (only for the pose model); anchors: (N, 2) stride units; strides: (N, 1).
        """
        b = maps[0].shape[0]
        heat = maps[3] if self.heatmap else None
        maps = maps[:3]
        flat = torch.cat([m.flatten(2) for m in maps], dim=2).transpose(1, 2)  # (B, N, C)
        anchors, strides = make_anchors([(int(m.shape[2]), int(m.shape[3])) for m in maps], STRIDES)
        r4 = 4 * self.reg_max
        out = {
            "dist": flat[..., :r4].reshape(b, -1, 4, self.reg_max),
            "cls": flat[..., r4 : r4 + self.nc],
            "anchors": anchors.to(flat.device),
            "strides": strides.to(flat.device),
        }
        if heat is not None:
            out |= self._flatten_heat(heat)
        elif self.nk:
            out["kpt"] = flat[..., r4 + self.nc :].reshape(b, -1, self.nk, 3)
        return out

    def _flatten_heat(self, heat: torch.Tensor) -> dict[str, torch.Tensor]:
        """The heatmap head's map (B, 4K, H, W) as per-cell tensors and the aggregated keypoints.

        Returns:
            heat: (B, K, M) logits over the M = H·W cells; heat_xy: (B, K, M, 2) each cell's vote
            (input px); heat_cells: (M, 2) cell centres (input px); kpt_agg: (B, K, 3) keypoint
            x, y (px) and visibility logit, the softmax-weighted means over the cells.
        """
        b, _, h, w = heat.shape
        k, s = self.nk, STRIDES[0]
        cells, _ = make_anchors([(int(h), int(w))], (s,))
        cells = cells.to(heat.device)
        flat = heat.flatten(2)  # (B, 4K, M)
        logits = flat[:, :k]
        raw = flat[:, k : 3 * k].reshape(b, k, 2, -1).transpose(2, 3)  # (B, K, M, 2)
        xy = (cells + 2.0 * raw - 0.5) * s
        vis = flat[:, 3 * k :]
        weight = (logits * self.heat_temperature).softmax(dim=-1)
        agg = torch.cat([(weight[..., None] * xy).sum(2), (weight * vis).sum(2, keepdim=True)], dim=-1)
        return {"heat": logits, "heat_xy": xy, "heat_cells": cells * s - 0.5, "kpt_agg": agg}

    def decode_ltrb(self, dist: torch.Tensor) -> torch.Tensor:
        """DFL logits (B, N, 4, reg_max) → expected distances (B, N, 4) in stride units."""
        return dist.softmax(dim=-1) @ self.bins

    def inference(self, x: torch.Tensor) -> torch.Tensor:
        """The export layout: (B, 4 + nc [+ 3K], N); boxes cx, cy, w, h and keypoints in input px."""
        p = self.flatten(self.forward(x))
        ltrb = self.decode_ltrb(p["dist"])
        a, s = p["anchors"], p["strides"]
        lt, rb = ltrb[..., :2], ltrb[..., 2:]
        centre = (a + (rb - lt) / 2) * s
        wh = (lt + rb) * s
        parts = [centre, wh, p["cls"].sigmoid()]
        if self.heatmap:
            agg = p["kpt_agg"]  # (B, K, 3): the same keypoints on every anchor
            kp = torch.cat([agg[..., :2], agg[..., 2:].sigmoid()], dim=-1).flatten(1)
            parts.append(kp[:, None, :].expand(-1, a.shape[0], -1))
        elif self.nk:
            k = p["kpt"]
            xy = (a[:, None, :] + 2.0 * k[..., :2] - 0.5) * s[:, None, :]
            parts.append(torch.cat([xy, k[..., 2:].sigmoid()], dim=-1).flatten(2))
        return torch.cat(parts, dim=-1).transpose(1, 2)


class ExportWrapper(nn.Module):
    """The module traced for ONNX: its forward is :meth:`YoloNet.inference`."""

    def __init__(self, net: YoloNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net.inference(images)


def build_model(
    num_classes: int, size: str = "nano", num_keypoints: int = 0, *, seed: int = 0, keypoint_head: str = "anchor"
) -> YoloNet:
    """A freshly initialised :class:`YoloNet`, the weights a function of ``seed`` alone."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return YoloNet(num_classes, size, num_keypoints, keypoint_head)


def count_parameters(model: nn.Module) -> int:
    """Number of parameters (weights and biases; BatchNorm statistics are buffers, not counted)."""
    return sum(p.numel() for p in model.parameters())
