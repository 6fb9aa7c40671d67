"""Projective data association of model samples with a scene pyramid level (paper 000 §II-B, §IV-B).

Each model sample ``p`` with normal ``n``, moved into the camera by ``cam_from_obj``, is projected
and paired with the scene pixel it falls on. The pair is an inlier when the pixel has a point and
a normal, the points are at most δd apart and the normals at most δθ apart (paper 000 §IV-B).
Every hypothesis × sample array is contiguous (A, N), points channel-first (3, A, N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posekit.geometry.camera import project
from posekit.registration.pyramid import ScenePyramid
from posekit.types import CameraIntrinsics

__all__ = ["Association", "LevelSamples", "associate", "pixel_indices"]


@dataclass(frozen=True, eq=False)
class LevelSamples:
    """The model samples of one level with the per-call constants of the association (object frame).

    ``n_dot_p`` and ``p_sq`` let the culling and grazing tests of every hypothesis come from one
    (A, 3) × (3, N) product each: with ``s = Rᵀ t``, ``(R n) · (R p + t) = n · p + n · s`` and
    ``|R p + t|² = |p|² + 2 p · s + |t|²``.
    """

    points: np.ndarray  # (N, 3)
    points_t: np.ndarray  # (3, N)
    normals_t: np.ndarray  # (3, N)
    n_dot_p: np.ndarray  # (N,)
    p_sq: np.ndarray  # (N,)

    @classmethod
    def of(cls, points: np.ndarray, normals: np.ndarray) -> LevelSamples:
        """From (N, 3) points and (N, 3) unit normals, object frame."""
        p_t, n_t = np.ascontiguousarray(points.T), np.ascontiguousarray(normals.T)
        pts = np.ascontiguousarray(points)
        return cls(pts, p_t, n_t, np.einsum("kn,kn->n", n_t, p_t), np.einsum("kn,kn->n", p_t, p_t))


@dataclass
class Association:
    """Association of A hypotheses × N samples, channel-first so every channel is a contiguous (A, N) array."""

    points: np.ndarray  # (3, A, N) model samples in the camera frame
    residual: np.ndarray  # (A, N) point-to-plane residual (p − q) · m
    scene_normals: np.ndarray  # (3, A, N)
    inlier: np.ndarray  # (A, N) bool
    visible: np.ndarray  # (A, N) bool: faces the camera and is not z-hidden (associated)
    counted: np.ndarray  # (A, N) bool: visible and within the grazing limit (the inlier ratio's population)
    pull: tuple[np.ndarray, np.ndarray] | None = None  # (K,) hypothesis and sample indices pulled to the silhouette
    pull_diff: np.ndarray | None = None  # (3, K) p − q_silhouette of those samples


def pixel_indices(
    px: np.ndarray, py: np.ndarray, pz: np.ndarray, intr: CameraIntrinsics, keep: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest pixels of camera-frame points given as (A, N) coordinate arrays, with distortion if any.

    Returns the (A, N) row-major index of the nearest pixel (0 where not inside), whether the point
    is in front of the camera, inside the image (and ``keep``), and the index of the nearest pixel
    clamped into the image (for points in front of the camera).
    """
    w, h = intr.width, intr.height
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if intr.distortion is None:
            inv_z = 1.0 / pz
            uf = (px * inv_z) * intr.fx + (intr.cx + 0.5)
            vf = (py * inv_z) * intr.fy + (intr.cy + 0.5)
        else:
            uv = project(np.stack([px, py, pz], axis=-1).reshape(-1, 3), intr).reshape(*pz.shape, 2)
            uf, vf = uv[..., 0] + 0.5, uv[..., 1] + 0.5
        front = pz > 1e-9
        inside = front & (uf >= 0) & (uf < w) & (vf >= 0) & (vf < h)
        if keep is not None:
            inside &= keep
        flat = np.where(inside, vf.astype(np.int64) * w + uf.astype(np.int64), 0)
        uc = np.clip(np.where(front, uf, 0.0), 0, w - 1).astype(np.int64)
        vc = np.clip(np.where(front, vf, 0.0), 0, h - 1).astype(np.int64)
    return flat, inside, vc * w + uc


