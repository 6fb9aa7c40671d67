"""Assignment and losses of the YOLO-style detector (:mod:`posekit.learn.models`).

**Assignment: task-aligned (TOOD, as YOLOv8 describes it).** For each ground-truth box, the
candidate anchors are those whose centre lies inside it. Each candidate gets the alignment
``t = s^α · u^β``, with ``s`` the predicted score of the box's class and ``u`` the IoU of the
predicted box with it; the ``top_k`` candidates by ``t`` are positives. An anchor claimed by
several boxes keeps the one it overlaps most. The soft class target of a positive is ``t``
normalised per box so that its best anchor gets that anchor's IoU. Everything is batched over
(image, box, anchor) with padded boxes.

**Losses.** Class: binary cross-entropy against the soft targets, summed and divided by the
sum of the targets. Box: (1 − CIoU) on positives, weighted by their target score. DFL: the
cross-entropy of the two bins around each true distance, weighted by linear interpolation.
Keypoints (pose model): an OKS-style term ``1 − exp(−d² / (8 σ² · area))`` on labelled keypoints
of positives (d in px, area of the true box), and a BCE of the visibility logit against
"labelled"; optionally an L1 term ``(|dx| + |dy|) / √area``, whose pull does not fade with the
distance as the OKS term's does (a keypoint far off, e.g. at the wrong corner, still moves).
With the heatmap keypoint head (one central object per image: the target whose box centre is
nearest the image centre) the keypoint terms are: the L1 term on the aggregated keypoints; the
cross-entropy of the heat softmax against a Gaussian of σ = one cell around the true point, plus
the L1 of the cells' votes weighted by that Gaussian (``heat`` gain); and the visibility BCE.
The total is the gain-weighted sum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.nn import functional as nnf

from posekit.learn.models import YoloNet

__all__ = ["LossConfig", "Targets", "YoloLoss", "bbox_ciou", "task_aligned_assign"]

_EPS = 1e-9


@dataclass(frozen=True)
class LossConfig:
    """Gains and assigner settings (YOLOv8's published defaults where it has them).

    Attributes:
        box, cls, dfl, kpt, kobj: loss gains.
        top_k, alpha, beta: task-aligned assigner (candidates per box, score and IoU exponents).
        kpt_sigma: σ of the OKS-style keypoint term, as a fraction of √area of the box.
        kpt_l1: gain of the L1 keypoint term (0: off, YOLOv8's loss).
        heat: gain of the heatmap terms (heatmap keypoint head only).
        ssd_box_balance: SSD only: each ground-truth box's positives share one box's weight in the
            class term, so thin and small boxes (few matched priors) count as much as large ones.
    """

    box: float = 7.5
    cls: float = 0.5
    dfl: float = 1.5
    kpt: float = 12.0
    kobj: float = 1.0
    top_k: int = 10
    alpha: float = 0.5
    beta: float = 6.0
    kpt_sigma: float = 0.1
    kpt_l1: float = 0.0
    heat: float = 1.0
    ssd_box_balance: bool = False


@dataclass
class Targets:
    """Padded ground truth of a batch.

    Attributes:
        boxes: (B, M, 4) xyxy in input px; classes: (B, M) int64; mask: (B, M) bool (real boxes);
        keypoints: (B, M, K, 3) x, y in px and visibility (> 0: labelled), or None.
    """

    boxes: torch.Tensor
    classes: torch.Tensor
    mask: torch.Tensor
    keypoints: torch.Tensor | None = None


def _iou_parts(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(IoU, widths and heights of a, of b) for boxes xyxy broadcast together."""
    wa, ha = (a[..., 2] - a[..., 0]).clamp(min=0), (a[..., 3] - a[..., 1]).clamp(min=0)
    wb, hb = (b[..., 2] - b[..., 0]).clamp(min=0), (b[..., 3] - b[..., 1]).clamp(min=0)
    iw = (torch.minimum(a[..., 2], b[..., 2]) - torch.maximum(a[..., 0], b[..., 0])).clamp(min=0)
    ih = (torch.minimum(a[..., 3], b[..., 3]) - torch.maximum(a[..., 1], b[..., 1])).clamp(min=0)
    inter = iw * ih
    union = wa * ha + wb * hb - inter + _EPS
    return inter / union, torch.stack([wa, ha], -1), torch.stack([wb, hb], -1)


def bbox_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of boxes xyxy ``a: (..., 4)`` and ``b: (..., 4)`` (broadcast)."""
    return _iou_parts(a, b)[0]


def bbox_ciou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Complete IoU (Zheng et al. 2020): IoU − centre distance² / enclosing diagonal² − α·v."""
    iou, wha, whb = _iou_parts(a, b)
    cw = torch.maximum(a[..., 2], b[..., 2]) - torch.minimum(a[..., 0], b[..., 0])
    ch = torch.maximum(a[..., 3], b[..., 3]) - torch.minimum(a[..., 1], b[..., 1])
    c2 = cw**2 + ch**2 + _EPS
    centre_a = (a[..., :2] + a[..., 2:]) / 2
    centre_b = (b[..., :2] + b[..., 2:]) / 2
    rho2 = ((centre_a - centre_b) ** 2).sum(-1)
    aspect_a = torch.atan(wha[..., 0] / (wha[..., 1] + _EPS))
    aspect_b = torch.atan(whb[..., 0] / (whb[..., 1] + _EPS))
    v = (4 / math.pi**2) * (aspect_b - aspect_a) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + 1.0).clamp(min=1e-7)  # 1 + eps rounds to 1 in float32: clamp instead
    return iou - (rho2 / c2 + v * alpha)


@torch.no_grad()
def task_aligned_assign(
    scores: torch.Tensor,
    pred_boxes: torch.Tensor,
    anchors_px: torch.Tensor,
    targets: Targets,
    cfg: LossConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Task-aligned assignment of anchors to ground-truth boxes.

    Args:
        scores: (B, N, nc) predicted class probabilities (after the sigmoid).
        pred_boxes: (B, N, 4) predicted boxes xyxy px.
        anchors_px: (N, 2) anchor points in px.
        targets: the padded ground truth (M boxes per image).

    Returns:
        gt_index: (B, N) index of the box each anchor is assigned to (0 where background);
        fg: (B, N) bool positives; target_scores: (B, N, nc) soft class targets;
        target_boxes: (B, N, 4) xyxy px of the assigned boxes.
    """
    b, n, nc = scores.shape
    m = targets.boxes.shape[1]
    if m == 0:
        return (torch.zeros(b, n, dtype=torch.long), torch.zeros(b, n, dtype=torch.bool),
                torch.zeros_like(scores), torch.zeros_like(pred_boxes))  # fmt: skip
    gt = targets.boxes  # (B, M, 4)
    lt = anchors_px[None, None] - gt[..., None, :2]
    rb = gt[..., None, 2:] - anchors_px[None, None]
    inside = (torch.cat([lt, rb], dim=-1).amin(dim=-1) > _EPS) & targets.mask[..., None]  # (B, M, N)
    iou = bbox_iou(gt[:, :, None, :], pred_boxes[:, None, :, :]).clamp(min=0) * inside
    cls_score = scores.transpose(1, 2).gather(1, targets.classes.clamp(min=0)[..., None].expand(b, m, n))
    align = cls_score.pow(cfg.alpha) * iou.pow(cfg.beta) * inside
    k = min(cfg.top_k, n)
    top = align.topk(k, dim=-1).indices  # (B, M, k)
    chosen = torch.zeros_like(align, dtype=torch.bool).scatter_(-1, top, True) & inside & (align > 0)
    # An anchor claimed by several boxes keeps the one it overlaps most.
    multi = chosen.sum(dim=1, keepdim=True) > 1
    best = nnf.one_hot((iou * chosen).argmax(dim=1), m).transpose(1, 2).bool()
    chosen = torch.where(multi, best & chosen, chosen)
    fg = chosen.any(dim=1)
    gt_index = chosen.float().argmax(dim=1)  # (B, N)
    align = align * chosen
    norm = align * (iou * chosen).amax(dim=-1, keepdim=True) / (align.amax(dim=-1, keepdim=True) + _EPS)
    weight = norm.amax(dim=1)  # (B, N)
    tgt_cls = targets.classes.gather(1, gt_index).clamp(min=0)
    target_scores = nnf.one_hot(tgt_cls, nc).float() * (weight * fg)[..., None]
    target_boxes = gt.gather(1, gt_index[..., None].expand(b, n, 4))
    return gt_index, fg, target_scores, target_boxes


class YoloLoss:
    """The training loss of a :class:`YoloNet`: ``loss(maps, targets) -> (total, parts)``."""

    def __init__(self, model: YoloNet, cfg: LossConfig | None = None) -> None:
        self.model = model
        self.cfg = cfg or LossConfig()

    def __call__(self, maps: list[torch.Tensor], targets: Targets) -> tuple[torch.Tensor, dict[str, float]]:
        """The gain-weighted total (scalar, per image) and each part (detached floats)."""
        net, cfg = self.model, self.cfg
        p = net.flatten(maps)
        anchors, strides = p["anchors"], p["strides"]
        ltrb = net.decode_ltrb(p["dist"])  # (B, N, 4) stride units
        pred_boxes = torch.cat([anchors - ltrb[..., :2], anchors + ltrb[..., 2:]], dim=-1) * strides
        gt_index, fg, target_scores, target_boxes = task_aligned_assign(
            p["cls"].detach().sigmoid(), pred_boxes.detach(), anchors * strides, targets, cfg
        )
        norm = target_scores.sum().clamp(min=1.0)
        loss_cls = nnf.binary_cross_entropy_with_logits(p["cls"], target_scores, reduction="sum") / norm
        parts = {"cls": loss_cls}
        zero = p["cls"].sum() * 0.0
        parts["box"], parts["dfl"] = zero, zero
        if fg.any():
            weight = target_scores.sum(-1)[fg]
            ciou = bbox_ciou(pred_boxes[fg], target_boxes[fg])
            parts["box"] = ((1.0 - ciou) * weight).sum() / norm
            b, n = fg.shape
            anchor_px = (anchors * strides)[None].expand(b, n, 2)[fg]
            stride = strides[None].expand(b, n, 1)[fg]
            dfl = self._dfl(p["dist"][fg], anchor_px, target_boxes[fg], stride)
            parts["dfl"] = (dfl * weight).sum() / norm
        total = cfg.cls * parts["cls"] + cfg.box * parts["box"] + cfg.dfl * parts["dfl"]
        if net.heatmap and targets.keypoints is not None:
            parts["heat"], parts["kpt_l1"], parts["kobj"] = self._heat_keypoints(p, targets)
            total = total + cfg.heat * parts["heat"] + cfg.kpt_l1 * parts["kpt_l1"] + cfg.kobj * parts["kobj"]
        elif net.nk and targets.keypoints is not None:
            parts["kpt"], parts["kobj"], l1 = self._keypoints(p, gt_index, fg, targets)
            total = total + cfg.kpt * parts["kpt"] + cfg.kobj * parts["kobj"]
            if cfg.kpt_l1 > 0:
                parts["kpt_l1"] = l1
                total = total + cfg.kpt_l1 * l1
        return total, {k: float(v.detach()) for k, v in parts.items()}

    def _dfl(
        self, dist: torch.Tensor, anchor_px: torch.Tensor, box: torch.Tensor, stride: torch.Tensor
    ) -> torch.Tensor:
        """DFL per positive: dist (P, 4, R) logits; anchor_px (P, 2); box (P, 4) xyxy px; stride (P, 1)."""
        r = self.model.reg_max
        target = torch.cat([anchor_px - box[:, :2], box[:, 2:] - anchor_px], dim=-1) / stride
        target = target.clamp(0, r - 1 - 0.01)
        left = target.long()
        w_right = target - left
        logp = dist.log_softmax(dim=-1)
        lo = logp.gather(-1, left[..., None])[..., 0]
        hi = logp.gather(-1, (left + 1)[..., None])[..., 0]
        return -(lo * (1 - w_right) + hi * w_right).mean(dim=-1)

    def _heat_keypoints(self, p: dict[str, torch.Tensor], targets: Targets) -> tuple[torch.Tensor, ...]:
        """(heatmap CE + vote L1, aggregated L1, visibility BCE) of each image's central target."""
        assert targets.keypoints is not None
        cells = p["heat_cells"]  # (M, 2) px
        size = cells.max(dim=0).values + cells.min(dim=0).values  # twice the image centre
        centre = 0.5 * (targets.boxes[..., :2] + targets.boxes[..., 2:])  # (B, M_gt, 2)
        dist = ((centre - 0.5 * size) ** 2).sum(-1).masked_fill(~targets.mask, float("inf"))
        pick = dist.argmin(dim=1)  # (B,)
        has = targets.mask.any(dim=1)
        rows = torch.arange(len(pick))
        gt = targets.keypoints[rows, pick]  # (B, K, 3)
        box = targets.boxes[rows, pick]
        root_area = ((box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1])).clamp(min=1.0).sqrt()[:, None]
        agg = p["kpt_agg"]
        mirror = getattr(self.model, "keypoint_mirror", None)
        if mirror is not None:  # a mirror-symmetric layout: train each image on its cheaper labelling
            swapped = gt[:, list(mirror.permutation)]

            def cost(t: torch.Tensor) -> torch.Tensor:
                return ((agg[..., :2] - t[..., :2]).abs().sum(-1) * (t[..., 2] > 0)).sum(-1)

            gt = torch.where((cost(swapped) < cost(gt)).detach()[:, None, None], swapped, gt)
        labelled = (gt[..., 2] > 0).float() * has[:, None].float()  # (B, K)
        n = labelled.sum().clamp(min=1.0)
        l1 = ((agg[..., :2] - gt[..., :2]).abs().sum(-1) / root_area * labelled).sum() / n
        stride = float(cells[1, 0] - cells[0, 0]) if len(cells) > 1 else 1.0
        d2 = ((cells[None, None] - gt[..., None, :2]) ** 2).sum(-1)  # (B, K, M)
        q = torch.softmax(-d2 / (2.0 * stride**2), dim=-1)  # a Gaussian of σ = one cell, normalised
        ce = -(q * p["heat"].log_softmax(dim=-1)).sum(-1)
        votes = ((p["heat_xy"] - gt[..., None, :2]).abs().sum(-1) / stride * q).sum(-1)
        heat = ((ce + votes) * labelled).sum() / n
        vis = nnf.binary_cross_entropy_with_logits(agg[..., 2], labelled, reduction="none")
        vis = (vis * has[:, None].float()).sum() / (has.sum() * labelled.shape[1]).clamp(min=1)
        return heat, l1, vis

    def _keypoints(
        self, p: dict[str, torch.Tensor], gt_index: torch.Tensor, fg: torch.Tensor, targets: Targets
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(OKS-style location loss, visibility BCE, L1 location loss) over the positives' keypoints."""
        assert targets.keypoints is not None
        b, n = gt_index.shape
        kp = targets.keypoints  # (B, M, K, 3)
        k = kp.shape[2]
        tgt = kp.gather(1, gt_index[..., None, None].expand(b, n, k, 3))[fg]  # (P, K, 3)
        if tgt.shape[0] == 0:
            zero = p["kpt"].sum() * 0.0
            return zero, zero, zero
        box = targets.boxes.gather(1, gt_index[..., None].expand(b, n, 4))[fg]
        anchors = p["anchors"][None].expand(b, n, 2)[fg]
        strides = p["strides"][None].expand(b, n, 1)[fg]
        raw = p["kpt"][fg]  # (P, K, 3)
        xy = (anchors[:, None] + 2.0 * raw[..., :2] - 0.5) * strides[:, None]
        labelled = (tgt[..., 2] > 0).float()
        area = ((box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1])).clamp(min=1.0)
        d2 = ((xy - tgt[..., :2]) ** 2).sum(-1)
        e = d2 / (8.0 * self.cfg.kpt_sigma**2 * area[:, None])
        oks = ((1.0 - torch.exp(-e)) * labelled).sum(-1) / labelled.sum(-1).clamp(min=1.0)
        vis = nnf.binary_cross_entropy_with_logits(raw[..., 2], labelled)
        l1 = ((xy - tgt[..., :2]).abs().sum(-1) / area[:, None].sqrt() * labelled).sum(-1)
        l1 = l1 / labelled.sum(-1).clamp(min=1.0)
        return oks.mean(), vis, l1.mean()
