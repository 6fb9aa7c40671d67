"""Depth-sensor noise models: stated σ, quantisation, dropout, shadows, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydantic import ValidationError

from posekit.datasets.sensors import (
    CAMERA_PRESETS,
    ActiveStereo,
    StructuredLight,
    TimeOfFlight,
    get_preset,
    occlusion_shadow,
)
from posekit.errors import InputError
from posekit.geometry.camera import pixel_rays
from posekit.types import CameraIntrinsics

SMALL = CameraIntrinsics(fx=300.0, fy=300.0, cx=99.5, cy=74.5, width=200, height=150)


def _wall(intr: CameraIntrinsics, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free fronto-parallel wall at distance z: depth and camera-facing normals."""
    depth = np.full((intr.height, intr.width), z, np.float32)
    normals = np.zeros((intr.height, intr.width, 3))
    normals[..., 2] = -1.0
    return depth, normals


def _tilted_plane(intr: CameraIntrinsics, angle_deg: float, z0: float = 1.0):
    """Plane through (0, 0, z0) rotated about the camera's y axis by angle_deg."""
    a = np.radians(angle_deg)
    n = np.array([np.sin(a), 0.0, -np.cos(a)])
    rays = pixel_rays(intr)
    depth = (n @ np.array([0.0, 0.0, z0])) / (rays @ n)
    depth = np.where(depth > 0, depth, 0.0).astype(np.float32)
    return depth, np.broadcast_to(n, (*depth.shape, 3)).copy()


WALL_CASES = [
    (name, z)
    for name, preset in CAMERA_PRESETS.items()
    for z in (0.4, 0.7, 1.0, 2.0, 3.5)
    if preset.sensor.min_range_m * 1.2 < z < preset.sensor.max_range_m * 0.9
]


@pytest.mark.parametrize(("name", "z"), WALL_CASES)
def test_wall_error_std_matches_sigma_z(name, z):
    preset = get_preset(name)
    depth, normals = _wall(preset.intrinsics, z)
    noisy = preset.apply(depth, normals, rng=42)
    valid = noisy > 0
    assert valid.mean() > 0.99  # a wall in range loses (almost) nothing
    err = noisy[valid].astype(np.float64) - z
    sigma = preset.sensor.sigma_z(z)
    assert 0.8 * sigma < err.std() < 1.2 * sigma
    assert abs(err.mean()) < 0.2 * sigma  # unbiased


def test_sigma_z_values_from_the_sources():
    kinect = get_preset("kinect-v1").sensor
    # Khoshelham & Elberink 2012: 1.425e-3 z² m
    assert kinect.sigma_z(1.0) == pytest.approx(1.425e-3, rel=1e-9)
    assert kinect.sigma_z(5.0) == pytest.approx(1.425e-3 * 25, rel=1e-9)
    np.testing.assert_allclose(kinect.sigma_z(np.array([1.0, 2.0])), [1.425e-3, 5.7e-3])
    # Intel: z² · 0.08 / (f · 0.05)
    assert get_preset("d435").sensor.sigma_z(1.0) == pytest.approx(0.08 / (640 * 0.05))
    assert get_preset("d435-640x480").sensor.sigma_z(2.0) == pytest.approx(4 * 0.08 / (384 * 0.05))
    l515 = get_preset("l515").sensor
    assert 1e-3 <= l515.sigma_z(0.3) < l515.sigma_z(1.0) <= 2.5e-3 + 1e-12  # near-constant, 1–2.5 mm
    nguyen = StructuredLight(axial_model="nguyen")
    assert nguyen.sigma_z(1.0) == pytest.approx(0.0012 + 0.0019 * 0.36)
    with_unit = ActiveStereo(depth_unit_m=0.001)
    assert with_unit.sigma_z(0.5) == pytest.approx(np.sqrt((0.25 * 0.08 / 32) ** 2 + 1e-6 / 12))


