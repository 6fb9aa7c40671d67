"""posekit.geometry.boxes: the depth under a box centre, its ray, the half-extent push-back."""

from __future__ import annotations

import numpy as np
import pytest

from posekit.geometry.boxes import box_centre_px, box_centre_ray, box_depth, half_depth_extent
from posekit.geometry.se3 import from_euler_xyz_deg
from posekit.types import CameraIntrinsics


def test_box_depth_falls_back_from_the_pixel_to_the_window_to_the_mask() -> None:
    depth = np.zeros((20, 30))
    depth[10, 15] = 0.8
    assert box_depth(depth, None, 15.4, 9.6, 2) == (0.8, "center")  # pixel-centre coordinates: the nearest pixel
    depth[10, 15] = 0.0
    depth[11, 16], depth[9, 14] = 0.7, 0.9
    assert box_depth(depth, None, 15.0, 10.0, 2) == (pytest.approx(0.8), "window")
    mask = np.zeros((20, 30), bool)
    mask[2:4, 2:4] = True
    depth[2:4, 2:4] = 1.5
    assert box_depth(depth, mask, 15.0, 10.0, 2) == (1.5, "mask")  # the window's depths are off the mask
    assert box_depth(np.zeros((20, 30)), None, 15.0, 10.0, 2) == (None, "none")
    assert box_depth(depth, None, -5.0, 40.0, 0)[1] == "none"  # a centre outside the image is clipped to it


def test_ray_and_half_extent() -> None:
    intr = CameraIntrinsics(fx=500.0, fy=400.0, cx=319.5, cy=239.5, width=640, height=480)
    np.testing.assert_allclose(box_centre_ray(intr, 819.5, 239.5), [1.0, 0.0, 1.0])
    size = np.array([0.3, 0.02, 0.04])
    assert half_depth_extent(np.eye(3), size) == pytest.approx(0.02)
    assert half_depth_extent(from_euler_xyz_deg([0.0, 90.0, 0.0]), size) == pytest.approx(0.15)


def test_box_centre_of_a_pixel_edge_box_is_in_pixel_centre_coordinates() -> None:
    assert box_centre_px(np.array([10.0, 20.0, 11.0, 21.0])) == (10.0, 20.0)  # the one pixel (10, 20)
    assert box_centre_px(np.array([10.0, 20.0, 14.0, 22.0])) == (11.5, 20.5)  # columns 10..13, rows 20..21
