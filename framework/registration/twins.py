"""Geometric twins of a model: rigid maps about its centre that take its surface (nearly) onto itself.

A printed carton turned 180° about any of its axes, or a labelled can turned about its own, has the
same shape: depth cannot tell the poses apart, only the print can. The candidates are the
rotations of a box's symmetry group in the surface's principal frame (the 24 signed axis
permutations, so a cube's quarter turns are tried too) or, when two principal variances agree,
turns about the distinct axis in ``roll_steps`` steps, each also flipped end for end. Each
candidate is refined by point-to-point ICP of the samples onto themselves, and it is a twin when
at most ``max_outliers`` of the moved samples lie off the surface: a can's key or a lid's flap
moves few samples, so it stays a twin here, and the frame's depth decides whether the difference
is visible; a jug's handle moves too many.
"""

from __future__ import annotations

import itertools
import weakref
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from posekit.datasets.models import sample_points
from posekit.geometry.se3 import axis_angle_to_matrix, rotation_angle_deg
from posekit.geometry.surface import surface_moments, surface_principal_axes
from posekit.lazy import lazy_module
from posekit.modelcache import persistent_cache
from posekit.registration.steps import kabsch_batch
from posekit.types import ObjectModel

__all__ = ["ShapeTwins", "shape_twins", "twin_poses", "undeclared_twins"]

spatial = lazy_module("scipy.spatial")

#: Principal variances this close (relative) make the distinct axis a candidate axis of revolution.
_SAME_VARIANCE = 0.05
_N_SAMPLES = 6000  # ~4 mm apart on a cereal carton

#: Bumped when the search changes, so that twins cached on disk by an older version are not reused.
_VERSION = 1
_CACHE: weakref.WeakKeyDictionary[ObjectModel, dict[tuple, ShapeTwins]] = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class ShapeTwins:
    """The twins of one model.

    Attributes:
        centre: (3,) the symmetry centre, object frame, m (midway between the 2nd and 98th
            percentiles of the surface along each principal axis); the candidates turn about it.
        transforms: (K, 4, 4) object-frame rigid maps of the shape onto itself (no identity): the
            candidate rotations about the centre, each refined by a few steps of point-to-point
            ICP of the samples onto themselves (a can's key tilts its principal axes by degrees).
        outliers: (K,) share of the mapped samples off the surface.
        axis: (3,) unit axis of revolution (a can's) in the object frame, or None.
        roll_step_deg: the step of the turns about ``axis`` among ``rotations`` (None without an axis).
    """

    centre: np.ndarray
    transforms: np.ndarray
    outliers: np.ndarray
    axis: np.ndarray | None
    roll_step_deg: float | None

    def __len__(self) -> int:
        return len(self.transforms)


def _group_rotations() -> np.ndarray:
    """(23, 3, 3) the non-identity signed permutation matrices with determinant +1 (a cube's rotations)."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[np.arange(3), perm] = signs
            if np.linalg.det(m) > 0 and not np.allclose(m, np.eye(3)):
                out.append(m)
    return np.asarray(out)


def _about(rotations: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(K, 4, 4) the rotations (K, 3, 3) about ``centre`` (3,)."""
    out = np.tile(np.eye(4), (len(rotations), 1, 1))
    out[:, :3, :3] = rotations
    out[:, :3, 3] = centre - rotations @ centre
    return out


def _off_surface(
    points: np.ndarray, normals: np.ndarray, tree: Any, transforms: np.ndarray, gap_m: float
) -> np.ndarray:
    """(K,) per map, the share of moved samples off the surface: none of their 4 nearest samples has
    its plane within ``gap_m`` and its normal within 45°."""
    rot = transforms[:, :3, :3]
    moved = points[None] @ rot.transpose(0, 2, 1) + transforms[:, None, :3, 3]  # (K, N, 3)
    turned = normals[None] @ rot.transpose(0, 2, 1)
    _, idx = tree.query(moved.reshape(-1, 3), k=4)  # at an edge the nearest sample may be the other face's
    idx = idx.reshape(*moved.shape[:2], 4)
    gaps = np.abs(
        np.einsum("knc,knjc->knj", moved, normals[idx]) - np.einsum("knjc,knjc->knj", points[idx], normals[idx])
    )
    facing = np.einsum("knc,knjc->knj", turned, normals[idx]) > np.cos(np.pi / 4)
    on = (gaps <= gap_m) & facing  # (K, N, 4)
    return (~on.any(axis=2)).mean(axis=1)


