"""Training-free detector for textureless objects: support planes out, depth clusters in (paper 000 pipelines).

RANSAC support planes (:func:`posekit.geometry.planes.find_support_planes`) are removed where
their support region spans more than an object could, and followed where they curve away from
their plane (a sagging cloth); the rest is cut at depth jumps and concave creases (where two
touching objects meet) into connected clusters, and each cluster gets the model whose box sizes
(then mean chromaticity) fit its PCA extents best. What is dropped is recorded with its reason
(:meth:`~posekit.stages.Stage.diagnose`): "merged with the support", "rejected by size",
"rejected by colour". Boxes are in pixel-edge coordinates; masks are full resolution.
Rationale: docs/methods/000.md, ``detectors.depth_clusters``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from pydantic import Field

from posekit.datasets.models import solidity
from posekit.features.chroma import N_BINS, histogram_overlap, model_chroma_histogram, region_chroma_histogram
from posekit.features.views import model_views
from posekit.geometry.camera import depth_to_point_map
from posekit.geometry.grouping import fragment_region, normal_known, region_relief, regroup_fragments
from posekit.geometry.planes import oriented_extents
from posekit.geometry.segments import (
    Segments,
    crease_edges,
    merge_interiors,
    segment_settings,
    support_free_segments,
)
from posekit.stages import Detector, Models, StageParams
from posekit.types import Detection, Frame, ObjectModel

__all__ = ["DepthClusterDetector", "size_cost"]

#: Extents run between these percentiles of the points (a few flying pixels at an edge do not stretch them).
_EXTENT_PERCENTILE = 1.0
#: Smallest view extent a misfit is relative to, m (a flat view has no depth; a thin tool's is millimetres).
_MIN_VIEW_EXTENT_M = 0.02
#: Models at least this solid (volume / hull volume) show no cavity; a region that does is not one of them.
_SOLID = 0.8
#: A region is a cavity when it lies this far behind its outline: m, and as a share of its smaller extent.
_CAVITY_M, _CAVITY_FRACTION = 0.003, 0.04
#: A region rejected by size with this share of its pixels on a support's plane includes part of the support.
_MERGED_COPLANAR = 0.2


def size_cost(
    extents: np.ndarray,
    model_sizes: np.ndarray,
    oversize_weight: float = 1.0,
    depth_weight: float = 0.0,
    slack_m: float = 0.0,
) -> float:
    """Relative misfit of a cluster's extents to a model's box sizes ``(3,)``.

    ``extents`` are the cluster's two largest (2,) or all three (3,) principal extents. The two
    largest are matched to the best pair of sizes, the third (if given) to the remaining size with
    ``depth_weight``: a single flat face seen alone falls short of it, two faces of one box cover it,
    and two objects side by side exceed it. A shortfall counts its relative size (occlusion hides part
    of an object); an excess beyond ``slack_m`` (depth noise, a fringe of edge pixels) counts
    ``oversize_weight`` times its relative size (a cluster larger than the object holds more than it).
    """
    s = np.sort(model_sizes)[::-1]
    triples = np.array([[s[0], s[1], s[2]], [s[0], s[2], s[1]], [s[1], s[2], s[0]]])[:, : len(extents)]
    diff = np.asarray(extents)[None, :] - triples
    excess = np.maximum(diff - slack_m, 0.0)
    rel = np.where(diff > 0, oversize_weight * excess, -diff) / np.maximum(triples, 1e-6)
    if len(extents) == 3:
        rel[:, 2] *= depth_weight
    return float(rel.sum(axis=1).min())


def _region_details(segments: Segments, label: int) -> dict[str, Any]:
    """What a diagnosis says about a region: its box, pixel count and share on a support's plane."""
    return {
        "box_xyxy": segments.box_xyxy(label).tolist(),
        "area_px": int(segments.stats[label, 4]),
        "coplanar": round(float(segments.coplanar[label]), 3),
    }


