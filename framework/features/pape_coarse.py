"""PAPE's coarse search (paper 004, PAPE §II-B, II-C): eq. 6's voting table and its maxima.

Over the coarse views, the in-plane rotation ``α`` and the scale ``sc``, eq. 3's Monte-Carlo
cross-correlation is computed as a voting table: each pair of a scene particle ``i`` (of ``L``)
and a view particle ``j`` (of ``L'``) whose orientations agree votes for the image position
``t = p_i − sc R_α p_j`` with weight ``w_j K_o K_c``; the table, blurred by the position kernel
``σ_pos``, has its maxima at the hypotheses. Where the scene point has a depth, the depth kernel is
applied at the scale it implies: the pair votes at ``sc = distance_m / (d_i − Δd_j)`` only (outside
``[sc_min, sc_max]`` it does not vote); without depth it votes at every scale with weight ``C₃``.
Depth thus fixes the scale, which tells equal shapes of different sizes apart. With gravity known
(``SceneData.up_cam``), ``α`` and the views' elevations are searched near what each particle's image
position implies (:func:`expected_view`).

The hypotheses go on to :mod:`posekit.features.pape_search`'s precision search, which holds the
settings and scene types used here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from posekit.features.pape import HUE_LEVELS, hue_codes, hue_kernel_table, orientation_kernel
from posekit.features.pape_views import ViewSet
from posekit.lazy import lazy_module
from posekit.types import CameraIntrinsics

if TYPE_CHECKING:
    from posekit.features.pape_search import SceneData, SearchSettings

ndimage = lazy_module("scipy.ndimage")

__all__ = ["Peak", "angle_bins", "coarse_search", "expected_view", "focal_ratio"]

#: A coarse hypothesis: (score, view index, α rad, sc, x px, y px).
Peak = tuple[float, int, float, float, float, float]


def angle_bins(angle: np.ndarray, n: int) -> np.ndarray:
    """Orientation bin (of ``n`` over [0, π)) of each angle; NaN (padding) falls in bin 0."""
    return (np.floor(np.mod(np.nan_to_num(angle), np.pi) / (np.pi / n)).astype(np.int64)) % n


def expected_view(intr: CameraIntrinsics, up_cam: np.ndarray, points_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) in-plane rotation (rad) and (N,) elevation (deg) of upright views seen at ``points_px``.

    An upright training view turned onto the ray through a pixel (:func:`hypothesis_rotation`)
    shows the world's up at the angle returned; the camera sits at the returned elevation above
    a horizontal plane through the point.

    Args:
        points_px: (N, 2) pixels.
    """
    r = np.stack(
        [(points_px[:, 0] - intr.cx) / intr.fx, (points_px[:, 1] - intr.cy) / intr.fy, np.ones(len(points_px))], 1
    )
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    # the minimal rotation from the optical axis to r, applied inversely to up: Rodrigues in closed form
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(np.broadcast_to(z, r.shape), r)
    sin = np.linalg.norm(axis, axis=1)
    cos = r[:, 2]
    k = np.where(sin[:, None] > 1e-12, axis / np.maximum(sin, 1e-12)[:, None], 0.0)
    u = np.broadcast_to(up_cam, r.shape)
    # rotate u by −angle about k
    u_r = (
        u * cos[:, None] - np.cross(k, u) * sin[:, None] + k * np.sum(k * u, axis=1, keepdims=True) * (1 - cos)[:, None]
    )
    roll = np.arctan2(u_r[:, 0], -u_r[:, 1])
    elevation = np.degrees(np.arcsin(np.clip(-np.sum(r * u, axis=1), -1.0, 1.0)))
    return roll, elevation


def focal_ratio(scene: SceneData, views: ViewSet) -> float:
    """The scene camera's focal length over the training views'."""
    return 0.5 * (scene.intrinsics.fx + scene.intrinsics.fy) / views.focal_px


