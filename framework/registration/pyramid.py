"""Scene pyramids and windows for projective registration.

A scene pyramid holds, per level, the depth, camera-frame points and normals of a window of the
frame around the hypotheses, finest level first (the three-level pyramid of paper 000 §II-B and
its source [14]). Normals follow :func:`posekit.geometry.normals.normals_from_point_map`, computed
channel-first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from posekit.errors import InputError
from posekit.geometry import camera as _camera
from posekit.geometry.camera import pixel_rays, project
from posekit.lazy import lazy_module
from posekit.types import CameraIntrinsics, ObjectModel

ndimage = lazy_module("scipy.ndimage")

__all__ = [
    "ScenePyramid",
    "build_scene_pyramid",
    "crop_intrinsics",
    "fast_normals",
    "hypothesis_window",
    "point_map",
    "window_radius",
]


@dataclass(frozen=True, eq=False)
class ScenePyramid:
    """Depth, points and normals of a window of the frame, finest level first.

    Each level is held channel-first as one (7, H_l, W_l) table ``x y z nx ny nz usable``, so that
    one gather fetches a pixel's point, normal and validity, and every channel is contiguous.

    Attributes:
        depths: per level (H_l, W_l) float32 metres, 0 = missing.
        tables: per level (7, H_l, W_l) float64: camera-frame point (zeros where missing), unit
            normal facing the camera (zeros where unknown) and 1.0 where both exist.
        intrinsics: per level, of the window (principal point shifted by the window origin).
        origin: (u0, v0) of the window in the full-resolution image, px.
        silhouettes: per level (H_l·W_l,) bool detection silhouette, or None.
        attractors: per level (H_l·W_l,) int64 flat index of the nearest silhouette pixel (a
            silhouette pixel is its own), or None.
    """

    depths: list[np.ndarray]
    tables: list[np.ndarray]
    intrinsics: list[CameraIntrinsics]
    origin: tuple[int, int] = (0, 0)
    silhouettes: list[np.ndarray] | None = None
    attractors: list[np.ndarray] | None = None

    @classmethod
    def from_arrays(
        cls,
        depths: Sequence[np.ndarray],
        normals: Sequence[np.ndarray],
        intrinsics: Sequence[CameraIntrinsics],
        points: Sequence[np.ndarray] | None = None,
        origin: tuple[int, int] = (0, 0),
    ) -> ScenePyramid:
        """Build from per-level (H, W) depths, (H, W, 3) normals and optional (H, W, 3) point maps."""
        if not (len(depths) == len(normals) == len(intrinsics)) or (points is not None and len(points) != len(depths)):
            raise InputError(
                f"scene pyramid: {len(depths)} depth levels, {len(normals)} normal levels and {len(intrinsics)} "
                "intrinsics levels"
            )
        d_out, tables = [], []
        for lvl, (d, n, k) in enumerate(zip(depths, normals, intrinsics, strict=True)):
            d = np.asarray(d, dtype=np.float32)
            n = np.asarray(n, dtype=np.float64)
            if d.shape != (k.height, k.width) or n.shape != (*d.shape, 3):
                raise InputError(
                    f"scene pyramid: level {lvl}: depth {d.shape} and normals {n.shape} do not match the intrinsics "
                    f"{k.width}×{k.height}"
                )
            table = np.empty((7, *d.shape))
            if points is None:
                table[:3] = point_map(d, k)
            else:
                table[:3] = np.moveaxis(np.asarray(points[lvl], dtype=np.float64), -1, 0)
            table[3:6] = np.moveaxis(n, -1, 0)
            table[6] = (table[2] > 0) & np.any(table[3:6] != 0, axis=0)
            d_out.append(d)
            tables.append(table)
        return cls(d_out, tables, list(intrinsics), origin)

    @property
    def levels(self) -> int:
        return len(self.depths)

    @property
    def points(self) -> list[np.ndarray]:
        """Per level (H_l, W_l, 3) camera-frame point maps (views)."""
        return [np.moveaxis(t[:3], 0, -1) for t in self.tables]

    @property
    def normals(self) -> list[np.ndarray]:
        """Per level (H_l, W_l, 3) unit normals facing the camera, zeros where unknown (views)."""
        return [np.moveaxis(t[3:6], 0, -1) for t in self.tables]

    def table(self, level: int) -> np.ndarray:
        """(7, H_l·W_l) flat view of level ``level``'s table."""
        return self.tables[level].reshape(7, -1)


def crop_intrinsics(intr: CameraIntrinsics, u0: int, v0: int, u1: int, v1: int) -> CameraIntrinsics:
    """Intrinsics of the window ``[u0, u1) × [v0, v1)`` px of ``intr`` (principal point shifted)."""
    return CameraIntrinsics(
        fx=intr.fx, fy=intr.fy, cx=intr.cx - u0, cy=intr.cy - v0, width=u1 - u0, height=v1 - v0,
        distortion=intr.distortion,
    )  # fmt: skip


