"""Pose error functions, following the BOP toolkit (``bop_toolkit_lib/pose_error.py``).

All functions are pure and vectorised. Units are SI: metres in, metres out, unless the name ends in
``_mm``, ``_deg`` or ``_px``.

Pose arguments:
    ``R_est``: (3, 3) or (..., 3, 3) estimated rotation(s); ``t_est``: (3,), (3, 1), (..., 3) or
    (..., 3, 1) translation(s) in metres. Leading batch dimensions are estimates; the result has the
    batch shape (a plain ``float`` when there is none). ``R_gt``/``t_gt`` are one ground-truth pose
    for the model-based errors (``add``, ``adi``, ``mssd``, ``mspd``, ...), and broadcast with the
    estimates for ``re_deg``, ``te`` and friends. The pose maps object points into the camera:
    ``x_cam = R @ x_obj + t``.

Symmetries (``syms``) are (S, 4, 4) ``obj_from_obj`` transforms as returned by
:func:`posekit.metrics.symmetry.symmetry_transforms` (identity included). MSSD and MSPD take the
minimum over them, as BOP does; ADD-S is symmetry-invariant by construction, VSD by working on
rendered depth. ``re_deg``, ``box_corner_reprojection_error_px`` and ``per_axis_errors`` accept an
optional ``syms`` too (a posekit extension; BOP's ``re`` has none), and then report the smallest
error over the GT poses the symmetries make equivalent.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from posekit.errors import InputError
from posekit.metrics.minmax import extreme_points, min_over_symmetries
from posekit.metrics.points_cache import cached_for_points

if TYPE_CHECKING:
    from posekit.types import CameraIntrinsics, ObjectModel

__all__ = [
    "BOP19_VSD_TAUS",
    "add",
    "add_s",
    "adi",
    "box_corner_reprojection_error_px",
    "box_corners",
    "centroid_error",
    "depth_to_distance",
    "mspd",
    "mssd",
    "overlapping_sphere_projections",
    "per_axis_errors",
    "re_deg",
    "rotation_error_axis_angle_deg",
    "te",
    "vsd",
    "vsd_from_poses",
]

#: BOP19 VSD misalignment tolerances τ (fractions of the diameter): ``np.arange(0.05, 0.51, 0.05)``,
#: the exact floats bop_toolkit uses.
BOP19_VSD_TAUS: tuple[float, ...] = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))

Scalar = float | np.ndarray


# --------------------------------------------------------------------------------------------
# Argument handling
# --------------------------------------------------------------------------------------------


def _rot(name: str, R: Any) -> np.ndarray:
    arr = np.asarray(R, dtype=np.float64)
    if arr.ndim < 2 or arr.shape[-2:] != (3, 3):
        raise InputError(f"{name}: expected shape (..., 3, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: contains non-finite values")
    return arr


def _vec(name: str, t: Any) -> np.ndarray:
    arr = np.asarray(t, dtype=np.float64)
    if arr.ndim >= 2 and arr.shape[-2:] == (3, 1):
        arr = arr[..., 0]
    if arr.ndim < 1 or arr.shape[-1] != 3:
        raise InputError(f"{name}: expected shape (..., 3) or (..., 3, 1), got {np.shape(t)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: contains non-finite values")
    return arr


def _est_batch(R_est: Any, t_est: Any) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """(B, 3, 3), (B, 3) and the batch shape of the estimates."""
    R = _rot("R_est", R_est)
    t = _vec("t_est", t_est)
    try:
        shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    except ValueError as exc:
        raise InputError(f"R_est {R.shape} and t_est {t.shape}: batch shapes do not broadcast") from exc
    R = np.broadcast_to(R, (*shape, 3, 3)).reshape(-1, 3, 3)
    t = np.broadcast_to(t, (*shape, 3)).reshape(-1, 3)
    return R, t, shape


def _gt_single(R_gt: Any, t_gt: Any) -> tuple[np.ndarray, np.ndarray]:
    R = _rot("R_gt", R_gt)
    t = _vec("t_gt", t_gt)
    if R.shape != (3, 3) or t.shape != (3,):
        raise InputError(f"R_gt/t_gt: expected one pose (3, 3) and (3,), got {R.shape} and {t.shape}")
    return R, t


def _points(points: Any) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise InputError(f"points: expected shape (N, 3) with N ≥ 1, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError("points: contains non-finite values")
    return pts


def _syms(syms: Any) -> np.ndarray:
    if syms is None:
        return np.eye(4)[None]
    arr = np.asarray(syms, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (4, 4) or len(arr) == 0:
        raise InputError(f"syms: expected shape (S, 4, 4) with S ≥ 1, got {np.shape(syms)}")
    return arr


def _camera_matrix(K: Any) -> np.ndarray:
    arr = np.asarray(K, dtype=np.float64)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise InputError(f"K: expected a finite (3, 3) camera matrix, got shape {arr.shape}")
    if arr[0, 0] <= 0 or arr[1, 1] <= 0:
        raise InputError(f"K: focal lengths must be > 0, got fx={arr[0, 0]}, fy={arr[1, 1]}")
    return arr


def _finish(values: np.ndarray, shape: tuple[int, ...]) -> Scalar:
    if shape == ():
        return float(np.asarray(values).reshape(-1)[0])
    return np.asarray(values).reshape(shape)


def _transform(R: np.ndarray, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(B, 3, 3), (B, 3), (N, 3) -> (B, N, 3)."""
    return np.matmul(pts[None], np.swapaxes(R, 1, 2)) + t[:, None, :]  # BLAS; einsum is ~10× slower here


