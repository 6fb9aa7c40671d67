"""The static background of a scene: exact triangle rasterisation of the pinhole rays and triplanar textures."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from posekit.datasets.synth.camera import _ray_tables
from posekit.datasets.synth.scene import Surface
from posekit.datasets.textures import Texture, make_texture
from posekit.lazy import open3d
from posekit.types import CameraIntrinsics

_RASTER_MAX_FACES = 512  # larger backgrounds go through Embree (the rasteriser loops over faces)
_NEAR_Z = 1e-6  # camera-frame depth where triangles are clipped before taking their pixel window


def _triangle_windows(tri_cam: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Pixel rows and columns that can see each camera-frame triangle (F, 3, 3): the bounding box
    of its projection after clipping it at z = ``_NEAR_Z``, grown by a pixel.

    Returns:
        (F, 4) int64 ``v0, v1, u0, u1`` (half-open rows and columns); empty (``v1 <= v0`` or
        ``u1 <= u0``) when the triangle is not in view.
    """
    a, b = tri_cam, np.roll(tri_cam, -1, axis=1)  # edges k → k + 1 (Sutherland–Hodgman)
    a_in, b_in = a[..., 2] >= _NEAR_Z, b[..., 2] >= _NEAR_Z
    with np.errstate(divide="ignore", invalid="ignore"):
        cut = a + ((_NEAR_Z - a[..., 2]) / (b[..., 2] - a[..., 2]))[..., None] * (b - a)
    pts = np.concatenate([a, cut], axis=1)  # (F, 6, 3): the vertices, then the edges' crossings
    kept = np.concatenate([a_in, a_in != b_in], axis=1)
    z = np.maximum(pts[..., 2], _NEAR_Z)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(kept, intr.fx * pts[..., 0] / z + intr.cx, np.nan)
        v = np.where(kept, intr.fy * pts[..., 1] / z + intr.cy, np.nan)
    out = np.zeros((len(tri_cam), 4), dtype=np.int64)
    seen = kept.any(axis=1)
    if seen.any():
        us, vs = u[seen], v[seen]
        out[seen, 0] = np.clip(np.floor(np.nanmin(vs, axis=1)) - 1, 0, intr.height)
        out[seen, 1] = np.clip(np.ceil(np.nanmax(vs, axis=1)) + 2, 0, intr.height)
        out[seen, 2] = np.clip(np.floor(np.nanmin(us, axis=1)) - 1, 0, intr.width)
        out[seen, 3] = np.clip(np.ceil(np.nanmax(us, axis=1)) + 2, 0, intr.width)
    return out