@dataclass(frozen=True)
class _Fit:
    """A cluster's best model (None: none fits, see ``reason``), its cost, size misfit and colour overlap."""

    obj_id: int | None
    cost: float
    size_cost: float
    color_overlap: float | None
    extents: np.ndarray
    tied: list[int]
    reason: str

    def details(self) -> dict[str, Any]:
        return {
            "size_cost": round(self.size_cost, 3),
            "extent_m": self.extents.round(4).tolist(),
            "color_overlap": None if self.color_overlap is None else round(self.color_overlap, 3),
        }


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
        support_curve_m: float = Field(
            0.06, ge=0, description="how far a support may curve below its plane (a sagging cloth), m; 0: planes only"
        )
        plane_sample_stride: int = Field(4, ge=1, le=64, description="pixel stride of the points used for RANSAC")
        depth_jump: float = Field(
            0.015, gt=0, description="neighbours farther apart than this × z are cut apart (touching objects: ~2 cm)"
        )
        bridge_px: int = Field(
            2, ge=0, le=32, description="necks narrower than ~2 × this + 1 px are cut (touching objects); 0: none"
        )
        regrow_px: int = Field(
            6, ge=0, le=64, description="crease-band pixels this close to a cluster join it afterwards, px; 0: never"
        )
        crease_angle_deg: float | None = Field(
            40.0, gt=0, le=180, description="concave folds sharper than this are cut, deg (None: depth jumps only)"
        )
        crease_stride_px: int = Field(
            3, ge=1, le=16, description="side of the pixel blocks the crease test samples, px"
        )
        crease_smooth_blocks: int = Field(3, ge=1, le=63, description="blocks the crease normals are smoothed over")
        crease_baseline_px: int = Field(
            2, ge=1, le=32, description="sample distance (blocks) of the pairs the crease test compares"
        )
        min_area_px: int = Field(
            150, ge=1, le=10_000_000, description="smallest cluster, px at 640×480 (scaled with the resolution)"
        )
        max_depth_m: float = Field(3.0, gt=0, description="depth beyond this is ignored, m")
        size_tolerance: float = Field(0.5, gt=0, description="largest size misfit accepted (sum of relative errors)")
        oversize_weight: float = Field(
            3.0, ge=0, description="weight of a cluster's excess over a model's size against a shortfall (occlusion)"
        )
        size_slack_m: float = Field(
            0.005, ge=0, description="excess over a model's size that costs nothing (depth noise, edge pixels), m"
        )
        depth_weight: float = Field(
            0.3, ge=0, description="weight of the third extent's misfit (the depth the cluster spans) in the size cost"
        )
        min_known_fraction: float = Field(
            0.85,
            ge=0,
            le=1,
            description="clusters with fewer pixels of usable surface normal are flying pixels at a depth edge",
        )
        use_views: bool = Field(
            True, description="match clusters to rendered views of each model (extents and colours), not its box"
        )
        same_size_margin: float = Field(0.05, ge=0, description="models within this misfit of the best tie on size")
        use_color: bool = Field(
            True, description="weigh colour in (chromaticity histograms) when models have vertex colours"
        )
        min_color_overlap: float = Field(
            0.4, ge=0, le=1, description="clusters sharing less of their colours with a model are not it (histogram ∩)"
        )
        color_weight: float = Field(
            2.0,
            ge=0,
            description="cost of an unshared colour share, against the size misfit (sum of 2 relative errors)",
        )
        split_regions: bool = Field(
            True, description="split a rejected cluster at colour and normal edges and regroup its pieces by fit"
        )
        color_edge: float = Field(
            0.06, gt=0, description="Lab colour change per px that cuts a rejected cluster (ΔE/100)"
        )
        resplit_above: float = Field(
            1.0, ge=0, description="a cluster fitted at a higher cost is also split, and the better explanation kept"
        )
        group_cost: float = Field(
            5.0,
            ge=0,
            description="cost of one more object when regrouping, in size misfit × the smallest cluster's area",
        )
        unexplained_cost: float = Field(
            1.5, ge=0, description="cost of leaving a piece that fits no model out of every group (regrouping), per px"
        )
        clutter_cost: float = Field(
            0.2, ge=0, description="cost of leaving a piece of the background's colours out of every group, per px"
        )
        normal_edge_deg: float = Field(
            30.0, gt=0, le=180, description="normal change between 3-px cells that cuts a rejected cluster, deg"
        )
        background_color: bool = Field(
            True,
            description="reject clusters whose colours are more the background's (supports, walls) than the model's",
        )

    requires = frozenset({"depth", "mesh"})

    def warm_up(self, models: Models) -> None:
        """Render every model's views and colour histograms now (~0.2–1.5 s a model), not on the first frame."""
        for model in models.values():
            if self.params.use_views:
                model_views(model)
            elif self.params.use_color:
                model_chroma_histogram(model)

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        p = self.params
        depth = np.where(frame.depth <= p.max_depth_m, frame.depth, 0.0).astype(np.float32)
        points = depth_to_point_map(depth, frame.intrinsics)
        diameter_m = max((m.diameter for m in models.values()), default=0.0)
        settings = segment_settings(p, min_extent_m=p.min_support_diameters * diameter_m, cut_both_sides=False)
        creases = crease_edges(points, depth > 0, p)
        segments = support_free_segments(points, depth > 0, self.rng(frame), settings, extra_edges=creases)
        self._note_support_merges(segments)
        segments = merge_interiors(segments)  # a container's inner wall, seen through its opening, joins it
        background = self._background_histogram(segments, frame)
        out: list[Detection] = []
        for label in segments.kept:
            out.extend(self._detect_region(segments, label, points, frame, models, background))
        out.sort(key=lambda d: -d.score)
        return out

    def _background_histogram(self, segments: Segments, frame: Frame) -> np.ndarray | None:
        """(N_BINS,) normalised chromaticity histogram of the pixels in no region (supports, walls, floor;
        every 4th pixel across and down), or None without colour or with ``background_color`` off."""
        p = self.params
        if frame.rgb is None or not (p.use_color and p.background_color):
            return None
        outside = (segments.labels[::4, ::4] == 0) & (segments.points[::4, ::4, 2] > 0)
        counts = region_chroma_histogram(frame.rgb[::4, ::4][outside])[0]
        return counts / counts.sum() if counts.sum() > 0 else None

    def _detect_region(
        self,
        segments: Segments,
        label: int,
        points: np.ndarray,
        frame: Frame,
        models: Models,
        background: np.ndarray | None = None,
    ) -> list[Detection]:
        """The detections of one region: itself when a model fits, else its regrouped pieces (or none,
        with the reason diagnosed). ``background``: see :meth:`_fit`."""
        p = self.params
        min_area = p.min_area_px * segments.labels.size / (640 * 480)
        x, y, w, h = (int(v) for v in segments.stats[label, :4])
        box = (slice(y, y + h), slice(x, x + w))  # the cluster's work stays inside its box
        local = segments.labels[box] == label
        rgb = None if frame.rgb is None else frame.rgb[box]
        features = np.zeros(N_BINS + 2)
        if rgb is not None:
            features[:N_BINS] = region_chroma_histogram(rgb[local])[0]
        features[N_BINS:] = normal_known(points[box], local).sum(), local.sum()
        fit = self._fit(points[box][local], features, models, background)
        if fit.obj_id is not None:
            fit = self._solid_check(fit, points[box], local, models)
        whole = [self._detection(fit, segments.mask(label), segments.box_xyxy(label))] if fit.obj_id else []
        if whole and (fit.cost <= p.resplit_above or not p.split_regions):
            return whole
        if p.split_regions and local.sum() >= 2 * min_area:
            found, split_cost = self._split(points[box], rgb, local, (x, y), models, min_area, frame.shape, background)
            # an imperfect fit of the whole keeps it unless its pieces, each a model, explain it better
            if found and (not whole or split_cost < fit.cost * local.sum()):
                return found
        if whole:
            return whole
        merged = segments.coplanar[label] >= _MERGED_COPLANAR
        self.diagnose(
            "merged with the support" if merged else fit.reason, **_region_details(segments, label), **fit.details()
        )
        return []

    def _note_support_merges(self, segments: Segments) -> None:
        """Diagnose the regions of object size dropped for lying mostly on a support's plane."""
        p = self.params
        min_area = p.min_area_px * segments.labels.size / (640 * 480)
        dropped = np.flatnonzero((segments.stats[:, 4] >= min_area) & (segments.coplanar > p.max_coplanar_fraction))
        for label in dropped[dropped > 0]:
            self.diagnose("merged with the support", **_region_details(segments, int(label)))

    def _fit(self, pts: np.ndarray, features: np.ndarray, models: Models, background: np.ndarray | None = None) -> _Fit:
        """The best model for a cluster's points (n, 3) and additive features (N_BINS + 2,: chromaticity
        counts, pixels with a surface normal, all pixels), or why none fits. A cluster sharing more of
        its colours with the ``background`` histogram (N_BINS,) than with the best model's view is a
        piece of the background (a cloth's fold over the table's edge, a patch of the wall)."""
        p = self.params
        extents = oriented_extents(pts, trim=_EXTENT_PERCENTILE)
        noisy = features[N_BINS] < p.min_known_fraction * features[N_BINS + 1]
        counts = features[:N_BINS] if p.use_color and features[:N_BINS].sum() > 0 else None
        ids = sorted(models)
        terms = np.array([self._terms(extents, counts, models[i]) for i in ids])  # (M, 2)
        sizes, overlap = terms[:, 0], terms[:, 1]
        fits_size = sizes <= p.size_tolerance
        colored = ~np.isnan(overlap)
        fits_color = ~colored | (overlap >= p.min_color_overlap)
        total = sizes + p.color_weight * np.where(colored, 1.0 - np.nan_to_num(overlap), 0.0)
        ok = fits_size & fits_color
        if not ok.any():
            k = int(np.argmin(sizes))
            reason = "rejected by size" if not fits_size.any() else "rejected by colour"
            color = None if np.isnan(overlap[k]) else float(overlap[k])
            return _Fit(None, float(total[k]), float(sizes[k]), color, extents, [], reason)
        k = int(np.argmin(np.where(ok, total, np.inf)))
        tied = [
            i for i, c, good in zip(ids, sizes, fits_size, strict=True) if good and c <= sizes[k] + p.same_size_margin
        ]
        color = None if np.isnan(overlap[k]) else float(overlap[k])
        if background is not None and counts is not None and color is not None:
            if float(histogram_overlap(counts, background)) > color:
                return _Fit(None, float(total[k]), float(sizes[k]), color, extents, [], "the colour of the background")
        if noisy:  # its size and colours may fit, but it has no surface: flying pixels between two depths
            return _Fit(None, float(total[k]), float(sizes[k]), color, extents, [], "noise at a depth edge")
        return _Fit(ids[k], float(total[k]), float(sizes[k]), color, extents, tied, "")

    def _terms(self, extents: np.ndarray, counts: np.ndarray | None, model: ObjectModel) -> tuple[float, float]:
        """Size misfit and colour overlap (nan: no colour to compare) of a cluster against ``model``:
        against its best-matching rendered view (``use_views``), or its box sizes and whole-surface
        histogram."""
        p = self.params
        if not p.use_views:
            size = size_cost(extents, model.bbox_size, p.oversize_weight, p.depth_weight, p.size_slack_m)
            hist = model_chroma_histogram(model) if counts is not None else None
            return size, (np.nan if counts is None or hist is None else float(histogram_overlap(counts, hist)))
        views = model_views(model)
        diff = extents[None, :] - views.extents  # (V, 3): both sorted, largest first
        scale = np.maximum(views.extents, _MIN_VIEW_EXTENT_M)
        rel = np.where(diff > 0, p.oversize_weight * np.maximum(diff - p.size_slack_m, 0.0), -diff) / scale
        size_v = rel[:, 0] + rel[:, 1] + p.depth_weight * rel[:, 2]
        overlap_v = np.full(len(size_v), np.nan)
        if counts is not None and views.hist is not None:
            overlap_v = np.asarray(histogram_overlap(counts, views.hist))
        v = int(np.argmin(size_v + p.color_weight * (1.0 - np.nan_to_num(overlap_v, nan=1.0))))
        return float(size_v[v]), float(overlap_v[v])

    def _split(
        self,
        points: np.ndarray,
        rgb: np.ndarray | None,
        local: np.ndarray,
        origin: tuple[int, int],
        models: Models,
        min_area: float,
        shape: tuple[int, int],
        background: np.ndarray | None = None,
    ) -> tuple[list[Detection], float]:
        """Detections of the groups of a cluster's fragments (its box's points, colours and mask), and the
        partition's cost (Σ pixels × cost per pixel, plus ``group_cost`` per group beyond the first)."""
        p = self.params
        frags = fragment_region(points, rgb, local, color_edge=p.color_edge, normal_edge_deg=p.normal_edge_deg)

        def cost(pts: np.ndarray, counts: np.ndarray) -> tuple[float, object, bool]:
            fit = self._fit(pts, counts, models, background)
            if fit.obj_id is not None:
                return fit.cost, fit, True
            # a piece of the background's colours is background; any other belongs to an object (a known
            # one, whose print the camera renders off its albedo, or an unknown one)
            return (p.clutter_cost if fit.reason == "the colour of the background" else p.unexplained_cost), fit, False

        out = []
        groups = regroup_fragments(frags, cost, group_cost_px=p.group_cost * min_area)
        total = sum(float(g.sum()) * c for g, c, _, _ in groups) + p.group_cost * min_area * (len(groups) - 1)
        for group, _, fit, fits in groups:
            if not fits or group.sum() < min_area:
                continue
            fit = self._solid_check(fit, points, group, models)
            if fit.obj_id is None:
                continue
            ys, xs = np.nonzero(group)
            x0, y0 = origin
            full = np.zeros(shape, dtype=bool)
            full[y0 + ys, x0 + xs] = True
            box = np.array([x0 + xs.min(), y0 + ys.min(), x0 + xs.max() + 1, y0 + ys.max() + 1], dtype=np.float64)
            det = self._detection(fit, full, box)  # type: ignore[arg-type]
            det.extra["split"] = True
            out.append(det)
        return out, total

    def _solid_check(self, fit: _Fit, points: np.ndarray, mask: np.ndarray, models: Models) -> _Fit:
        """The fit, or a rejection when a solid model (solidity ≥ 0.8) was fitted to a region that lies
        behind its own outline: the inside of a container seen through its opening."""
        model_solidity = solidity(models[fit.obj_id]) if fit.obj_id is not None else None
        if model_solidity is None or model_solidity < _SOLID:
            return fit
        relief = region_relief(points, mask)
        if relief >= -max(_CAVITY_M, _CAVITY_FRACTION * float(fit.extents.min())):
            return fit
        return replace(fit, obj_id=None, reason="a cavity, not a solid object")

    @staticmethod
    def _detection(fit: _Fit, mask: np.ndarray, box_xyxy: np.ndarray) -> Detection:
        assert fit.obj_id is not None
        return Detection(
            obj_id=fit.obj_id,
            score=float(np.exp(-fit.size_cost)),
            bbox_xyxy=box_xyxy,
            mask=mask,
            extra={**fit.details(), "candidates": fit.tied},
        )