def _project(K: np.ndarray, pts_cam: np.ndarray) -> np.ndarray:
    """(..., N, 3) camera points -> (..., N, 2) pixels (no clipping, as bop_toolkit's project_pts)."""
    proj = pts_cam @ K.T
    return proj[..., :2] / proj[..., 2:3]


# --------------------------------------------------------------------------------------------
# Model-based errors
# --------------------------------------------------------------------------------------------


def add(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, points: Any) -> Scalar:
    """ADD: mean distance between corresponding model points (Hinterstoisser et al. 2012).

    Args:
        R_est: (..., 3, 3); t_est: (..., 3) metres.
        R_gt: (3, 3); t_gt: (3,) metres.
        points: (N, 3) model points, metres.

    Returns:
        Error in metres, with the batch shape of the estimates.
    """
    R_e, t_e, shape = _est_batch(R_est, t_est)
    R_g, t_g = _gt_single(R_gt, t_gt)
    pts = _points(points)
    # Rigid: |R_e p + t_e - R_g p - t_g| = |(R_e - R_g) p + (t_e - t_g)|.
    diff = _transform(R_e - R_g[None], t_e - t_g, pts)
    return _finish(np.linalg.norm(diff, axis=-1).mean(axis=-1), shape)


def adi(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, points: Any) -> Scalar:
    """ADD-S / ADI: mean distance from each GT-posed point to the nearest estimate-posed point.

    As bop_toolkit's ``adi``: nearest neighbours from the points in the GT pose to the points in
    the estimated pose, via ``scipy.spatial.cKDTree``. The tree is built once on the model points
    and queried with the GT points mapped into each estimate's object frame, which gives the same
    distances (the map is rigid).

    Args:
        R_est: (..., 3, 3); t_est: (..., 3) metres.
        R_gt: (3, 3); t_gt: (3,) metres.
        points: (N, 3) model points, metres.

    Returns:
        Error in metres, with the batch shape of the estimates.
    """
    R_e, t_e, shape = _est_batch(R_est, t_est)
    R_g, t_g = _gt_single(R_gt, t_gt)
    pts = _points(points)
    pts_gt = pts @ R_g.T + t_g  # (N, 3) camera frame
    # Into each estimate's object frame: R_eᵀ (x - t_e); as row vectors (x - t_e) @ R_e.
    queries = np.matmul(pts_gt[None] - t_e[:, None, :], R_e)
    dists, _ = cached_for_points("kdtree", pts, cKDTree).query(queries, k=1)
    return _finish(np.asarray(dists).mean(axis=-1), shape)


#: ADD-S is another name of ADI.
add_s = adi


