"""Scene windows and pyramids: crops, levels, point maps, normals and silhouettes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posekit.errors import InputError
from posekit.geometry.camera import depth_pyramid, depth_to_point_map
from posekit.geometry.normals import normals_from_point_map
from posekit.registration import (
    ScenePyramid,
    build_scene_pyramid,
    crop_intrinsics,
    fast_normals,
    hypothesis_window,
    point_map,
    window_radius,
)
from posekit.types import CameraIntrinsics, ObjectModel

INTR = CameraIntrinsics(fx=150.0, fy=151.5, cx=79.63, cy=60.21, width=160, height=120)
DISTORTED = CameraIntrinsics(
    fx=150.0, fy=151.5, cx=79.63, cy=60.21, width=160, height=120, distortion=np.array([0.05, -0.01, 0.001, 0.0, 0.0])
)


def _step_depth() -> np.ndarray:
    """A tilted plane with a nearer block and a hole: slopes, a depth jump and missing pixels."""
    v, u = np.mgrid[0:120, 0:160]
    depth = (0.8 + 0.001 * u + 0.0005 * v).astype(np.float32)
    depth[40:80, 50:110] -= 0.2
    depth[10:20, 10:30] = 0.0
    return depth


@pytest.mark.parametrize("intr", [INTR, DISTORTED])
def test_point_map_is_the_framework_point_map(intr: CameraIntrinsics) -> None:
    depth = _step_depth()
    np.testing.assert_allclose(np.moveaxis(point_map(depth, intr), 0, -1), depth_to_point_map(depth, intr), atol=1e-12)


def test_fast_normals_equal_normals_from_point_map() -> None:
    pts = point_map(_step_depth(), INTR)
    ours = np.moveaxis(fast_normals(pts), 0, -1)
    np.testing.assert_allclose(ours, normals_from_point_map(np.moveaxis(pts, 0, -1)), atol=1e-12)
    assert np.all(ours[10:20, 10:30] == 0)  # no normal without depth


def test_window_radius_and_hypothesis_window() -> None:
    mesh = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    model = ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)
    centre, radius = window_radius(model, 0.02)
    np.testing.assert_allclose(radius, np.linalg.norm([0.05, 0.1, 0.15]) + 0.02)
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 1.5]
    u0, v0, u1, v1 = hypothesis_window(INTR, pose[None], centre, radius, align=4)
    assert all(x % 4 == 0 for x in (u0, v0)) and (u1 - u0) % 4 == 0 and (v1 - v0) % 4 == 0
    r_px = INTR.fx * radius / np.sqrt(1.5**2 - radius**2)  # the sphere's image radius
    assert u0 <= INTR.cx - r_px and u1 >= INTR.cx + r_px and v0 <= INTR.cy - r_px and v1 >= INTR.cy + r_px
    assert u1 - u0 <= 2 * r_px + 9
    behind = pose.copy()
    behind[2, 3] = -1.5
    assert hypothesis_window(INTR, behind[None], centre, radius) is None
    aside = pose.copy()
    aside[0, 3] = 5.0  # projects far outside the image
    assert hypothesis_window(INTR, aside[None], centre, radius) is None
    both = hypothesis_window(INTR, np.stack([pose, behind]), centre, radius, align=4)
    assert both == (u0, v0, u1, v1)  # a pose behind the camera does not widen the window


def test_windowed_pyramid_levels() -> None:
    depth = _step_depth()
    window = (40, 20, 120, 100)
    pyr = build_scene_pyramid(depth, INTR, 3, window=window)
    assert pyr.levels == 3 and pyr.origin == (40, 20)
    assert [d.shape for d in pyr.depths] == [(80, 80), (40, 40), (20, 20)]
    k0, crop = pyr.intrinsics[0], crop_intrinsics(INTR, *window)
    assert (k0.cx, k0.cy, k0.width, k0.height) == (crop.cx, crop.cy, crop.width, crop.height)
    np.testing.assert_allclose([k0.cx, k0.cy, k0.width, k0.height], [INTR.cx - 40, INTR.cy - 20, 80, 80])
    full = depth_to_point_map(depth, INTR)
    np.testing.assert_allclose(pyr.points[0], full[20:100, 40:120], atol=1e-12)  # the crop sees the same points
    for table, d, k in zip(pyr.tables, pyr.depths, pyr.intrinsics, strict=True):
        assert table.shape == (7, k.height, k.width) and d.shape == (k.height, k.width)
        np.testing.assert_array_equal(table[6] > 0, np.any(table[3:6] != 0, axis=0))
        assert np.all(table[6][d == 0] == 0)
    ref = depth_pyramid(np.ascontiguousarray(depth[20:100, 40:120]), pyr.intrinsics[0], 3)
    for lvl, (d, _) in enumerate(ref):
        np.testing.assert_array_equal(pyr.depths[lvl], d)
    assert pyr.table(1).shape == (7, 40 * 40)


def test_mask_and_silhouette() -> None:
    depth = _step_depth()
    sil = np.zeros(depth.shape, bool)
    sil[40:80, 50:110] = True
    pyr = build_scene_pyramid(depth, INTR, 2, mask=sil, silhouette=sil, silhouette_finest=True)
    assert np.all(pyr.depths[0][~sil] == 0)
    assert pyr.silhouettes is not None and pyr.attractors is not None
    for lvl in range(2):
        flat_sil, att = pyr.silhouettes[lvl], pyr.attractors[lvl]
        assert np.all(flat_sil[att])  # every pixel's attractor is a silhouette pixel
        np.testing.assert_array_equal(att[flat_sil], np.flatnonzero(flat_sil))  # a silhouette pixel is its own
    assert pyr.silhouettes[1].sum() == 20 * 30
    lazy = build_scene_pyramid(depth, INTR, 2, silhouette=sil)
    assert lazy.attractors is not None and not lazy.attractors[0].any()  # the finest level's map is unused
    empty = build_scene_pyramid(depth, INTR, 2, silhouette=np.zeros(depth.shape, bool))
    assert empty.silhouettes is None and empty.attractors is None


def test_scene_pyramid_from_arrays() -> None:
    depth = _step_depth()
    pts = depth_to_point_map(depth, INTR)
    pyr = ScenePyramid.from_arrays([depth], [normals_from_point_map(pts)], [INTR])
    built = build_scene_pyramid(depth, INTR, 1)
    np.testing.assert_allclose(pyr.tables[0], built.tables[0], atol=1e-12)
    with pytest.raises(InputError, match="levels"):
        ScenePyramid.from_arrays([depth, depth], [normals_from_point_map(pts)], [INTR])
    with pytest.raises(InputError, match="do not match"):
        ScenePyramid.from_arrays([depth[:-1]], [normals_from_point_map(pts)[:-1]], [INTR])