def test_structured_light_quantisation_steps_visible():
    sensor = get_preset("kinect-v1").sensor
    fb = sensor.focal_px * sensor.baseline_m
    z = 2.0
    depth, normals = _wall(SMALL, z)
    noisy = sensor.apply(depth, normals, rng=0, intrinsics=SMALL)
    levels = np.unique(noisy[noisy > 0]).astype(np.float64)
    assert 3 <= len(levels) <= 12
    # the levels are fb / (k q): integer multiples of the disparity step
    k = fb / levels / sensor.disparity_step_px
    np.testing.assert_allclose(k, np.round(k), atol=1e-3)
    step = z**2 * sensor.disparity_step_px / fb  # ≈ 1.15 cm at 2 m
    np.testing.assert_allclose(np.diff(levels), step, rtol=0.05)
    # a continuous sensor has no such levels
    stereo = ActiveStereo().apply(depth, normals, rng=0, intrinsics=SMALL)
    assert len(np.unique(stereo)) > 0.9 * stereo.size


def test_grazing_angle_dropout():
    sensor = ActiveStereo(min_range_m=0.1)
    kept = {}
    for angle in (0.0, 30.0, 60.0, 78.0, 84.0):
        # a plane tilted about y; use the optical-axis approximation so the angle is uniform
        depth, normals = _tilted_plane(SMALL, angle, 1.0)
        noisy = sensor.apply(depth, normals, rng=1)
        kept[angle] = float((noisy > 0).sum() / (depth > 0).sum())
    assert kept[0.0] > 0.999 and kept[30.0] > 0.999 and kept[60.0] > 0.999
    assert kept[78.0] == pytest.approx(1 - 8 / 15, abs=0.05)  # ramp 70° → 85°
    assert kept[84.0] < 0.15
    # with intrinsics the viewing ray of each pixel counts: the side of a fronto-parallel wall
    # seen at > 85° off-axis would drop; here the wide-angle corners stay below 70° and survive
    depth, normals = _wall(SMALL, 1.0)
    assert (sensor.apply(depth, normals, rng=1, intrinsics=SMALL) > 0).mean() > 0.999


def test_tof_dark_albedo_dropout():
    sensor = get_preset("l515").sensor
    depth, normals = _wall(SMALL, 0.8)
    albedo = np.full((*depth.shape, 3), 0.7)
    albedo[:, :50] = (0.02, 0.02, 0.02)  # black
    albedo[:, 50:100] = (0.6, 0.05, 0.05)  # dark red
    albedo[:, 100:150] = (0.1, 0.3, 0.8)  # blue
    noisy = sensor.apply(depth, normals, rng=3, albedo=albedo, intrinsics=SMALL)
    kept = [(noisy[:, a : a + 50] > 0).mean() for a in (0, 50, 100, 150)]
    assert kept[0] < 0.02 and kept[1] < 0.05
    assert kept[2] > 0.99 and kept[3] > 0.99
    # uint8 albedo is accepted and equivalent
    same = sensor.apply(depth, normals, rng=3, albedo=(albedo * 255).round().astype(np.uint8), intrinsics=SMALL)
    assert abs((same > 0).mean() - (noisy > 0).mean()) < 0.01
    # the structured-light model ignores albedo for dropout
    sl = get_preset("kinect-v1").sensor.apply(depth, normals, rng=3, albedo=albedo, intrinsics=SMALL)
    assert (sl > 0).mean() > 0.99


def test_specular_dropout_all_sensors():
    depth, normals = _wall(SMALL, 1.0)
    spec = np.zeros(depth.shape)
    spec[:, 100:] = 1.0
    for sensor in (StructuredLight(), ActiveStereo(), TimeOfFlight()):
        noisy = sensor.apply(depth, normals, rng=5, specular=spec)
        assert (noisy[:, :96] > 0).mean() > 0.99
        assert not noisy[:, 104:].any()  # lateral jitter (σ 0.8 px) may move the boundary a little


def test_range_cutoffs():
    for name, preset in CAMERA_PRESETS.items():
        s = preset.sensor
        # the cut applies to the measured depth, so stay well clear of the limits
        for z, expect_valid in ((0.5 * s.min_range_m, False), (2.0 * s.max_range_m, False)):
            depth, normals = _wall(SMALL, z)
            out = s.apply(depth, normals, rng=0)
            assert out.any() == expect_valid, name
        out = s.apply(*_wall(SMALL, s.min_range_m * 1.5), rng=0)
        valid = out[out > 0]
        assert valid.size and valid.min() >= s.min_range_m and valid.max() <= s.max_range_m