def mssd(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, points: Any, syms: Any = None) -> Scalar:
    """MSSD: maximum symmetry-aware surface distance (BOP 2019).

    ``min_S max_n |R_e p_n + t_e - (R_g (R_S p_n + t_S) + t_g)|``, with distances computed
    directly (0 for a pose that is a symmetry of the GT). The search over S skips the symmetries
    that a bound on the model's extreme points rules out (:mod:`posekit.metrics.minmax`); the
    result is the exhaustive one.

    Args:
        R_est: (..., 3, 3); t_est: (..., 3) metres.
        R_gt: (3, 3); t_gt: (3,) metres.
        points: (N, 3) model points, metres.
        syms: (S, 4, 4) symmetry transforms (identity included), or None for identity only.

    Returns:
        Error in metres, with the batch shape of the estimates.
    """
    R_e, t_e, shape = _est_batch(R_est, t_est)
    R_g, t_g = _gt_single(R_gt, t_gt)
    pts = _points(points)
    S = _syms(syms)
    # Compare in the GT object frame (distances are preserved): q = R_gᵀ (R_e p + t_e - t_g).
    q = (_transform(R_e, t_e, pts) - t_g) @ R_g  # (B, N, 3)

    def sym_points(s_idx: np.ndarray, p_idx: np.ndarray | None) -> np.ndarray:
        return _transform(S[s_idx, :3, :3], S[s_idx, :3, 3], pts if p_idx is None else pts[p_idx])

    best = min_over_symmetries(q, sym_points, len(S), extreme_points(pts))
    return _finish(np.sqrt(best), shape)


def mspd(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, points: Any, K: Any, syms: Any = None) -> Scalar:
    """MSPD: maximum symmetry-aware projection distance in pixels (BOP 2019).

    ``min_S max_n |π(K, R_e p_n + t_e) - π(K, R_g (R_S p_n + t_S) + t_g)|``, searched over S as
    :func:`mssd` (pruned, exact). The BOP19 score scales
    this by ``640 / image width`` before thresholding (done in :mod:`posekit.metrics.recall`, not
    here).

    Args:
        R_est: (..., 3, 3); t_est: (..., 3) metres.
        R_gt: (3, 3); t_gt: (3,) metres.
        points: (N, 3) model points, metres.
        K: (3, 3) camera matrix, px.
        syms: (S, 4, 4) symmetry transforms, or None.

    Returns:
        Error in px, with the batch shape of the estimates.
    """
    R_e, t_e, shape = _est_batch(R_est, t_est)
    R_g, t_g = _gt_single(R_gt, t_gt)
    pts = _points(points)
    Km = _camera_matrix(K)
    S = _syms(syms)
    proj_est = _project(Km, _transform(R_e, t_e, pts))  # (B, N, 2)

    def gt_projections(s_idx: np.ndarray, p_idx: np.ndarray | None) -> np.ndarray:
        s = S[s_idx]
        R_gs = R_g[None] @ s[:, :3, :3]
        t_gs = s[:, :3, 3] @ R_g.T + t_g
        return _project(Km, _transform(R_gs, t_gs, pts if p_idx is None else pts[p_idx]))  # (s, n, 2)

    best = min_over_symmetries(proj_est, gt_projections, len(S), extreme_points(pts))
    return _finish(np.sqrt(best), shape)


def centroid_error(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, points: Any) -> Scalar:
    """Distance between the model centroid in the estimated and in the GT pose (paper 000, Fig. 8).

    Args:
        R_est: (..., 3, 3); t_est: (..., 3) metres.
        R_gt: (3, 3); t_gt: (3,) metres.
        points: (N, 3) model points, whose mean is the centroid, or a (3,) centroid in the object
            frame (for example ``model.center``, the bounding-box centre).

    Returns:
        Error in metres, with the batch shape of the estimates.
    """
    R_e, t_e, shape = _est_batch(R_est, t_est)
    R_g, t_g = _gt_single(R_gt, t_gt)
    arr = np.asarray(points, dtype=np.float64)
    centroid = _vec("centroid", arr) if arr.shape == (3,) else _points(arr).mean(axis=0)
    c_est = R_e @ centroid + t_e
    c_gt = R_g @ centroid + t_g
    return _finish(np.linalg.norm(c_est - c_gt, axis=-1), shape)


