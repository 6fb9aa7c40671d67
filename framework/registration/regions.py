"""Which scene data a hypothesis is registered against, and how hypotheses share it.

The scene region of a point-cloud ICP (detection mask, box, or the model's bounding sphere around
the hypothesis), the grouping of hypotheses that share a region or a scene pyramid, and the
detection mask a hypothesis carries.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from posekit.geometry.camera import backproject
from posekit.geometry.planes import fit_planes_ransac
from posekit.registration.pyramid import hypothesis_window, window_radius
from posekit.types import Frame, ObjectModel, PoseHypothesis

__all__ = [
    "Region",
    "RegionSettings",
    "centroid_translation",
    "detection_mask",
    "group_by_region",
    "group_hypotheses",
    "region_mask",
    "scene_region_points",
    "support_around_box",
]

Region = Literal["auto", "mask", "box", "radius"]


class RegionSettings(BaseModel):
    """Which scene points a point-cloud ICP uses (shared by the point-cloud peers); immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    region: Region = Field(
        "auto",
        description="scene points: 'mask', 'box', 'radius' (bounding sphere around the pose), 'auto' (first available)",
    )
    radius_margin_m: float = Field(
        0.02, ge=0, description="growth of the bounding sphere of the 'radius' region, metres"
    )
    max_scene_points: int = Field(3000, ge=10, le=1_000_000, description="scene points kept (seeded random subset)")
    support_gap_m: float = Field(
        0.0, ge=0.0, le=0.1, description="'box' region: drop points lower than this over the box's support plane, m"
    )
    n_model_points: int = Field(2000, ge=10, le=1_000_000, description="model surface samples")


def region_mask(
    frame: Frame, hypothesis: PoseHypothesis, model: ObjectModel, region: Region, margin_m: float
) -> tuple[np.ndarray, str]:
    """(H, W) bool pixels of the region and the region used ('auto' resolved, falling back to 'radius').

    'radius' gives the window of the model's bounding sphere (grown by ``margin_m``) here; the
    points outside the sphere are dropped by :func:`scene_region_points`.
    """
    det = hypothesis.detection
    if region == "auto":
        region = "mask" if det is not None and det.mask is not None else "box" if det is not None else "radius"
    h, w = frame.shape
    mask = np.zeros((h, w), bool)
    if region == "mask" and det is not None and det.mask is not None:
        mask = det.mask
    elif region in ("mask", "box") and det is not None:
        x0, y0, x1, y1 = det.bbox_xyxy
        c0, r0 = int(np.clip(np.floor(x0), 0, w)), int(np.clip(np.floor(y0), 0, h))
        c1, r1 = int(np.clip(np.ceil(x1), 0, w)), int(np.clip(np.ceil(y1), 0, h))
        mask[r0:r1, c0:c1] = True
        region = "box"
    else:
        region = "radius"
        centre, radius = window_radius(model, margin_m)
        win = hypothesis_window(frame.intrinsics, hypothesis.cam_from_obj[None], centre, radius)
        if win is not None:
            u0, v0, u1, v1 = win
            mask[v0:v1, u0:u1] = True
    return mask, region


def scene_region_points(
    frame: Frame,
    hypothesis: PoseHypothesis,
    model: ObjectModel,
    params: RegionSettings,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, str]:
    """Camera-frame scene points of a hypothesis's region.

    Args:
        frame: the frame (with depth).
        hypothesis: its detection gives the mask or box.
        model: for the bounding sphere of the 'radius' region.
        params: region choice, margin and the number of points kept.
        rng: for the subset when there are more than ``max_scene_points``.

    Returns:
        points: (N, 3) metres; pixels: (N, 2) int (u, v); the region used.
    """
    assert frame.depth is not None
    mask, region = region_mask(frame, hypothesis, model, params.region, params.radius_margin_m)
    points, pixels = backproject(frame.depth, frame.intrinsics, mask)
    if region == "box" and params.support_gap_m > 0 and len(points):
        plane = support_around_box(frame, hypothesis.detection.bbox_xyxy, rng)  # type: ignore[union-attr]
        if plane is not None:
            above = points @ plane[:3] + plane[3] > params.support_gap_m
            points, pixels = points[above], pixels[above]
    if region == "radius" and len(points):
        centre_cam = hypothesis.cam_from_obj[:3, :3] @ model.center + hypothesis.cam_from_obj[:3, 3]
        _, radius = window_radius(model, params.radius_margin_m)
        near = np.einsum("ni,ni->n", points - centre_cam, points - centre_cam) <= radius**2
        points, pixels = points[near], pixels[near]
    if len(points) > params.max_scene_points:
        keep = np.sort(rng.choice(len(points), params.max_scene_points, replace=False))
        points, pixels = points[keep], pixels[keep]
    return points, pixels, region


