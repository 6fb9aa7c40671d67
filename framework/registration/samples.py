"""Model surface samples for registration, cached per model.

Area-uniform samples of :func:`posekit.datasets.models.sample_points`, seeded by (seed, obj_id),
with the normals of the sampled triangles by default.
"""

from __future__ import annotations

import dataclasses
import weakref

import numpy as np

from posekit.datasets.models import sample_points
from posekit.types import ObjectModel

__all__ = ["ModelSampleCache"]


class ModelSampleCache:
    """Per-model surface samples, seeded by (seed, obj_id) and kept for the model's lifetime.

    With ``face_normals`` (the default) each sample carries the normal of the triangle it lies on
    rather than the interpolated vertex normal, which meshes with shared vertices average across
    sharp edges; the face normal is the surface the renderer and the depth camera see.
    """

    def __init__(self, seed: int, n: int, *, face_normals: bool = True) -> None:
        self.seed, self.n, self.face_normals = int(seed), int(n), bool(face_normals)
        self._cache: weakref.WeakKeyDictionary[ObjectModel, tuple[np.ndarray, np.ndarray]] = weakref.WeakKeyDictionary()

    def get(self, model: ObjectModel) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) points and (n, 3) unit normals in the object frame, metres (read-only)."""
        hit = self._cache.get(model)
        if hit is None:
            source = model
            if self.face_normals and model.vertex_normals is not None:
                source = dataclasses.replace(model, vertex_normals=None)  # same samples, face normals
            pts, nrm = sample_points(source, self.n, np.random.default_rng([self.seed, model.obj_id, 0x1C9]))
            pts.setflags(write=False)
            nrm.setflags(write=False)
            hit = (pts, nrm)
            self._cache[model] = hit
        return hit