def _row_spans(coef: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Columns ``[lo, hi)`` of each row where all three edge functions are ≥ 0.

    Edge function k at pixel (i, j) is ``fl32(a x_j) + fl32(b y_i + c)`` (float32 sum), ≥ 0 iff
    ``fl32(a x_j) ≥ −fl32(b y_i + c)``; ``fl32(a x_j)`` is monotonic in j (x increases), so each
    edge keeps a prefix or a suffix of a row, found by binary search: the same pixels as testing
    every one of them.

    Args:
        coef: (3, 3) rows ``(a, b, c)`` of the edge functions (signed so that inside is ≥ 0).
        x, y: (W',) and (H',) float64 ray coordinates of the window's columns and rows.

    Returns:
        lo, hi: (H',) int64 column bounds within the window (empty when ``hi <= lo``).
    """
    lo = np.zeros(len(y), dtype=np.int64)
    hi = np.full(len(y), len(x), dtype=np.int64)
    for a, b, c in coef:
        ex = (a * x).astype(np.float32)
        need = -(b * y + c).astype(np.float32)  # inside iff ex[j] >= need[i]
        if a > 0:  # ex non-decreasing: a suffix
            np.maximum(lo, np.searchsorted(ex, need, side="left"), out=lo)
        elif a < 0:  # ex non-increasing: a prefix
            np.minimum(hi, len(x) - np.searchsorted(ex[::-1], need, side="left"), out=hi)
        else:  # ex is ±0 everywhere: the whole row or none of it
            np.minimum(hi, np.where(need <= 0, len(x), 0), out=hi)
    return lo, hi


_BAND_ROWS = 48  # a tall triangle's window is split into bands of rows, each with its own columns


def _raster_triangles(
    vertices_cam: np.ndarray, faces: np.ndarray, intr: CameraIntrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """First hit of every pixel's ray ``(x_u, y_v, 1)`` with a small triangle mesh, without a BVH.

    The ray through pixel d hits triangle (P₀, P₁, P₂) iff ``d = a P₀ + b P₁ + c P₂`` with a, b,
    c ≥ 0 (the cone from the camera centre over the triangle); by Cramer's rule a, b, c are the
    edge functions ``d · (P₁ × P₂)``, ``d · (P₂ × P₀)``, ``d · (P₀ × P₁)`` over ``det(P₀, P₁, P₂)``,
    and the hit's z-depth is ``det / (n · d)`` with ``n`` the sum of the three cross products (the
    plane normal). With d = (x_u, y_v, 1) each of them is affine in x_u and y_v: the inside pixels
    of a row are one run of columns (:func:`_row_spans`), and the depth is a few broadcast passes
    over bands of the triangle's pixel window (:func:`_triangle_windows`) cut to those runs; a
    z-buffer keeps the nearest (the first face on a tie). Shared edges are watertight (a shared
    edge's functions are exact negatives).

    Args:
        vertices_cam: (V, 3) camera-frame vertices, metres.
        faces: (F, 3) vertex indices.
        intr: camera without distortion.

    Returns:
        z-depth (H·W,) float32 (inf = miss) and face ids (H·W,) int64 (-1 = miss), row-major.
    """
    h, w = intr.height, intr.width
    zbuf = np.full((h, w), np.inf, dtype=np.float32)
    prim = np.full((h, w), -1, dtype=np.int16 if len(faces) < 32768 else np.int64)
    xs = (np.arange(w, dtype=np.float64) - intr.cx) / intr.fx
    ys = (np.arange(h, dtype=np.float64) - intr.cy) / intr.fy
    tri = vertices_cam[faces]  # (F, 3, 3)
    edge = np.stack([np.cross(tri[:, 1], tri[:, 2]), np.cross(tri[:, 2], tri[:, 0]), np.cross(tri[:, 0], tri[:, 1])], 1)
    det = np.einsum("fi,fi->f", tri[:, 0], edge[:, 0])
    normal = edge.sum(axis=1)
    size = np.abs(tri).max(axis=(1, 2))
    windows = _triangle_windows(tri, intr)
    faceon = np.abs(det) > 1e-12 * size**3  # others are seen edge-on
    in_view = (windows[:, 1] > windows[:, 0]) & (windows[:, 3] > windows[:, 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        for f in np.flatnonzero(faceon & in_view):
            v0, v1, u0, u1 = (int(k) for k in windows[f])
            coef = edge[f] if det[f] > 0 else -edge[f]
            lo, hi = _row_spans(coef, xs[u0:u1], ys[v0:v1])
            rows = np.flatnonzero(hi > lo)
            for r0 in range(int(rows[0]), int(rows[-1]) + 1, _BAND_ROWS) if len(rows) else ():
                r1 = min(r0 + _BAND_ROWS, int(rows[-1]) + 1)
                _raster_band(zbuf, prim, f, det[f], normal[f], xs, ys, v0 + r0, u0 + lo[r0:r1], u0 + hi[r0:r1])
    return zbuf.reshape(-1), prim.reshape(-1).astype(np.int64, copy=False)


def _raster_band(
    zbuf: np.ndarray,
    prim: np.ndarray,
    f: int,
    det: float,
    normal: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    row0: int,
    lo: np.ndarray,
    hi: np.ndarray,
) -> None:
    """Z-test face ``f`` on rows ``row0 + i`` over its inside columns ``[lo[i], hi[i])`` (image
    columns), writing the nearer hits into ``zbuf`` and ``prim`` (H, W)."""
    full = hi > lo
    if not full.any():
        return
    c0, c1 = int(lo[full].min()), int(hi[full].max())
    rows, cols = slice(row0, row0 + len(lo)), slice(c0, c1)
    x, y = xs[cols], ys[rows]
    j = np.arange(c0, c1)
    inside = j[None, :] >= lo[:, None]
    inside &= j[None, :] < hi[:, None]
    nx, ny, nz = normal
    z = (nx * x).astype(np.float32)[None, :] + (ny * y + nz).astype(np.float32)[:, None]
    np.divide(np.float32(det), z, out=z)
    zwin = zbuf[rows, cols]
    inside &= z < zwin
    np.copyto(zwin, z, where=inside)
    np.copyto(prim[rows, cols], f, where=inside)


class _Background:
    """The static background of a scene: its world-frame triangles, their texture mapping and the
    surfaces' textures (built once per scene)."""

    def __init__(self, surfaces: Sequence[Surface]) -> None:
        self.surfaces = list(surfaces)
        verts, faces, owner, base = [], [], [], 0
        for i, s in enumerate(self.surfaces):
            verts.append(np.asarray(s.vertices, dtype=np.float64))
            faces.append(np.asarray(s.faces, dtype=np.int64) + base)
            owner.append(np.full(len(s.faces), i, dtype=np.int64))
            base += len(s.vertices)
        self.vertices = np.concatenate(verts) if verts else np.zeros((0, 3))
        self.faces = np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64)
        self.owner = np.concatenate(owner) if owner else np.zeros(0, dtype=np.int64)
        # triplanar mapping: each face drops the world axis closest to its normal
        tri = self.vertices[self.faces] if len(self.faces) else np.zeros((0, 3, 3))
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) if len(tri) else np.zeros((0, 3))
        self.face_axis = np.argmax(np.abs(normal), axis=1) if len(normal) else np.zeros(0, dtype=np.int64)
        self._unit = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)  # (F, 3) world
        self.textures: list[Texture] = [
            make_texture(s.texture, s.seed + 7919 * i, s.color) for i, s in enumerate(self.surfaces)
        ]
        # texture groups: faces of one surface that drop the same axis share one planar mapping
        # (u, v) = M p_world (metres), M rotated by the surface's angle
        keys = self.owner * 3 + self.face_axis
        uniq, self.face_group = np.unique(keys, return_inverse=True)
        self.face_group = self.face_group.ravel()
        kept = ((1, 2), (0, 2), (0, 1))  # world axes that remain for a normal along x, y, z
        self.group_surface = (uniq // 3).astype(np.int64)
        self.group_uv = np.zeros((len(uniq), 2, 3))  # rows: u and v in metres per world metre
        for g, key in enumerate(uniq):
            s = self.surfaces[int(key // 3)]
            a, b = kept[int(key % 3)]
            c, sn = math.cos(s.angle_rad), math.sin(s.angle_rad)
            self.group_uv[g, 0, a], self.group_uv[g, 0, b] = c, sn
            self.group_uv[g, 1, a], self.group_uv[g, 1, b] = -sn, c
        self._scene: Any = None

    @property
    def scene(self) -> Any:
        """The world-frame Open3D ``RaycastingScene`` of the triangles (built on first use), or None."""
        if self._scene is None and len(self.faces):
            o3d = open3d()

            self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(
                o3d.core.Tensor.from_numpy(self.vertices.astype(np.float32)),
                o3d.core.Tensor.from_numpy(self.faces.astype(np.uint32)),
            )
        return self._scene

    def cast(self, world_from_cam: np.ndarray, intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Z-depth (H·W,) float32 (inf = miss) and face ids (H·W,) int64 (-1 = miss), row-major.

        The same pinhole rays as the object renderer (so the hit distance is the z-depth): by
        :func:`_raster_triangles` for a background of up to ``_RASTER_MAX_FACES`` triangles seen by
        an undistorted camera (a few passes per triangle instead of 0.3 million BVH queries), else
        by Open3D's ray casting.
        """
        n = intr.height * intr.width
        if not len(self.faces):
            return np.full(n, np.inf, np.float32), np.full(n, -1, np.int64)
        if intr.distortion is None and len(self.faces) <= _RASTER_MAX_FACES:
            verts_cam = (self.vertices - world_from_cam[:3, 3]) @ world_from_cam[:3, :3]
            return _raster_triangles(verts_cam, self.faces, intr)
        o3d = open3d()

        rays = np.empty((n, 6), dtype=np.float32)
        rays[:, :3] = world_from_cam[:3, 3].astype(np.float32)
        rays[:, 3:] = _ray_tables(intr).rays_aos @ world_from_cam[:3, :3].T.astype(np.float32)
        out = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        prim = out["primitive_ids"].numpy().astype(np.int64)
        prim[prim == 0xFFFFFFFF] = -1
        return out["t_hit"].numpy(), prim

    def face_normals_cam(self, world_from_cam: np.ndarray) -> np.ndarray:
        """(3, F + 1) float32 unit face normals in the camera frame, each turned towards the camera,
        and a zero column last (so that face id -1 gives 0).

        A planar face is seen from one side only, so one sign per face orients every pixel on it.
        """
        away = np.einsum("fi,fi->f", self.vertices[self.faces[:, 0]] - world_from_cam[:3, 3], self._unit) > 0
        unit = np.where(away[:, None], -self._unit, self._unit)
        out = np.zeros((3, len(unit) + 1), dtype=np.float32)
        out[:, :-1] = world_from_cam[:3, :3].T @ unit.T
        return out

    def albedo(
        self,
        world_from_cam: np.ndarray,
        intr: CameraIntrinsics,
        t: np.ndarray,
        prim: np.ndarray,
        pixels: slice | np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Texture colours (k, 3), specular strength (k,) and shininess (k,) of background hits.

        A hit at z-depth t through pixel (u, v) is ``p = eye + t R (x_u, y_v, 1)``, so its texel
        coordinates ``M p / texel − ½`` are ``α + t (β_x x_u + β_y y_v + β_z)``: per texture group,
        two affine functions of the pixel times t. When one group fills the view they are formed
        by broadcasting over the image (no gather).

        Args:
            world_from_cam: (4, 4) camera pose.
            intr: camera.
            t: (H·W,) float32 z-depth of the background hits.
            prim: (H·W,) face ids (≥ 0 on ``pixels``).
            pixels: slice(None) (every pixel hits the background) or the (k,) flat indices of
                the pixels to colour.
        """
        h, w = intr.height, intr.width
        xs = (np.arange(w, dtype=np.float64) - intr.cx) / intr.fx
        ys = (np.arange(h, dtype=np.float64) - intr.cy) / intr.fy
        rot, eye = world_from_cam[:3, :3], world_from_cam[:3, 3]
        group = self.face_group[prim[pixels]]
        present = np.flatnonzero(np.bincount(group, minlength=len(self.group_uv)))
        coefs = []
        for g in present:
            tex = self.textures[int(self.group_surface[g])]
            m = self.group_uv[g] / tex.texel_m  # texels per world metre
            coefs.append((tex, m @ eye - 0.5, m @ rot))  # texel coordinate = α + t β · (x_u, y_v, 1)
        if len(present) == 1 and isinstance(pixels, slice):  # one texture fills the view
            tex, alpha, beta = coefs[0]
            maps = []
            for c in range(2):
                coord = (beta[c, 0] * xs).astype(np.float32)[None, :] + (beta[c, 1] * ys + beta[c, 2]).astype(
                    np.float32
                )[:, None]
                coord *= t.reshape(h, w)
                coord += np.float32(alpha[c])
                maps.append(coord)
            n = h * w
            rgb = tex.remap(maps[0], maps[1]).reshape(n, 3)
            return rgb, np.full(n, tex.specular, np.float32), np.full(n, tex.shininess, np.float32)
        flat = np.arange(h * w) if isinstance(pixels, slice) else pixels
        # the pixels in group order (stable: ascending within a group), so that each group is a slice
        order = np.argsort(group.astype(np.int16 if len(self.group_uv) < 32768 else np.int64), kind="stable")
        ends = np.cumsum(np.bincount(group, minlength=len(self.group_uv)))
        rows, cols = np.divmod(flat[order], w)
        x_all, y_all, tz_all = xs[cols], ys[rows], t[flat[order]]
        by_group = np.empty((len(group), 3), dtype=np.float32)  # colours in group order
        for g, (tex, alpha, beta) in zip(present, coefs, strict=True):
            part = slice(int(ends[g - 1]) if g > 0 else 0, int(ends[g]))
            x, y, tz = x_all[part], y_all[part], tz_all[part]
            maps = [
                np.float32(alpha[c]) + tz * (beta[c, 0] * x + beta[c, 1] * y + beta[c, 2]).astype(np.float32)
                for c in range(2)
            ]
            by_group[part] = tex.sample_texels(maps[0], maps[1])
        back = np.empty(len(order), dtype=np.int64)  # pixel → its place in group order
        back[order] = np.arange(len(order))
        rgb = np.take(by_group, back, axis=0)  # a row gather: 4× faster than scattering rows
        specular = np.array([t_.specular for t_ in self.textures], dtype=np.float32)[self.group_surface]
        shininess = np.array([t_.shininess for t_ in self.textures], dtype=np.float32)[self.group_surface]
        return rgb, specular[group], shininess[group]