def _camera_frame(
    rot: np.ndarray, trans: np.ndarray, samples: LevelSamples
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Samples moved by (A, 3, 3) ``rot`` and (A, 3) ``trans``.

    Returns points (3, A, N), normals (3, A, N), ``s = Rᵀ t`` (A, 3) and ``facing`` (A, N) = n · p
    in the camera frame (< 0 when the sample faces the camera).
    """
    n_hyp, n_pts = len(rot), samples.points_t.shape[1]
    rot_rows = rot.transpose(1, 0, 2).reshape(3 * n_hyp, 3)  # row (k, a) = R_a[k]
    P = np.matmul(rot_rows, samples.points_t).reshape(3, n_hyp, n_pts)
    P += trans.T[:, :, None]  # (3, A, N)
    Nn = np.matmul(rot_rows, samples.normals_t).reshape(3, n_hyp, n_pts)
    s = np.einsum("aji,aj->ai", rot, trans)  # Rᵀ t
    facing = np.matmul(s, samples.normals_t)
    facing += samples.n_dot_p
    return P, Nn, s, facing


def _within_grazing(
    facing: np.ndarray, s: np.ndarray, trans: np.ndarray, samples: LevelSamples, cos_graze: float
) -> np.ndarray:
    """(A, N) bool −n · p ≥ cos(limit) |p| (camera frame) of facing samples; squares ``facing`` in place."""
    r2 = np.matmul(s, samples.points_t)
    r2 *= 2.0
    r2 += samples.p_sq
    r2 += np.einsum("ai,ai->a", trans, trans)[:, None]  # |p|²
    r2 *= cos_graze * cos_graze
    np.multiply(facing, facing, out=facing)
    return facing >= r2


def _undistorted_pixels(
    px: np.ndarray, py: np.ndarray, pz: np.ndarray, intr: CameraIntrinsics, visible: np.ndarray, clamp: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """:func:`pixel_indices` for a camera without distortion, in place on few temporaries.

    Returns flat index (A, N) (0 where not inside), inside (A, N) bool (visible, in front and in
    the image) and, with ``clamp``, the flat index clamped into the image (else None).
    """
    w_img, h_img = intr.width, intr.height
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_z = 1.0 / pz
        uf = px * inv_z
        uf *= intr.fx
        uf += intr.cx + 0.5
        vf = py * inv_z
        vf *= intr.fy
        vf += intr.cy + 0.5
        in_front_of_camera = pz > 1e-9
        inside = visible & in_front_of_camera & (uf >= 0) & (uf < w_img) & (vf >= 0) & (vf < h_img)
        flat = vf.astype(np.int64)
        flat *= w_img
        flat += uf.astype(np.int64)
        flat[~inside] = 0
        clamped = None
        if clamp:  # nearest pixel in the image, for every sample in front of the camera
            uc = np.where(in_front_of_camera, uf, 0.0)
            vc = np.where(in_front_of_camera, vf, 0.0)
            np.clip(uc, 0, w_img - 1, out=uc)
            np.clip(vc, 0, h_img - 1, out=vc)
            clamped = vc.astype(np.int64)
            clamped *= w_img
            clamped += uc.astype(np.int64)
    return flat, inside, clamped


def _gather_and_test(
    table: np.ndarray,
    flat: np.ndarray,
    inside: np.ndarray,
    P: np.ndarray,
    Nn: np.ndarray,
    dd2: float,
    cos_max: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scene normal (3, A, N), inlier (A, N) bool and point-to-plane residual (A, N) of each pair.

    ``table`` is the level's (7, H·W) table; pixels without depth or normal have a zero normal,
    so the normal test rejects them whenever δθ < 90° and the validity channel is read only
    otherwise.
    """
    px, py, pz = P[0], P[1], P[2]
    g = np.take(table if cos_max <= 0 else table[:6], flat, axis=1)  # (6 or 7, A, N), each channel contiguous
    dx, dy, dz = px - g[0], py - g[1], pz - g[2]
    mx, my, mz = g[3], g[4], g[5]
    inlier = Nn[0] * mx
    inlier += Nn[1] * my
    inlier += Nn[2] * mz
    inlier = inlier >= cos_max
    inlier &= inside
    d2 = dx * dx
    d2 += dy * dy
    d2 += dz * dz
    inlier &= d2 <= dd2
    if cos_max <= 0:
        inlier &= g[6] > 0
    residual = dx * mx
    residual += dy * my
    residual += dz * mz
    return g[3:6], inlier, residual


def _free_space_pull(
    scene: ScenePyramid, level: int, clamped: np.ndarray, assoc: Association, inside: np.ndarray, dd2: float
) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray] | None:
    """Visible samples seen in front of the background (or off the window) outside the silhouette.

    Each is paired with the 3-D point of the nearest silhouette pixel when within 2 δd of it.
    Returns the (K,) hypothesis (sorted) and sample indices and the (3, K) differences p − q, or
    None when no sample is pulled.
    """
    assert scene.attractors is not None and scene.silhouettes is not None
    table = scene.table(level)
    P = assoc.points
    pz = P[2]
    zs = np.take(table[2], clamped)
    off_sil = ~np.take(scene.silhouettes[level], clamped)
    in_front = (zs <= 0) | (zs > pz + np.sqrt(dd2)) | ~inside
    pulled = assoc.visible & (pz > 0) & off_sil & in_front & ~assoc.inlier
    a_idx, n_idx = np.nonzero(pulled)  # sorted by hypothesis
    if len(a_idx):
        pix = scene.attractors[level][clamped[a_idx, n_idx]]
        pdiff = P[:, a_idx, n_idx] - table[:3, pix]  # (3, K)
        close = np.einsum("kj,kj->j", pdiff, pdiff) <= 4.0 * dd2
        if np.any(close):
            return (a_idx[close], n_idx[close]), pdiff[:, close]
    return None


