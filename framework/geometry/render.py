"""CPU renderer on Open3D's ``RaycastingScene`` (headless, no GPU, no OpenGL context).

Rays leave the camera centre through pixel centres (see :mod:`posekit.geometry.camera`) with
direction ``(x/z, y/z, 1)``, so the hit distance Embree returns *is* the z-depth.
:class:`ModelRenderer` builds one BVH per model and renders a pose by moving the rays into the
object frame (``o = -Rᵀt``, ``d_obj = Rᵀ d_cam``; rotations keep the z-depth), casting only inside
the projected bounding box. Scenes of several instances are merged with a z-buffer, which also
gives each instance's unoccluded mask (BOP ``visib_fract``). Outputs: :class:`RenderOutput`.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from posekit.errors import InputError
from posekit.geometry.camera import _intrinsics_key, _rays_cached, pixel_rays
from posekit.lazy import lazy_module, open3d
from posekit.types import CameraIntrinsics, ObjectModel, check_rigid

cv2 = lazy_module("cv2")

__all__ = [
    "ModelRenderer",
    "RenderOutput",
    "default_renderer",
    "render_depth",
    "render_depth_uncached",
    "render_instance_masks",
    "render_scene",
]

_INVALID = np.uint32(0xFFFFFFFF)
_MAX_RAYS_PER_CAST = 4_000_000


@dataclass(frozen=True, eq=False)
class RenderOutput:
    """What :func:`render_scene` returns.

    Attributes:
        depth: (H, W) float32 z-depth in metres, 0 = nothing hit.
        normals: (H, W, 3) float32 camera-frame unit normals facing the camera, 0 = nothing hit.
        instance: (H, W) int32 index into the instances, -1 for background meshes and misses.
        face: (H, W) int64 triangle index within the hit mesh (the instance's model or the
            background mesh), -1 on a miss.
        full_masks: (n, H, W) bool unoccluded silhouette of each instance, when requested.
        uv: (H, W, 2) float32 barycentric coordinates ``(u, v)`` of the hit in its triangle,
            ``p = (1 − u − v) v₀ + u v₁ + v v₂`` (Embree's), 0 on a miss; when requested.
    """

    depth: np.ndarray
    normals: np.ndarray
    instance: np.ndarray
    face: np.ndarray
    full_masks: np.ndarray | None = None
    uv: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape  # type: ignore[return-value]

    def visible_mask(self, index: int) -> np.ndarray:
        """(H, W) bool pixels where instance ``index`` is the closest surface."""
        return self.instance == index

    def visible_masks(self, n: int | None = None) -> np.ndarray:
        """(n, H, W) bool visible masks of instances 0..n-1 (n defaults to the number rendered)."""
        if n is None:
            if self.full_masks is None:
                n = int(self.instance.max()) + 1 if self.instance.size else 0
            else:
                n = len(self.full_masks)
        return self.instance[None] == np.arange(n)[:, None, None]

    def visib_fract(self) -> np.ndarray:
        """(n,) visible pixels / full-silhouette pixels per instance (BOP ``visib_fract``).

        0 for an instance outside the image. Needs ``full_masks`` (``render_scene(...,
        full_masks=True)``).
        """
        if self.full_masks is None:
            raise InputError("visib_fract: render with full_masks=True to get the unoccluded masks")
        full = self.full_masks.reshape(len(self.full_masks), -1).sum(axis=1)
        visible = self.visible_masks(len(self.full_masks)).reshape(len(self.full_masks), -1).sum(axis=1)
        return np.where(full > 0, visible / np.maximum(full, 1), 0.0)


@dataclass(frozen=True, eq=False)
class _ModelScene:
    scene: Any
    corners: np.ndarray  # (8, 3) bounding-box corners, object frame
    n_faces: int


@dataclass(frozen=True, eq=False)
class _Hits:
    """Ray-cast result of one instance inside its pixel window ``rows × cols``."""

    rows: slice
    cols: slice
    t: np.ndarray  # (h, w) float32, inf on a miss
    prim: np.ndarray | None  # (h, w) int64, -1 on a miss (None when not requested)
    normals: np.ndarray | None  # (h, w, 3) float32 camera frame, facing the camera
    uv: np.ndarray | None = None  # (h, w, 2) float32 barycentric (u, v) (None when not requested)


def _check_mesh(name: str, vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    verts = np.asarray(vertices, dtype=np.float64)
    tris = np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) == 0:
        raise InputError(f"{name}.vertices: expected a non-empty (N, 3) array, got shape {verts.shape}")
    if not np.all(np.isfinite(verts)):
        raise InputError(f"{name}.vertices: contains non-finite values")
    if tris.ndim != 2 or tris.shape[1] != 3 or tris.dtype.kind not in "iu":
        raise InputError(f"{name}.faces: expected an (M, 3) integer array, got shape {tris.shape} dtype {tris.dtype}")
    if len(tris) == 0:
        raise InputError(f"{name}.faces: the mesh has no triangles, nothing can be rendered")
    if tris.min() < 0 or tris.max() >= len(verts):
        raise InputError(f"{name}.faces: vertex index out of range for {len(verts)} vertices")
    return verts, tris


def _build_scene(vertices: np.ndarray, faces: np.ndarray) -> Any:
    o3d = open3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, dtype=np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(faces, dtype=np.uint32)),
    )
    return scene


def _cast(
    scene: Any, rays: np.ndarray, *, want_normals: bool, want_uvs: bool = False, want_prim: bool = True
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Cast (..., 6) float32 rays.

    Returns:
        t (...) float32 (inf = miss), prim ids (...) int64 (-1 = miss) or None, face normals (..., 3)
        float32 in the scene frame or None, barycentric uvs (..., 2) float32 or None.
    """
    o3d = open3d()
    shape = rays.shape[:-1]
    flat = np.ascontiguousarray(rays.reshape(-1, 6), dtype=np.float32)
    ts, prims, norms, uvs = [], [], [], []
    for start in range(0, max(len(flat), 1), _MAX_RAYS_PER_CAST):
        chunk = flat[start : start + _MAX_RAYS_PER_CAST]
        out = scene.cast_rays(o3d.core.Tensor.from_numpy(chunk))
        ts.append(out["t_hit"].numpy())
        if want_prim:
            prims.append(out["primitive_ids"].numpy())
        if want_normals:
            norms.append(out["primitive_normals"].numpy())
        if want_uvs:
            uvs.append(out["primitive_uvs"].numpy())
    t = np.concatenate(ts).reshape(shape)
    prim = None
    if want_prim:
        prim_u = np.concatenate(prims).reshape(shape)
        prim = np.where(prim_u == _INVALID, -1, prim_u.astype(np.int64))
    normals = np.concatenate(norms).reshape(*shape, 3) if want_normals else None
    uv = np.concatenate(uvs).reshape(*shape, 2) if want_uvs else None
    return t, prim, normals, uv


def _face_camera(normals: np.ndarray, dirs_cam: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """Normalise, turn towards the camera (n · d < 0) and zero the misses: (..., 3) float32.

    One scale factor per pixel (1/|n|, negated to flip, 0 for a miss or a zero normal), computed
    in float32 and applied once.
    """
    n = np.asarray(normals, dtype=np.float32)
    d = np.asarray(dirs_cam, dtype=np.float32)
    n0, n1, n2 = n[..., 0], n[..., 1], n[..., 2]
    norm2 = n0 * n0 + n1 * n1 + n2 * n2
    along = n0 * d[..., 0] + n1 * d[..., 1] + n2 * d[..., 2]
    good = hit & (norm2 > 0)
    scale = np.zeros(norm2.shape, dtype=np.float32)
    np.divide(np.float32(1.0), np.sqrt(norm2), out=scale, where=good)
    np.negative(scale, out=scale, where=along > 0)
    out = n * scale[..., None]
    np.copyto(out, np.float32(0.0), where=~good[..., None])  # misses may hold non-finite normals
    return out


def _interpolated_normals(model: ObjectModel, prim: np.ndarray, uv: np.ndarray, face_normals: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of the model's vertex normals at the hits (object frame).

    Embree's ``(u, v)`` weight the triangle's second and third vertices: p = (1-u-v) v0 + u v1 + v v2.
    """
    hit = prim >= 0
    out = face_normals.copy()
    if not np.any(hit):
        return out
    vn = model.vertex_normals
    assert vn is not None
    tri = model.faces[prim[hit]]  # (k, 3)
    u, v = uv[hit][:, :1].astype(np.float64), uv[hit][:, 1:2].astype(np.float64)
    n = (1.0 - u - v) * vn[tri[:, 0]] + u * vn[tri[:, 1]] + v * vn[tri[:, 2]]
    good = np.linalg.norm(n, axis=-1) > 1e-9
    sel = out[hit]
    sel[good] = n[good]
    out[hit] = sel
    return out


@lru_cache(maxsize=4)
def _camera_rays_cached(key: tuple[Any, ...]) -> np.ndarray:
    dirs = _rays_cached(key)
    rays = np.zeros((*dirs.shape[:2], 6), dtype=np.float32)
    rays[..., 3:] = dirs
    rays.setflags(write=False)
    return rays


@lru_cache(maxsize=4)
def _rays_f32_cached(key: tuple[Any, ...]) -> np.ndarray:
    rays = _rays_cached(key).astype(np.float32)
    rays.setflags(write=False)
    return rays


def _rays_f32(intr: CameraIntrinsics) -> np.ndarray:
    """(H, W, 3) float32 read-only :func:`pixel_rays`."""
    return _rays_f32_cached(_intrinsics_key(intr))


def _camera_rays(intr: CameraIntrinsics) -> np.ndarray:
    """(H, W, 6) float32 read-only rays from the camera centre through every pixel centre."""
    return _camera_rays_cached(_intrinsics_key(intr))


def _check_intrinsics(intrinsics: Any) -> CameraIntrinsics:
    if not isinstance(intrinsics, CameraIntrinsics):
        raise InputError(f"intrinsics: expected CameraIntrinsics, got {intrinsics!r}")
    return intrinsics


class ModelRenderer:
    """Renders object models at many poses, building each model's BVH only once.

    Scenes are cached per :class:`ObjectModel` instance (models are immutable) and dropped when
    the model is garbage-collected. The cache is lock-protected; Open3D builds a scene's BVH
    lazily on its first query, so call :meth:`warm` before rendering one model from several
    threads at once.

    Args:
        smooth_normals: interpolate the model's ``vertex_normals`` with the hit's barycentric
            coordinates (Phong-style) when the model has them; otherwise face normals.
        use_roi: cast only the rays inside the projected bounding box (identical results, faster).
    """

    def __init__(self, *, smooth_normals: bool = False, use_roi: bool = True) -> None:
        self.smooth_normals = smooth_normals
        self.use_roi = use_roi
        self._scenes: weakref.WeakKeyDictionary[ObjectModel, _ModelScene] = weakref.WeakKeyDictionary()
        self._lock = threading.Lock()

    # -- cache -------------------------------------------------------------------------------

    def _model_scene(self, model: ObjectModel) -> _ModelScene:
        if not isinstance(model, ObjectModel):
            raise InputError(f"model: expected ObjectModel, got {type(model).__name__}")
        with self._lock:
            cached = self._scenes.get(model)
            if cached is not None:
                return cached
        verts, faces = _check_mesh(f"model {model.obj_id}", model.vertices, model.faces)
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        entry = _ModelScene(scene=_build_scene(verts, faces), corners=corners, n_faces=len(faces))
        with self._lock:
            return self._scenes.setdefault(model, entry)

    def warm(self, models: Sequence[ObjectModel]) -> None:
        """Build (and keep) the scenes of ``models`` now rather than on first use."""
        o3d = open3d()
        probe = o3d.core.Tensor.from_numpy(np.zeros((1, 6), dtype=np.float32))
        for model in models:
            self._model_scene(model).scene.cast_rays(probe)  # forces the BVH build

    def clear(self) -> None:
        """Drop every cached scene."""
        with self._lock:
            self._scenes.clear()

    def __len__(self) -> int:
        return len(self._scenes)

    # -- core --------------------------------------------------------------------------------

    def _window(self, entry: _ModelScene, cam_from_obj: np.ndarray, intr: CameraIntrinsics) -> tuple[slice, slice]:
        full = (slice(0, intr.height), slice(0, intr.width))
        if not self.use_roi or intr.distortion is not None:
            return full
        corners = entry.corners @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
        z = corners[:, 2]
        if np.all(z <= 0):
            return (slice(0, 0), slice(0, 0))
        if np.any(z <= 1e-6):
            return full  # the box straddles the camera plane: no finite bound
        u = intr.fx * corners[:, 0] / z + intr.cx
        v = intr.fy * corners[:, 1] / z + intr.cy
        u0 = int(np.clip(np.floor(u.min()) - 1, 0, intr.width))
        u1 = int(np.clip(np.ceil(u.max()) + 2, 0, intr.width))
        v0 = int(np.clip(np.floor(v.min()) - 1, 0, intr.height))
        v1 = int(np.clip(np.ceil(v.max()) + 2, 0, intr.height))
        if u1 <= u0 or v1 <= v0:
            return (slice(0, 0), slice(0, 0))
        return (slice(v0, v1), slice(u0, u1))

    @staticmethod
    def _object_rays(cam_from_obj: np.ndarray, intr: CameraIntrinsics, rows: slice, cols: slice) -> np.ndarray:
        """(h, w, 6) float32 rays of the pixel window, in the object frame.

        ``o = -Rᵀ t`` and ``d_obj = Rᵀ d_cam``. Without distortion ``d_cam = (x_u, y_v, 1)`` is
        separable, so ``d_obj = x_u R[0] + y_v R[1] + R[2]`` is formed by broadcasting (no
        per-pixel matrix product).
        """
        rot, trans = cam_from_obj[:3, :3], cam_from_obj[:3, 3]
        h, w = rows.stop - rows.start, cols.stop - cols.start
        pattern = np.zeros(6, dtype=np.float32)
        pattern[:3] = -(rot.T @ trans)
        rays = np.tile(pattern, (h, w, 1))  # origins filled, directions overwritten below
        if intr.distortion is None:
            xs = (np.arange(cols.start, cols.stop, dtype=np.float64) - intr.cx) / intr.fx
            ys = (np.arange(rows.start, rows.stop, dtype=np.float64) - intr.cy) / intr.fy
            row_part = (ys[:, None] * rot[1] + rot[2]).astype(np.float32)  # (h, 3)
            col_part = (xs[:, None] * rot[0]).astype(np.float32)  # (w, 3)
            for c in range(3):  # one 2-D broadcast per component: long inner loops, ~3× faster
                np.add(row_part[:, None, c], col_part[None, :, c], out=rays[..., 3 + c])
        else:
            rays[..., 3:] = pixel_rays(intr)[rows, cols] @ rot  # row-wise Rᵀ d
        return rays

    def _hits(
        self,
        model: ObjectModel,
        cam_from_obj: Any,
        intrinsics: CameraIntrinsics,
        *,
        want_normals: bool,
        want_prim: bool = True,
        want_uvs: bool = False,
    ) -> _Hits:
        entry = self._model_scene(model)
        pose = check_rigid("cam_from_obj", cam_from_obj)
        rows, cols = self._window(entry, pose, intrinsics)
        if rows.stop <= rows.start or cols.stop <= cols.start:
            empty = np.zeros((0, 0))
            return _Hits(rows, cols, np.full(empty.shape, np.inf, np.float32), np.full(empty.shape, -1, np.int64), None)
        smooth = want_normals and self.smooth_normals and model.vertex_normals is not None
        rays = self._object_rays(pose, intrinsics, rows, cols)
        t, prim, normals_obj, uv = _cast(
            entry.scene, rays, want_normals=want_normals, want_uvs=smooth or want_uvs, want_prim=want_prim or smooth
        )
        normals = None
        if want_normals:
            assert normals_obj is not None
            n_obj = normals_obj
            if smooth:
                assert uv is not None and prim is not None
                n_obj = _interpolated_normals(model, prim, uv, n_obj.astype(np.float64))
            # R n per pixel with cv2.transform (no BLAS call: its threads stall on a loaded machine)
            n_cam = cv2.transform(np.ascontiguousarray(n_obj, dtype=np.float32), pose[:3, :3])
            normals = _face_camera(n_cam, _rays_f32(intrinsics)[rows, cols], np.isfinite(t))
        return _Hits(rows, cols, t, prim, normals, uv if want_uvs else None)

    # -- public ------------------------------------------------------------------------------

    def render_depth(self, model: ObjectModel, cam_from_obj: Any, intrinsics: CameraIntrinsics) -> np.ndarray:
        """Depth of one model at one pose.

        Args:
            model: the object.
            cam_from_obj: (4, 4).
            intrinsics: camera.

        Returns:
            (H, W) float32 z-depth in metres, 0 where nothing is hit.
        """
        intr = _check_intrinsics(intrinsics)
        hits = self._hits(model, cam_from_obj, intr, want_normals=False, want_prim=False)
        depth = np.zeros((intr.height, intr.width), dtype=np.float32)
        depth[hits.rows, hits.cols] = np.where(np.isfinite(hits.t), hits.t, 0.0)
        return depth

    def render_depth_batch(self, model: ObjectModel, cam_from_objs: Any, intrinsics: CameraIntrinsics) -> np.ndarray:
        """Depths of one model at many poses, with a single ray cast for the whole batch.

        Args:
            model: the object.
            cam_from_objs: (B, 4, 4).
            intrinsics: camera.

        Returns:
            (B, H, W) float32 z-depths, 0 where nothing is hit.
        """
        return self._batch(model, cam_from_objs, intrinsics, surface=False)[0]

    def render_surface_batch(
        self, model: ObjectModel, cam_from_objs: Any, intrinsics: CameraIntrinsics
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Depths, face ids and barycentric ``(u, v)`` of one model at many poses, from one ray cast.

        Returns:
            depth (B, H, W) float32 (0 = no hit), face (B, H, W) int64 (−1 = no hit) and
            uv (B, H, W, 2) float32 (Embree's convention, see :class:`RenderOutput`).
        """
        depth, face, uv = self._batch(model, cam_from_objs, intrinsics, surface=True)
        assert face is not None and uv is not None
        return depth, face, uv

    def _batch(
        self, model: ObjectModel, cam_from_objs: Any, intrinsics: CameraIntrinsics, *, surface: bool
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        intr = _check_intrinsics(intrinsics)
        poses = np.asarray(cam_from_objs, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise InputError(f"cam_from_objs: expected shape (B, 4, 4), got {poses.shape}")
        entry = self._model_scene(model)
        windows, chunks = [], []
        for i, p in enumerate(poses):
            pose = check_rigid(f"cam_from_objs[{i}]", p)
            rows, cols = self._window(entry, pose, intr)
            windows.append((rows, cols))
            chunks.append(self._object_rays(pose, intr, rows, cols).reshape(-1, 6))
        shape = (len(poses), intr.height, intr.width)
        out = np.zeros(shape, dtype=np.float32)
        face = np.full(shape, -1, dtype=np.int64) if surface else None
        uv = np.zeros((*shape, 2), dtype=np.float32) if surface else None
        flat = np.concatenate(chunks) if chunks else np.zeros((0, 6), np.float32)
        if len(flat) == 0:
            return out, face, uv
        t, prim, _, bary = _cast(entry.scene, flat, want_normals=False, want_prim=surface, want_uvs=surface)
        offset = 0
        for i, ((rows, cols), chunk) in enumerate(zip(windows, chunks, strict=True)):
            h, w = rows.stop - rows.start, cols.stop - cols.start
            part = slice(offset, offset + len(chunk))
            offset += len(chunk)
            if not len(chunk):
                continue
            out[i, rows, cols] = np.where(np.isfinite(t[part]), t[part], 0.0).reshape(h, w)
            if face is not None and uv is not None and prim is not None and bary is not None:
                face[i, rows, cols] = prim[part].reshape(h, w)
                uv[i, rows, cols] = bary[part].reshape(h, w, 2)
        return out, face, uv

    def render(self, model: ObjectModel, cam_from_obj: Any, intrinsics: CameraIntrinsics) -> RenderOutput:
        """Depth, normals and face ids of one model (instance 0); ``full_masks`` is its mask."""
        return self.render_scene(intrinsics, [(model, cam_from_obj)], full_masks=True)

    def render_scene(
        self,
        intrinsics: CameraIntrinsics,
        instances: Sequence[tuple[ObjectModel, Any]],
        *,
        background: Sequence[tuple[Any, Any]] = (),
        full_masks: bool = False,
        uvs: bool = False,
    ) -> RenderOutput:
        """Render several instances (and static background meshes) with mutual occlusion.

        Args:
            intrinsics: camera.
            instances: ``(model, cam_from_obj (4, 4))`` pairs; a model may appear several times.
            background: ``(vertices (V, 3), faces (F, 3))`` meshes given in the *camera* frame
                (tables, bins, walls); they occlude and are occluded but get instance -1.
            full_masks: also return each instance's unoccluded silhouette (no extra cost).
            uvs: also return the hits' barycentric coordinates (no extra ray cast).

        Returns:
            :class:`RenderOutput`. On equal depth the earlier instance wins.
        """
        intr = _check_intrinsics(intrinsics)
        h, w = intr.height, intr.width
        zbuf = np.full((h, w), np.inf, dtype=np.float32)
        normals = np.zeros((h, w, 3), dtype=np.float32)
        instance = np.full((h, w), -1, dtype=np.int32)
        face = np.full((h, w), -1, dtype=np.int64)
        masks = np.zeros((len(instances), h, w), dtype=bool) if full_masks else None
        uv = np.zeros((h, w, 2), dtype=np.float32) if uvs else None
        for i, item in enumerate(instances):
            if not isinstance(item, (tuple, list)) or len(item) != 2:
                raise InputError(f"instances[{i}]: expected a (model, cam_from_obj) pair, got {item!r}")
            model, pose = item
            hits = self._hits(model, pose, intr, want_normals=True, want_uvs=uvs)
            if hits.t.size == 0:
                continue
            assert hits.normals is not None and hits.prim is not None
            win = (hits.rows, hits.cols)
            closer = hits.t < zbuf[win]
            np.copyto(zbuf[win], hits.t, where=closer)
            np.copyto(normals[win], hits.normals, where=closer[..., None])
            np.copyto(instance[win], i, where=closer)
            np.copyto(face[win], hits.prim, where=closer)
            if uv is not None:
                assert hits.uv is not None
                np.copyto(uv[win], hits.uv, where=closer[..., None])
            if masks is not None:
                masks[i][win] = np.isfinite(hits.t)
        if background:
            verts_list, faces_list, face_offsets = [], [], []
            base = 0
            for j, mesh in enumerate(background):
                if not isinstance(mesh, (tuple, list)) or len(mesh) != 2:
                    raise InputError(f"background[{j}]: expected a (vertices, faces) pair")
                verts, tris = _check_mesh(f"background[{j}]", *mesh)
                verts_list.append(verts)
                faces_list.append(tris.astype(np.int64) + base)
                face_offsets.append(sum(len(f) for f in faces_list[:-1]))
                base += len(verts)
            scene = _build_scene(np.concatenate(verts_list), np.concatenate(faces_list))
            t, prim, n_bg, uv_bg = _cast(scene, _camera_rays(intr), want_normals=True, want_uvs=uvs)
            assert n_bg is not None and prim is not None
            # face index within its own background mesh
            starts = np.asarray(face_offsets, dtype=np.int64)
            local = prim - starts[np.maximum(np.searchsorted(starts, prim, side="right") - 1, 0)]
            closer = t < zbuf
            zbuf = np.where(closer, t, zbuf)
            normals = np.where(closer[..., None], _face_camera(n_bg, _rays_f32(intr), prim >= 0), normals)
            instance = np.where(closer, -1, instance).astype(np.int32)
            face = np.where(closer, np.where(prim >= 0, local, -1), face)
            if uv is not None:
                assert uv_bg is not None
                uv = np.where(closer[..., None], uv_bg, uv)
        depth = np.where(np.isfinite(zbuf), zbuf, 0.0).astype(np.float32)
        return RenderOutput(depth=depth, normals=normals, instance=instance, face=face, full_masks=masks, uv=uv)

    def render_instance_masks(
        self, intrinsics: CameraIntrinsics, instances: Sequence[tuple[ObjectModel, Any]]
    ) -> np.ndarray:
        """(n, H, W) bool unoccluded silhouettes of each instance (each rendered alone)."""
        intr = _check_intrinsics(intrinsics)
        masks = np.zeros((len(instances), intr.height, intr.width), dtype=bool)
        for i, (model, pose) in enumerate(instances):
            hits = self._hits(model, pose, intr, want_normals=False, want_prim=False)
            masks[i][hits.rows, hits.cols] = np.isfinite(hits.t)
        return masks


_DEFAULT_RENDERER = ModelRenderer()


def default_renderer() -> ModelRenderer:
    """The process-wide :class:`ModelRenderer` that the module-level functions use."""
    return _DEFAULT_RENDERER


def render_depth(
    model: ObjectModel,
    cam_from_obj: Any,
    intrinsics: CameraIntrinsics,
    *,
    cached: bool = True,
) -> np.ndarray:
    """Depth image of one model at one pose.

    Args:
        model: the object (metres).
        cam_from_obj: (4, 4) pose.
        intrinsics: camera.
        cached: use the process-wide :class:`ModelRenderer` (BVH built once per model); False
            builds a fresh scene of the mesh moved into the camera frame
            (:func:`render_depth_uncached`).

    Returns:
        (H, W) float32 z-depth in metres, 0 where the ray misses.
    """
    if not cached:
        return render_depth_uncached(model, cam_from_obj, intrinsics)
    return _DEFAULT_RENDERER.render_depth(model, cam_from_obj, intrinsics)


def render_depth_uncached(model: ObjectModel, cam_from_obj: Any, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Reference path: transform the mesh into the camera frame, build a scene, cast every pixel.

    Returns:
        (H, W) float32 z-depth in metres, 0 where the ray misses.
    """
    intr = _check_intrinsics(intrinsics)
    if not isinstance(model, ObjectModel):
        raise InputError(f"model: expected ObjectModel, got {type(model).__name__}")
    pose = check_rigid("cam_from_obj", cam_from_obj)
    verts, faces = _check_mesh(f"model {model.obj_id}", model.vertices, model.faces)
    scene = _build_scene(verts @ pose[:3, :3].T + pose[:3, 3], faces)
    t, _, _, _ = _cast(scene, _camera_rays(intr), want_normals=False, want_prim=False)
    return np.where(np.isfinite(t), t, 0.0).astype(np.float32)


def render_scene(
    intrinsics: CameraIntrinsics,
    instances: Sequence[tuple[ObjectModel, Any]],
    *,
    background: Sequence[tuple[Any, Any]] = (),
    full_masks: bool = False,
) -> RenderOutput:
    """Render instances and background meshes with occlusion; see :meth:`ModelRenderer.render_scene`."""
    return _DEFAULT_RENDERER.render_scene(intrinsics, instances, background=background, full_masks=full_masks)


def render_instance_masks(intrinsics: CameraIntrinsics, instances: Sequence[tuple[ObjectModel, Any]]) -> np.ndarray:
    """(n, H, W) bool unoccluded silhouette of each instance."""
    return _DEFAULT_RENDERER.render_instance_masks(intrinsics, instances)