def box_corners(bbox_min: Any, bbox_size: Any) -> np.ndarray:
    """The 8 corners of an axis-aligned box in the object frame.

    Args:
        bbox_min: (3,) minimum corner, metres.
        bbox_size: (3,) extent, metres.

    Returns:
        (8, 3) corners; bit k of the row index selects min (0) or max (1) along axis k.
    """
    lo = _vec("bbox_min", bbox_min)
    size = _vec("bbox_size", bbox_size)
    bits = (np.arange(8)[:, None] >> np.arange(3)[None, :]) & 1
    return lo[None, :] + bits * size[None, :]


def box_corner_reprojection_error_px(
    R_est: Any,
    t_est: Any,
    R_gt: Any,
    t_gt: Any,
    K: Any,
    bbox_min: Any,
    bbox_size: Any,
    syms: Any = None,
) -> Scalar:
    """Mean 2-D distance of the 8 projected 3-D box corners (paper 003, eq. 3).

    Args:
        R_est: (..., 3, 3); t_est: (..., 3) metres.
        R_gt: (3, 3); t_gt: (3,) metres.
        K: (3, 3) camera matrix.
        bbox_min, bbox_size: (3,) object-frame box (``model.bbox_min``, ``model.bbox_size``).
        syms: optional (S, 4, 4) symmetries; the minimum over the equivalent GT poses is returned
            (the paper has none: leave None to reproduce it).

    Returns:
        Error in px, with the batch shape of the estimates.
    """
    R_e, t_e, shape = _est_batch(R_est, t_est)
    R_g, t_g = _gt_single(R_gt, t_gt)
    Km = _camera_matrix(K)
    S = _syms(syms)
    corners = box_corners(bbox_min, bbox_size)
    proj_est = _project(Km, _transform(R_e, t_e, corners))  # (B, 8, 2)
    R_gs = R_g[None] @ S[:, :3, :3]
    t_gs = S[:, :3, 3] @ R_g.T + t_g
    proj_gt = _project(Km, _transform(R_gs, t_gs, corners))  # (S, 8, 2)
    err = np.linalg.norm(proj_est[:, None] - proj_gt[None], axis=-1).mean(axis=-1)  # (B, S)
    return _finish(err.min(axis=1), shape)


# --------------------------------------------------------------------------------------------
# Pose-parameter errors
# --------------------------------------------------------------------------------------------


def _rot_sym(R_gt: np.ndarray, syms: Any) -> np.ndarray:
    """(..., 3, 3) GT rotations -> (..., S, 3, 3) symmetric equivalents."""
    S = _syms(syms)
    return R_gt[..., None, :, :] @ S[:, :3, :3]


def re_deg(R_est: Any, R_gt: Any, syms: Any = None) -> Scalar:
    """Rotation error: the geodesic angle ``arccos((tr(R_e R_gᵀ) - 1) / 2)`` in degrees (BOP ``re``).

    Args:
        R_est: (..., 3, 3).
        R_gt: (..., 3, 3), broadcast with ``R_est``.
        syms: optional (S, 4, 4) symmetries; then the minimum over ``R_gt @ R_S`` (posekit
            extension, BOP's ``re`` has no symmetries).

    Returns:
        Angle in [0, 180] degrees, with the broadcast batch shape.
    """
    R_e = _rot("R_est", R_est)
    R_g = _rot("R_gt", R_gt)
    if syms is None:
        cos = 0.5 * (np.einsum("...ij,...ij->...", R_e, R_g) - 1.0)
    else:
        R_gs = _rot_sym(R_g, syms)
        cos = (0.5 * (np.einsum("...ij,...sij->...s", R_e, R_gs) - 1.0)).max(axis=-1)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return _finish(angle, angle.shape)


def rotation_error_axis_angle_deg(R_est: Any, R_gt: Any) -> Scalar:
    """Norm of the axis-angle vector of ``R_est R_gtᵀ`` in degrees (paper 001, Tables I–II).

    Mathematically the same angle as :func:`re_deg`; computed through scipy's quaternion path,
    which is better conditioned near 0° and 180°.

    Args:
        R_est: (..., 3, 3).
        R_gt: (..., 3, 3), broadcast with ``R_est``.

    Returns:
        Angle in [0, 180] degrees, with the broadcast batch shape.
    """
    R_e = _rot("R_est", R_est)
    R_g = _rot("R_gt", R_gt)
    rel = R_e @ np.swapaxes(R_g, -1, -2)
    shape = rel.shape[:-2]
    mag = Rotation.from_matrix(rel.reshape(-1, 3, 3)).magnitude()
    return _finish(np.degrees(mag), shape)


