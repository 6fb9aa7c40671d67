"""Cameras of the synthetic scenes: noise-scaled sensors, rescaled intrinsics, viewpoints and ray tables."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from posekit.datasets.sensors import ActiveStereo, SensorModel, StructuredLight, TimeOfFlight
from posekit.datasets.synth.scene import SceneContext
from posekit.errors import InputError
from posekit.geometry import se3
from posekit.geometry.camera import pixel_rays
from posekit.types import CameraIntrinsics


def scale_sensor(sensor: SensorModel, factor: float) -> SensorModel | None:
    """The sensor with its random parts scaled by ``factor`` (None for 0: a noise-free image).

    Scaled: the axial noise (Kinect's σ coefficient, the D435's subpixel disparity error, the
    L515's σ base and slope) and the lateral jitter. Holes (shadows, edges, grazing angles,
    specular and dark dropout) and quantisation are physics of the set-up and stay as they are.

    Raises:
        InputError: a negative or non-finite factor, or a sensor type it cannot scale.
    """
    numeric = isinstance(factor, (int, float, np.integer, np.floating)) and not isinstance(factor, bool)
    if not (numeric and math.isfinite(factor) and factor >= 0):
        raise InputError(f"noise: expected a number ≥ 0 (0 = noise-free, 1 = the camera preset), got {factor!r}")
    if factor == 0:
        return None
    if factor == 1:
        return sensor
    updates: dict[str, Any] = {"lateral_sigma_px": sensor.lateral_sigma_px * factor}
    if isinstance(sensor, StructuredLight):
        if sensor.axial_model != "khoshelham":
            raise InputError(f"noise: cannot scale the {sensor.axial_model!r} axial model; use noise 0 or 1")
        updates["axial_sigma_coeff"] = sensor.axial_sigma_coeff * factor
    elif isinstance(sensor, ActiveStereo):
        updates["subpixel_px"] = sensor.subpixel_px * factor
    elif isinstance(sensor, TimeOfFlight):
        updates["sigma_base_m"] = sensor.sigma_base_m * factor
        updates["sigma_slope"] = sensor.sigma_slope * factor
    else:
        raise InputError(f"noise: cannot scale a {type(sensor).__name__} sensor; use noise 0 or 1")
    return sensor.model_copy(update=updates)


def _reads_albedo(sensor: SensorModel) -> bool:
    """Whether the sensor model uses the albedo: time of flight (dark-surface noise and dropout),
    or any model with its own extra dropout. The disparity sensors ignore it, and skipping its
    conversion saves 20–30 ms per VGA frame without changing their output."""
    return isinstance(sensor, TimeOfFlight) or type(sensor)._extra_dropout is not SensorModel._extra_dropout


def scaled_intrinsics(base: CameraIntrinsics, width: int | None = None, height: int | None = None) -> CameraIntrinsics:
    """The preset's camera at another resolution: focal length scaled by ``width / base.width``
    (or the height ratio when only ``height`` is given), the extra rows or columns of a different
    aspect ratio centred on the principal point (a centre crop or pad)."""
    for label, value in (("width", width), ("height", height)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 8):
            raise InputError(f"{label}: expected an integer ≥ 8 px, got {value!r}")
    if width is None and height is None:
        return base
    s = width / base.width if width is not None else height / base.height  # type: ignore[operator]
    w = int(width) if width is not None else max(8, round(base.width * s))
    h = int(height) if height is not None else max(8, round(base.height * s))
    return CameraIntrinsics(
        fx=base.fx * s,
        fy=base.fy * s,
        cx=(base.cx + 0.5) * s - 0.5 + 0.5 * (w - base.width * s),
        cy=(base.cy + 0.5) * s - 0.5 + 0.5 * (h - base.height * s),
        width=w,
        height=h,
    )


def _look_at(eye: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """``world_from_cam`` of a camera at ``eye`` looking at ``target`` (world +z appears up)."""
    up = np.array([0.0, 0.0, 1.0])
    view = target - eye
    if np.linalg.norm(np.cross(view / np.linalg.norm(view), up)) < 0.05:
        up = np.array([0.0, 1.0, 0.0])
    cam_from_world = se3.look_at(eye, target, up)
    if roll_rad:
        roll = np.eye(4)
        roll[:3, :3] = se3.from_euler_xyz([0.0, 0.0, roll_rad])
        cam_from_world = roll @ cam_from_world
    return se3.invert(cam_from_world)


def _in_view(
    world_from_cam: np.ndarray, points: np.ndarray, intr: CameraIntrinsics, margin: float, min_z: float
) -> int:
    cam = se3.transform_points(se3.invert(world_from_cam), points)
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * cam[:, 0] / z + intr.cx
        v = intr.fy * cam[:, 1] / z + intr.cy
    mx, my = margin * intr.width, margin * intr.height
    ok = (z > min_z) & (u > mx) & (u < intr.width - mx) & (v > my) & (v < intr.height - my)
    return int(ok.sum())


def _orbit_camera(
    ctx: SceneContext,
    rng: np.random.Generator,
    target: np.ndarray,
    look_points: np.ndarray,
    *,
    distance: tuple[float, float],
    elevation_deg: tuple[float, float],
    azimuth_deg: tuple[float, float] = (0.0, 360.0),
    jitter: float = 0.02,
    tries: int = 30,
) -> np.ndarray:
    """A viewpoint on a sphere around ``target`` that keeps as many ``look_points`` in view as it can."""
    best, best_n = None, -1
    for _ in range(tries):
        d = rng.uniform(*distance)
        el = math.radians(rng.uniform(*elevation_deg))
        az = math.radians(rng.uniform(*azimuth_deg))
        eye = target + d * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        aim = target + rng.normal(0.0, jitter, 3)
        pose = _look_at(eye, aim, math.radians(rng.uniform(-4, 4)))
        n = _in_view(pose, look_points, ctx.intrinsics, 0.06, ctx.min_range_m)
        if n > best_n:
            best, best_n = pose, n
        if n == len(look_points):
            break
    assert best is not None
    return best


@dataclass(frozen=True, eq=False)
class _RayTables:
    """Per-camera ray tables: ``rays_aos`` (H·W, 3), ``rays`` (3, H·W) with z = 1 and ``view``
    (3, H·W) unit vectors towards the camera, float32, row-major pixel order; ``half`` the rays
    (3, h₂·w₂) of the even rows and columns (the shadow rays' pixels)."""

    rays_aos: np.ndarray
    rays: np.ndarray
    view: np.ndarray
    half: np.ndarray


_RAY_TABLES: dict[tuple[float, float, float, float, int, int], _RayTables] = {}


def _ray_tables(intr: CameraIntrinsics) -> _RayTables:
    key = (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height)
    if key not in _RAY_TABLES:
        if len(_RAY_TABLES) > 8:
            _RAY_TABLES.clear()
        rays = pixel_rays(intr)
        half = rays[0 : 2 * max(1, intr.height // 2) : 2, 0 : 2 * max(1, intr.width // 2) : 2].reshape(-1, 3)
        rays = rays.reshape(-1, 3)
        view = -rays / np.linalg.norm(rays, axis=1, keepdims=True)
        _RAY_TABLES[key] = _RayTables(
            rays.astype(np.float32),
            np.ascontiguousarray(rays.T, np.float32),
            np.ascontiguousarray(view.T, np.float32),
            np.ascontiguousarray(half.T, np.float32),
        )
    return _RAY_TABLES[key]
