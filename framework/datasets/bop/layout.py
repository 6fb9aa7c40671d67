"""BOP constants and the unit conversions at its boundary: depth_scale units and millimetres to metres."""

from __future__ import annotations

import math

import numpy as np

from posekit.errors import InputError

TARGETS_FILE = "test_targets_bop19.json"
_MM = 1000.0


def depth_from_uint16(depth_raw: np.ndarray, depth_scale: float) -> np.ndarray:
    """BOP depth image → metres.

    Args:
        depth_raw: (H, W) uint16 in units of ``depth_scale`` millimetres.
        depth_scale: millimetres per unit (BOP ``depth_scale``).

    Returns:
        (H, W) float32 metres, 0 = missing.
    """
    return (np.asarray(depth_raw, dtype=np.float64) * (float(depth_scale) / _MM)).astype(np.float32)


def depth_to_uint16(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """Metres → BOP depth image, rounded to the nearest ``depth_scale`` step.

    Args:
        depth_m: (H, W) float metres, 0 = missing.
        depth_scale: millimetres per unit.

    Returns:
        (H, W) uint16. ``depth_from_uint16`` of it reproduces any depth already on the grid.

    Raises:
        InputError: a depth beyond 65535 units (use a larger depth_scale).
    """
    if not (math.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"depth_scale: expected a number > 0 mm, got {depth_scale!r}")
    units = np.rint(np.asarray(depth_m, dtype=np.float64) * (_MM / float(depth_scale)))
    units[~np.isfinite(units)] = 0
    if units.size and units.max() > np.iinfo(np.uint16).max:
        raise InputError(
            f"depth: {float(np.nanmax(depth_m)):.3f} m exceeds the uint16 range at depth_scale={depth_scale} mm "
            f"(max {65535 * depth_scale / _MM:.3f} m); pass a larger depth_scale"
        )
    return units.clip(0).astype(np.uint16)


def _invert_rigid(dst_from_src: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    rot = dst_from_src[:3, :3]
    out[:3, :3] = rot.T
    out[:3, 3] = -rot.T @ dst_from_src[:3, 3]
    return out


def _floats(values: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]