def te(t_est: Any, t_gt: Any) -> Scalar:
    """Translation error ``|t_est - t_gt|`` in metres (BOP ``te``).

    Args:
        t_est: (..., 3) or (..., 3, 1) metres.
        t_gt: (..., 3) or (..., 3, 1) metres, broadcast with ``t_est``.

    Returns:
        Error in metres, with the broadcast batch shape.
    """
    err = np.linalg.norm(_vec("t_est", t_est) - _vec("t_gt", t_gt), axis=-1)
    return _finish(err, err.shape)


def per_axis_errors(
    cam_from_obj_est: Any,
    cam_from_obj_gt: Any,
    frame_from_cam: Any = None,
    *,
    euler: str = "xyz",
    syms: Any = None,
) -> dict[str, Scalar]:
    """Absolute per-axis position and Euler-angle differences (paper 002, Tables 4 and 6).

    Both poses are first expressed in a chosen frame F (``F_from_obj = F_from_cam @ cam_from_obj``;
    the paper uses the robot tool frame {T}). Position differences are ``|p_est - p_gt|`` per
    axis; angle differences are ``|wrap(r_est - r_gt)|`` with ``wrap`` into [-180°, 180°).

    Args:
        cam_from_obj_est: (..., 4, 4) estimated pose(s).
        cam_from_obj_gt: (..., 4, 4) GT pose(s), broadcast with the estimates.
        frame_from_cam: (4, 4) transform into the reporting frame, or None for the camera frame.
        euler: scipy Euler sequence of (rx, ry, rz). The default ``"xyz"`` (extrinsic, i.e.
            ``R = Rz(rz) Ry(ry) Rx(rx)``, roll-pitch-yaw) is the one of the paper's equations
            (``ry = atan2(-r31, sqrt(r11² + r21²))``). Near ry = ±90° the angles are singular, as
            the paper notes.
        syms: optional (S, 4, 4) symmetries: the GT pose equivalent under symmetry with the
            smallest geodesic rotation error to the estimate is used (a posekit extension).

    Returns:
        ``{"dx_mm", "dy_mm", "dz_mm", "drx_deg", "dry_deg", "drz_deg"}``, each with the batch shape
        (floats when unbatched). The keys ``dx, dy, dz, drx, dry, drz`` hold the same values.
    """
    est = np.asarray(cam_from_obj_est, dtype=np.float64)
    gt = np.asarray(cam_from_obj_gt, dtype=np.float64)
    for name, arr in (("cam_from_obj_est", est), ("cam_from_obj_gt", gt)):
        if arr.ndim < 2 or arr.shape[-2:] != (4, 4) or not np.all(np.isfinite(arr)):
            raise InputError(f"{name}: expected finite (..., 4, 4), got shape {arr.shape}")
    try:
        shape = np.broadcast_shapes(est.shape[:-2], gt.shape[:-2])
    except ValueError as exc:
        raise InputError(f"per_axis_errors: batch shapes {est.shape} and {gt.shape} do not broadcast") from exc
    est = np.broadcast_to(est, (*shape, 4, 4)).reshape(-1, 4, 4)
    gt = np.broadcast_to(gt, (*shape, 4, 4)).reshape(-1, 4, 4)
    if syms is not None:
        S = _syms(syms)
        gt_s = gt[:, None] @ S[None]  # (B, S, 4, 4)
        cos = np.einsum("bij,bsij->bs", est[:, :3, :3], gt_s[:, :, :3, :3])
        gt = gt_s[np.arange(len(gt)), cos.argmax(axis=1)]
    if frame_from_cam is not None:
        F = np.asarray(frame_from_cam, dtype=np.float64)
        if F.shape != (4, 4) or not np.all(np.isfinite(F)):
            raise InputError(f"frame_from_cam: expected a finite (4, 4) transform, got shape {F.shape}")
        est = F[None] @ est
        gt = F[None] @ gt
    dp_mm = np.abs(est[:, :3, 3] - gt[:, :3, 3]) * 1000.0
    ang_e = Rotation.from_matrix(est[:, :3, :3]).as_euler(euler, degrees=True)
    ang_g = Rotation.from_matrix(gt[:, :3, :3]).as_euler(euler, degrees=True)
    dr = np.abs((ang_e - ang_g + 180.0) % 360.0 - 180.0)
    out: dict[str, Scalar] = {}
    for k, axis in enumerate("xyz"):
        out[f"d{axis}_mm"] = _finish(dp_mm[:, k], shape)
        out[f"dr{axis}_deg"] = _finish(dr[:, k], shape)
    for name in ("dx", "dy", "dz"):
        out[name] = out[f"{name}_mm"]
    for name in ("drx", "dry", "drz"):
        out[name] = out[f"{name}_deg"]
    return out