def point_map(depth: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """(3, H, W) channel-first camera-frame points of an (H, W) depth image in metres (zeros where missing)."""
    h, w = depth.shape
    d = depth.astype(np.float64)
    if intr.distortion is None:
        x = (np.arange(w, dtype=np.float64) - intr.cx) / intr.fx
        y = (np.arange(h, dtype=np.float64) - intr.cy) / intr.fy
        out = np.empty((3, h, w))
        np.multiply(d, x[None, :], out=out[0])
        np.multiply(d, y[:, None], out=out[1])
        out[2] = d
        return out
    return np.moveaxis(pixel_rays(intr) * d[..., None], -1, 0).copy()


def _derivative(P: np.ndarray, valid: np.ndarray, axis: int, max_jump: float) -> tuple[np.ndarray, np.ndarray]:
    """Central (else one-sided) difference of a (3, H, W) point map along image ``axis`` (1 = rows, 2 = columns).

    The rule of :func:`posekit.geometry.normals.normals_from_point_map`: a neighbour is usable when
    valid and within ``max_jump × z`` in depth; both usable → central difference, one → one-sided.
    Returns the (3, H, W) difference and the (H, W) bool mask of pixels that have one.
    """
    n = P.shape[axis]
    lo = [slice(None)] * 3
    hi = [slice(None)] * 3
    lo[axis], hi[axis] = slice(0, n - 1), slice(1, n)
    lo2, hi2 = tuple(lo[1:]), tuple(hi[1:])
    z = P[2]
    d = P[tuple(hi)] - P[tuple(lo)]  # (3, ...) forward difference of each pixel but the last
    ok = valid[hi2] & valid[lo2] & (np.abs(z[hi2] - z[lo2]) <= max_jump * np.minimum(z[hi2], z[lo2]))
    fwd_ok = np.zeros(valid.shape, bool)
    bwd_ok = np.zeros(valid.shape, bool)
    fwd_ok[lo2] = ok
    bwd_ok[hi2] = ok
    both = fwd_ok & bwd_ok
    wf = np.where(both, 0.5, fwd_ok.astype(np.float64))
    wb = np.where(both, 0.5, bwd_ok.astype(np.float64))
    out = np.zeros(P.shape)
    out[tuple(lo)] += d * wf[lo2]
    out[tuple(hi)] += d * wb[hi2]
    return out, fwd_ok | bwd_ok


def fast_normals(P: np.ndarray, max_depth_jump: float = 0.05) -> np.ndarray:
    """(3, H, W) unit normals of a (3, H, W) point map, facing the camera, zeros where unknown.

    Equal to :func:`posekit.geometry.normals.normals_from_point_map` (same differences and
    discontinuity rule) but channel-first, several times faster.
    """
    valid = P[2] > 0
    du, ok_u = _derivative(P, valid, 2, max_depth_jump)
    dv, ok_v = _derivative(P, valid, 1, max_depth_jump)
    n = np.empty(P.shape)
    np.subtract(du[1] * dv[2], du[2] * dv[1], out=n[0])
    np.subtract(du[2] * dv[0], du[0] * dv[2], out=n[1])
    np.subtract(du[0] * dv[1], du[1] * dv[0], out=n[2])
    norm = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    good = valid & ok_u & ok_v & (norm > 1e-12 * np.maximum(P[2], 1e-12) ** 2)
    facing_away = n[0] * P[0] + n[1] * P[1] + n[2] * P[2] > 0
    scale = np.where(good, np.where(facing_away, -1.0, 1.0) / np.where(good, norm, 1.0), 0.0)
    n *= scale
    return n


def window_radius(model: ObjectModel, margin_m: float) -> tuple[np.ndarray, float]:
    """(centre (3,), radius) of the bounding sphere of ``model`` grown by ``margin_m``, object frame, metres."""
    centre = np.asarray(model.center, dtype=np.float64)
    radius = float(np.max(np.linalg.norm(model.vertices - centre, axis=1))) + margin_m
    return centre, radius


def hypothesis_window(
    intrinsics: CameraIntrinsics,
    cam_from_obj: np.ndarray,
    center_obj: np.ndarray,
    radius_m: float,
    *,
    align: int = 1,
) -> tuple[int, int, int, int] | None:
    """Pixel window covering the projected spheres of radius ``radius_m`` around the model centre.

    Args:
        intrinsics: full-resolution camera.
        cam_from_obj: (B, 4, 4) poses.
        center_obj: (3,) sphere centre in the object frame, metres.
        radius_m: sphere radius, metres.
        align: the window origin and size are multiples of this (2^(levels-1) for a pyramid).

    Returns:
        (u0, v0, u1, v1) in px, clamped to the image, or None when no sphere is in front of the
        camera or the window is empty.
    """
    poses = np.asarray(cam_from_obj, dtype=np.float64).reshape(-1, 4, 4)
    centres = np.einsum("bij,j->bi", poses[:, :3, :3], center_obj) + poses[:, :3, 3]
    z = centres[:, 2]
    front = z > radius_m + 1e-3
    if not np.any(front):
        return None
    c, zf = centres[front], z[front]
    # the sphere's image is inside the circle of radius f·r / sqrt(z² − r²) around the centre's projection
    rad_u = intrinsics.fx * radius_m / np.sqrt(zf**2 - radius_m**2)
    rad_v = intrinsics.fy * radius_m / np.sqrt(zf**2 - radius_m**2)
    uv = project(c, intrinsics) if intrinsics.distortion is not None else None
    if uv is None:
        uc = intrinsics.fx * c[:, 0] / zf + intrinsics.cx
        vc = intrinsics.fy * c[:, 1] / zf + intrinsics.cy
    else:
        uc, vc = uv[:, 0], uv[:, 1]
    a = max(1, int(align))
    u0 = max(0, int(np.floor(float(np.min(uc - rad_u)) / a)) * a)
    v0 = max(0, int(np.floor(float(np.min(vc - rad_v)) / a)) * a)
    u1 = min(intrinsics.width, int(np.ceil((float(np.max(uc + rad_u)) + 1.0) / a)) * a)
    v1 = min(intrinsics.height, int(np.ceil((float(np.max(vc + rad_v)) + 1.0) / a)) * a)
    if u1 - u0 < a or v1 - v0 < a:
        return None
    return u0, v0, u1, v1


def build_scene_pyramid(
    depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    levels: int,
    *,
    window: tuple[int, int, int, int] | None = None,
    mask: np.ndarray | None = None,
    silhouette: np.ndarray | None = None,
    silhouette_finest: bool = False,
) -> ScenePyramid:
    """Depth pyramid (lower median of valid 2×2 blocks), point maps and normals of a window.

    Args:
        depth: (H, W) float32 metres, 0 = missing.
        intrinsics: full-resolution camera.
        levels: pyramid levels, ≥ 1.
        window: (u0, v0, u1, v1) px, or None for the whole image; origin and size should be
            multiples of 2^(levels-1) so the levels stay aligned.
        mask: optional (H, W) bool; depth outside it is treated as missing.
        silhouette: optional (H, W) bool object silhouette (the detection mask); gives each
            level the nearest-silhouette-pixel map of the free-space pull.
        silhouette_finest: also build that map at the finest level (otherwise it is unused there).

    Returns:
        :class:`ScenePyramid`, finest level first.
    """
    d = np.asarray(depth, dtype=np.float32)
    if mask is not None:
        d = np.where(mask, d, np.float32(0.0))
    u0, v0, u1, v1 = window if window is not None else (0, 0, intrinsics.width, intrinsics.height)
    crop = np.ascontiguousarray(d[v0:v1, u0:u1])
    intr = crop_intrinsics(intrinsics, u0, v0, u1, v1) if window is not None else intrinsics
    pyr = _camera.depth_pyramid(crop, intr, levels)
    depths, tables, intrs = [], [], []
    for dl, kl in pyr:
        table = np.empty((7, *dl.shape))
        table[:3] = point_map(dl, kl)
        table[3:6] = fast_normals(table[:3])
        table[6] = (table[3] != 0) | (table[4] != 0) | (table[5] != 0)  # zero normal = none
        depths.append(dl)
        tables.append(table)
        intrs.append(kl)
    sils = atts = None
    if silhouette is not None:
        sils, atts = _silhouette_levels(np.asarray(silhouette, dtype=bool)[v0:v1, u0:u1], depths, silhouette_finest)
    return ScenePyramid(depths, tables, intrs, origin=(u0, v0), silhouettes=sils, attractors=atts)


def _silhouette_levels(
    sil: np.ndarray, depths: list[np.ndarray], finest: bool
) -> tuple[list[np.ndarray] | None, list[np.ndarray] | None]:
    """Per-level flat silhouettes and nearest-silhouette-pixel indices of a windowed (H, W) silhouette.

    Returns (None, None) for an empty silhouette. The finest level's index map is zeros (unused)
    unless ``finest`` or the pyramid has one level.
    """
    if not sil.any():
        return None, None
    sils, atts = [], []
    for lvl, dl in enumerate(depths):
        sil_l = _block_any(sil, dl.shape)
        sil = sil_l
        sils.append(sil_l.reshape(-1))
        if lvl == 0 and not finest and len(depths) > 1:
            atts.append(np.zeros(sil_l.size, dtype=np.int64))  # not used at the finest level
            continue
        iy, ix = ndimage.distance_transform_edt(~sil_l, return_distances=False, return_indices=True)
        atts.append((iy * sil_l.shape[1] + ix).reshape(-1).astype(np.int64))
    return sils, atts


def _block_any(mask: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``mask`` reduced to ``shape`` (itself, or half its size) by OR over 2×2 blocks (odd sizes padded)."""
    if mask.shape == shape:
        return mask
    h, w = shape
    pad = np.zeros((2 * h, 2 * w), bool)
    hh, ww = min(2 * h, mask.shape[0]), min(2 * w, mask.shape[1])
    pad[:hh, :ww] = mask[:hh, :ww]
    return pad.reshape(h, 2, w, 2).any(axis=(1, 3))
