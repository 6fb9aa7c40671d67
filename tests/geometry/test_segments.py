"""posekit.geometry.segments: regions above a support, and concave creases against convex ridges."""

from __future__ import annotations

import numpy as np
import trimesh

from posekit.geometry.camera import depth_to_point_map
from posekit.geometry.segments import (
    Segments,
    SegmentSettings,
    concave_creases,
    far_side_edges,
    merge_interiors,
    support_free_segments,
)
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


def _segments_of(label_image: np.ndarray, z: np.ndarray) -> Segments:
    """Segments over a hand-drawn label image (every label kept) with depth z."""
    import cv2

    n = int(label_image.max()) + 1
    stats = np.zeros((n, 5), np.int32)
    for k in range(1, n):
        ys, xs = np.nonzero(label_image == k)
        stats[k] = [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1, len(xs)]
    stats[0, cv2.CC_STAT_AREA] = int((label_image == 0).sum())
    points = np.zeros((*label_image.shape, 3))
    points[..., 2] = z
    return Segments(label_image.astype(np.int32), list(range(1, n)), stats, np.zeros(n), points, [])


def test_a_region_seen_through_an_opening_joins_it_and_a_nearer_one_does_not() -> None:
    import cv2

    lab = np.zeros((120, 200), np.uint8)
    cv2.circle(lab, (50, 60), 40, 1, 8)  # a cup's rim and outer wall: a ring
    cv2.circle(lab, (50, 60), 30, 2, -1)  # its inner wall, inside the ring (a 2 px cut band between)
    cv2.circle(lab, (150, 60), 40, 3, 8)  # a plate's ring ...
    cv2.circle(lab, (150, 60), 20, 4, -1)  # ... with a cup standing on it, nearer to the camera
    z = np.where(lab == 2, 1.1, np.where(lab == 4, 0.9, 1.0))
    merged = merge_interiors(_segments_of(lab, z))
    assert merged.kept == [1, 3, 4]
    assert np.all(merged.labels[lab == 2] == 1) and np.all(merged.labels[lab == 4] == 4)
    assert merged.stats[1, 4] == (lab == 1).sum() + (lab == 2).sum()


def _cloth_scene() -> tuple[np.ndarray, np.ndarray]:
    """Point map and validity of a 1 m cloth seen from 0.8 m up at 45°: flat in the middle, 3.5 cm lower
    at its edges, and a 20 × 2.4 × 1.5 cm tool lying flat at its centre."""
    from posekit.geometry.render import render_scene
    from posekit.geometry.se3 import look_at
    from posekit.types import ObjectModel

    g = np.linspace(-0.5, 0.5, 51)
    gx, gy = np.meshgrid(g, g)
    r2 = gx**2 + gy**2
    verts = np.stack([gx.ravel(), gy.ravel(), (-0.024 * np.clip(r2 / 0.16 - 0.1, 0, None)).ravel()], axis=1)
    idx = np.arange(51 * 51).reshape(51, 51)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    cam_from_world = look_at(eye=[0.0, -0.8, 0.8], target=[0.0, 0.0, 0.0], up=[0, 0, 1])
    cloth = ((cam_from_world[:3, :3] @ verts.T).T + cam_from_world[:3, 3], faces)
    tool_mesh = trimesh.creation.box(extents=(0.2, 0.024, 0.015))
    tool = np.eye(4)
    tool[2, 3] = 0.0075
    out = render_scene(CAM, [(ObjectModel.from_arrays(1, tool_mesh.vertices, tool_mesh.faces), cam_from_world @ tool)],
                       background=[cloth])  # fmt: skip
    return depth_to_point_map(out.depth.astype(np.float32), CAM), out.instance == 0


def test_a_sagging_cloth_is_removed_and_a_flat_tool_on_it_stays() -> None:
    points, tool = _cloth_scene()
    valid = points[..., 2] > 0
    settings = SegmentSettings(min_extent_m=0.3, min_area_px=50, max_planes=1)
    flat = support_free_segments(points, valid, np.random.default_rng(0), settings)
    curved = support_free_segments(
        points, valid, np.random.default_rng(0), SegmentSettings(**{**settings.__dict__, "curved_below_m": 0.06})
    )
    assert any(flat.stats[k, 4] > 2000 for k in flat.kept), "the plane alone leaves the sagging cloth as a region"
    kept = [k for k in curved.kept if curved.stats[k, 4] > 50]
    assert len(kept) == 1, [curved.stats[k].tolist() for k in kept]
    found = curved.labels == kept[0]
    assert (found & tool).sum() / (found | tool).sum() > 0.8


def test_a_thin_neck_is_cut_and_a_shaft_stays_with_its_handle() -> None:
    depth = np.full((240, 320), 1.0)
    yy, xx = np.mgrid[:240, :320]
    blob_a = (yy - 120) ** 2 + (xx - 100) ** 2 < 30**2
    blob_b = (yy - 120) ** 2 + (xx - 200) ** 2 < 30**2
    neck = (np.abs(yy - 120) <= 1) & (xx > 100) & (xx < 200)  # 3 px wide
    handle = (np.abs(yy - 200) < 8) & (xx > 40) & (xx < 120)
    shaft = (np.abs(yy - 200) <= 1) & (xx >= 120) & (xx < 220)  # 3 px wide, 100 px long
    objects = blob_a | blob_b | neck | handle | shaft
    depth[objects] = 0.9
    points = depth_to_point_map(depth, CAM)
    plain = SegmentSettings(min_extent_m=0.3, min_area_px=50, cut_both_sides=False)
    cut = SegmentSettings(**{**plain.__dict__, "bridge_px": 2})
    one = support_free_segments(points, depth > 0, np.random.default_rng(0), plain)
    two = support_free_segments(points, depth > 0, np.random.default_rng(0), cut)
    assert one.labels[120, 100] == one.labels[120, 200]  # joined by the neck
    assert two.labels[120, 100] != two.labels[120, 200] and two.labels[120, 100] in two.kept
    assert two.labels[200, 215] == two.labels[200, 80]  # the shaft's tip belongs to the handle
    assert two.stats[two.labels[200, 80], 4] == (handle | shaft).sum()