# --------------------------------------------------------------------------------------------
# Visible Surface Discrepancy
# --------------------------------------------------------------------------------------------


def depth_to_distance(depth: Any, K: Any) -> np.ndarray:
    """Depth (z) image to distance-from-camera-centre image (bop_toolkit ``depth_im_to_dist_im``).

    Pixel (u, v) is the ray through ``((u - cx) / fx, (v - cy) / fy, 1)`` (integer pixel indices,
    as in bop_toolkit).

    Args:
        depth: (..., H, W) metres, 0 = missing.
        K: (3, 3) camera matrix.

    Returns:
        (..., H, W) float64 distances in metres, 0 where the depth is 0.
    """
    d = np.asarray(depth, dtype=np.float64)
    Km = _camera_matrix(K)
    h, w = d.shape[-2:]
    xs = (np.arange(w, dtype=np.float64) - Km[0, 2]) / Km[0, 0]
    ys = (np.arange(h, dtype=np.float64) - Km[1, 2]) / Km[1, 1]
    scale = np.sqrt(xs[None, :] ** 2 + ys[:, None] ** 2 + 1.0)
    return d * scale


def _checked_depth(name: str, depth: Any) -> np.ndarray:
    """``depth`` as an array after checking it is a numeric (…, H, W) map with no negative value."""
    d = np.asarray(depth)
    if d.dtype.kind not in "fiu" or d.ndim < 2:
        raise InputError(f"{name}: expected a numeric (H, W) depth map, got {d.dtype} {d.shape}")
    if np.any(d < 0):
        raise InputError(f"{name}: negative depth {float(np.nanmin(d))} m; use 0 for missing")
    return d


def _finite_float(depth: np.ndarray) -> np.ndarray:
    """float64 copy with NaN and inf as 0 (missing)."""
    d = np.asarray(depth, dtype=np.float64)
    return np.where(np.isfinite(d), d, 0.0)


def _visib_mask(d_test: np.ndarray, d_model: np.ndarray, delta: float) -> np.ndarray:
    """bop_toolkit ``_estimate_visib_mask`` in "bop19" mode (missing test depth counts as visible)."""
    diff = d_model.astype(np.float32) - d_test.astype(np.float32)
    return ((diff <= np.float32(delta)) | (d_test == 0)) & (d_model > 0)


