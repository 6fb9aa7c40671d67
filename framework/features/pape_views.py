"""PAPE's multiview object model (paper 004, PAPE §II-A and §IV): features of training views.

The paper captures each object on a robot arm over azimuth ``[0, 2π)`` × elevation
``[0, π/2]`` and keeps, per view, its pose and segmented features. :func:`render_views` does the
same from the mesh: the object rests on a plane in each of its distinct stable poses
(:func:`posekit.datasets.synth.resting.resting_poses`), and a camera at ``distance_m`` looks at
its centre from every (azimuth, elevation) of a regular grid, upright (image x along the
azimuth's tangent). Each view keeps:

- its ``cam_from_obj`` (the object centre on the optical axis at ``distance_m``);
- up to ``max_points`` edge features (:func:`posekit.features.pape.edge_features`) relative to
  the centre pixel, in a seeded random order so that the first ``L'`` are the Monte-Carlo
  particles of the coarse search (§II-B);
- small "cue crops" (grey, mask, depth relative to the centre, normals) that the confidence
  rate compares with the scene (§III).

:class:`ViewSet` is a plain bundle of arrays that :meth:`ViewSet.to_arrays` /
:meth:`ViewSet.from_arrays` write to and read from ``.npz``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np

from posekit.errors import InputError
from posekit.features.pape import edge_features, hue_codes
from posekit.geometry.render import ModelRenderer
from posekit.lazy import lazy_module
from posekit.types import CameraIntrinsics, ObjectModel

cv2 = lazy_module("cv2")

__all__ = ["ViewGrid", "ViewSet", "distinct_rests", "look_at_rotation", "planned_views", "render_views"]

_FORMAT = 1  # bump when the arrays' meaning changes


@dataclass(frozen=True)
class ViewGrid:
    """Where the training views are, and how the features are read from them.

    Attributes:
        azimuth_step_deg: azimuth spacing of the dense views (the paper's densely sampled database).
        elevation_deg: (low, high) elevation range of the camera above the support plane, degrees.
        elevation_step_deg: elevation spacing of the dense views.
        coarse_every: every ``coarse_every``-th azimuth and elevation is a coarse view (θ_v).
        distance_m: camera-to-centre distance of every view, metres.
        focal_px: focal length of the training camera, px.
        max_points: edge features kept per view.
        cue_size_px: side of the cue crops, px.
        min_rest_probability: stable rests less likely than this are not trained.
        min_area_fraction: views whose silhouette is smaller than this share of the largest view's
            (a flat board seen edge-on) are dropped: their few collinear edges match any straight edge.
        canny: Canny thresholds (as the scene's).
    """

    azimuth_step_deg: float = 10.0
    elevation_deg: tuple[float, float] = (0.0, 90.0)
    elevation_step_deg: float = 10.0
    coarse_every: int = 3
    distance_m: float = 1.2
    focal_px: float = 572.0
    max_points: int = 400
    cue_size_px: int = 48
    min_rest_probability: float = 0.05
    min_area_fraction: float = 0.2
    canny: tuple[float, float] = (50.0, 100.0)


@dataclass(frozen=True, eq=False)
class ViewSet:
    """One object's training views (V of them; P feature slots; S × S cue crops).

    Attributes:
        obj_id: the model's id.
        cam_from_obj: (V, 4, 4) view poses, metres.
        rest, azimuth_deg, elevation_deg: (V,) rest index and camera angles of each view.
        coarse: (V,) bool, the coarse-search views.
        points: (V, P, 2) float32 edge points relative to the centre pixel, px at ``focal_px``.
        orientation: (V, P) float32 edge tangents, rad in [0, π) (0 in the padding).
        rel_depth: (V, P) float32 depth minus ``distance_m``, metres (NaN: none).
        hue: (V, P) float32 hue in [0, 1) (NaN: none).
        count: (V,) int32 valid slots per view (the rest are padding).
        cue_grey: (V, S, S) uint8; cue_mask: (V, S, S) bool; cue_depth: (V, S, S) float16 depth
            minus ``distance_m`` (0 off the mask); cue_normal: (V, S, S, 3) int8 camera-frame
            normals × 127.
        cue_px: training px per cue-crop px (the crop is centred on the centre pixel).
        focal_px, distance_m, diameter_m: the training camera, distance and the model's diameter.
        azimuth_step_deg, elevation_step_deg: the dense grid's spacing.
    """

    obj_id: int
    cam_from_obj: np.ndarray
    rest: np.ndarray
    azimuth_deg: np.ndarray
    elevation_deg: np.ndarray
    coarse: np.ndarray
    points: np.ndarray
    orientation: np.ndarray
    rel_depth: np.ndarray
    hue: np.ndarray
    count: np.ndarray
    cue_grey: np.ndarray
    cue_mask: np.ndarray
    cue_depth: np.ndarray
    cue_normal: np.ndarray
    cue_px: float
    focal_px: float
    distance_m: float
    diameter_m: float
    azimuth_step_deg: float
    elevation_step_deg: float

    def __len__(self) -> int:
        return len(self.cam_from_obj)

    @cached_property
    def hue_code(self) -> np.ndarray:
        """(V, P) int16 :func:`~posekit.features.pape.hue_codes` of ``hue``, for the search's kernel lookups."""
        return hue_codes(self.hue)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Every field as an array (for ``np.savez``)."""
        out = {f.name: np.asarray(getattr(self, f.name)) for f in fields(self)}
        out["format"] = np.asarray(_FORMAT)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> ViewSet:
        """The inverse of :meth:`to_arrays` (raises ValueError on another format version)."""
        if int(arrays.get("format", -1)) != _FORMAT:
            raise ValueError(f"PAPE view set format {arrays.get('format')!r}, expected {_FORMAT}")
        scalars = {"obj_id": int, "cue_px": float, "focal_px": float, "distance_m": float, "diameter_m": float}
        scalars |= {"azimuth_step_deg": float, "elevation_step_deg": float}
        kw = {f.name: arrays[f.name] for f in fields(cls)}
        kw["orientation"] = np.nan_to_num(kw["orientation"])  # padding slots: any angle, masked by count
        for name, kind in scalars.items():
            kw[name] = kind(kw[name])
        return cls(**kw)


def look_at_rotation(azimuth_rad: float, elevation_rad: float) -> np.ndarray:
    """(3, 3) ``cam_from_world`` of an upright camera at (azimuth, elevation) looking at the origin.

    The world's +z is up; the camera's x is the azimuth's tangent ``(−sin φ, cos φ, 0)``, so the
    top view (elevation 90°) is defined too.
    """
    ca, sa, ce, se = math.cos(azimuth_rad), math.sin(azimuth_rad), math.cos(elevation_rad), math.sin(elevation_rad)
    z = -np.array([ce * ca, ce * sa, se])
    x = np.array([-sa, ca, 0.0])
    y = np.cross(z, x)
    return np.stack([x, y, z])


def distinct_rests(model: ObjectModel, min_probability: float) -> list[np.ndarray]:
    """``support_from_obj`` rotations of the model's stable rests, one per class of equivalent rests.

    Two rests are equivalent when a model symmetry and a turn about the vertical take one to the
    other (the azimuth grid covers the turn). Rests below ``min_probability`` are left out, but
    the most likely rest is always kept.
    """
    from posekit.datasets.synth.resting import resting_poses  # the synthetic scenes: only for training

    poses = sorted(resting_poses(model), key=lambda p: -p.probability)
    syms = [np.eye(3)] + [np.asarray(s)[:3, :3] for s in model.symmetries_discrete]
    kept: list[np.ndarray] = []
    for i, pose in enumerate(poses):
        if i > 0 and pose.probability < min_probability:
            continue
        rot = np.asarray(pose.rotation, dtype=np.float64)
        same = any(abs((k @ s @ rot.T)[2, 2] - 1.0) < 1e-6 for k in kept for s in syms)
        if not same:
            kept.append(rot)
    return kept


def _grid(grid: ViewGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(azimuths, elevations, coarse) of the dense grid, degrees."""
    n_az = max(1, round(360.0 / grid.azimuth_step_deg))
    az = np.arange(n_az) * (360.0 / n_az)
    lo, hi = grid.elevation_deg
    n_el = max(1, round((hi - lo) / grid.elevation_step_deg) + 1)
    el = np.linspace(lo, hi, n_el) if n_el > 1 else np.array([lo])
    A, E = np.meshgrid(az, el, indexing="ij")
    ia, ie = np.meshgrid(np.arange(n_az), np.arange(n_el), indexing="ij")
    coarse = (ia % grid.coarse_every == 0) & (ie % grid.coarse_every == 0)
    return A.ravel(), E.ravel(), coarse.ravel()


def planned_views(model: ObjectModel, grid: ViewGrid) -> int:
    """How many views :func:`render_views` renders for ``model`` (before dropping the edge-on ones)."""
    return len(_grid(grid)[0]) * len(distinct_rests(model, grid.min_rest_probability))


def _view_pose(model: ObjectModel, rest: np.ndarray, az_deg: float, el_deg: float, distance: float) -> np.ndarray:
    cam_from_world = look_at_rotation(math.radians(az_deg), math.radians(el_deg))
    pose = np.eye(4)
    pose[:3, :3] = cam_from_world @ rest
    pose[:3, 3] = np.array([0.0, 0.0, distance]) - pose[:3, :3] @ model.center
    return pose


def _render_intrinsics(model: ObjectModel, grid: ViewGrid) -> CameraIntrinsics:
    radius = 0.5 * model.diameter
    if grid.distance_m <= 1.5 * radius:
        raise InputError(
            f"PAPE views of model {model.obj_id}: distance_m {grid.distance_m} must exceed 1.5 × the "
            f"model's radius ({radius:.3f} m)"
        )
    side = int(2 * math.ceil(1.1 * grid.focal_px * radius / (grid.distance_m - radius))) + 4
    c = (side - 1) / 2.0
    return CameraIntrinsics(fx=grid.focal_px, fy=grid.focal_px, cx=c, cy=c, width=side, height=side)


def _cue_crops(
    grey: np.ndarray, mask: np.ndarray, rel_depth: np.ndarray, normals: np.ndarray, size: int
) -> tuple[np.ndarray, ...]:
    """The view's render resized to ``size`` × ``size`` (area for grey and normals, nearest for depth)."""
    area = cv2.INTER_AREA
    g = cv2.resize(grey, (size, size), interpolation=area)
    m_frac = cv2.resize(mask.astype(np.float32), (size, size), interpolation=area)
    m = m_frac > 0.5
    d = cv2.resize(np.where(mask, rel_depth, 0).astype(np.float32), (size, size), interpolation=area)
    d = np.where(m, d / np.maximum(m_frac, 1e-6), 0.0).astype(np.float16)
    n = cv2.resize(normals.astype(np.float32), (size, size), interpolation=area)
    n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-6)
    n = np.where(m[..., None], np.rint(n * 127), 0).astype(np.int8)
    return g, m, d, n


def _render_view(
    model: ObjectModel,
    pose: np.ndarray,
    intr: CameraIntrinsics,
    grid: ViewGrid,
    renderer: ModelRenderer,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """One view's features and cue crops (keys: pts, ori, dep, hue, count, g, m, d, n)."""
    from posekit.datasets.shaded import shade_render, shot_lights  # rendering views: training only
    from posekit.datasets.textures import sensor_rgb

    out = renderer.render_scene(intr, [(model, pose)], uvs=True)
    mask = out.depth > 0
    lights, ambient = shot_lights(None, False)  # the fixed studio set-up
    rgb = sensor_rgb(shade_render(model, out, intr, pose[:3, :3], lights, ambient), np.random.default_rng(0), noise=0.0)
    near = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    feats = edge_features(rgb, out.depth, canny=grid.canny, mask=near)
    P = grid.max_points
    order = rng.permutation(len(feats))[:P]
    k = len(order)
    row: dict[str, np.ndarray] = {"count": np.int32(k), "pts": np.zeros((P, 2), np.float32)}
    row["pts"][:k] = feats.points[order] - np.array([intr.cx, intr.cy], dtype=np.float32)
    for key, src in (("ori", feats.orientation), ("dep", feats.depth_m - grid.distance_m), ("hue", feats.hue)):
        row[key] = np.full((P,), np.nan, np.float32)
        row[key][:k] = src[order]
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    crops = _cue_crops(grey, mask, out.depth - grid.distance_m, out.normals, grid.cue_size_px)
    row.update(zip(("g", "m", "d", "n"), crops, strict=True))
    return row


def render_views(
    model: ObjectModel,
    grid: ViewGrid = ViewGrid(),
    *,
    seed: int = 0,
    renderer: ModelRenderer | None = None,
    on_view: Callable[[], None] | None = None,
) -> ViewSet:
    """Render and featurise the training views of ``model`` (see the module docstring).

    Args:
        model: the object (metres).
        grid: the views and the feature settings.
        seed: seeds the particles' order.
        renderer: the renderer (a fresh one by default).
        on_view: called after each view (a progress bar's advance).

    Raises:
        InputError: the model has no faces, or no view shows any edge.
    """
    if len(model.faces) == 0:
        raise InputError(f"PAPE views of model {model.obj_id} ({model.name}): the mesh has no faces")
    renderer = renderer or ModelRenderer()
    intr = _render_intrinsics(model, grid)
    az, el, coarse = _grid(grid)
    rests = distinct_rests(model, grid.min_rest_probability)
    rng = np.random.default_rng([seed, model.obj_id, 0xA9E])
    rows: list[dict[str, np.ndarray]] = []
    poses, meta = [], []
    for r, rest in enumerate(rests):
        for a, e, c in zip(az, el, coarse, strict=True):
            poses.append(_view_pose(model, rest, a, e, grid.distance_m))
            rows.append(_render_view(model, poses[-1], intr, grid, renderer, rng))
            meta.append((r, a, e, c))
            if on_view is not None:
                on_view()
    area = np.asarray([row["m"].sum() for row in rows], dtype=np.float64)
    keep = np.flatnonzero(area >= grid.min_area_fraction * area.max())
    rows, poses, meta = [rows[i] for i in keep], [poses[i] for i in keep], [meta[i] for i in keep]
    col = {k: np.asarray([row[k] for row in rows]) for k in rows[0]}
    if not np.any(col["count"] > 0):
        raise InputError(f"PAPE views of model {model.obj_id} ({model.name}): no view has an edge point")
    rest_i, az_d, el_d, co = (np.asarray(v) for v in zip(*meta, strict=True))
    return ViewSet(
        obj_id=model.obj_id,
        cam_from_obj=np.asarray(poses),
        rest=rest_i.astype(np.int16),
        azimuth_deg=az_d.astype(np.float32),
        elevation_deg=el_d.astype(np.float32),
        coarse=co.astype(bool),
        points=col["pts"],
        orientation=np.nan_to_num(col["ori"]),
        rel_depth=col["dep"],
        hue=col["hue"],
        count=col["count"].astype(np.int32),
        cue_grey=col["g"],
        cue_mask=col["m"],
        cue_depth=col["d"],
        cue_normal=col["n"],
        cue_px=intr.width / grid.cue_size_px,
        focal_px=grid.focal_px,
        distance_m=grid.distance_m,
        diameter_m=float(model.diameter),
        azimuth_step_deg=float(grid.azimuth_step_deg),
        elevation_step_deg=float(grid.elevation_step_deg),
    )
