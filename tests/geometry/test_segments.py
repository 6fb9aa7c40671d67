"""posekit.geometry.segments: regions above a support, and concave creases against convex ridges."""

from __future__ import annotations

import numpy as np

from posekit.geometry.camera import depth_to_point_map
from posekit.geometry.segments import SegmentSettings, concave_creases, far_side_edges, support_free_segments
from posekit.types import CameraIntrinsics

CAM = CameraIntrinsics(fx=500.0, fy=500.0, cx=159.5, cy=119.5, width=320, height=240)


def _fold(slope: float) -> np.ndarray:
    """Depth of a fold along the middle column: z = 1 + slope·|x| (slope > 0: ridge, < 0: valley)."""
    u = np.arange(320)[None, :].repeat(240, axis=0)
    x_over_z = (u - CAM.cx) / CAM.fx
    # z = 1 + slope · |x|, x = z · x_over_z  →  z = 1 / (1 − slope · |x_over_z|)
    return 1.0 / (1.0 - slope * np.abs(x_over_z))


def test_a_valley_is_a_crease_and_a_ridge_is_not() -> None:
    for slope, crease in ((-1.0, True), (1.0, False)):
        points = depth_to_point_map(_fold(slope), CAM)
        cut = concave_creases(points, points[..., 2] > 0, min_angle_deg=30)
        middle = cut[:, 156:164].any(axis=1)
        assert bool(middle.all()) == crease and not (cut[:, :150].any() or cut[:, 170:].any()), slope


def test_creases_need_the_angle() -> None:
    points = depth_to_point_map(_fold(-0.2), CAM)  # a shallow valley: 23° between the sides
    valid = points[..., 2] > 0
    assert not concave_creases(points, valid, min_angle_deg=30).any()
    assert concave_creases(points, valid, min_angle_deg=5).any()


def test_a_box_on_a_table_is_one_segment_and_the_table_is_gone() -> None:
    depth = np.full((240, 320), 1.0)
    depth[100:160, 120:200] = 0.9  # a 10 cm step towards the camera: a box's top face
    points = depth_to_point_map(depth, CAM)
    settings = SegmentSettings(min_extent_m=0.3, min_area_px=50)
    seg = support_free_segments(points, depth > 0, np.random.default_rng(0), settings)
    assert len(seg.kept) == 1 and len(seg.supports) == 1
    mask = seg.mask(seg.kept[0])
    inner = np.zeros_like(mask)
    inner[101:159, 121:199] = True  # the depth jump takes the one-pixel border
    assert mask[inner].all() and mask.sum() <= 60 * 80
    np.testing.assert_array_equal(seg.box_xyxy(seg.kept[0]), [121, 101, 199, 159])
    extra = np.zeros_like(mask)
    extra[:, 160] = True  # an extra cut splits it in two
    seg2 = support_free_segments(points, depth > 0, np.random.default_rng(0), settings, extra_edges=extra)
    assert len(seg2.kept) == 2


def test_far_side_edges_mark_only_the_occluded_side() -> None:
    depth = np.full((6, 8), 1.0)
    depth[:, :4] = 0.5  # a near surface on the left
    depth[0, 0] = 0.0  # missing depth is never an edge
    edges = far_side_edges(depth, 0.03)
    expected = np.zeros_like(edges)
    expected[:, 4] = True
    np.testing.assert_array_equal(edges, expected)
    diag = np.full((5, 5), 1.0)
    diag[2, 2] = 0.5  # a near pixel: all eight far neighbours are cut, the pixel itself kept
    ring = far_side_edges(diag, 0.03)
    assert ring.sum() == 8 and not ring[2, 2] and ring[1:4, 1:4].sum() == 8