def vsd(
    depth_est: Any,
    depth_gt: Any,
    depth_test: Any,
    diameter: float,
    *,
    K: Any = None,
    delta: float = 0.015,
    taus: Sequence[float] = BOP19_VSD_TAUS,
    normalized_by_diameter: bool = True,
    cost_type: Literal["step", "tlinear"] = "step",
) -> np.ndarray:
    """Visible Surface Discrepancy (Hodaň et al.), as bop_toolkit's ``pose_error.vsd``.

    ``e(τ) = (#{D >= τ} + |U \\ I|) / |U|`` over the union ``U`` and intersection ``I`` of the GT and
    estimate visibility masks ("bop19" mode), 1 when ``U`` is empty; definitions and the effect of
    ``K`` (distance images, as bop_toolkit, instead of z-depths): ``docs/methods/metrics.md``.

    Args:
        depth_est: (H, W) or (B, H, W) rendered depth of the model in the estimated pose(s), metres,
            0 where the model is absent (NaN/inf are treated as 0).
        depth_gt: (H, W) rendered depth of the model in the GT pose, metres.
        depth_test: (H, W) measured depth of the scene, metres, 0 = missing.
        diameter: object diameter in metres.
        K: (3, 3) camera matrix, to compare distances as bop_toolkit does.
        delta: visibility tolerance in metres (BOP: 15 mm).
        taus: misalignment tolerances; fractions of the diameter when ``normalized_by_diameter``,
            else metres.
        normalized_by_diameter: divide the pixel distances by the diameter.
        cost_type: "step" (BOP since 2017) or "tlinear" (ECCVW 2016).

    Returns:
        (T,) errors in [0, 1] for each τ, or (B, T) for a batch of estimates.
    """
    d_est = _checked_depth("depth_est", depth_est)
    d_gt = _checked_depth("depth_gt", depth_gt)
    d_test = _checked_depth("depth_test", depth_test)
    tau_arr = _check_vsd_args(d_est, d_gt, d_test, diameter, taus, cost_type)
    batched = d_est.ndim == 3
    if not batched:
        d_est = d_est[None]
    d_est, d_gt, d_test, origin = _crop_to_models(d_est, d_gt, d_test)
    d_est, d_gt, d_test = _finite_float(d_est), _finite_float(d_gt), _finite_float(d_test)
    if K is not None:  # the crop's pixel (0, 0) is the image's origin (u0, v0)
        K_crop = _camera_matrix(K).copy()
        K_crop[:2, 2] -= origin
        d_est, d_gt, d_test = (depth_to_distance(d, K_crop) for d in (d_est, d_gt, d_test))
    errors = _vsd_errors(d_est, d_gt, d_test, diameter, delta, tau_arr, normalized_by_diameter, cost_type)
    return errors if batched else errors[0]


