"""Training-free detector for textureless objects: support planes out, depth clusters in (paper 000 pipelines).

RANSAC support planes (:func:`posekit.geometry.planes.find_support_planes`) are removed where
their support region spans more than an object could, the rest is cut at depth jumps into
connected clusters, and each cluster gets the model whose box sizes (then mean chromaticity)
fit its PCA extents best. Boxes are in pixel-edge coordinates; masks are full resolution.
Rationale: docs/methods/000.md, ``detectors.depth_clusters``.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from posekit.geometry.camera import depth_to_point_map
from posekit.geometry.columns import column_mean
from posekit.geometry.planes import point_directions
from posekit.geometry.segments import segment_settings, support_free_segments
from posekit.stages import Detector, Models, StageParams
from posekit.types import Detection, Frame, ObjectModel

__all__ = ["DepthClusterDetector", "size_cost"]


def size_cost(extents: np.ndarray, model_sizes: np.ndarray) -> float:
    """Relative misfit of a cluster's two largest extents ``(2,)`` to the best pair of ``model_sizes (3,)``."""
    s = np.sort(model_sizes)[::-1]
    pairs = np.array([[s[0], s[1]], [s[0], s[2]], [s[1], s[2]]])
    rel = np.abs(extents[None, :] - pairs) / np.maximum(pairs, 1e-6)
    return float(rel.sum(axis=1).min())


def _chromaticity(rgb: np.ndarray) -> np.ndarray:
    """(3,) colour with the intensity divided out (r, g, b) / (r + g + b): robust to shading."""
    return rgb / max(float(rgb.sum()), 1e-6)


def _mean_color(model: ObjectModel) -> np.ndarray | None:
    if model.vertex_colors is None:
        return None
    return model.vertex_colors.astype(float).mean(axis=0)


class DepthClusterDetector(Detector):
    """Support planes removed by RANSAC, the rest clustered; classes from model sizes (and colour)."""

    class Params(StageParams):
        max_planes: int = Field(
            10, ge=0, le=100, description="planes sought: floor, shelf boards and their fronts, back, sides, wall"
        )
        plane_distance_m: float = Field(0.01, gt=0, description="RANSAC inlier distance, m")
        min_plane_fraction: float = Field(
            0.005, gt=0, le=1, description="smallest share of the sampled points a plane must hold (a shelf back: ~2 %)"
        )
        ransac_iterations: int = Field(200, ge=10, le=100_000, description="triplet hypotheses scored per plane")
        min_support_diameters: float = Field(
            1.5, ge=0, description="a plane is background when its support region spans ≥ this × the largest diameter"
        )
        support_margin_m: float = Field(
            0.02, ge=0, description="growth of a support's rectangle, m (the 4-px grid at 1 m)"
        )
        max_coplanar_fraction: float = Field(
            0.8, ge=0, le=1, description="a cluster with more of its pixels on one support's plane is part of it"
        )
        plane_sample_stride: int = Field(4, ge=1, le=64, description="pixel stride of the points used for RANSAC")
        depth_jump: float = Field(0.03, gt=0, description="neighbours farther apart than this × z are cut apart")
        min_area_px: int = Field(
            150, ge=1, le=10_000_000, description="smallest cluster, px at 640×480 (scaled with the resolution)"
        )
        max_depth_m: float = Field(3.0, gt=0, description="depth beyond this is ignored, m")
        size_tolerance: float = Field(0.6, gt=0, description="largest size misfit accepted (sum of 2 relative errors)")
        same_size_margin: float = Field(0.05, ge=0, description="models within this misfit of the best tie on size")
        use_color: bool = Field(
            True, description="break size ties by mean chromaticity when models have vertex colours"
        )
        max_chroma_distance: float = Field(
            0.15, gt=0, description="clusters farther than this from the model's mean chromaticity are clutter"
        )

    requires = frozenset({"depth", "mesh"})

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        p = self.params
        depth = np.where(frame.depth <= p.max_depth_m, frame.depth, 0.0).astype(np.float32)
        points = depth_to_point_map(depth, frame.intrinsics)
        diameter_m = max((m.diameter for m in models.values()), default=0.0)
        settings = segment_settings(p, min_extent_m=p.min_support_diameters * diameter_m)
        segments = support_free_segments(points, depth > 0, self.rng(frame), settings)
        out: list[Detection] = []
        for label in segments.kept:
            x, y, w, h = (int(v) for v in segments.stats[label, :4])
            box = (slice(y, y + h), slice(x, x + w))  # the cluster's work stays inside its box
            local = segments.labels[box] == label
            rgb = None if frame.rgb is None else frame.rgb[box][local]
            det = self._classify(points[box][local], rgb, segments.mask(label), segments.box_xyxy(label), models)
            if det is not None:
                out.append(det)
        out.sort(key=lambda d: -d.score)
        return out

    def _classify(
        self, pts: np.ndarray, rgb: np.ndarray | None, mask: np.ndarray, box_xyxy: np.ndarray, models: Models
    ) -> Detection | None:
        """The detection of one cluster: its points (n, 3), colours (n, 3) or None, (H, W) mask and (4,) box."""
        p = self.params
        vt = point_directions(pts)
        proj = vt[:2] @ pts.T  # (2, n): the extents are translation-free, so no centring
        extents = proj.max(axis=1) - proj.min(axis=1)
        ids = sorted(models)
        costs = np.array([size_cost(extents, models[i].bbox_size) for i in ids])
        best = float(costs.min())
        if best > p.size_tolerance:
            return None
        tied = [i for i, c in zip(ids, costs, strict=True) if c <= best + p.same_size_margin]
        chosen = ids[int(np.argmin(costs))]
        color_distance = None
        if p.use_color and rgb is not None:
            colors = {i: _mean_color(models[i]) for i in tied}
            if all(c is not None for c in colors.values()):
                seen = _chromaticity(column_mean(rgb.astype(float)))
                dist = {i: float(np.linalg.norm(_chromaticity(colors[i]) - seen)) for i in tied}  # type: ignore[arg-type]
                chosen = min(tied, key=dist.__getitem__)
                color_distance = dist[chosen]
                if color_distance > p.max_chroma_distance:
                    return None  # the right size but the wrong colour: clutter
        return Detection(
            obj_id=chosen,
            score=float(np.exp(-best)),
            bbox_xyxy=box_xyxy,
            mask=mask,
            extra={
                "size_cost": best,
                "extent_m": extents.round(4).tolist(),
                "candidates": tied,
                "chroma_distance": color_distance,
            },
        )