#: the ring around a box where its support plane is fitted: this fraction of the box's side on each side
_RING_GROWTH = 0.5
#: the RANSAC of that fit: inlier distance (m), triplets, the share of the ring the plane must hold, ring points kept
_RING_INLIER_M, _RING_ITERATIONS, _RING_MIN_FRACTION, _RING_POINTS = 0.005, 200, 0.3, 2000


def support_around_box(frame: Frame, box_xyxy: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
    """The plane (4,) the boxed object rests on, camera on its positive side, or None.

    Fitted by RANSAC (:func:`~posekit.geometry.planes.fit_planes_ransac`) on the depth of a ring
    around the box (the box grown by half its side each way, less the box; at most 2000 of its
    points), so the object itself casts no vote; None when the ring has no plane holding 30 % of them.
    """
    assert frame.depth is not None
    h, w = frame.shape
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    gx, gy = _RING_GROWTH * (x1 - x0), _RING_GROWTH * (y1 - y0)
    outer = np.zeros((h, w), bool)
    outer[int(max(0, y0 - gy)) : int(min(h, y1 + gy + 1)), int(max(0, x0 - gx)) : int(min(w, x1 + gx + 1))] = True
    outer[int(max(0, y0)) : int(min(h, np.ceil(y1))), int(max(0, x0)) : int(min(w, np.ceil(x1)))] = False
    ring, _ = backproject(frame.depth, frame.intrinsics, outer)
    if len(ring) < 30:
        return None
    if len(ring) > _RING_POINTS:  # a seeded subset: the plane needs no more
        ring = ring[rng.choice(len(ring), _RING_POINTS, replace=False)]
    planes = fit_planes_ransac(ring, rng, max_planes=1, distance_m=_RING_INLIER_M, min_fraction=_RING_MIN_FRACTION,
                               iterations=_RING_ITERATIONS)  # fmt: skip
    return planes[0] if planes else None


def centroid_translation(
    scene_points: np.ndarray, cam_from_obj_rotation: np.ndarray, samples: np.ndarray, normals: np.ndarray
) -> np.ndarray:
    """(3,) ``cam_from_obj`` translation that puts the model's visible side on the scene points' centroid.

    The visible side is the samples whose normals, so rotated, face the camera along the ray to the
    centroid (an orthographic view of the object), each weighted by its foreshortening (the depth
    camera's points per unit area); the translation moves their weighted centroid onto the scene's.
    For an elongated object seen obliquely this is far closer than one depth pushed back by half
    the object's extent along the optical axis.

    Args:
        scene_points: (M, 3) the object's scene points, camera frame, metres (M ≥ 1).
        cam_from_obj_rotation: (3, 3) the object's rotation.
        samples: (N, 3) model surface samples and normals: (N, 3) their unit normals, object frame.
    """
    centre = scene_points.mean(axis=0)
    ray = centre / max(float(np.linalg.norm(centre)), 1e-12)
    weight = np.maximum(-(normals @ cam_from_obj_rotation.T) @ ray, 0.0)  # projected area: pixels per sample
    if not weight.sum() > 0:
        weight = np.ones(len(samples))
    return centre - cam_from_obj_rotation @ (weight @ samples / weight.sum())


def group_by_region(hypotheses: Sequence[PoseHypothesis]) -> list[list[int]]:
    """Hypothesis indices grouped by (obj_id, detection), or by position when there is no detection."""
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, hyp in enumerate(hypotheses):
        det = hyp.detection
        key = (hyp.obj_id, id(det)) if det is not None else (hyp.obj_id, None, *np.round(hyp.cam_from_obj[:3, 3], 4))
        groups.setdefault(key, []).append(i)
    return list(groups.values())


def group_hypotheses(hypotheses: Sequence[PoseHypothesis], *, by_mask: bool) -> dict[tuple[int, int | None], list[int]]:
    """Indices of hypotheses grouped by obj_id (and by detection-mask identity when ``by_mask``)."""
    groups: dict[tuple[int, int | None], list[int]] = {}
    for i, hyp in enumerate(hypotheses):
        key_mask = None
        if by_mask and hyp.detection is not None and hyp.detection.mask is not None:
            key_mask = id(hyp.detection.mask)
        groups.setdefault((hyp.obj_id, key_mask), []).append(i)
    return groups


def detection_mask(hyp: PoseHypothesis, use: bool) -> np.ndarray | None:
    """The hypothesis's (H, W) bool detection mask when ``use`` and it has one."""
    if use and hyp.detection is not None and hyp.detection.mask is not None:
        return hyp.detection.mask
    return None
