"""Which of a pose's twins the frame agrees with: its depth, and the colours the model's print shows.

Each candidate pose is rendered once in a window around the object (depth and unlit surface
colours, :func:`~posekit.datasets.albedo.render_albedo_depth`). Its **geometry** score is the
share of the object's pixels it explains (rendered within ``delta_m`` of the measured depth) less
the share it contradicts (rendered more than ``delta_m`` in front of the measured surface, where
the camera would have seen it). Its **appearance** score is the normalised cross-correlation of
the rendered colours with the image over the explained pixels, each channel's mean removed first
and the channels pooled: a light's brightness and tint (a gain and an offset per channel) leave it
unchanged, shading is the same for every twin (they share the geometry), and what is left is
whether the print lines up.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from posekit.datasets.albedo import has_colors, render_albedo_depth_batch
from posekit.geometry.camera import project
from posekit.types import CameraIntrinsics, Frame, ObjectModel

__all__ = [
    "ObjectView",
    "TwinScores",
    "crop_intrinsics",
    "object_view",
    "object_window",
    "score_poses",
    "score_poses_against_frame",
]

#: Fewest explained pixels that give a pose an appearance score.
_MIN_PIXELS = 30


@dataclass(frozen=True)
class TwinScores:
    """Per-candidate scores (B,) of :func:`score_poses_against_frame`.

    Attributes:
        geometry: explained minus contradicted share of the object's pixels with depth, −1..1.
        appearance: colour correlation over the explained pixels, −1..1; nan without colours,
            without an RGB image or with fewer than 30 explained pixels.
        pixels: explained pixels per candidate.
        colours: (B, k, 3) each candidate's rendered colours on the k pixels they all explain
            (most of them when few are common), or None without an appearance score.
        observed: (k, 3) the image's colours there, 0..1, or None.
        depth_errors: (B, m) each candidate's depth error on the m object pixels any candidate
            covers, capped at ``delta_m`` (``delta_m`` where it misses), m.
        rendered_z: (B, m) each candidate's rendered depth there (0: a miss), m.
    """

    geometry: np.ndarray
    appearance: np.ndarray
    pixels: np.ndarray
    colours: np.ndarray | None = None
    observed: np.ndarray | None = None
    depth_errors: np.ndarray | None = None
    rendered_z: np.ndarray | None = None

    def depth_preference(self, a: int, b: int, min_pixels: int = 10, apart_m: float = 0.0015) -> tuple[float, int]:
        """How much closer candidate ``a``'s rendered depth lies to the measured depth than ``b``'s,
        m, on the object's pixels where the two renders differ (by more than ``apart_m``, or one
        misses): a key or a flap 2-6 mm proud shows there and nowhere else; (0, n) below
        ``min_pixels`` such pixels."""
        if self.depth_errors is None or self.rendered_z is None:
            return 0.0, 0
        za, zb = self.rendered_z[a], self.rendered_z[b]
        differ = ((za > 0) != (zb > 0)) | (np.abs(za - zb) > apart_m)
        n = int(differ.sum())
        if n < min_pixels:
            return 0.0, n
        return float((self.depth_errors[b, differ] - self.depth_errors[a, differ]).mean()), n

    def preference(self, a: int, b: int, min_pixels: int = _MIN_PIXELS) -> tuple[float, int]:
        """How much better candidate ``a`` matches the image than ``b`` where the two look different
        (correlation of ``a`` minus that of ``b``, pixels weighted by their colour difference), and
        the number of pixels that differ by more than 0.1; (0, n) when fewer than ``min_pixels`` do."""
        if self.colours is None or self.observed is None:
            return 0.0, 0
        diff = np.abs(self.colours[a] - self.colours[b]).mean(axis=1)  # (k,)
        n = int((diff > 0.1).sum())
        if n < min_pixels:
            return 0.0, n
        pair = _pooled_ncc(self.observed, self.colours[[a, b]], diff)
        return float(pair[0] - pair[1]), n


def crop_intrinsics(intrinsics: CameraIntrinsics, x0: int, y0: int, x1: int, y1: int) -> CameraIntrinsics:
    """The camera of the pixel window [x0, x1) × [y0, y1) of ``intrinsics``' image."""
    return CameraIntrinsics(
        fx=intrinsics.fx, fy=intrinsics.fy, cx=intrinsics.cx - x0, cy=intrinsics.cy - y0, width=x1 - x0, height=y1 - y0
    )