def _distinct(transforms: np.ndarray, outliers: np.ndarray, min_deg: float = 10.0) -> np.ndarray:
    """(K,) bool: the maps more than ``min_deg`` from the identity and from every better-fitting one
    kept before them (refinement can carry two candidates to the same twin, or one back home)."""
    keep = np.zeros(len(transforms), dtype=bool)
    taken = [np.eye(3)]
    for k in np.argsort(outliers, kind="stable"):
        rot = transforms[k, :3, :3]
        if all(rotation_angle_deg(rot, t) > min_deg for t in taken):
            keep[k] = True
            taken.append(rot)
    return keep


def _refine(points: np.ndarray, tree: Any, transforms: np.ndarray, iterations: int = 20) -> np.ndarray:
    """(K, 4, 4) ``transforms`` refined so that they map the samples onto themselves: point-to-point
    ICP (Kabsch), the pairs beyond three times their median distance dropped (a key, a flap)."""
    out = transforms.copy()
    src = np.broadcast_to(points, (len(out), *points.shape))
    for _ in range(iterations):
        moved = points[None] @ out[:, :3, :3].transpose(0, 2, 1) + out[:, None, :3, 3]
        dist, idx = tree.query(moved.reshape(-1, 3))
        dist, idx = dist.reshape(moved.shape[:2]), idx.reshape(moved.shape[:2])
        weights = (dist <= 3.0 * np.median(dist, axis=1, keepdims=True) + 1e-9).astype(np.float64)
        rot, trans = kabsch_batch(src, points[idx], weights)
        out[:, :3, :3], out[:, :3, 3] = rot, trans
    return out


def shape_twins(
    model: ObjectModel, *, max_outliers: float = 0.03, gap_m: float = 0.002, roll_steps: int = 24
) -> ShapeTwins:
    """The geometric twins of ``model`` (cached per model and settings, in memory and on disk:
    :func:`posekit.modelcache.persistent_cache`).

    Args:
        model: the object (metres).
        max_outliers: largest share of a twin's moved samples that may lie off the surface (a
            can's key covers ~1 % of it, a jug's handle ~10 %).
        gap_m: a moved sample farther than this from the surface is off it, m (or 1 % of the
            diameter when that is more).
        roll_steps: turns tried about an axis of revolution (24: every 15°).
    """
    key = (float(max_outliers), float(gap_m), int(roll_steps))
    per_model = _CACHE.setdefault(model, {})
    if key not in per_model:
        settings = {"max_outliers": key[0], "gap_m": key[1], "roll_steps": key[2], "version": _VERSION}
        per_model[key] = persistent_cache("twins").get(
            model, settings, lambda: _find_twins(model, *key), to_arrays=_to_arrays, from_arrays=_from_arrays
        )
    return per_model[key]


def _to_arrays(twins: ShapeTwins) -> dict[str, np.ndarray]:
    axis = np.full(3, np.nan) if twins.axis is None else twins.axis
    step = np.nan if twins.roll_step_deg is None else twins.roll_step_deg
    return {
        "centre": twins.centre,
        "transforms": twins.transforms,
        "outliers": twins.outliers,
        "axis": axis,
        "roll_step_deg": np.array(step),
    }


def _from_arrays(data: dict[str, np.ndarray]) -> ShapeTwins:
    axis = None if np.isnan(data["axis"]).any() else data["axis"]
    step = float(data["roll_step_deg"])
    return ShapeTwins(data["centre"], data["transforms"], data["outliers"], axis, None if np.isnan(step) else step)


