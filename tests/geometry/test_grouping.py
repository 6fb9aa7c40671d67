"""geometry.grouping: a region of touching objects cut into fragments and regrouped by a fit."""

from __future__ import annotations

import numpy as np
import trimesh

from posekit.geometry.camera import depth_to_point_map
from posekit.geometry.grouping import fragment_region, normal_known, region_relief, regroup_fragments
from posekit.geometry.render import render_scene
from posekit.geometry.se3 import look_at
from posekit.types import CameraIntrinsics, ObjectModel

INTR = CameraIntrinsics(fx=500.0, fy=500.0, cx=159.5, cy=119.5, width=320, height=240)
CAM_FROM_WORLD = look_at(eye=[0.0, -0.6, 0.35], target=[0.0, 0.0, 0.05], up=[0, 0, 1])


def _scene(models_at: list[tuple[ObjectModel, list[float]]]):
    poses = []
    for model, pos in models_at:
        m = np.eye(4)
        m[:3, 3] = pos
        poses.append((model, CAM_FROM_WORLD @ m))
    out = render_scene(INTR, poses)
    points = depth_to_point_map(out.depth.astype(np.float32), INTR)
    return out, points


def _box(size) -> ObjectModel:
    mesh = trimesh.creation.box(extents=size)
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)


def _size_fit(size_of: dict[str, np.ndarray]):
    """A fit cost from the group's two largest extents against named box sizes (lower is better)."""

    def cost(pts: np.ndarray, counts: np.ndarray) -> tuple[float, object, bool]:
        centred = pts - pts.mean(axis=0)
        vt = np.linalg.svd(centred, full_matrices=False)[2]
        proj = centred @ vt[:2].T
        ext = np.sort(proj.max(axis=0) - proj.min(axis=0))[::-1]
        best = min(size_of, key=lambda k: np.abs(ext - size_of[k]).sum() / size_of[k].sum())
        c = float(np.abs(ext - size_of[best]).sum() / size_of[best].sum())
        return (c, best, True) if c < 0.35 else (1.5, None, False)

    return cost


def test_two_flush_boxes_of_two_colours_split_by_colour() -> None:
    # two 10 × 10 × 10 cm boxes side by side, their fronts flush: no depth step between them
    out, points = _scene([(_box((0.1, 0.1, 0.1)), [-0.05, 0.0, 0.05]), (_box((0.1, 0.1, 0.1)), [0.05, 0.0, 0.05])])
    rgb = np.zeros((*out.depth.shape, 3), dtype=np.uint8)
    rgb[out.instance == 0] = (200, 30, 30)
    rgb[out.instance == 1] = (30, 60, 200)
    mask = out.instance >= 0
    frags = fragment_region(points, rgb, mask)
    groups = regroup_fragments(frags, _size_fit({"box": np.array([0.1, 0.1])}), group_cost_px=50.0)
    fitted = [g for g in groups if g[3]]
    assert len(fitted) == 2
    for inst in (0, 1):
        truth = out.instance == inst
        best = max((g[0] & truth).sum() / (g[0] | truth).sum() for g in fitted)
        assert best > 0.8
    # without colour the flush fronts are one surface: no group is either box
    grey = np.full_like(rgb, 128)
    cost = _size_fit({"box": np.array([0.1, 0.1])})
    for group, _, _, fits in regroup_fragments(fragment_region(points, grey, mask), cost, group_cost_px=50.0):
        for inst in (0, 1):
            truth = out.instance == inst
            assert not fits or (group & truth).sum() / (group | truth).sum() < 0.8


def test_a_label_patch_rejoins_its_carton() -> None:
    out, points = _scene([(_box((0.16, 0.06, 0.21)), [0.0, 0.0, 0.105])])
    mask = out.instance == 0
    rgb = np.zeros((*mask.shape, 3), dtype=np.uint8)
    rgb[mask] = (200, 30, 30)
    ys, xs = np.nonzero(mask)
    patch = (
        mask
        & (np.abs(xs.mean() - np.arange(mask.shape[1]))[None, :] < 10)
        & (np.abs(ys.mean() - np.arange(mask.shape[0]))[:, None] < 12)
    )
    rgb[patch] = (240, 220, 40)  # a yellow panel printed on the front
    frags = fragment_region(points, rgb, mask)
    assert frags.n >= 2  # the panel is a fragment of its own
    groups = regroup_fragments(frags, _size_fit({"carton": np.array([0.21, 0.16])}), group_cost_px=50.0)
    fitted = [g for g in groups if g[3]]
    assert len(fitted) == 1
    assert (fitted[0][0] & mask).sum() / mask.sum() > 0.95


def test_relief_tells_a_solid_from_a_cavity() -> None:
    cylinder = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=64)
    can = ObjectModel.from_arrays(1, cylinder.vertices, cylinder.faces)
    out, points = _scene([(can, [0.0, 0.0, 0.05])])
    assert region_relief(points, out.instance == 0) > 0.005  # a can bulges towards the camera
    out, points = _scene([(_box((0.1, 0.002, 0.1)), [0.0, 0.0, 0.05])])
    assert abs(region_relief(points, out.instance == 0)) < 0.002  # a flat board
    # a bowl's inside, seen from above through its opening, lies behind its rim
    outer = trimesh.creation.icosphere(subdivisions=3, radius=0.06)
    bowl_cam = look_at(eye=[0.0, -0.05, 0.5], target=[0.0, 0.0, 0.0], up=[0, 1, 0])
    inner = outer.copy()
    inner.invert()  # the inside of a hemisphere: keep the faces below z = 0, facing inwards
    keep = inner.vertices[inner.faces].mean(axis=1)[:, 2] < 0
    half = ObjectModel.from_arrays(1, inner.vertices, inner.faces[keep])
    render = render_scene(INTR, [(half, bowl_cam)])
    pts = depth_to_point_map(render.depth.astype(np.float32), INTR)
    assert region_relief(pts, render.instance == 0) < -0.01


def test_normal_known_is_false_on_flying_pixels_between_two_depths() -> None:
    # a box in front of a far wall: the box's face has normals; a smear of pixels across the jump has none
    out, points = _scene([(_box((0.1, 0.1, 0.1)), [0.0, 0.0, 0.05])])
    mask = out.instance == 0
    known = normal_known(points, mask)
    assert known[mask].mean() > 0.85
    # a strip of pixels scattered between 0.6 m and 1.2 m, as at the edge of an object in front of a wall
    h, w = 60, 30
    z = np.random.default_rng(0).uniform(0.6, 1.2, (h, w)).astype(np.float32)
    intr = CameraIntrinsics(fx=500.0, fy=500.0, cx=w / 2, cy=h / 2, width=w, height=h)
    smear = depth_to_point_map(z, intr)
    assert normal_known(smear, np.ones((h, w), bool)).mean() < 0.5  # depth_clusters wants 0.85 of a cluster


def test_a_standing_carton_seen_from_above_is_no_cavity() -> None:
    # cluttered-table's cereal box, fully visible on the cloth (Kinect v1 noise): its silhouette
    # zigzags 6 cm in depth, and its inside lay 12 mm behind the plane through it
    from posekit.datasets.synth.synthesizer import Synthesizer

    frame = Synthesizer("cluttered-table", seed=31).render(0, 0).frame
    carton = next(g for g in frame.gt if g.obj_id == 1)
    assert carton.visib_fract > 0.99
    points = depth_to_point_map(frame.depth, frame.intrinsics)
    assert region_relief(points, carton.mask_visib & (frame.depth > 0)) >= 0.0
