"""Image moments (paper 004 eq. 4–8): the formulas, cv2.moments, and rasterised shapes with known angles."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from posekit.errors import InputError
from posekit.geometry.moments import (
    central_moments,
    covariance_from_moments,
    moment_ellipse,
    nearest_point_index,
    orientation_from_moments,
    raw_moments,
)

_CV_ORDERS = [(i, j) for i in range(4) for j in range(4) if i + j <= 3]


def _ellipse(angle_deg: float, axes=(30, 9), size=(120, 100), centre=(60, 50)) -> np.ndarray:
    img = np.zeros(size[::-1], np.uint8)
    cv2.ellipse(img, centre, axes, angle_deg, 0, 360, 255, -1)
    return img > 0


def _rod(angle_deg: float, length=60.0, width=7.0, centre=(64.0, 60.0)) -> np.ndarray:
    """A ``length`` × ``width`` px bar along ``angle_deg``, rasterised by pixel-centre sampling."""
    d = np.array([math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))])
    ys, xs = np.mgrid[:120, :128].astype(float)
    rel = np.stack([xs - centre[0], ys - centre[1]], axis=-1)
    return (np.abs(rel @ d) <= 0.5 * length) & (np.abs(rel @ np.array([-d[1], d[0]])) <= 0.5 * width)


def test_raw_and_central_moments_follow_eq_4_and_5() -> None:
    rng = np.random.default_rng(3)
    img = rng.uniform(0, 1, (13, 17))
    ys, xs = np.mgrid[:13, :17].astype(float)
    M = raw_moments(img, order=3)
    mu, centroid = central_moments(img, order=3)
    xbar, ybar = (xs * img).sum() / img.sum(), (ys * img).sum() / img.sum()
    np.testing.assert_allclose(centroid, [xbar, ybar], rtol=1e-12)
    for i in range(4):
        for j in range(4):
            assert M[i, j] == pytest.approx((xs**i * ys**j * img).sum(), rel=1e-10)
            assert mu[i, j] == pytest.approx(((xs - xbar) ** i * (ys - ybar) ** j * img).sum(), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("binary", [True, False])
def test_moments_agree_with_cv2(binary: bool) -> None:
    rng = np.random.default_rng(7)
    img = (rng.uniform(0, 1, (40, 55)) > 0.7) if binary else rng.integers(0, 256, (40, 55)).astype(np.uint8)
    want = cv2.moments(img.astype(np.uint8), binaryImage=False)
    M = raw_moments(img, order=3)
    mu, _ = central_moments(img, order=3)
    for i, j in _CV_ORDERS:
        assert M[i, j] == pytest.approx(want[f"m{i}{j}"], rel=1e-9)
        if i + j >= 2:
            assert mu[i, j] == pytest.approx(want[f"mu{i}{j}"], rel=1e-6, abs=1e-6)


def test_moments_are_vectorised_over_a_batch() -> None:
    imgs = np.stack([_ellipse(a) for a in (0.0, 35.0, 120.0)])
    mu, centroids = central_moments(imgs, order=2)
    assert mu.shape == (3, 3, 3) and centroids.shape == (3, 2)
    for k, img in enumerate(imgs):
        one, c = central_moments(img, order=2)
        np.testing.assert_allclose(mu[k], one, rtol=1e-12)
        np.testing.assert_allclose(centroids[k], c, rtol=1e-12)
    np.testing.assert_allclose(raw_moments(imgs, 2)[1], raw_moments(imgs[1], 2))


@pytest.mark.parametrize("angle_deg", [-80.0, -45.0, -10.0, 0.0, 17.0, 45.0, 63.0, 90.0])
def test_orientation_of_ellipses(angle_deg: float) -> None:
    mu, _ = central_moments(_ellipse(angle_deg), order=2)
    theta = math.degrees(float(orientation_from_moments(mu)))
    diff = (theta - angle_deg + 90.0) % 180.0 - 90.0
    assert abs(diff) < 0.5
    assert -90.0 < theta <= 90.0


def test_orientation_when_mu20_equals_mu02() -> None:
    """At 45° the denominator of eq. 7's tan 2θ is zero; the atan2 form still gives 45°."""
    img = _ellipse(45.0, axes=(30, 6), size=(101, 101), centre=(50, 50))
    img = img | img.T  # exactly symmetric under x <-> y: mu20 == mu02
    mu, _ = central_moments(img, order=2)
    assert mu[2, 0] == pytest.approx(mu[0, 2], rel=1e-12)
    assert math.degrees(float(orientation_from_moments(mu))) == pytest.approx(45.0, abs=1e-9)
    disc = _ellipse(0.0, axes=(20, 20))
    assert float(orientation_from_moments(central_moments(disc, 2)[0])) == pytest.approx(0.0, abs=0.5)