def _find_twins(model: ObjectModel, max_outliers: float, gap_m: float, roll_steps: int) -> ShapeTwins:
    """:func:`shape_twins`, computed."""
    points, normals = sample_points(model, _N_SAMPLES, np.random.default_rng([model.obj_id, 0x7A1]))
    axes, variances = surface_principal_axes(model.vertices, model.faces)
    # the symmetry centre: midway between the 2nd and 98th percentiles along each principal axis
    # (a key or a flap, a few per cent of the surface, moves the area centroid but not these)
    centroid = surface_moments(model.vertices, model.faces)[1]
    lo, hi = np.percentile((points - centroid) @ axes.T, [2.0, 98.0], axis=0)
    centre = centroid + (0.5 * (lo + hi)) @ axes
    tree = spatial.cKDTree(points)
    gap = max(gap_m, 0.01 * model.diameter)
    axis, step, perpendicular = None, None, None
    rel = np.abs(np.diff(variances)) / np.maximum(variances[:-1], 1e-300)  # (2,): v0 vs v1, v1 vs v2
    for same, distinct, other in ((0, 2, 0), (1, 0, 2)):  # v0 ≈ v1: axis 2 is distinct; v1 ≈ v2: axis 0
        if rel[same] > _SAME_VARIANCE:
            continue
        turn = _about(axis_angle_to_matrix(axes[distinct] * (2 * np.pi / roll_steps))[None], centre)
        if _off_surface(points, normals, tree, turn, gap)[0] <= max_outliers:
            axis, step, perpendicular = axes[distinct], 360.0 / roll_steps, axes[other]
            break
    if axis is not None:  # the turns about the axis are exact; the end-for-end flip is refined
        rolls = _about(
            np.stack([axis_angle_to_matrix(axis * (2 * np.pi * k / roll_steps)) for k in range(roll_steps)]), centre
        )
        flip = _refine(
            points[::3], spatial.cKDTree(points[::3]), _about(axis_angle_to_matrix(perpendicular * np.pi)[None], centre)
        )
        candidates = np.concatenate([rolls[1:], rolls @ flip])
    else:
        rough = _about(axes.T @ _group_rotations() @ axes, centre)  # the group in the principal frame
        # near-equal variances (a 97 × 82 mm can face) leave the axes unstable: a key tilts them by
        # degrees, so every candidate is refined (on a third of the samples) before it is judged
        candidates = _refine(points[::3], spatial.cKDTree(points[::3]), rough)
    outliers = _off_surface(points, normals, tree, candidates, gap)
    keep = (outliers <= max_outliers) & _distinct(candidates, outliers)
    return ShapeTwins(centre, candidates[keep], outliers[keep], axis, step)


def twin_poses(cam_from_obj: np.ndarray, twins: ShapeTwins) -> np.ndarray:
    """(K + 1, 4, 4) the pose and its twins: ``cam_from_obj`` composed with each self-map."""
    maps = np.concatenate([np.eye(4)[None], twins.transforms])
    return np.asarray(cam_from_obj, dtype=np.float64) @ maps


def undeclared_twins(twins: ShapeTwins, model: ObjectModel, *, within_deg: float = 2.0) -> ShapeTwins:
    """``twins`` less those within ``within_deg`` of one of the model's declared symmetries (its
    models_info ones: BOP scores such poses alike, so there is nothing to tell apart)."""
    if not (model.symmetries_discrete or model.symmetries_continuous) or not len(twins):
        return twins
    from posekit.metrics.symmetry import symmetry_transforms

    declared = symmetry_transforms(model)[:, :3, :3]  # (S, 3, 3), identity first
    rot = np.repeat(twins.transforms[:, None, :3, :3], len(declared), axis=1)
    angle = np.asarray(rotation_angle_deg(rot, np.broadcast_to(declared, rot.shape)))  # (K, S)
    keep = angle.min(axis=1) > within_deg
    if keep.all():
        return twins
    turns_left = False
    if twins.axis is not None and twins.roll_step_deg is not None:
        n_turns = round(360.0 / twins.roll_step_deg) - 1  # the turns come first, then the flipped ones
        turns_left = bool(keep[:n_turns].any())
    return replace(
        twins,
        transforms=twins.transforms[keep],
        outliers=twins.outliers[keep],
        axis=twins.axis if turns_left else None,
        roll_step_deg=twins.roll_step_deg if turns_left else None,
    )
