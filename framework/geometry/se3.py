"""Rigid transforms (SE(3)) and rotations (SO(3)) as plain numpy functions.

Conventions: a 4×4 ``dst_from_src`` maps points of frame ``src`` into frame
``dst``, ``x_dst = R @ x_src + t``. Angles are radians unless a name says ``_deg``. Every function
accepts a single transform or a batch with leading dimensions, as its docstring states, and none
loops over elements in Python.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from posekit.errors import InputError
from posekit.lazy import lazy_module

spatial = lazy_module("scipy.spatial")

__all__ = [
    "as_generator",
    "axis_angle_to_matrix",
    "euler_xyz",
    "euler_xyz_deg",
    "from_euler",
    "from_euler_deg",
    "from_euler_xyz",
    "from_euler_xyz_deg",
    "invert",
    "look_at",
    "make_transform",
    "matrix_to_axis_angle",
    "project_to_rotation",
    "random_rotations",
    "rotation_angle_deg",
    "rotation_angle_rad",
    "transform_points",
]


def as_generator(rng: int | np.random.Generator) -> np.random.Generator:
    """A numpy Generator from a seed or an existing Generator (which is returned as is)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise InputError(f"rng: expected an int seed or a numpy.random.Generator, got {rng!r}")


def _array(name: str, value: Any, trailing: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim < len(trailing) or arr.shape[arr.ndim - len(trailing) :] != trailing:
        want = "(..., " + ", ".join(map(str, trailing)) + ")"
        raise InputError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr


def make_transform(R: Any, t: Any) -> np.ndarray:
    """Assemble homogeneous transforms from rotations and translations.

    Args:
        R: (..., 3, 3) rotation matrices.
        t: (..., 3) translations in metres; broadcast against ``R``'s leading dimensions.

    Returns:
        (..., 4, 4) float64 ``dst_from_src`` with ``x_dst = R @ x_src + t``.
    """
    rot = _array("R", R, (3, 3))
    trans = _array("t", t, (3,))
    lead = np.broadcast_shapes(rot.shape[:-2], trans.shape[:-1])
    out = np.zeros((*lead, 4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = trans
    out[..., 3, 3] = 1.0
    return out


def invert(dst_from_src: Any) -> np.ndarray:
    """Invert rigid transforms exactly (``Rᵀ``, ``-Rᵀ t``), without a general matrix inverse.

    Args:
        dst_from_src: (..., 4, 4) rigid transforms.

    Returns:
        (..., 4, 4) ``src_from_dst``.
    """
    mat = _array("dst_from_src", dst_from_src, (4, 4))
    rot_t = np.swapaxes(mat[..., :3, :3], -1, -2)
    out = np.zeros_like(mat)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, mat[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(dst_from_src: Any, points: Any) -> np.ndarray:
    """Map points from frame ``src`` into frame ``dst``.

    Args:
        dst_from_src: (4, 4) or (B, 4, 4).
        points: (N, 3) in frame ``src``, or (B, N, 3) (one set per transform).

    Returns:
        (N, 3) for a single transform; (B, N, 3) for a batch. float64.
    """
    mat = _array("dst_from_src", dst_from_src, (4, 4))
    pts = _array("points", points, (3,))
    if mat.ndim == 2:
        if pts.ndim != 2:
            raise InputError(f"points: expected shape (N, 3) with a single transform, got {pts.shape}")
        return pts @ mat[:3, :3].T + mat[:3, 3]
    if mat.ndim != 3:
        raise InputError(f"dst_from_src: expected (4, 4) or (B, 4, 4), got {mat.shape}")
    rot, trans = mat[:, :3, :3], mat[:, None, :3, 3]
    # matmul goes through BLAS; the equivalent einsum is about 10× slower at these shapes
    if pts.ndim == 2:
        return np.matmul(pts[None], np.swapaxes(rot, 1, 2)) + trans
    if pts.ndim == 3 and pts.shape[0] == mat.shape[0]:
        return np.matmul(pts, np.swapaxes(rot, 1, 2)) + trans
    b = mat.shape[0]
    raise InputError(f"points: expected (N, 3) or ({b}, N, 3) for {b} transforms, got {pts.shape}")


def rotation_angle_rad(R_a: Any, R_b: Any) -> np.ndarray | float:
    """Geodesic angle between rotations, ``angle(R_aᵀ R_b)`` in [0, π] radians.

    Uses ``atan2(|sin|, cos)`` from the skew and trace parts of ``R_aᵀ R_b``, which stays
    accurate near 0 and near π (``arccos`` of the trace loses half the digits near 0).

    Args:
        R_a: (..., 3, 3).
        R_b: (..., 3, 3), broadcast against ``R_a``.

    Returns:
        (...) angles in radians (a float for single matrices).
    """
    a = _array("R_a", R_a, (3, 3))
    b = _array("R_b", R_b, (3, 3))
    rel = np.einsum("...ji,...jk->...ik", a, b)
    cos = 0.5 * (np.trace(rel, axis1=-2, axis2=-1) - 1.0)
    skew = np.stack(
        [rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]],
        axis=-1,
    )
    sin = 0.5 * np.linalg.norm(skew, axis=-1)
    angle = np.arctan2(sin, cos)
    return float(angle) if angle.ndim == 0 else angle


def rotation_angle_deg(R_a: Any, R_b: Any) -> np.ndarray | float:
    """Geodesic angle between rotations in degrees, in [0, 180]. See :func:`rotation_angle_rad`.

    Args:
        R_a: (..., 3, 3).
        R_b: (..., 3, 3).

    Returns:
        (...) degrees (a float for single matrices).
    """
    angle = np.degrees(rotation_angle_rad(R_a, R_b))
    return float(angle) if np.ndim(angle) == 0 else angle


def axis_angle_to_matrix(rotvec: Any) -> np.ndarray:
    """spatial.transform.Rotation matrices from rotation vectors (unit axis × angle in radians).

    Args:
        rotvec: (..., 3).

    Returns:
        (..., 3, 3).
    """
    vec = _array("rotvec", rotvec, (3,))
    lead = vec.shape[:-1]
    mats = spatial.transform.Rotation.from_rotvec(vec.reshape(-1, 3)).as_matrix()
    return mats.reshape(*lead, 3, 3)


def matrix_to_axis_angle(R: Any) -> np.ndarray:
    """spatial.transform.Rotation vectors (axis × angle, angle in [0, π]) from rotation matrices.

    Args:
        R: (..., 3, 3); a slightly non-orthonormal input is projected to the nearest rotation.

    Returns:
        (..., 3) radians.
    """
    rot = _array("R", R, (3, 3))
    lead = rot.shape[:-2]
    vecs = spatial.transform.Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec()
    return vecs.reshape(*lead, 3)


def project_to_rotation(M: Any) -> np.ndarray:
    """Nearest proper rotation in the Frobenius norm (SVD polar decomposition, det fixed to +1).

    Args:
        M: (..., 3, 3) arbitrary matrices (for example a regressed 3×3 output).

    Returns:
        (..., 3, 3) rotations ``U diag(1, 1, det(U Vᵀ)) Vᵀ``.
    """
    mat = _array("M", M, (3, 3))
    u, _, vt = np.linalg.svd(mat)
    det = np.linalg.det(u @ vt)
    fix = np.ones((*mat.shape[:-2], 3))
    fix[..., 2] = np.sign(det) + (det == 0)
    return (u * fix[..., None, :]) @ vt


def random_rotations(n: int, rng: int | np.random.Generator) -> np.ndarray:
    """Rotations drawn uniformly (Haar measure) from SO(3).

    Args:
        n: how many, ≥ 0.
        rng: seed or Generator.

    Returns:
        (n, 3, 3).
    """
    if n < 0:
        raise InputError(f"n: expected ≥ 0 rotations, got {n}")
    if n == 0:
        return np.zeros((0, 3, 3))
    return spatial.transform.Rotation.random(n, random_state=as_generator(rng)).as_matrix()


def look_at(eye: Any, target: Any, up: Any = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``cam_from_world`` of an OpenCV camera at ``eye`` looking at ``target``.

    The camera's +z points from ``eye`` to ``target``, +x to the image right and +y down, with
    ``up`` (world frame) appearing upwards in the image (that is, along -y).

    Args:
        eye: (..., 3) camera centres in the world frame, metres.
        target: (..., 3) points looked at; broadcast against ``eye``.
        up: (..., 3) world up direction; must not be parallel to the viewing direction.

    Returns:
        (..., 4, 4) ``cam_from_world``.

    Raises:
        InputError: ``eye`` equals ``target`` or ``up`` is parallel to the viewing direction.
    """
    eye_ = _array("eye", eye, (3,))
    target_ = _array("target", target, (3,))
    up_ = _array("up", up, (3,))
    forward = target_ - eye_
    dist = np.linalg.norm(forward, axis=-1, keepdims=True)
    if np.any(dist < 1e-12):
        raise InputError("look_at: eye and target coincide")
    z = forward / dist
    x = np.cross(z, up_)
    xn = np.linalg.norm(x, axis=-1, keepdims=True)
    if np.any(xn < 1e-9 * np.linalg.norm(up_, axis=-1, keepdims=True)) or np.any(xn == 0):
        raise InputError("look_at: up is parallel to the viewing direction; choose another up vector")
    x = x / xn
    y = np.cross(z, x)
    world_from_cam_R = np.stack([x, y, z], axis=-1)  # columns are the camera axes
    lead = np.broadcast_shapes(world_from_cam_R.shape[:-2], eye_.shape[:-1])
    world_from_cam = make_transform(np.broadcast_to(world_from_cam_R, (*lead, 3, 3)), np.broadcast_to(eye_, (*lead, 3)))
    return invert(world_from_cam)


def from_euler(angles_rad: Any, seq: str = "xyz") -> np.ndarray:
    """Rotations from Euler angles in radians in any scipy sequence.

    Lower-case ``seq`` (``"xyz"``, ``"zyx"``, ...) is extrinsic (fixed axes), upper-case
    (``"XYZ"``, ``"ZYZ"``, ...) intrinsic (moving axes), as in scipy.

    Args:
        angles_rad: (..., 3).
        seq: axis sequence.

    Returns:
        (..., 3, 3).
    """
    ang = _array("angles_rad", angles_rad, (3,))
    lead = ang.shape[:-1]
    try:
        rot = spatial.transform.Rotation.from_euler(seq, ang.reshape(-1, 3))
    except ValueError as err:
        raise InputError(f"seq: {err}") from None
    return rot.as_matrix().reshape(*lead, 3, 3)


def from_euler_deg(angles_deg: Any, seq: str = "xyz") -> np.ndarray:
    """:func:`from_euler` with the angles in degrees.

    Args:
        angles_deg: (..., 3).
        seq: axis sequence (see :func:`from_euler`).

    Returns:
        (..., 3, 3).
    """
    return from_euler(np.radians(_array("angles_deg", angles_deg, (3,))), seq)


def from_euler_xyz(angles_rad: Any) -> np.ndarray:
    """Rotations from extrinsic x-y-z Euler angles (roll, pitch, yaw) in radians.

    ``R = Rz(γ) @ Ry(β) @ Rx(α)`` for angles ``(α, β, γ)``: first about the fixed x axis, then y,
    then z (the same as intrinsic z-y'-x''; scipy's ``"xyz"``).

    Args:
        angles_rad: (..., 3).

    Returns:
        (..., 3, 3).
    """
    return from_euler(angles_rad, "xyz")


def from_euler_xyz_deg(angles_deg: Any) -> np.ndarray:
    """:func:`from_euler_xyz` with the angles in degrees.

    Args:
        angles_deg: (..., 3).

    Returns:
        (..., 3, 3).
    """
    return from_euler_xyz(np.radians(_array("angles_deg", angles_deg, (3,))))


def euler_xyz(R: Any) -> np.ndarray:
    """Extrinsic x-y-z Euler angles (α, β, γ) in radians, the inverse of :func:`from_euler_xyz`.

    β is in [-π/2, π/2]; α and γ in (-π, π]. At gimbal lock (β = ±π/2) scipy's convention
    applies (it warns and sets one angle to 0).

    Args:
        R: (..., 3, 3).

    Returns:
        (..., 3).
    """
    rot = _array("R", R, (3, 3))
    lead = rot.shape[:-2]
    return spatial.transform.Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_euler("xyz").reshape(*lead, 3)


def euler_xyz_deg(R: Any) -> np.ndarray:
    """:func:`euler_xyz` in degrees.

    Args:
        R: (..., 3, 3).

    Returns:
        (..., 3) degrees.
    """
    return np.degrees(euler_xyz(R))
