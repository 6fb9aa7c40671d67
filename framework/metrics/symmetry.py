"""Symmetry transformations of object models, discretised as the BOP toolkit does.

As ``bop_toolkit_lib.misc.get_symmetry_transformations``: the identity, the discrete symmetries,
and each continuous axis discretised into ``ceil(pi / max_sym_disc_step)`` rotations composed with
every discrete one (``docs/methods/metrics.md``). All are ``obj_from_obj`` 4×4 matrices in metres:
a GT pose ``cam_from_obj`` is equivalent to ``cam_from_obj @ S`` for every ``S`` returned here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from posekit.errors import InputError
from posekit.types import ObjectModel

__all__ = ["axis_angle_matrices", "symmetry_transforms", "symmetry_transforms_from_info"]


def axis_angle_matrices(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rotation matrices about one axis (Rodrigues' formula, right-handed).

    Args:
        axis: (3,) rotation axis (normalised here).
        angles: (A,) angles in radians.

    Returns:
        (A, 3, 3) rotation matrices.
    """
    a = np.asarray(axis, dtype=np.float64).reshape(3)
    norm = np.linalg.norm(a)
    if not np.isfinite(norm) or norm < 1e-12:
        raise InputError(f"symmetry axis: expected a non-zero finite axis, got {a.tolist()}")
    a = a / norm
    ang = np.asarray(angles, dtype=np.float64).reshape(-1)
    skew = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    s = np.sin(ang)[:, None, None]
    c = np.cos(ang)[:, None, None]
    return np.eye(3)[None] + s * skew[None] + (1.0 - c) * (skew @ skew)[None]


def symmetry_transforms_from_info(
    symmetries_discrete: Sequence[Any] = (),
    symmetries_continuous: Sequence[Mapping[str, Any]] = (),
    max_sym_disc_step: float = 0.01,
) -> np.ndarray:
    """Discretised symmetry set from raw symmetry descriptions.

    Args:
        symmetries_discrete: each a (4, 4) ``obj_from_obj`` matrix or 16 numbers row-major
            (translation in metres); the identity is added here and need not be listed.
        symmetries_continuous: each ``{"axis": (3,), "offset": (3,) metres}``; ``offset`` defaults
            to the origin.
        max_sym_disc_step: largest fraction of the diameter that the vertex farthest from a
            continuous axis travels between consecutive discretised rotations.

    Returns:
        (S, 4, 4) float64 ``obj_from_obj`` transforms; the first one is the identity.
    """
    if not np.isfinite(max_sym_disc_step) or max_sym_disc_step <= 0:
        raise InputError(f"max_sym_disc_step: expected a positive number, got {max_sym_disc_step!r}")
    disc = [np.eye(4)]
    for k, sym in enumerate(symmetries_discrete):
        mat = np.asarray(sym, dtype=np.float64)
        if mat.size != 16:
            raise InputError(f"symmetries_discrete[{k}]: expected 16 numbers (4×4), got shape {mat.shape}")
        disc.append(mat.reshape(4, 4))
    disc_arr = np.stack(disc)  # (D, 4, 4)

    conts = []
    for sym in symmetries_continuous:
        axis = np.asarray(sym["axis"], dtype=np.float64).reshape(3)
        offset = np.asarray(sym.get("offset", np.zeros(3)), dtype=np.float64).reshape(3)
        n_steps = int(np.ceil(np.pi / max_sym_disc_step))
        rots = axis_angle_matrices(axis, np.arange(n_steps) * (2.0 * np.pi / n_steps))
        cont = np.tile(np.eye(4), (n_steps, 1, 1))
        cont[:, :3, :3] = rots
        cont[:, :3, 3] = offset - rots @ offset  # rotation about the axis through `offset`
        conts.append(cont)
    if not conts:
        return disc_arr
    cont_arr = np.concatenate(conts)  # (C, 4, 4)
    # For each discrete symmetry (outer), each continuous one (inner): S = S_cont @ S_disc.
    combined = cont_arr[None, :, :, :] @ disc_arr[:, None, :, :]  # (D, C, 4, 4)
    return combined.reshape(-1, 4, 4)


def symmetry_transforms(model: ObjectModel, max_sym_disc_step: float = 0.01) -> np.ndarray:
    """The BOP symmetry set of a model (identity, discrete, discretised continuous).

    Args:
        model: the object model; its ``symmetries_discrete`` and ``symmetries_continuous``
            are used (metres).
        max_sym_disc_step: see :func:`symmetry_transforms_from_info` (BOP default 0.01).

    Returns:
        (S, 4, 4) float64 ``obj_from_obj`` transforms, identity first. ``S = 1`` for an
        asymmetric model, ``S = (1 + D) * sum_k ceil(pi / max_sym_disc_step)`` with continuous
        symmetries (315 per axis at the default step).
    """
    return symmetry_transforms_from_info(model.symmetries_discrete, model.symmetries_continuous, max_sym_disc_step)
