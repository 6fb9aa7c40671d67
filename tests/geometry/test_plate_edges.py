"""posekit.geometry.edges (moving-edge search) and posekit.geometry.plate.fit_face_to_edges."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from posekit.datasets.objects import brake_plate
from posekit.geometry.edges import edge_offsets
from posekit.geometry.plate import apply_homographies, fit_face_to_edges, plate_template


def _step_image(edge_u: float, width: int = 100, height: int = 40) -> np.ndarray:
    """Dark left of ``edge_u``, bright right of it; each pixel holds its covered fraction (an ideal sensor)."""
    u = np.arange(width, dtype=np.float64)
    cover = np.clip(u + 0.5 - edge_u, 0.0, 1.0)  # the share of pixel [u - 0.5, u + 0.5] right of the edge
    return np.tile(20.0 + 200.0 * cover, (height, 1)).astype(np.float32)


@pytest.mark.parametrize("edge_u", [50.0, 50.3, 50.75])
def test_edge_offsets_find_a_step_to_a_fraction_of_a_pixel(edge_u: float) -> None:
    image = cv2.GaussianBlur(_step_image(edge_u), (0, 0), 1.0)
    uv = np.array([[47.0, 10.0], [52.5, 20.0], [49.0, 30.0]])
    offsets, strength, polarity = edge_offsets(image, uv, np.tile([1.0, 0.0], (3, 1)), radius_px=4.0)
    assert polarity == 1 and (strength > 50).all()
    np.testing.assert_allclose(uv[:, 0] + offsets, edge_u, atol=0.05)
    # seen along the opposite normal the edge falls: the same place, the other polarity
    back, _, polarity = edge_offsets(image, uv, np.tile([-1.0, 0.0], (3, 1)), radius_px=4.0)
    assert polarity == -1
    np.testing.assert_allclose(uv[:, 0] - back, edge_u, atol=0.05)
    # a polarity that is not there gives no edge (the bicubic profile's ringing, well under 1 %)
    _, none, _ = edge_offsets(image, uv, np.tile([1.0, 0.0], (3, 1)), radius_px=4.0, polarity=-1)
    assert (none < 0.01 * strength).all()


def _face_image(H: np.ndarray, outline: np.ndarray, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A bright face on a dark ground, anti-aliased (16× supersampled), with sensor noise."""
    ss = 16
    uv = apply_homographies(H[None], outline)[0]
    big = np.zeros((shape[0] * ss, shape[1] * ss), np.uint8)
    cv2.fillPoly(big, [np.round((uv + 0.5) * ss - 0.5).astype(np.int32).reshape(-1, 1, 2)], 255)
    cover = cv2.resize(big.astype(np.float32) / 255, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    return np.clip(40 + 140 * cover + rng.normal(0, 3, shape), 0, 255).astype(np.uint8)


def test_fit_face_to_edges_makes_keypoints_sub_pixel() -> None:
    template = plate_template(brake_plate(1))
    rng = np.random.default_rng(3)
    # a plate some 300 px long seen obliquely: the plane-to-image map is a proper homography
    corners_px = np.array([[180.0, 330.0], [470.0, 300.0], [455.0, 190.0], [200.0, 170.0]])
    H_true, _ = cv2.findHomography(template.corners_2d, corners_px, 0)
    image = _face_image(H_true, template.outline, (480, 640), rng)
    true_kps = apply_homographies(H_true[None], template.keypoints_2d)[0]
    noisy = true_kps + rng.uniform(-2.5, 2.5, true_kps.shape)  # a learned model's few-pixel error
    H0, _ = cv2.findHomography(template.keypoints_2d, noisy, 0)
    fit = fit_face_to_edges(image, H0, template.outline)
    err = np.linalg.norm(apply_homographies(fit.H[None], template.keypoints_2d)[0] - true_kps, axis=1)
    assert np.abs(noisy - true_kps).max() > 1.5
    assert err.max() < 0.15, err
    assert fit.inlier_fraction > 0.9 and fit.rms_px < 0.3 and fit.polarity == -1  # brighter than its ground


def test_fit_face_to_edges_on_an_image_without_edges_reports_no_inliers() -> None:
    template = plate_template(brake_plate(1))
    H0, _ = cv2.findHomography(template.corners_2d, np.array([[100.0, 300.0], [400.0, 300.0], [400, 200], [100, 200]]))
    fit = fit_face_to_edges(np.full((480, 640), 90, np.uint8), H0, template.outline)
    assert fit.inlier_fraction == 0.0 and not np.isfinite(fit.rms_px)
    np.testing.assert_allclose(fit.H, H0 / H0[2, 2])
