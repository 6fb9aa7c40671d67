"""The other side of a pose's fit: how much of the object's scene surface the posed model explains.

Paper 000's e of eq. (3) and the inlier ratio ask whether the model's visible samples find scene
support. A pose that turns a part away (a mug's handle to the back) leaves real surface without a
model sample in front of it and is not penalised by them; :func:`explained_fraction` measures that:
the share of the object's scene pixels that the model, rendered at the pose, covers at a depth
within ``delta_m`` of the scene's.

The object's scene pixels are the detection mask's pixels with depth when there is a mask, else
the pixels whose 3-D point lies within the model's bounding sphere around each pose's centre.
"""

from __future__ import annotations

import numpy as np

from posekit.geometry.render import ModelRenderer
from posekit.registration.pyramid import ScenePyramid
from posekit.types import ObjectModel

__all__ = ["explained_fraction", "level_mask"]


def level_mask(mask: np.ndarray, origin: tuple[int, int], shape: tuple[int, int], level: int) -> np.ndarray:
    """(h, w) bool: ``mask`` (H, W) cropped to a pyramid window and reduced to ``level`` (a cell is in
    when any of its 2^level × 2^level full-resolution pixels is)."""
    step = 2**level
    u0, v0 = origin
    h, w = shape
    crop = np.zeros((h * step, w * step), dtype=bool)
    part = mask[v0 : v0 + h * step, u0 : u0 + w * step]
    crop[: part.shape[0], : part.shape[1]] = part
    return crop.reshape(h, step, w, step).any(axis=(1, 3))


_renderer = ModelRenderer()


def explained_fraction(
    scene: ScenePyramid,
    level: int,
    model: ObjectModel,
    cam_from_obj: np.ndarray,
    *,
    delta_m: float,
    region: np.ndarray | None = None,
) -> np.ndarray:
    """(B,) share of the object's scene pixels at ``level`` that each pose's rendered model explains.

    A pixel is explained when the model rendered at the pose covers it at a depth within
    ``delta_m`` of the scene's (one batched ray cast at the level's resolution).

    Args:
        scene: the window's pyramid.
        level: the pyramid level to count on.
        model: the model (its mesh is rendered; its bounding sphere bounds the object without ``region``).
        cam_from_obj: (B, 4, 4) poses.
        delta_m: largest depth difference between the rendered model and the scene, metres.
        region: (h, w) bool object pixels at ``level`` (:func:`level_mask` of the detection mask),
            or None for the pixels within the bounding sphere around each pose's centre.

    Returns:
        explained pixels / object pixels with depth, per pose (0 where there are none).
    """
    intr = scene.intrinsics[level]
    h, w = intr.height, intr.width
    table = scene.tables[level]
    poses = np.asarray(cam_from_obj, dtype=np.float64).reshape(-1, 4, 4)
    rendered = _renderer.render_depth_batch(model, poses, intr)  # (B, h, w), 0 = no hit
    scene_z = table[2].reshape(h, w).astype(np.float32)
    usable = (table[6] > 0).reshape(h, w)
    explained = (rendered > 0) & (np.abs(rendered - scene_z) < delta_m)
    if region is not None:
        objects = np.broadcast_to(region & usable, explained.shape)
    else:
        centre = poses[:, :3, :3] @ model.center + poses[:, :3, 3]  # (B, 3)
        pts = table[:3].reshape(3, -1)
        d2 = ((pts[None] - centre[:, :, None]) ** 2).sum(axis=1)  # (B, h·w)
        objects = (d2 < (0.5 * model.diameter) ** 2).reshape(-1, h, w) & usable
    total = objects.sum(axis=(1, 2))
    return np.where(total > 0, (explained & objects).sum(axis=(1, 2)) / np.maximum(total, 1), 0.0)
