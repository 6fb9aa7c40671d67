"""Training samples of paper 003's grid network: grid features of the instances of synthetic frames.

Each frame of a scenario (``tableware`` by default: its table, clutter, residue, the L515's
noise and dropouts, 0.3–1.2 m) gives one sample per instance that is visible enough and has
depth: the grid tensor and the rim vector (:mod:`posekit.features.grid`) of its visible mask,
with its class, rotation, translation and box size. Paper 003 §4's augmentations come in two
places: the masks are grown or shrunk by a pixel or two (SAM's masks overshoot, §4), and each
instance is also featurised once more on depth with extra noise; the random grid masking is
applied per batch by the trainer (:func:`mask_cells`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from posekit.errors import InputError
from posekit.features.grid import grid_features

__all__ = ["GridDataConfig", "GridSamples", "mask_cells", "render_grid_samples"]


@dataclass(frozen=True)
class GridDataConfig:
    """How the samples are made.

    Attributes:
        scenario: the synthetic scenario; grid: cells per side.
        min_visible: smallest visible fraction of an instance; min_points: fewest mask pixels with depth.
        mask_jitter_px: masks are dilated or eroded by up to this many pixels.
        extra_noise_m: σ of the depth noise of the second copy of each instance, m (0: no copy).
    """

    scenario: str = "tableware"
    grid: int = 16
    min_visible: float = 0.3
    min_points: int = 60
    mask_jitter_px: int = 2
    extra_noise_m: float = 0.003


@dataclass(frozen=True)
class GridSamples:
    """Arrays of N samples: grids (N, G, G, 7) f32, rims (N, 21) f32, classes (N,) int64,
    rotations (N, 3, 3) f32, translations (N, 3) f32 m, sizes (N, 3) f32 m, frames (N,) int64 (source frame)."""

    grids: np.ndarray
    rims: np.ndarray
    classes: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    sizes: np.ndarray
    frames: np.ndarray

    def __len__(self) -> int:
        return len(self.classes)

    def subset(self, index: np.ndarray) -> GridSamples:
        return GridSamples(**{k: v[index] for k, v in asdict(self).items()})

    @staticmethod
    def concatenate(parts: list[GridSamples], grid: int) -> GridSamples:
        if not parts:
            return GridSamples(np.zeros((0, grid, grid, 7), np.float32), np.zeros((0, 21), np.float32),
                               np.zeros(0, np.int64), np.zeros((0, 3, 3), np.float32), np.zeros((0, 3), np.float32),
                               np.zeros((0, 3), np.float32), np.zeros(0, np.int64))  # fmt: skip
        return GridSamples(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in asdict(parts[0])})


def _jitter_mask(mask: np.ndarray, rng: np.random.Generator, max_px: int) -> np.ndarray:
    """The mask grown (k > 0) or shrunk (k < 0) by |k| ≤ max_px pixels, k uniform."""
    k = int(rng.integers(-max_px, max_px + 1)) if max_px > 0 else 0
    if k == 0:
        return mask
    kernel = np.ones((2 * abs(k) + 1,) * 2, np.uint8)
    op = cv2.dilate if k > 0 else cv2.erode
    return op(mask.astype(np.uint8), kernel).astype(bool)


def _frame_samples(synth: Any, frame_index: int, cfg: GridDataConfig, class_of: dict[int, int]) -> list[tuple]:
    """(grid, rim, class, R, t, size, frame) of every usable instance of one frame (scene ``frame_index``, image 0)."""
    rendered = synth.render(frame_index, 0)
    frame = rendered.frame
    rng = np.random.default_rng([synth.seed, frame_index, 7])
    depth = frame.depth
    noisy = None
    if cfg.extra_noise_m > 0:
        noisy = np.where(depth > 0, depth + rng.normal(0.0, cfg.extra_noise_m, depth.shape), 0.0).astype(np.float32)
    out = []
    for g in frame.gt:
        if (g.visib_fract or 0.0) < cfg.min_visible or g.mask_visib is None or g.obj_id not in class_of:
            continue
        model = synth.models[g.obj_id]
        for source in [depth] + ([noisy] if noisy is not None else []):
            mask = _jitter_mask(g.mask_visib, rng, cfg.mask_jitter_px)
            if int((mask & (source > 0)).sum()) < cfg.min_points:
                continue
            try:
                feats = grid_features(source, mask, frame.intrinsics, grid=cfg.grid)
            except InputError:
                continue
            assert feats.rim is not None
            out.append((feats.tensor, feats.rim.vector(), class_of[g.obj_id], g.cam_from_obj[:3, :3],
                        g.cam_from_obj[:3, 3], model.bbox_size, frame_index))  # fmt: skip
    return out


def _render_range(args: tuple[GridDataConfig, int, int, int, list[int]]) -> GridSamples:
    cfg, seed, start, stop, obj_ids = args
    from posekit.datasets.synth import Synthesizer

    synth = Synthesizer(cfg.scenario, seed=seed)
    class_of = {o: k for k, o in enumerate(obj_ids)}
    rows = [r for i in range(start, stop) for r in _frame_samples(synth, i, cfg, class_of)]
    if not rows:
        return GridSamples.concatenate([], cfg.grid)
    cols = list(zip(*rows, strict=True))
    return GridSamples(
        grids=np.stack(cols[0]).astype(np.float32),
        rims=np.stack(cols[1]).astype(np.float32),
        classes=np.array(cols[2], dtype=np.int64),
        rotations=np.stack(cols[3]).astype(np.float32),
        translations=np.stack(cols[4]).astype(np.float32),
        sizes=np.stack(cols[5]).astype(np.float32),
        frames=np.array(cols[6], dtype=np.int64),
    )


def render_grid_samples(
    cfg: GridDataConfig,
    *,
    seed: int,
    frames: int,
    obj_ids: list[int],
    workers: int = 1,
    on_chunk: Callable[[int], None] | None = None,
    chunk: int = 20,
) -> GridSamples:
    """The samples of frames ``0 .. frames − 1`` of ``Synthesizer(cfg.scenario, seed=seed)``.

    Args:
        obj_ids: the classes, in class-index order (other objects are skipped).
        workers: processes (spawned: Open3D's renderer does not survive a fork); on_chunk: called
            with the frames done after each chunk of ``chunk`` frames.
    """
    jobs = [(cfg, seed, i, min(i + chunk, frames), list(obj_ids)) for i in range(0, frames, chunk)]
    parts: list[GridSamples] = []
    if workers > 1 and len(jobs) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            for job, part in zip(jobs, pool.map(_render_range, jobs), strict=True):
                parts.append(part)
                if on_chunk:
                    on_chunk(job[3] - job[2])
    else:
        for job in jobs:
            parts.append(_render_range(job))
            if on_chunk:
                on_chunk(job[3] - job[2])
    return GridSamples.concatenate(parts, cfg.grid)


def mask_cells(grids: np.ndarray, rng: np.random.Generator, max_fraction: float) -> np.ndarray:
    """Paper 003 §4's random grid masking: a copy of (B, G, G, 7) with a random share (≤ max_fraction) of
    each sample's cells zeroed, as one rectangle (an occluder) or scattered cells, in turn."""
    out = grids.copy()
    b, g = grids.shape[:2]
    share = rng.uniform(0.0, max_fraction, b)
    block = rng.random(b) < 0.5
    rows = rng.random((b, g, g)) < share[:, None, None]
    hh = np.maximum(1, np.round(np.sqrt(share) * g)).astype(int)
    y0 = rng.integers(0, g, b)
    x0 = rng.integers(0, g, b)
    yy, xx = np.arange(g)[None, :, None], np.arange(g)[None, None, :]
    rect = (yy >= y0[:, None, None]) & (yy < (y0 + hh)[:, None, None]) & (xx >= x0[:, None, None])
    rect &= xx < (x0 + hh)[:, None, None]
    drop = np.where(block[:, None, None], rect, rows)
    out[drop] = 0.0
    return out
