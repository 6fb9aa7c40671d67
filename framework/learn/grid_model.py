"""Paper 003's pose network: a transformer encoder over the depth-normal grid, with an MLP head (§3.4).

- **tokens**: one per P × P patch of grid cells (each cell's normal, its centroid relative to the
  object's origin in decimetres, its occupancy; P = 1 is a token per cell, the paper's size) plus
  a learned position embedding; one per rim point (§3.3); one
  global token carrying the origin itself (the object's place in the view). The origin is the
  occupancy-weighted mean of the cell centroids, computed in the graph;
- **blocks** (§3.4): RMSNorm (Zhang & Sennrich 2019) instead of LayerNorm, multi-head attention
  whose query, key, value and output projections are low-rank factorised (``W = B A``, rank r),
  and a feed-forward layer with SiLU (Swish);
- **widened attention output** (§3.4): the encoder's tokens are pooled by an attention layer
  with ``slots`` learned queries whose outputs are concatenated, ``slots × d`` wide, so that one
  forward pass carries several object embeddings. posekit passes one object per grid and all the
  objects of a frame as one batch; the slots give the head a wider summary of each;
- **head**: an MLP to the rotation (nine numbers per class, projected onto SO(3) by SVD at
  inference as in paper 001), the translation offset from the origin, the 3-D box size and the
  category logits.

:data:`PAPER_CONFIG` is the paper's size (8 blocks, 256 units, 16 heads, ≈ 9.66 M parameters,
§4); :data:`SMALL_CONFIG` trains on a CPU in minutes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as nnf

from posekit.errors import ConfigError

__all__ = [
    "CONFIGS",
    "PAPER_CONFIG",
    "POSITION_SCALE_M",
    "SMALL_CONFIG",
    "GridNetConfig",
    "GridPoseNet",
    "LowRankAttention",
    "LowRankLinear",
    "RMSNorm",
]

#: Positions enter the network in units of this (decimetres): tableware spans a few of them.
POSITION_SCALE_M = 0.1
#: Channels of one rim point: position (3), normal (3), validity (1) (:meth:`RimFeatures.vector`).
RIM_CHANNELS = 7
RIM_POINTS = 3


@dataclass(frozen=True)
class GridNetConfig:
    """The size of a :class:`GridPoseNet`.

    Attributes:
        grid: cells per side G; patch: cells per side of one token (P × P cells, G/P per side);
        dim: token width d; depth: encoder blocks; heads: attention heads.
        rank: rank r of the factorised attention projections; ffn: feed-forward width.
        slots: learned queries of the pooling attention (its output is slots × d wide).
        dropout: dropout in the blocks and the head.
    """

    grid: int = 16
    patch: int = 2
    dim: int = 64
    depth: int = 4
    heads: int = 4
    rank: int = 16
    ffn: int = 256
    slots: int = 4
    dropout: float = 0.0

    def __post_init__(self) -> None:
        if self.dim % self.heads:
            raise ConfigError(f"GridNetConfig: dim {self.dim} is not a multiple of heads {self.heads}", field="dim")
        for name in ("grid", "patch", "dim", "depth", "heads", "rank", "ffn", "slots"):
            if getattr(self, name) < 1:
                raise ConfigError(f"GridNetConfig: expected ≥ 1, got {getattr(self, name)!r}", field=name)
        if self.grid % self.patch:
            raise ConfigError(f"GridNetConfig: grid {self.grid} is not a multiple of patch {self.patch}", field="patch")


#: The paper's network (§4, Table 1): 8 blocks of 256 units and 16 heads, ≈ 9.66 M parameters.
PAPER_CONFIG = GridNetConfig(grid=16, patch=1, dim=256, depth=8, heads=16, rank=64, ffn=1920, slots=4, dropout=0.1)
#: posekit's CPU size: the shipped model.
SMALL_CONFIG = GridNetConfig(grid=16, patch=4, dim=96, depth=4, heads=4, rank=24, ffn=256, slots=2, dropout=0.0)
CONFIGS = {"paper": PAPER_CONFIG, "small": SMALL_CONFIG}


class RMSNorm(nn.Module):
    """x / sqrt(mean(x²) + eps) · g over the last axis (no mean subtraction, no bias)."""

    def __init__(self, dim: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(dim))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.rsqrt(x.pow(2).mean(dim=-1, keepdim=True) + self.eps) * self.weight


class LowRankLinear(nn.Module):
    """y = B (A x) + b with A: d_in → r and B: r → d_out, (d_in + d_out) · r weights instead of d_in · d_out."""

    def __init__(self, d_in: int, d_out: int, rank: int) -> None:
        super().__init__()
        self.down = nn.Linear(d_in, rank, bias=False)
        self.up = nn.Linear(rank, d_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.up(self.down(x))


class LowRankAttention(nn.Module):
    """Multi-head attention with low-rank query, key, value and output projections.

    ``forward(x, context=None)``: self-attention of x (B, T, d), or queries x attending to context.
    """

    def __init__(self, dim: int, heads: int, rank: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.heads = heads
        self.q, self.k, self.v, self.o = (LowRankLinear(dim, dim, rank) for _ in range(4))
        self.dropout = dropout

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        ctx = x if context is None else context
        b, t, d = x.shape
        h = self.heads

        def split(z: torch.Tensor) -> torch.Tensor:
            return z.view(z.shape[0], z.shape[1], h, d // h).transpose(1, 2)

        q, k, v = split(self.q(x)), split(self.k(ctx)), split(self.v(ctx))
        att = torch.softmax(q @ k.transpose(-2, -1) * (d // h) ** -0.5, dim=-1)
        att = nnf.dropout(att, self.dropout, self.training)
        return self.o((att @ v).transpose(1, 2).reshape(b, t, d))


class EncoderBlock(nn.Module):
    """Pre-norm block: x + attention(RMSNorm(x)), then x + W₂ SiLU(W₁ RMSNorm(x))."""

    def __init__(self, cfg: GridNetConfig) -> None:
        super().__init__()
        self.norm1, self.norm2 = RMSNorm(cfg.dim), RMSNorm(cfg.dim)
        self.attn = LowRankAttention(cfg.dim, cfg.heads, cfg.rank, cfg.dropout)
        self.ffn = nn.Sequential(
            nn.Linear(cfg.dim, cfg.ffn), nn.SiLU(), nn.Dropout(cfg.dropout), nn.Linear(cfg.ffn, cfg.dim)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.ffn(self.norm2(x))


class GridPoseNet(nn.Module):
    """Grid (B, G, G, 7) and rim (B, 21) → rotation rows (B, C, 9), translation (B, 3) m, size (B, 3) m, logits (B, C).

    The inputs are :class:`posekit.features.grid.GridFeatures` ``tensor`` and ``rim.vector()``
    in the camera frame; the translation is the object frame's origin in the camera frame.
    """

    def __init__(self, num_classes: int, cfg: GridNetConfig = SMALL_CONFIG) -> None:
        super().__init__()
        self.cfg, self.num_classes = cfg, num_classes
        d = cfg.dim
        self.cell_embed = nn.Linear(7 * cfg.patch**2, d)
        self.rim_embed = nn.Linear(RIM_CHANNELS, d)
        self.origin_embed = nn.Linear(3, d)
        self.cell_pos = nn.Parameter(torch.zeros(1, (cfg.grid // cfg.patch) ** 2, d))
        self.rim_pos = nn.Parameter(torch.zeros(1, RIM_POINTS, d))
        self.global_token = nn.Parameter(torch.zeros(1, 1, d))
        nn.init.normal_(self.cell_pos, std=0.02)
        nn.init.normal_(self.rim_pos, std=0.02)
        self.blocks = nn.ModuleList(EncoderBlock(cfg) for _ in range(cfg.depth))
        self.norm = RMSNorm(d)
        self.queries = nn.Parameter(torch.randn(1, cfg.slots, d) * 0.02)
        self.pool = LowRankAttention(d, cfg.heads, cfg.rank)
        self.outputs = {"rotation": 9 * num_classes, "translation": 3, "size": 3, "logits": num_classes}
        width = sum(self.outputs.values())
        self.head = nn.Sequential(
            nn.Linear(cfg.slots * d, 2 * d), nn.SiLU(), nn.Dropout(cfg.dropout), nn.Linear(2 * d, width)
        )

    def arch(self) -> dict[str, object]:
        return {"name": "GridPoseNet", **asdict(self.cfg)}

    def forward(self, grid: torch.Tensor, rim: torch.Tensor) -> tuple[torch.Tensor, ...]:
        b = grid.shape[0]
        g = self.cfg.grid
        cells = grid.reshape(b, g * g, 7)
        occ = cells[..., 6:7]
        origin = (cells[..., 3:6] * occ).sum(dim=1) / occ.sum(dim=1).clamp(min=1.0)  # (B, 3) m
        rel = (cells[..., 3:6] - origin[:, None]) / POSITION_SCALE_M * occ
        feats = torch.cat([cells[..., :3], rel, occ], -1)  # (B, G², 7)
        p, n = self.cfg.patch, g // self.cfg.patch
        patches = feats.view(b, n, p, n, p, 7).permute(0, 1, 3, 2, 4, 5).reshape(b, n * n, p * p * 7)
        tokens = [self.cell_embed(patches) + self.cell_pos]
        rims = rim.reshape(b, RIM_POINTS, RIM_CHANNELS)
        valid = rims[..., 6:7]
        rim_rel = (rims[..., :3] - origin[:, None]) / POSITION_SCALE_M * valid
        tokens.append(self.rim_embed(torch.cat([rim_rel, rims[..., 3:6], valid], -1)) + self.rim_pos)
        tokens.append(self.origin_embed(origin)[:, None] + self.global_token)
        x = torch.cat(tokens, dim=1)
        for block in self.blocks:
            x = block(x)
        x = self.norm(x)
        pooled = self.pool(self.queries.expand(b, -1, -1), x).reshape(b, -1)  # (B, slots · d)
        out = self.head(pooled)
        rot, offset, size, logits = torch.split(out, list(self.outputs.values()), dim=1)
        translation = origin + offset * POSITION_SCALE_M
        return rot.view(b, self.num_classes, 9), translation, nnf.softplus(size) * POSITION_SCALE_M, logits


def parameter_count(net: nn.Module) -> int:
    """Trainable parameters."""
    return int(sum(p.numel() for p in net.parameters() if p.requires_grad))
