"""Chromaticity histograms of image regions and of model surfaces, and their overlap.

Chromaticity ``(r, g) = (R, G) / (R + G + B)`` divides the shading out, so a red carton face in
shadow and in light fall in the same bin. Histograms are soft-binned (bilinear) on a ``bins × bins``
grid over [0, 1]², so a colour on a bin border is not split by noise. Pixels darker than
``MIN_BRIGHTNESS`` carry no usable chromaticity: they go to one extra "dark" bin, where a model's
histogram holds its dark faces (albedo below ``DARK_ALBEDO``: black plastic renders below the
threshold), so a black tool matches a dark region and a red carton in deep shadow matches little.
A model's histogram weighs each
face's colour by the face's area, so a label's share does not depend on tessellation.
"""

from __future__ import annotations

import weakref

import numpy as np

from posekit.datasets.albedo import has_colors, surface_rgb
from posekit.types import ObjectModel

__all__ = ["BINS", "N_BINS", "chroma_bins", "histogram_overlap", "model_chroma_histogram", "region_chroma_histogram"]

#: Bins per chromaticity axis (0.1 wide).
BINS = 10
#: Pixels with a mean channel below this (0..1) are too dark for their chromaticity to mean anything.
MIN_BRIGHTNESS = 0.08
#: Model faces whose mean albedo channel is below this count as dark (they render below ``MIN_BRIGHTNESS``).
DARK_ALBEDO = 0.15

_MODEL_HIST: weakref.WeakKeyDictionary[ObjectModel, np.ndarray] = weakref.WeakKeyDictionary()


#: Histogram length: the chromaticity bins and the dark bin.
N_BINS = BINS * BINS + 1


def chroma_bins(
    rgb: np.ndarray, bins: int = BINS, min_brightness: float = MIN_BRIGHTNESS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Soft-bin indices and weights of colours ``rgb (n, 3)`` (any scale, 0..1 or 0..255): (n, 4) flat bin
    indices, (n, 4) bilinear weights and (n,) bool "bright enough"; a dark colour has all its weight
    in the dark bin (index ``bins²``)."""
    c = np.asarray(rgb, dtype=np.float64)
    total = c.sum(axis=1)
    peak = 255.0 if c.size and c.max() > 1.0 else 1.0
    bright = total >= 3.0 * min_brightness * peak
    rg = c[:, :2] / np.maximum(total, 1e-12)[:, None]
    pos = np.clip(rg * bins - 0.5, 0.0, bins - 1.0)  # bin centres at (i + 0.5) / bins
    lo = np.minimum(np.floor(pos).astype(np.int64), bins - 2 if bins > 1 else 0)
    frac = pos - lo
    idx, wts = [], []
    for dy in (0, 1):
        for dx in (0, 1):
            idx.append((lo[:, 0] + dx) * bins + lo[:, 1] + dy)
            wts.append(np.where(dx, frac[:, 0], 1 - frac[:, 0]) * np.where(dy, frac[:, 1], 1 - frac[:, 1]))
    weights = np.stack(wts, axis=1) * bright[:, None]
    index = np.stack(idx, axis=1)
    index[~bright, 0] = bins * bins
    weights[~bright, 0] = 1.0
    return index, weights, bright


def region_chroma_histogram(rgb: np.ndarray, labels: np.ndarray | None = None, n_labels: int = 1) -> np.ndarray:
    """Unnormalised chromaticity histograms (n_labels, N_BINS) of colours ``rgb (n, 3)``, one per label
    ``labels (n,)`` in 0..n_labels − 1 (all in one when None): the counts add when regions merge."""
    idx, wts, _ = chroma_bins(rgb)
    lab = np.zeros(len(idx), dtype=np.int64) if labels is None else np.asarray(labels, dtype=np.int64)
    flat = (lab[:, None] * N_BINS + idx).ravel()
    counts = np.bincount(flat, weights=wts.ravel(), minlength=n_labels * N_BINS)
    return counts.reshape(n_labels, N_BINS)


def model_chroma_histogram(model: ObjectModel) -> np.ndarray | None:
    """(N_BINS,) normalised, area-weighted chromaticity histogram of a model's surface (its dark faces
    in the dark bin): each face's colour at its centre (vertex colours or texture,
    :func:`~posekit.datasets.albedo.surface_rgb`), or None without colours."""
    if not has_colors(model):
        return None
    cached = _MODEL_HIST.get(model)
    if cached is None:
        tri = model.vertices[model.faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        centre = np.full((len(model.faces), 3), 1.0 / 3.0)
        face_rgb = surface_rgb(model, np.arange(len(model.faces)), centre)
        idx, wts, _ = chroma_bins(face_rgb, min_brightness=DARK_ALBEDO)
        counts = np.bincount(idx.ravel(), weights=(wts * area[:, None]).ravel(), minlength=N_BINS)
        cached = counts / max(float(counts.sum()), 1e-300)
        _MODEL_HIST[model] = cached
    return cached


def histogram_overlap(counts: np.ndarray, model_hist: np.ndarray) -> float | np.ndarray:
    """Histogram intersection Σ min(p, q) of a region's counts (N_BINS,) (normalised here) and a model's
    histogram (N_BINS,), or each of several (V, N_BINS) (one per rendered view): 1 when the region's
    colours are the model's in the same shares, 0 when none are."""
    total = float(counts.sum())
    hist = np.asarray(model_hist)
    if total <= 0:
        return 0.0 if hist.ndim == 1 else np.zeros(len(hist))
    overlap = np.minimum(counts / total, hist).sum(axis=-1)
    return float(overlap) if hist.ndim == 1 else overlap