def test_structured_light_shadow_and_edges():
    fg_z, bg_z = 1.0, 2.0
    depth = np.full((SMALL.height, SMALL.width), bg_z, np.float32)
    depth[40:110, 80:130] = fg_z
    normals = np.zeros((*depth.shape, 3))
    normals[..., 2] = -1.0
    width = SMALL.fx * 0.075 * (1 / fg_z - 1 / bg_z)  # 11.25 px
    shadow = occlusion_shadow(depth, SMALL.fx, 0.075, "right")
    row = shadow[75]
    assert row[80 - int(width) + 1 : 80].all() and not row[: 80 - int(width) - 1].any()
    assert not row[80:].any() and not shadow[:40].any()
    left = occlusion_shadow(depth, SMALL.fx, 0.075, "left")[75]
    assert left[130 : 130 + int(width)].all() and not left[:130].any()
    sensor = StructuredLight(lateral_sigma_px=0.0, edge_dropout_prob=1.0)
    noisy = sensor.apply(depth, normals, rng=0, intrinsics=SMALL)
    assert not noisy[75, 80 - int(width) + 1 : 80].any()  # shadow band
    assert not noisy[75, 129].any() and not noisy[39, 100].any()  # object rim
    assert (noisy[45:105, 85:125] > 0).all()  # interior of the object
    assert (noisy[:, :60] > 0).mean() > 0.99  # open background
    # the invalid band of the D435 is on the same side (second imager at +x)
    d435 = ActiveStereo(focal_px=SMALL.fx, min_range_m=0.2).apply(depth, normals, rng=0, intrinsics=SMALL)
    assert not d435[75, 80 - int(0.05 * SMALL.fx * 0.5) + 1 : 80].any()


def test_tof_flying_pixels_between_surfaces():
    depth = np.full((SMALL.height, SMALL.width), 1.5, np.float32)
    depth[:, 100:] = 1.0
    normals = np.zeros((*depth.shape, 3))
    normals[..., 2] = -1.0
    sensor = TimeOfFlight(flying_pixel_prob=1.0, sigma_base_m=0.0, sigma_slope=0.0)
    noisy = sensor.apply(depth, normals, rng=2)
    edge = noisy[:, 99:101]
    between = (edge > 1.0 + 1e-6) & (edge < 1.5 - 1e-6)
    assert between.mean() > 0.9
    np.testing.assert_array_equal(noisy[:, :98], 1.5)
    np.testing.assert_array_equal(noisy[:, 102:], 1.0)


def test_lateral_jitter_on_edges_only():
    depth = np.full((SMALL.height, SMALL.width), 1.5, np.float32)
    depth[:, 100:] = 1.0
    sensor = StructuredLight(edge_dropout_prob=0.0, shadow=False, axial_sigma_coeff=1e-9, disparity_step_px=0.0)
    noisy = sensor.apply(depth, None, rng=4)
    interior = np.r_[0:95, 105:200]
    np.testing.assert_allclose(noisy[:, interior], depth[:, interior], rtol=1e-6)
    changed = np.abs(noisy[:, 97:103] - depth[:, 97:103]) > 0.1
    assert 0.05 < changed.mean() < 0.5  # jagged edge from σ_L = 0.8 px


def test_determinism_and_seed_sensitivity():
    depth, normals = _tilted_plane(SMALL, 75.0)
    depth[60:90, 60:90] = 0.6
    albedo = np.random.default_rng(0).random((*depth.shape, 3))
    for preset in CAMERA_PRESETS.values():
        a = preset.sensor.apply(depth, normals, 11, albedo=albedo, intrinsics=SMALL)
        b = preset.sensor.apply(depth, normals, np.random.default_rng(11), albedo=albedo, intrinsics=SMALL)
        c = preset.sensor.apply(depth, normals, 12, albedo=albedo, intrinsics=SMALL)
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c)
        assert a.dtype == np.float32 and a.shape == depth.shape


