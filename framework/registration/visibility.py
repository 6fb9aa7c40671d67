"""Self-occlusion tests of model samples at given poses (the visibility a rendered model gives).

Back-face culling (in :mod:`posekit.registration.association`) removes samples facing away; these
tests remove samples that face the camera but lie behind another part of the model: one
occlusion ray per sample (Open3D ``RaycastingScene.test_occlusions``), or a batched depth render.
"""

from __future__ import annotations

import threading
import weakref
from typing import Any

import numpy as np

from posekit.geometry.render import ModelRenderer
from posekit.lazy import open3d
from posekit.registration.association import LevelSamples, pixel_indices
from posekit.types import CameraIntrinsics, ObjectModel

__all__ = ["prepare_occlusion_scene", "render_visibility", "self_occlusion_visibility", "zbuffer_visibility"]


class _OcclusionScenes:
    """Per-model Open3D ``RaycastingScene`` in the object frame, kept for the model's lifetime."""

    def __init__(self) -> None:
        self._cache: weakref.WeakKeyDictionary[ObjectModel, Any] = weakref.WeakKeyDictionary()
        self._lock = threading.Lock()

    def get(self, model: ObjectModel) -> Any:
        with self._lock:
            scene = self._cache.get(model)
            if scene is None:
                o3d = open3d()

                scene = o3d.t.geometry.RaycastingScene()
                scene.add_triangles(
                    o3d.core.Tensor.from_numpy(np.ascontiguousarray(model.vertices, dtype=np.float32)),
                    o3d.core.Tensor.from_numpy(np.ascontiguousarray(model.faces, dtype=np.uint32)),
                )
                self._cache[model] = scene
            return scene


_occlusion_scenes = _OcclusionScenes()
_renderer = ModelRenderer()


def prepare_occlusion_scene(model: ObjectModel) -> None:
    """Build ``model``'s occlusion scene now (a worker's warm-up), not in the first frame's z-test."""
    _occlusion_scenes.get(model)


def zbuffer_visibility(model: ObjectModel, poses: np.ndarray, samples: LevelSamples, tol: float) -> np.ndarray:
    """(A, N) bool: no part of the model lies more than ``tol`` in front of the sample (self-occlusion test).

    One ray per sample that faces the camera, all (A, 4, 4) ``poses`` in one Open3D
    ``test_occlusions``: from the sample towards the camera centre (in the object frame), with
    unit direction, hidden when the model is hit more than ``tol`` metres from the sample — the
    same as "the first surface on the camera ray is more than ``tol`` short of the sample", with
    any-hit instead of closest-hit traversal. Samples facing away are left True (back-face culling
    removes them).
    """
    rot, trans = poses[:, :3, :3], poses[:, :3, 3]
    eye = -np.matmul(trans[:, None, :], rot)[:, 0]  # (A, 3) camera centre, object frame: −Rᵀ t
    facing = np.matmul(-eye, samples.normals_t)
    facing += samples.n_dot_p  # (R n)·(R p + t) = n · (p − eye) < 0: faces the camera
    a_idx, n_idx = np.nonzero(facing < 0)
    out = np.ones(facing.shape, dtype=bool)
    if len(a_idx) == 0:
        return out
    rays = np.empty((len(a_idx), 6), dtype=np.float32)
    rays[:, :3] = samples.points[n_idx]
    to_eye = eye[a_idx] - samples.points[n_idx]  # (K, 3)
    to_eye /= np.sqrt(np.einsum("ki,ki->k", to_eye, to_eye))[:, None]
    rays[:, 3:] = to_eye
    o3d = open3d()

    hidden = _occlusion_scenes.get(model).test_occlusions(o3d.core.Tensor.from_numpy(rays), tnear=tol).numpy()
    out[a_idx[hidden], n_idx[hidden]] = False
    return out


def render_visibility(
    model: ObjectModel, poses: np.ndarray, intr: CameraIntrinsics, samples: LevelSamples, tol: float
) -> np.ndarray:
    """(A, N) bool: the sample is not deeper than the batched render of the model at its pixel + ``tol`` metres.

    ``poses`` (A, 4, 4) are rendered with ``intr`` (typically half the level's resolution).
    """
    rendered = _renderer.render_depth_batch(model, poses, intr)  # (A, H, W)
    P = np.matmul(poses[:, :3, :3], samples.points_t) + poses[:, :3, 3, None]  # (A, 3, N)
    flat, inside, _ = pixel_indices(P[:, 0], P[:, 1], P[:, 2], intr)
    zr = np.take_along_axis(rendered.reshape(len(poses), -1), flat, axis=1)
    return ~inside | (zr <= 0) | (P[:, 2] <= zr + tol)


def self_occlusion_visibility(
    model: ObjectModel,
    poses: np.ndarray,
    samples: LevelSamples,
    render_intrinsics: CameraIntrinsics,
    tol: float,
    *,
    render: bool = False,
) -> np.ndarray:
    """(A, N) bool visibility of the samples at (A, 4, 4) ``poses``: occlusion rays, or a render when ``render``."""
    if render:
        return render_visibility(model, poses, render_intrinsics, samples, tol)
    return zbuffer_visibility(model, poses, samples, tol)
