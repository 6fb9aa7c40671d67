"""What a model looks like from around it: box extents and colours of rendered views.

A cluster of depth pixels is matched against these rather than against the model as a whole:
from the side a can shows a two-coloured label and a 10 × 7 cm outline; from above a grey disc.
Each view renders the model alone, its pixels covering what a 640 × 480 Kinect-class camera's
cover at 1 m (~1.75 mm), and measures the visible surface as a cluster is measured.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from posekit.datasets.albedo import has_colors, render_albedo
from posekit.features.chroma import DARK_ALBEDO, N_BINS, chroma_bins
from posekit.geometry.camera import depth_to_point_map
from posekit.geometry.planes import oriented_extents
from posekit.geometry.render import default_renderer
from posekit.geometry.se3 import look_at
from posekit.modelcache import persistent_cache
from posekit.types import CameraIntrinsics, ObjectModel

__all__ = ["ModelViews", "model_views"]

#: Metres per pixel the views are rendered at (a 640 × 480, 572 px camera at 1 m).
_FOOTPRINT_M = 1.0 / 572.0

#: Bumped when the views or their descriptors change, so that older entries cached on disk are not reused.
_VERSION = 1
_CACHE: weakref.WeakKeyDictionary[ObjectModel, dict[tuple, ModelViews]] = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class ModelViews:
    """Descriptors of V rendered views of one model.

    Attributes:
        extents: (V, 3) box extents of the visible surface, largest first, m.
        hist: (V, N_BINS) normalised chromaticity histogram of the visible albedo (dark faces in the dark bin),
            or None for a model without colours.
    """

    extents: np.ndarray
    hist: np.ndarray | None


def _view_directions(azimuths: int, elevations: tuple[float, ...]) -> np.ndarray:
    """(V, 3) unit directions from the object to the camera: a ring per elevation, and straight above."""
    out = [[0.0, 0.0, 1.0]]
    for el in elevations:
        for k in range(azimuths):
            az = 2 * math.pi * k / azimuths
            e = math.radians(el)
            out.append([math.cos(e) * math.cos(az), math.cos(e) * math.sin(az), math.sin(e)])
    return np.asarray(out)


def model_views(
    model: ObjectModel, *, azimuths: int = 12, elevations: tuple[float, ...] = (-30.0, 0.0, 30.0, 60.0)
) -> ModelViews:
    """The view descriptors of ``model`` (cached per model and views, in memory and on disk:
    :func:`posekit.modelcache.persistent_cache`): a ring of ``azimuths`` views at each of
    ``elevations`` (degrees, about the model's z) and one from straight above. Views from below
    are included: a model lying on its side shows its bottom to a camera above the table."""
    key = (int(azimuths), tuple(float(e) for e in elevations))
    per_model = _CACHE.setdefault(model, {})
    if key not in per_model:
        settings = {"azimuths": key[0], "elevations": list(key[1]), "version": _VERSION}
        per_model[key] = persistent_cache("views").get(
            model, settings, lambda: _render_views(model, *key), to_arrays=_to_arrays, from_arrays=_from_arrays
        )
    return per_model[key]


def _to_arrays(views: ModelViews) -> dict[str, np.ndarray]:
    return {"extents": views.extents} if views.hist is None else {"extents": views.extents, "hist": views.hist}


def _from_arrays(data: dict[str, np.ndarray]) -> ModelViews:
    return ModelViews(data["extents"], data.get("hist"))


def _render_views(model: ObjectModel, azimuths: int, elevations: tuple[float, ...]) -> ModelViews:
    """:func:`model_views`, rendered."""
    distance = max(0.5, 2.0 * model.diameter)
    f = distance / _FOOTPRINT_M
    size = math.ceil(1.3 * model.diameter / _FOOTPRINT_M) | 1  # the model and a margin, in pixels
    intr = CameraIntrinsics(fx=f, fy=f, cx=(size - 1) / 2, cy=(size - 1) / 2, width=size, height=size)
    renderer = default_renderer()
    centre = model.bbox_min + 0.5 * model.bbox_size
    extents, hists = [], []
    for d in _view_directions(azimuths, elevations):
        up = [0.0, 1.0, 0.0] if abs(d[2]) > 0.99 else [0.0, 0.0, 1.0]
        cam_from_obj = look_at(eye=centre + distance * d, target=centre, up=up)
        out = renderer.render_scene(intr, [(model, cam_from_obj)], uvs=True)
        mask = out.instance == 0
        points = depth_to_point_map(out.depth.astype(np.float32), intr)
        extents.append(oriented_extents(points[mask]))
        if has_colors(model):
            rgb, seen = render_albedo(model, cam_from_obj, intr, renderer=renderer)
            idx, wts, _ = chroma_bins(rgb[seen], min_brightness=DARK_ALBEDO)
            counts = np.bincount(idx.ravel(), weights=wts.ravel(), minlength=N_BINS)
            hists.append(counts / max(float(counts.sum()), 1e-300))
    return ModelViews(np.asarray(extents), np.asarray(hists) if hists else None)
