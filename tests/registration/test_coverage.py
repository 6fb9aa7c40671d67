"""posekit.registration.coverage: the share of the object's scene pixels a posed model explains."""

from __future__ import annotations

import numpy as np
from box_scene import GT, INTR, MODEL, WALL

from posekit.geometry.render import render_scene
from posekit.geometry.se3 import from_euler_xyz_deg
from posekit.plugins.refiners.multistart_icp import select_start
from posekit.registration import (
    build_scene_pyramid,
    explained_fraction,
    hypothesis_window,
    level_mask,
    window_radius,
)

RENDER = render_scene(INTR, [(MODEL, GT)], background=[WALL])


def _scene():
    centre, radius = window_radius(MODEL, 0.02)
    window = hypothesis_window(INTR, GT[None], centre, radius, align=4)
    return build_scene_pyramid(RENDER.depth, INTR, 3, window=window)


def test_the_true_pose_explains_its_pixels_and_a_turned_one_fewer() -> None:
    scene = _scene()
    turned = GT.copy()
    turned[:3, :3] = GT[:3, :3] @ from_euler_xyz_deg([0.0, 0.0, 40.0])  # the box turned about its own z
    shifted = GT.copy()
    shifted[:3, 3] += [0.03, 0.0, 0.0]
    poses = np.stack([GT, turned, shifted])
    mask = RENDER.instance == 0
    k = scene.intrinsics[1]
    region = level_mask(mask, scene.origin, (k.height, k.width), 1)
    with_mask = explained_fraction(scene, 1, MODEL, poses, delta_m=0.01, region=region)
    assert with_mask[0] > 0.95  # the misses are boundary cells, half object and half wall
    assert with_mask[1] < with_mask[0] - 0.1 and with_mask[2] < with_mask[0] - 0.2
    sphere = explained_fraction(scene, 1, MODEL, poses, delta_m=0.01)  # no mask: the bounding sphere
    assert sphere[0] > 0.9 and sphere[2] < sphere[0]


def test_level_mask_keeps_a_cell_when_any_of_its_pixels_is_in() -> None:
    mask = np.zeros((16, 16), bool)
    mask[5, 9] = True
    cells = level_mask(mask, (4, 4), (3, 3), 1)  # window from (4, 4), 3 × 3 cells of 2 px
    assert cells.sum() == 1 and cells[0, 2]


def test_select_start_drops_candidates_that_explain_much_less() -> None:
    error = np.array([1.0, 0.5, 0.8])
    ratio = np.array([0.8, 0.8, 0.8])
    explained = np.array([0.95, 0.6, 0.93])
    assert select_start(error, ratio, 0.3, 0.0)[0] == 1
    assert select_start(error, ratio, 0.3, 0.0, explained, 0.95)[0] == 2  # 0.6 < 0.95 × 0.95
