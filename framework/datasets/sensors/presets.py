"""The RGB-D cameras of the papers as presets: depth-stream intrinsics and sensor model."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posekit.datasets.sensors.base import SensorModel
from posekit.datasets.sensors.disparity import ActiveStereo, StructuredLight
from posekit.datasets.sensors.tof import TimeOfFlight
from posekit.errors import InputError
from posekit.types import CameraIntrinsics


@dataclass(frozen=True, eq=False)
class CameraPreset:
    """An RGB-D camera used in the papers: depth-stream intrinsics, resolution and sensor model.

    Attributes:
        name: preset key.
        intrinsics: typical intrinsics of the depth stream (or of the stream depth is aligned to).
        sensor: the noise model.
        papers: which papers used the camera.
        description: what the numbers are and where they come from.
    """

    name: str
    intrinsics: CameraIntrinsics
    sensor: SensorModel
    papers: tuple[str, ...] = ()
    description: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def resolution(self) -> tuple[int, int]:
        """(width, height) in px."""
        return (self.intrinsics.width, self.intrinsics.height)

    def apply(
        self,
        depth_m: Any,
        normals_cam: Any,
        rng: int | np.random.Generator,
        *,
        albedo: Any = None,
        specular: Any = None,
    ) -> np.ndarray:
        """:meth:`SensorModel.apply` with this preset's intrinsics."""
        return self.sensor.apply(
            depth_m, normals_cam, rng, albedo=albedo, specular=specular, intrinsics=self.intrinsics
        )


def _fov_focal(size_px: int, fov_deg: float) -> float:
    return 0.5 * size_px / math.tan(math.radians(fov_deg) / 2.0)


def _centred(width: int, height: int, f: float) -> CameraIntrinsics:
    return CameraIntrinsics(fx=f, fy=f, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height)


def _make_presets() -> dict[str, CameraPreset]:
    presets = _structured_light_presets() + _realsense_presets()
    return {p.name: p for p in presets}


def _structured_light_presets() -> list[CameraPreset]:
    """The PrimeSense PS1080 cameras: Carmine 1.09 (paper 000) and Kinect v1 (papers 001, 004)."""
    carmine_f = _fov_focal(640, 57.5)  # ≈ 583.3 px
    return [
        CameraPreset(
            name="carmine-1.09",
            intrinsics=_centred(640, 480, carmine_f),
            sensor=StructuredLight(focal_px=carmine_f, baseline_m=0.075, min_range_m=0.35, max_range_m=1.4),
            papers=("000",),
            description=(
                "PrimeSense Carmine 1.09 (short range), the Fetch robot's head camera in paper 000. "
                "VGA depth; focal length from the datasheet FOV (57.5° horizontal), principal point at "
                "the image centre; operating range 0.35–1.4 m (datasheet). Same PS1080 light-coding "
                "SoC as the Kinect v1, so the Kinect's disparity noise, 1/8-px quantisation and 7.5 cm "
                "baseline are assumed (giving 0.7 mm depth steps at 0.5 m, consistent with the "
                "datasheet's ~1 mm depth resolution there)."
            ),
        ),
        CameraPreset(
            name="kinect-v1",
            intrinsics=CameraIntrinsics(fx=572.4114, fy=573.57043, cx=325.2611, cy=242.04899, width=640, height=480),
            sensor=StructuredLight(focal_px=580.0, baseline_m=0.075, min_range_m=0.5, max_range_m=5.0),
            papers=("001", "004"),
            description=(
                "Microsoft Kinect v1 (papers 001 and 004). Intrinsics: the calibrated Kinect v1 "
                "camera of the LINEMOD dataset (BOP 'lm' camera.json), 640×480. Noise: Khoshelham & "
                "Elberink 2012 (σ_z = 1.425e-3 z², f ≈ 580 px, b = 7.5 cm, 1/8-px disparity steps, "
                "range measured 0.5–5 m; Microsoft's nominal range is 0.8–4 m)."
            ),
        ),
    ]


def _realsense_presets() -> list[CameraPreset]:
    """The Intel RealSense cameras: D435 at two resolutions (paper 002), L515 at two (paper 003)."""
    d435_f = 640.0
    d435_vga_f = 0.6 * d435_f  # 384 px
    l515_f = _fov_focal(1024, 70.0)  # ≈ 731.2 px
    l515_rgb_f = _fov_focal(1280, 70.0)  # ≈ 914.0 px
    tof = TimeOfFlight()
    return [
        CameraPreset(
            name="d435",
            intrinsics=_centred(1280, 720, d435_f),
            sensor=ActiveStereo(focal_px=d435_f, min_range_m=0.28),
            papers=("002",),
            description=(
                "Intel RealSense D435 depth at 1280×720, as in paper 002 (camera 750 mm above the "
                "table; ideal range 0.3–3 m). f = 640 px from the 90° depth HFOV Intel's white papers "
                "use (datasheet 87° ± 3°), principal point at the centre. Noise: Intel's RMS formula "
                "with 50 mm baseline and 0.08 px subpixel error; min-Z ≈ 0.28 m (datasheet)."
            ),
        ),
        CameraPreset(
            name="d435-640x480",
            intrinsics=_centred(640, 480, d435_vga_f),
            sensor=ActiveStereo(focal_px=d435_vga_f, min_range_m=0.17),
            papers=("002",),
            description=(
                "Intel RealSense D435 depth at 640×480: the 1280×800 imager scaled by 0.6 and "
                "centre-cropped, so f = 384 px (typical factory calibrations report 380–390 px). "
                "σ_z is 1/0.6 times the 1280×720 value; min-Z scales with f (≈ 0.17 m)."
            ),
        ),
        CameraPreset(
            name="l515",
            intrinsics=_centred(1024, 768, l515_f),
            sensor=tof,
            papers=("003",),
            description=(
                "Intel RealSense L515 lidar depth stream at 1024×768 (paper 003), f from the 70° "
                "horizontal FOV (giving ≈ 55° vertical, as the paper states). Range 0.25–9 m."
            ),
        ),
        CameraPreset(
            name="l515-1280x720",
            intrinsics=_centred(1280, 720, l515_rgb_f),
            sensor=tof,
            papers=("003",),
            description=(
                "Intel RealSense L515 depth aligned to its 1280×720 colour stream, as paper 003 used "
                "it; colour FOV 70° × 43° (datasheet) gives f ≈ 914 px."
            ),
        ),
    ]


#: Camera presets keyed by name: carmine-1.09, kinect-v1, d435, d435-640x480, l515, l515-1280x720.
CAMERA_PRESETS: dict[str, CameraPreset] = _make_presets()


def get_preset(name: str) -> CameraPreset:
    """The preset called ``name``; an unknown name raises :class:`InputError` listing the known ones."""
    try:
        return CAMERA_PRESETS[name]
    except KeyError:
        raise InputError(f"camera preset {name!r} is unknown; known: {', '.join(sorted(CAMERA_PRESETS))}") from None
