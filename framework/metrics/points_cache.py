"""Per-model precomputations of the pose errors (KD-tree, extreme points), keyed by the points' content.

An evaluation asks for the same model once per (estimate batch, GT instance) pair; building its
KD-tree or finding its extreme points again each time was a third of ADD-S and MSPD. The key is
a hash of the points' bytes, so an edited model never reuses a stale entry.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["cached_for_points"]

_MAX_ENTRIES = 128  # models × kinds kept; the oldest is dropped first
_CACHE: dict[tuple[str, tuple[int, ...], bytes], Any] = {}


def cached_for_points(kind: str, points: np.ndarray, build: Callable[[np.ndarray], Any]) -> Any:
    """``build(points)``, computed once per ``kind`` and points content.

    Args:
        kind: what is built (``"kdtree"``, ``"extremes"``), part of the key.
        points: (N, 3) model points; the float64 contiguous copy is what ``build`` gets.
        build: the precomputation; its result must not be mutated by callers.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    key = (kind, pts.shape, hashlib.blake2b(pts.tobytes(), digest_size=16).digest())
    found = _CACHE.get(key)
    if found is None:
        found = build(pts)
        if len(_CACHE) >= _MAX_ENTRIES:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = found
    return found
