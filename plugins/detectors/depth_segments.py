"""Class-agnostic, training-free object masks from depth: support planes out, cut at depth jumps and creases.

The default mask source of paper 003's pipeline (the paper uses YOLO-World or Grounding DINO boxes
and SAM masks, §3.1), so that it runs with nothing downloaded. RANSAC support planes larger than
any object (a table) are removed, the rest is cut at depth discontinuities and at concave
creases (a cup standing on a plate) into regions (:mod:`posekit.geometry.segments`). A region
is kept when its size fits an object. With ``depthless``, the holes without depth that a support
surrounds are proposed too (``extra["depthless"]``): black ware under a LiDAR returns no depth,
and ``estimators.grid_transformer`` poses such a mask from its silhouette. Detections carry no
``obj_id`` (label ``"object"``): a downstream estimator names the category.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from posekit.geometry.camera import depth_to_point_map
from posekit.geometry.segments import (
    crease_edges,
    depthless_regions,
    merge_interiors,
    segment_settings,
    support_free_segments,
)
from posekit.stages import Detector, Models, StageParams
from posekit.types import Detection, Frame

__all__ = ["DepthSegmentDetector"]

#: The region points an extent is measured on (a strided subset of larger regions).
_EXTENT_POINTS = 4000


class DepthSegmentDetector(Detector):
    """Object masks without models: regions of the depth image above its support planes."""

    class Params(StageParams):
        max_planes: int = Field(6, ge=0, le=100, description="planes sought: the table, the floor, walls")
        plane_distance_m: float = Field(0.008, gt=0, description="RANSAC inlier distance, m")
        min_plane_fraction: float = Field(0.02, gt=0, le=1, description="smallest share of the points a plane holds")
        ransac_iterations: int = Field(200, ge=10, le=100_000, description="triplet hypotheses scored per plane")
        plane_sample_stride: int = Field(4, ge=1, le=64, description="pixel stride of the points used for RANSAC")
        min_support_extent_m: float = Field(
            0.45, ge=0, description="a plane whose region spans this is a support, m (a plate is ≤ 0.3 m)"
        )
        support_margin_m: float = Field(0.02, ge=0, description="growth of a support's rectangle, m")
        max_coplanar_fraction: float = Field(
            0.8, ge=0, le=1, description="a region with more of its pixels on a support's plane is part of it"
        )
        depth_jump: float = Field(0.03, gt=0, description="neighbours farther apart than this × z are cut apart")
        crease_angle_deg: float | None = Field(
            70.0, gt=0, le=180, description="concave folds sharper than this are cut, deg (None: depth jumps only)"
        )
        crease_stride_px: int = Field(
            3, ge=1, le=16, description="side of the pixel blocks the crease test samples, px"
        )
        crease_smooth_blocks: int = Field(
            3, ge=1, le=63, description="blocks the crease normals are smoothed over, per side"
        )
        crease_baseline_px: int = Field(
            2, ge=1, le=32, description="sample distance (blocks) of the pairs the crease test compares"
        )
        min_area_px: int = Field(
            300, ge=1, le=10_000_000, description="smallest region, px at 640×480 (scaled with the resolution)"
        )
        min_extent_m: float = Field(0.02, ge=0, description="regions whose largest extent is below this are noise, m")
        max_extent_m: float = Field(
            0.5, gt=0, description="regions whose largest extent exceeds this are background, m"
        )
        max_depth_m: float = Field(3.0, gt=0, description="depth beyond this is ignored, m")
        merge_interiors: bool = Field(
            True, description="a region seen through another's opening (a cup's inner wall) joins it"
        )
        fill_holes: bool = Field(
            True, description="add what a region encloses (a plate's centre, flush with the table)"
        )
        depthless: bool = Field(
            True, description="also propose the holes without depth that a support surrounds (black ware)"
        )
        depthless_on_support: float = Field(
            0.6, ge=0, le=1, description="least share of a hole's ring on a support for it to be proposed"
        )

    requires = frozenset({"depth"})

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        p = self.params
        assert frame.depth is not None
        depth = np.where(frame.depth <= p.max_depth_m, frame.depth, 0.0).astype(np.float32)
        points = depth_to_point_map(depth, frame.intrinsics)
        creases = crease_edges(points, depth > 0, p)
        settings = segment_settings(p, min_extent_m=p.min_support_extent_m, cut_both_sides=False)
        segments = support_free_segments(points, depth > 0, self.rng(frame), settings, extra_edges=creases)
        if p.merge_interiors:
            segments = merge_interiors(segments)
        out: list[Detection] = []
        for label in segments.kept:
            mask = segments.filled_mask(label) if p.fill_holes else segments.mask(label)
            extent = _largest_extent_m(points[mask & (depth > 0)])
            if not p.min_extent_m <= extent <= p.max_extent_m:
                continue
            out.append(
                Detection(
                    obj_id=None,
                    label="object",
                    score=float(1.0 - segments.coplanar[label]),
                    bbox_xyxy=segments.box_xyxy(label),
                    mask=mask,
                    extra={"extent_m": round(extent, 4), "area_px": int(segments.stats[label, 4])},
                )
            )
        if p.depthless:
            out.extend(self._depthless(frame, points, segments.supports))
        out.sort(key=lambda d: -d.score)
        return out

    def _depthless(self, frame: Frame, points: np.ndarray, supports: list) -> list[Detection]:
        """Holes without depth on a support, scored half their ring's support share (below any region with depth)."""
        p = self.params
        assert frame.depth is not None
        scale = frame.depth.shape[0] * frame.depth.shape[1] / (640 * 480)
        found = depthless_regions(
            frame.depth > 0, points, supports, frame.intrinsics.fx, min_area_px=max(1, round(p.min_area_px * scale)),
            extent_m=(p.min_extent_m, p.max_extent_m), min_on_support=p.depthless_on_support,
            distance_m=p.plane_distance_m,
        )  # fmt: skip
        return [
            Detection(obj_id=None, label="object", score=0.5 * r.support_share, bbox_xyxy=r.box_xyxy, mask=r.mask,
                      extra={"extent_m": round(r.extent_m, 4), "area_px": int(r.mask.sum()), "depthless": True})
            for r in found
        ]  # fmt: skip

    @staticmethod
    def contract_scene() -> Any:
        """The default scene: a box before a wall, the wall a support plane."""
        from posekit.testing.scenes import default_scene

        return default_scene()


def _largest_extent_m(points: np.ndarray) -> float:
    """The region's spread along its principal axis, m (points: (N, 3))."""
    sub = points[:: max(1, len(points) // _EXTENT_POINTS)]
    centred = sub - sub.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    proj = centred @ vt[0]
    return float(proj.max() - proj.min())