def _bin_pairs(
    test_bins: np.ndarray,
    train_bins: np.ndarray,
    n_bins: int,
    allowed: np.ndarray | None = None,
    train_group: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(scene index, view-particle index) of every pair whose orientation bins differ by at most one.

    With ``allowed`` ((G, L) bool over the scene points) and ``train_group`` ((N',) int in [0, G)),
    a view particle pairs only with the scene points allowed in its group. Pairs come by bin
    offset, then view particle, then scene point.
    """
    if allowed is None:
        allowed, train_group = np.ones((1, len(test_bins)), bool), np.zeros(len(train_bins), np.int64)
    group, item = np.nonzero(allowed)  # group-major, ascending scene points within a group
    keys = group * n_bins + test_bins[item]
    order = item[np.argsort(keys, kind="stable")]
    counts = np.bincount(keys, minlength=len(allowed) * n_bins)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out_i, out_j = [], []
    for offset in (-1, 0, 1):
        b = train_group * n_bins + (train_bins + offset) % n_bins
        n = counts[b]
        total = int(n.sum())
        if total == 0:
            continue
        j = np.repeat(np.arange(len(train_bins)), n)
        within = np.arange(total) - np.repeat(np.cumsum(n) - n, n)
        out_i.append(order[np.repeat(starts[b], n) + within])
        out_j.append(j)
    if not out_i:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(out_i), np.concatenate(out_j)


def _grid_values(lo: float, hi: float, step: float) -> np.ndarray:
    n = max(1, math.floor((hi - lo) / step + 1e-9) + 1)
    return lo + step * np.arange(n)


@dataclass(frozen=True)
class _VoteParticles:
    """The coarse views' first ``L'`` particles, flat (N',), at the scene's focal length."""

    vid: np.ndarray  # view column
    x: np.ndarray
    y: np.ndarray
    orientation: np.ndarray
    bins: np.ndarray
    rel_depth: np.ndarray
    hue_code: np.ndarray
    weight: np.ndarray
    group: np.ndarray  # index into ``elevations``
    elevations: np.ndarray


def _vote_particles(scene: SceneData, views: ViewSet, settings: SearchSettings, view_ids: np.ndarray) -> _VoteParticles:
    Lp = settings.particles_view
    k = focal_ratio(scene, views)
    valid = np.arange(views.points.shape[1])[None, :Lp] < views.count[view_ids, None]
    vid, jid = np.nonzero(valid)
    p_j = views.points[view_ids[vid], jid].astype(np.float64) * k
    a_j = views.orientation[view_ids[vid], jid].astype(np.float64)
    n_v = np.maximum(views.count[view_ids[vid]], 1).astype(np.float64)
    elevations, group = np.unique(views.elevation_deg[view_ids[vid]].astype(np.float64), return_inverse=True)
    return _VoteParticles(
        vid=vid,
        x=p_j[:, 0].copy(),
        y=p_j[:, 1].copy(),
        orientation=a_j,
        bins=angle_bins(a_j, settings.orientation_bins),
        rel_depth=np.nan_to_num(views.rel_depth[view_ids[vid], jid].astype(np.float64)),
        hue_code=hue_codes(views.hue[view_ids[vid], jid]).astype(np.int64),
        weight=np.power(n_v, 1.0 - settings.weight_c) / np.minimum(n_v, Lp),  # a particle stands for n / L' features
        group=group.reshape(-1),
        elevations=elevations,
    )


def coarse_search(scene: SceneData, views: ViewSet, settings: SearchSettings, view_ids: np.ndarray) -> list[Peak]:
    """The best ``settings.candidates`` maxima of the voting table over (view, α, sc, t) (eq. 3, 6), best first.

    Maxima closer than 15 % of the object's diameter to a better one are left out. The peaks' view
    indices are into ``views`` (``view_ids``: the coarse views searched).
    """
    vp = _vote_particles(scene, views, settings, view_ids)
    part = scene.particles
    scales = _grid_values(settings.scale[0], settings.scale[1], settings.scale_step)
    allowed = None
    if scene.up_cam is not None:  # gravity: α about each particle's expected roll; views near its elevation
        roll_i, elev_i = expected_view(scene.intrinsics, scene.up_cam, part.points.astype(np.float64))
        offsets = np.radians(_grid_values(*settings.gravity_alpha_deg, settings.alpha_step_deg))
        allowed = np.abs(elev_i[None, :] - vp.elevations[:, None]) <= settings.gravity_elevation_tol_deg
    else:
        roll_i = np.zeros(len(part))
        offsets = np.radians(_grid_values(*settings.alpha_deg, settings.alpha_step_deg))
        offsets = offsets[offsets < offsets[0] + 2 * np.pi - 1e-9]
    found: list[Peak] = []
    cell = settings.vote_cell_px
    for offset in offsets:
        table = _vote_table(scene, views, settings, vp, len(view_ids), roll_i + offset, scales, allowed)
        S, V, Hc, Wc = table.shape
        table = table.reshape(S * V, Hc, Wc)
        used = np.flatnonzero(table.any(axis=(1, 2)))  # an empty (sc, view) slice stays 0: no maximum of it
        blurred = ndimage.gaussian_filter(table[used], (0, 1.0, 1.0), truncate=2.0)
        peaks = _peaks(blurred, used, V, scales, float(offset), cell, settings.candidates)
        if scene.up_cam is not None and peaks:
            rolls = expected_view(scene.intrinsics, scene.up_cam, np.array([[pk[4], pk[5]] for pk in peaks]))[0]
            peaks = [
                (sco, vi, al + float(r), sc, x, y) for (sco, vi, al, sc, x, y), r in zip(peaks, rolls, strict=True)
            ]
        found.extend(peaks)
    found.sort(key=lambda f: -f[0])
    k = focal_ratio(scene, views)
    return _distinct(
        found, view_ids, settings.candidates, min_sep_px=0.15 * views.diameter_m * k * views.focal_px / views.distance_m
    )


def _vote_table(
    scene: SceneData,
    views: ViewSet,
    settings: SearchSettings,
    vp: _VoteParticles,
    V: int,
    alpha_i: np.ndarray,
    scales: np.ndarray,
    allowed: np.ndarray | None,
) -> np.ndarray:
    """(S, V, Hc, Wc) eq. 6 voting table of one coarse in-plane rotation (``alpha_i``: (L,) per scene particle)."""
    h, w = scene.depth.shape
    cell = settings.vote_cell_px
    Hc, Wc = math.ceil(h / cell), math.ceil(w / cell)
    S = len(scales)
    lo = scales[0] - 0.5 * settings.scale_step
    part = scene.particles
    B = settings.orientation_bins
    ti, tj = _bin_pairs(angle_bins(part.orientation - alpha_i, B), vp.bins, B, allowed, vp.group)
    # pairs with depth vote once, at the scale their depth implies; the others at every scale
    implied = views.distance_m / (np.take(part.depth_m.astype(np.float64), ti) - np.take(vp.rel_depth, tj))
    has = np.isfinite(implied)  # NaN without the scene point's depth
    si = np.floor((np.where(has, implied, 0.0) - lo) / settings.scale_step).astype(np.int64)
    none = np.flatnonzero(~has)
    pair = np.concatenate([np.flatnonzero(has & (si >= 0) & (si < S)), np.tile(none, S)])
    n_sel = len(pair) - S * len(none)
    sc, sbin = np.take(implied, pair), np.take(si, pair)
    sc[n_sel:], sbin[n_sel:] = np.repeat(scales, len(none)), np.repeat(np.arange(S), len(none))
    ti, tj = np.take(ti, pair), np.take(tj, pair)
    al = np.take(alpha_i, ti)
    wt = np.take(vp.weight, tj) * orientation_kernel(
        np.take(part.orientation, ti), np.take(vp.orientation, tj) + al, settings.kappa
    )
    hue_rows = hue_codes(part.hue).astype(np.int64) * (HUE_LEVELS + 1)
    wt *= np.take(
        hue_kernel_table(settings.hue_kappa, settings.hue_missing, "float64"),
        np.take(hue_rows, ti) + np.take(vp.hue_code, tj),
    )
    wt[n_sel:] *= settings.depth_missing
    c, s = np.take(np.cos(alpha_i), ti), np.take(np.sin(alpha_i), ti)
    px, py = np.take(vp.x, tj), np.take(vp.y, tj)
    cx = np.floor((np.take(part.points[:, 0], ti) - sc * (c * px - s * py)) / cell).astype(np.int64)
    cy = np.floor((np.take(part.points[:, 1], ti) - sc * (s * px + c * py)) / cell).astype(np.int64)
    # negative cells viewed as unsigned are past the table, so one comparison checks both sides
    inside = (cx.view(np.uint64) < Wc) & (cy.view(np.uint64) < Hc) & (wt > 1e-3)
    idx = ((sbin * V + np.take(vp.vid, tj)) * Hc + cy) * Wc + cx
    return np.bincount(idx[inside], weights=wt[inside], minlength=S * V * Hc * Wc).reshape(S, V, Hc, Wc)


def _peaks(
    table: np.ndarray, slices: np.ndarray, V: int, scales: np.ndarray, alpha: float, cell: float, n: int
) -> list[Peak]:
    """(score, view column, α, sc, x, y) of the table's top spatial maxima (best over view and scale).

    ``table``: (K, Hc, Wc) non-negative, the (sc, view) slices ``slices`` (index ``sc · V + view``)
    of the blurred voting table; the others are 0.
    """
    if len(slices) == 0:
        return []
    arg = table.argmax(axis=0)
    best = np.take_along_axis(table, arg[None], axis=0)[0]
    local = (best == ndimage.maximum_filter(best, size=3)) & (best > 0)
    ys, xs = np.nonzero(local)
    if len(ys) == 0:
        return []
    top = np.argsort(-best[ys, xs])[:n]
    out = []
    for y, x in zip(ys[top], xs[top], strict=True):
        si, vi = divmod(int(slices[arg[y, x]]), V)
        out.append((float(best[y, x]), vi, alpha, float(scales[si]), (x + 0.5) * cell, (y + 0.5) * cell))
    return out


def _distinct(found: list[Peak], view_ids: np.ndarray, n: int, min_sep_px: float) -> list[Peak]:
    """The best ``n`` peaks at least ``min_sep_px`` apart, their view columns turned into view indices."""
    kept: list[Peak] = []
    centres: list[np.ndarray] = []
    for score, vi, alpha, sc, x, y in found:
        centre = np.array([x, y])
        if any(np.hypot(*(centre - c)) < min_sep_px for c in centres):
            continue
        kept.append((score, int(view_ids[vi]), alpha, sc, x, y))
        centres.append(centre)
        if len(kept) == n:
            break
    return kept