@pytest.mark.parametrize("angle_deg", [-60.0, -5.0, 30.0, 88.0])
def test_rod_orientation_and_axis_ends(angle_deg: float) -> None:
    rod = _rod(angle_deg)
    e = moment_ellipse(rod)
    diff = (math.degrees(e.theta_rad) - angle_deg + 90.0) % 180.0 - 90.0
    assert abs(diff) < 0.5
    np.testing.assert_allclose(e.centroid, [64.0, 60.0], atol=0.3)
    # a bar of length ℓ: the axis ends ℓ/√3 from its centre, just beyond its ends (ℓ/2)
    assert e.semi_axes[0] == pytest.approx(60.0 / math.sqrt(3), abs=0.6)
    ys, xs = np.nonzero(rod)
    pts = np.stack([xs, ys], 1)
    d = np.array([math.cos(e.theta_rad), math.sin(e.theta_rad)])
    for end, sign in zip(e.end_points, (1, -1), strict=True):
        tip = pts[nearest_point_index(pts, end)]  # eq. 8 on the region's own pixels
        assert sign * ((tip - e.centroid) @ d) == pytest.approx(30.0, abs=1.0)
        assert abs((tip - e.centroid) @ np.array([-d[1], d[0]])) < 2.0  # on the end face, near the axis


def test_ellipse_semi_axes_and_end_points() -> None:
    e = moment_ellipse(_ellipse(30.0, axes=(36, 10)))
    np.testing.assert_allclose(e.semi_axes, [36.5, 10.5], atol=0.3)  # cv2 fills the boundary pixels too
    np.testing.assert_allclose(
        e.end_points[0], [60 + 36 * math.cos(math.pi / 6), 50 + 36 * math.sin(math.pi / 6)], atol=1.2
    )
    cov = covariance_from_moments(central_moments(_ellipse(30.0, axes=(36, 10)), 2)[0])
    assert np.linalg.eigvalsh(cov)[-1] == pytest.approx(36.5**2 / 4, rel=0.02)
    assert e.elongation == pytest.approx(3.6, rel=0.05)


def test_nearest_point_index() -> None:
    pts = np.array([[0.0, 0.0], [5.0, 5.0], [10.0, 0.0]])
    assert nearest_point_index(pts, [9.0, 1.0]) == 2
    np.testing.assert_array_equal(nearest_point_index(pts, [[1.0, 1.0], [4.0, 6.0]]), [0, 1])
    with pytest.raises(InputError, match="points"):
        nearest_point_index(np.zeros((0, 2)), [0.0, 0.0])


def test_bad_input() -> None:
    with pytest.raises(InputError, match="empty"):
        central_moments(np.zeros((5, 5)))
    with pytest.raises(InputError, match="empty"):
        moment_ellipse(np.zeros((5, 5), bool))
    with pytest.raises(InputError, match="order"):
        raw_moments(np.ones((3, 3)), order=12)
    with pytest.raises(InputError, match="non-finite"):
        raw_moments(np.array([[1.0, np.nan]]))
    with pytest.raises(InputError, match="shape"):
        raw_moments(np.ones(4))
    with pytest.raises(InputError, match="non-negative"):
        moment_ellipse(-np.ones((3, 3)))
