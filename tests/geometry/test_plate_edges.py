"""posekit.geometry.edges (moving-edge search) and posekit.geometry.plate's edge fits (homography and pose)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from posekit.datasets.objects import brake_plate
from posekit.datasets.synth import Synthesizer
from posekit.geometry.edges import edge_offsets
from posekit.geometry.plate import (
    PlateTemplate,
    _plane_homographies,
    _pose_jacobian,
    _pose_residuals,
    apply_homographies,
    fit_face_to_edges,
    fit_keypoints_to_edges,
    fit_plate_pose_to_edges,
    plate_template,
)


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


@pytest.fixture(scope="module")
def sloped_plates() -> list[tuple[np.ndarray, np.ndarray, np.ndarray, PlateTemplate]]:
    """(grey, K, true cam_from_obj, template) of rendered brake plates on Table 2's negative slope (seed 0)."""
    synth = Synthesizer("brake-plates", seed=0)
    template = plate_template(synth.models[1])
    out = []
    for im_id in (0, 4):
        frame = synth.render(0, im_id).frame
        (gt,) = frame.gt
        out.append((cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY), frame.intrinsics.K, gt.cam_from_obj, template))
    return out


def _rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(cv2.Rodrigues(a[:3, :3] @ b[:3, :3].T)[0])))


def test_fit_plate_pose_to_edges_sets_the_seen_side_face_aside(sloped_plates) -> None:
    """On the slope the plate shows its 8 mm side as a band of up to ~6 px: fitted there too, the outline
    tilts the pose by over 2.5°; set aside, the pose comes back from 1.5° off to under 1°."""
    for grey, K, truth, template in sloped_plates:
        assert template.thickness_m == pytest.approx(0.008)
        start = truth.copy()
        start[:3, :3] = cv2.Rodrigues(np.array([0.02, -0.015, 0.01]))[0] @ truth[:3, :3]  # 1.5° off
        start[:3, 3] += [0.002, -0.001, 0.003]
        fit = fit_plate_pose_to_edges(grey, start, K, template)
        naive = fit_plate_pose_to_edges(grey, start, K, template, max_side_band_px=np.inf)
        assert 0.1 < fit.side_fraction < 0.4 and naive.side_fraction == 0.0
        assert fit.inlier_fraction > 0.9 and fit.polarity == -1  # brighter than the belt
        assert _rotation_error_deg(fit.cam_from_obj, truth) < 1.0
        assert np.linalg.norm(fit.cam_from_obj[:3, 3] - truth[:3, 3]) < 3e-3
        assert _rotation_error_deg(naive.cam_from_obj, truth) > 2.5


def test_fit_keypoints_to_edges_with_the_camera_matrix_runs_the_pose_fit(sloped_plates) -> None:
    grey, K, truth, template = sloped_plates[0]
    face = _plane_homographies(truth @ template.obj_from_plane, K, 0.0)[0]
    true_kps = apply_homographies(face[None], template.keypoints_2d)[0]
    noisy = true_kps + np.random.default_rng(6).uniform(-3, 3, true_kps.shape)
    kps, report = fit_keypoints_to_edges(grey, noisy, template, K)
    assert report["edge_refined"] and report["edge_side_fraction"] > 0.1, report
    err = np.linalg.norm(kps - true_kps, axis=1)
    assert err.max() < 1.0, err
    # without K, the homography fit alone: no side set aside, and the band pulls the keypoints off
    flat_kps, flat = fit_keypoints_to_edges(grey, noisy, template)
    assert flat["edge_refined"] and "edge_side_fraction" not in flat
    assert np.linalg.norm(flat_kps - true_kps, axis=1).max() > err.max()


def test_pose_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(0)
    K = np.array([[900.0, 0.5, 640.0], [0.0, 910.0, 360.0], [0.0, 0.0, 1.0]])
    cam_pts = rng.normal(0.0, 0.05, (20, 3)) + np.array([0.0, 0.0, 0.7])
    target = rng.normal(600.0, 50.0, (20, 2))
    normals = rng.normal(size=(20, 2))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    args = (cam_pts, target, normals, K)
    for v in (np.zeros(6), np.array([0.05, -0.1, 0.2, 0.01, 0.02, -0.01])):
        step = np.eye(6) * 1e-7
        numeric = np.stack([(_pose_residuals(v + e, *args) - _pose_residuals(v - e, *args)) / 2e-7 for e in step], 1)
        np.testing.assert_allclose(_pose_jacobian(v, *args), numeric, rtol=1e-5, atol=1e-3)