def test_bad_inputs():
    s = TimeOfFlight()
    depth, normals = _wall(SMALL, 1.0)
    with pytest.raises(InputError, match="negative"):
        s.apply(-depth, normals, 0)
    with pytest.raises(InputError, match="normals_cam"):
        s.apply(depth, normals[:-1], 0)
    with pytest.raises(InputError, match="albedo"):
        s.apply(depth, normals, 0, albedo=np.zeros((3, 3, 3)))
    with pytest.raises(InputError, match="specular"):
        s.apply(depth, normals, 0, specular=np.zeros((2, 2)))
    with pytest.raises(InputError, match="intrinsics say"):
        s.apply(depth[:, :-1], None, 0, intrinsics=SMALL)
    with pytest.raises(InputError, match="rng"):
        s.apply(depth, normals, None)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="depth_m"):
        s.apply(np.zeros(5), None, 0)
    with pytest.raises(InputError, match="unknown; known"):
        get_preset("kinect-v3")
    with pytest.raises(ValidationError):
        StructuredLight(min_range_m=2.0, max_range_m=1.0)
    with pytest.raises(ValidationError):
        TimeOfFlight(unknown_field=1)  # type: ignore[call-arg]
    nan = depth.copy()
    nan[0, 0] = np.nan
    assert s.apply(nan, normals, 0)[0, 0] == 0.0


def test_presets_describe_the_papers_cameras():
    assert {"carmine-1.09", "kinect-v1", "d435", "d435-640x480", "l515"} <= set(CAMERA_PRESETS)
    assert get_preset("d435").resolution == (1280, 720)
    assert get_preset("d435-640x480").resolution == (640, 480)
    assert get_preset("kinect-v1").resolution == (640, 480)
    assert get_preset("l515").resolution == (1024, 768)
    assert isinstance(get_preset("carmine-1.09").sensor, StructuredLight)
    assert isinstance(get_preset("d435").sensor, ActiveStereo)
    assert isinstance(get_preset("l515").sensor, TimeOfFlight)
    papers = {p for preset in CAMERA_PRESETS.values() for p in preset.papers}
    assert papers == {"000", "001", "002", "003", "004"}
    for preset in CAMERA_PRESETS.values():
        assert len(preset.description) > 80


# Every value is exactly representable in float32: hypothesis refuses elements that would be rounded.
TINY_DEPTH_M = float(np.float32(1e-30))
depth_values = st.one_of(
    st.just(0.0), st.floats(0.0, 20.0, width=32), st.just(np.nan), st.just(np.inf), st.just(TINY_DEPTH_M)
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    depth=arrays(np.float32, (6, 7), elements=depth_values),
    normals=arrays(np.float64, (6, 7, 3), elements=st.one_of(st.floats(-1e3, 1e3), st.just(np.nan))),
    albedo=arrays(np.float64, (6, 7, 3), elements=st.floats(-1.0, 2.0)),
    specular=arrays(np.float64, (6, 7), elements=st.floats(0.0, 1.0)),
    name=st.sampled_from(sorted(CAMERA_PRESETS)),
    seed=st.integers(0, 2**32 - 1),
)
def test_fuzz_apply_never_negative_or_nan(depth, normals, albedo, specular, name, seed):
    sensor = CAMERA_PRESETS[name].sensor
    out = sensor.apply(depth, normals, seed, albedo=albedo, specular=specular)
    assert out.shape == depth.shape and out.dtype == np.float32
    assert np.all(np.isfinite(out))
    assert np.all(out >= 0)
    valid = out[out > 0]
    assert np.all((valid >= sensor.min_range_m) & (valid <= sensor.max_range_m))


def test_fast_gaussian_samplers_are_gaussian_and_seeded() -> None:
    from scipy import stats

    from posekit.datasets.sensors import fast_rounded_normal, fast_standard_normal, table_standard_normal

    for sampler in (fast_standard_normal, table_standard_normal):
        x = sampler(np.random.default_rng(3), (200, 500))
        assert x.dtype == np.float32 and x.shape == (200, 500)
        assert abs(float(x.mean())) < 0.01 and abs(float(x.std()) - 1.0) < 0.01
        # quantiles match the Gaussian's (Kolmogorov–Smirnov distance of 100 k samples)
        assert stats.kstest(x.ravel(), "norm").statistic < 0.01, sampler.__name__
        np.testing.assert_array_equal(x, sampler(np.random.default_rng(3), (200, 500)))
    assert np.abs(table_standard_normal(np.random.default_rng(0), 10**6)).max() <= 4.33  # tails cut at 4.32 σ
    r = fast_rounded_normal(np.random.default_rng(0), 0.8, 10**5)
    assert r.dtype == np.int16 and abs(float(r.std()) - np.sqrt(0.8**2 + 1 / 12)) < 0.02  # rounding adds 1/12