def _crop_to_models(
    d_est: np.ndarray, d_gt: np.ndarray, d_test: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The three depths cropped to the box where any render (estimates or GT) is > 0, and its (u0, v0).

    A pixel outside both renders is in neither visibility mask, so it adds nothing to VSD's union,
    intersection or costs: the crop is exact, and the work scales with the object, not the image.
    """
    present = (d_gt > 0) | (d_est > 0).any(axis=0)  # NaN is not > 0; an inf only widens the box
    rows, cols = np.flatnonzero(present.any(axis=1)), np.flatnonzero(present.any(axis=0))
    if rows.size == 0:
        return d_est[:, :0, :0], d_gt[:0, :0], d_test[:0, :0], np.zeros(2)
    v0, v1, u0, u1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    box = (slice(v0, v1), slice(u0, u1))
    return d_est[(slice(None), *box)], d_gt[box], d_test[box], np.array([u0, v0], dtype=np.float64)


def _check_vsd_args(
    d_est: np.ndarray, d_gt: np.ndarray, d_test: np.ndarray, diameter: float, taus: Sequence[float], cost_type: str
) -> np.ndarray:
    """(T,) the tolerances as float64, after checking the depth shapes, diameter and cost type."""
    if d_gt.ndim != 2 or d_test.ndim != 2 or d_est.ndim not in (2, 3):
        raise InputError(
            f"vsd: expected depth_gt and depth_test (H, W) and depth_est (H, W) or (B, H, W), got "
            f"{d_gt.shape}, {d_test.shape} and {d_est.shape}"
        )
    if d_gt.shape != d_test.shape or d_est.shape[-2:] != d_test.shape:
        raise InputError(f"vsd: depth maps differ in size: est {d_est.shape}, gt {d_gt.shape}, test {d_test.shape}")
    if not np.isfinite(diameter) or diameter <= 0:
        raise InputError(f"vsd: diameter must be > 0 metres, got {diameter!r}")
    if cost_type not in ("step", "tlinear"):
        raise InputError(f"vsd: cost_type must be 'step' or 'tlinear', got {cost_type!r}")
    tau_arr = np.asarray(list(taus), dtype=np.float64).reshape(-1)
    if tau_arr.size == 0 or np.any(tau_arr <= 0):
        raise InputError(f"vsd: taus must be positive, got {tau_arr.tolist()}")
    return tau_arr


def _vsd_errors(
    d_est: np.ndarray,
    d_gt: np.ndarray,
    d_test: np.ndarray,
    diameter: float,
    delta: float,
    tau_arr: np.ndarray,
    normalized_by_diameter: bool,
    cost_type: str,
) -> np.ndarray:
    """(B, T) VSD of d_est (B, H, W) against d_gt (H, W) over d_test (H, W), for each τ of tau_arr (T,)."""
    visib_gt = _visib_mask(d_test, d_gt, delta)  # (H, W)
    visib_est = _visib_mask(d_test[None], d_est, delta) | (visib_gt[None] & (d_est > 0))  # (B, H, W)
    inter = visib_gt[None] & visib_est
    union = visib_gt[None] | visib_est
    n_union = union.sum(axis=(-2, -1)).astype(np.float64)  # (B,)
    n_comp = n_union - inter.sum(axis=(-2, -1))
    dists = np.abs(d_gt[None] - d_est)
    if normalized_by_diameter:
        dists = dists / diameter
    costs = np.empty((len(d_est), tau_arr.size))
    for k, tau in enumerate(tau_arr):  # ≤ 10 tolerances
        if cost_type == "step":
            costs[:, k] = ((dists >= tau) & inter).sum(axis=(-2, -1))
        else:
            costs[:, k] = np.where(inter, np.minimum(dists / tau, 1.0), 0.0).sum(axis=(-2, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        errors = (costs + n_comp[:, None]) / n_union[:, None]
    errors[n_union == 0] = 1.0
    return errors


def overlapping_sphere_projections(radius: float, t_a: Any, t_b: Any) -> bool:
    """Whether the image projections of two spheres of ``radius`` around ``t_a`` and ``t_b`` overlap.

    The approximate test of bop_toolkit's ``misc.overlapping_sphere_projections``, used there to
    skip VSD (error 1) when the estimate is nowhere near the GT.

    Args:
        radius: sphere radius, metres (half the diameter).
        t_a, t_b: (3,) sphere centres in the camera frame, metres.
    """
    a = _vec("t_a", t_a)
    b = _vec("t_b", t_b)
    if a[2] == 0 or b[2] == 0:
        return False
    dist = float(np.linalg.norm(a[:2] / a[2] - b[:2] / b[2]))
    return dist < radius * (1.0 / a[2] + 1.0 / b[2])


def vsd_from_poses(
    model: ObjectModel,
    cam_from_obj_est: Any,
    cam_from_obj_gt: Any,
    depth_test: Any,
    intrinsics: CameraIntrinsics,
    *,
    delta: float = 0.015,
    taus: Sequence[float] = BOP19_VSD_TAUS,
    normalized_by_diameter: bool = True,
    cost_type: Literal["step", "tlinear"] = "step",
    depth_gt: Any = None,
) -> np.ndarray:
    """VSD of pose estimates, rendering the model with :func:`posekit.geometry.render.render_depth`.

    Args:
        model: object model (its ``diameter`` normalises the distances).
        cam_from_obj_est: (4, 4) or (B, 4, 4) estimated pose(s).
        cam_from_obj_gt: (4, 4) GT pose.
        depth_test: (H, W) measured depth, metres (H, W must match ``intrinsics``).
        intrinsics: camera intrinsics.
        delta, taus, normalized_by_diameter, cost_type: as :func:`vsd`.
        depth_gt: optional pre-rendered (H, W) GT depth (to reuse it across estimates).

    Returns:
        (T,) errors, or (B, T) for a batch of estimates.
    """
    from posekit.geometry.render import render_depth

    est = np.asarray(cam_from_obj_est, dtype=np.float64)
    if est.shape[-2:] != (4, 4) or est.ndim not in (2, 3):
        raise InputError(f"cam_from_obj_est: expected (4, 4) or (B, 4, 4), got {est.shape}")
    size = (intrinsics.height, intrinsics.width)
    if np.shape(depth_test) != size:
        raise InputError(f"depth_test: shape {np.shape(depth_test)} does not match intrinsics {size}")
    if depth_gt is None:
        depth_gt = render_depth(model, np.asarray(cam_from_obj_gt, dtype=np.float64), intrinsics)
    renders = np.stack([render_depth(model, p, intrinsics) for p in est.reshape(-1, 4, 4)])
    errors = vsd(
        renders,
        depth_gt,
        depth_test,
        model.diameter,
        K=intrinsics.K,
        delta=delta,
        taus=taus,
        normalized_by_diameter=normalized_by_diameter,
        cost_type=cost_type,
    )
    return errors if est.ndim == 3 else errors[0]