def object_window(
    frame: Frame, model: ObjectModel, cam_from_obj: np.ndarray, region: np.ndarray | None, margin_px: int = 8
) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) pixel window holding the object: the region's box, else the projection of
    the model's bounding sphere at the pose, grown by ``margin_px`` and clipped to the image."""
    h, w = frame.shape
    if region is not None and region.any():
        ys, xs = np.nonzero(region)
        x0, y0, x1, y1 = int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1
    else:
        centre = cam_from_obj[:3, :3] @ model.center + cam_from_obj[:3, 3]
        z = max(float(centre[2]), 1e-3)
        r_px = 0.5 * model.diameter * frame.intrinsics.fx / z
        uv = project(centre[None], frame.intrinsics)[0]
        x0, y0 = int(np.floor(uv[0] - r_px)), int(np.floor(uv[1] - r_px))
        x1, y1 = int(np.ceil(uv[0] + r_px)) + 1, int(np.ceil(uv[1] + r_px)) + 1
    x0, y0 = max(x0 - margin_px, 0), max(y0 - margin_px, 0)
    x1, y1 = min(x1 + margin_px, w), min(y1 + margin_px, h)
    return x0, y0, max(x1, x0 + 1), max(y1, y0 + 1)


@dataclass(frozen=True)
class ObjectView:
    """The frame cut to one object's window: what every candidate pose of it is scored against.

    Attributes:
        intrinsics: the window's camera; depth: (h, w) float32 m; rgb: (h, w, 3) float32 0..1,
            or None (no image, or a model without colours); region: (h, w) bool the object's
            pixels (a detection mask), or None.
    """

    intrinsics: CameraIntrinsics
    depth: np.ndarray
    rgb: np.ndarray | None
    region: np.ndarray | None

    def halved(self) -> ObjectView:
        """Every second pixel of every second row (a quarter of the rays, for coarse search): pixel
        (u, v) of the result is pixel (2u, 2v) here."""
        k = self.intrinsics
        intr = CameraIntrinsics(
            fx=k.fx / 2, fy=k.fy / 2, cx=k.cx / 2, cy=k.cy / 2, width=(k.width + 1) // 2, height=(k.height + 1) // 2
        )
        rgb = None if self.rgb is None else self.rgb[::2, ::2]
        region = None if self.region is None else self.region[::2, ::2]
        return ObjectView(intr, self.depth[::2, ::2], rgb, region)


def object_view(frame: Frame, model: ObjectModel, cam_from_obj: np.ndarray, region: np.ndarray | None) -> ObjectView:
    """The :class:`ObjectView` of ``model`` near ``cam_from_obj`` (4, 4) in ``frame`` (its window:
    :func:`object_window`)."""
    x0, y0, x1, y1 = object_window(frame, model, cam_from_obj, region)
    rgb = None
    if frame.rgb is not None and has_colors(model):
        rgb = np.asarray(frame.rgb[y0:y1, x0:x1], dtype=np.float32) / 255.0
    return ObjectView(
        crop_intrinsics(frame.intrinsics, x0, y0, x1, y1),
        np.asarray(frame.depth[y0:y1, x0:x1], dtype=np.float32),
        rgb,
        None if region is None else np.asarray(region[y0:y1, x0:x1], dtype=bool),
    )