def associate(
    level: int,
    scene: ScenePyramid,
    rot: np.ndarray,
    trans: np.ndarray,
    samples: LevelSamples,
    zvisible: np.ndarray | None,
    dd2: float,
    cos_max: float,
    pull: bool = False,
    cos_graze: float = 0.0,
) -> Association:
    """Projective data association at level ``level``: one gather per sample.

    Args:
        level: pyramid level of ``scene``.
        scene: the scene pyramid.
        rot: (A, 3, 3) and trans: (A, 3) the ``cam_from_obj`` of each hypothesis.
        samples: the level's N model samples.
        zvisible: optional (A, N) bool, False where the sample is self-occluded.
        dd2: δd², m².
        cos_max: cos δθ.
        pull: find the free-space pull pairs (needs the scene's silhouettes).
        cos_graze: cos of the grazing limit of the inlier ratio's population; 0 = culling only.

    A sample is visible when it faces the camera and is not z-hidden; counted when also within
    the grazing limit.
    """
    P, Nn, s, facing = _camera_frame(rot, trans, samples)
    visible = facing < 0
    if zvisible is not None:
        visible &= zvisible
    counted = visible
    if cos_graze > 0:
        counted = visible & _within_grazing(facing, s, trans, samples, cos_graze)
    intr = scene.intrinsics[level]
    if intr.distortion is None:
        flat, inside, clamped = _undistorted_pixels(P[0], P[1], P[2], intr, visible, pull)
    else:
        flat, inside, clamped = pixel_indices(P[0], P[1], P[2], intr, visible)
    scene_normals, inlier, residual = _gather_and_test(scene.table(level), flat, inside, P, Nn, dd2, cos_max)
    assoc = Association(
        points=P, residual=residual, scene_normals=scene_normals, inlier=inlier, visible=visible, counted=counted
    )
    if pull and clamped is not None and scene.attractors is not None and scene.silhouettes is not None:
        pulled = _free_space_pull(scene, level, clamped, assoc, inside, dd2)
        if pulled is not None:
            assoc.pull, assoc.pull_diff = pulled
    return assoc