def score_poses_against_frame(
    frame: Frame,
    model: ObjectModel,
    cam_from_obj: np.ndarray,
    region: np.ndarray | None,
    *,
    delta_m: float = 0.01,
) -> TwinScores:
    """Geometry and appearance scores of candidate poses (B, 4, 4) of ``model`` in ``frame``.

    Args:
        frame: needs depth; RGB for the appearance scores.
        model: the object.
        cam_from_obj: (B, 4, 4) candidate poses (twins of one estimate: they cover the same pixels).
        region: (H, W) bool the object's pixels (a detection mask), or None for the pixels any
            candidate covers.
        delta_m: depth agreement of an explained pixel, m.
    """
    poses = np.asarray(cam_from_obj, dtype=np.float64).reshape(-1, 4, 4)
    return score_poses(object_view(frame, model, poses[0], region), model, poses, delta_m=delta_m)


def score_poses(view: ObjectView, model: ObjectModel, cam_from_obj: np.ndarray, *, delta_m: float = 0.01) -> TwinScores:
    """:func:`score_poses_against_frame` in a prepared :class:`ObjectView` (several rounds of candidates
    of one object share it)."""
    poses = np.asarray(cam_from_obj, dtype=np.float64).reshape(-1, 4, 4)
    depth = view.depth
    albedo, masks, z = render_albedo_depth_batch(model, poses, view.intrinsics)  # one ray cast for all
    objects = (view.region if view.region is not None else masks.any(axis=0)) & (depth > 0)
    n_objects = max(int(objects.sum()), 1)
    seen = masks & objects
    explained = seen & (np.abs(z - depth) < delta_m)
    contradicted = seen & (depth > z + delta_m)
    pixels = explained.sum(axis=(1, 2))
    geometry = (pixels - contradicted.sum(axis=(1, 2))) / n_objects
    if view.rgb is None:
        scores = TwinScores(geometry, np.full(len(poses), np.nan), pixels)
    else:
        scores = _appearance(view.rgb, albedo, explained, geometry, pixels)
    covered = objects & masks.any(axis=0)  # per candidate: its capped depth error, delta_m where it misses
    rendered = np.where(masks[:, covered], z[:, covered], 0.0)
    errors = np.where(rendered > 0, np.minimum(np.abs(rendered - depth[covered]), delta_m), delta_m)
    return replace(scores, depth_errors=errors, rendered_z=rendered)


def _appearance(
    rgb: np.ndarray,
    albedo: np.ndarray,
    explained: np.ndarray,
    geometry: np.ndarray,
    pixels: np.ndarray,
) -> TwinScores:
    """The scores with each candidate's weighted colour correlation: its albedo (B, h, w, 3) against
    ``rgb`` (h, w, 3) over the pixels every candidate explains, each pixel weighted by how much the
    candidates' colours differ there (where they all agree it says nothing about which is right)."""
    out = np.full(len(albedo), np.nan)
    common = explained.all(axis=0)
    if common.sum() < _MIN_PIXELS:
        common = explained.sum(axis=0) * 2 >= len(albedo)  # pixels most candidates explain
    if common.sum() < _MIN_PIXELS:
        return TwinScores(geometry, out, pixels)
    colours = albedo[:, common]  # (B, k, 3)
    weight = colours.std(axis=0).mean(axis=1) if len(albedo) > 1 else np.ones(colours.shape[1])
    if weight.sum() <= 1e-9:  # every candidate looks the same: nothing to tell them apart by
        weight = np.ones_like(weight)
    observed = rgb[common]
    scored = pixels >= _MIN_PIXELS
    out[scored] = _pooled_ncc(observed, colours[scored], weight)
    return TwinScores(geometry, out, pixels, colours, observed)


def _pooled_ncc(observed: np.ndarray, rendered: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Weighted correlation of (k, 3) observed colours with each of (B, k, 3) rendered ones (or one,
    (k, 3)), pixel weights (k,): each channel's weighted mean removed, channels pooled."""
    w = (weight / weight.sum())[:, None]
    a = observed - (w * observed).sum(axis=0)
    b = rendered - (w * rendered).sum(axis=-2, keepdims=True)
    num = (w * a * b).sum(axis=(-2, -1))
    denom = np.sqrt((w * a * a).sum() * (w * b * b).sum(axis=(-2, -1)))
    return np.where(denom > 1e-12, num / np.maximum(denom, 1e-300), 0.0)
