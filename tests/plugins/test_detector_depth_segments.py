"""detectors.depth_segments: class-agnostic masks of tableware on a table, from depth alone."""

from __future__ import annotations

import numpy as np
import pytest

from posekit.datasets.objects.library import get_object
from posekit.errors import InputError
from posekit.geometry.render import render_scene
from posekit.geometry.se3 import look_at, transform_points
from posekit.plugins.detectors.depth_segments import DepthSegmentDetector
from posekit.types import CameraIntrinsics, Frame, ObjectModel

INTR = CameraIntrinsics(fx=520.0, fy=520.0, cx=319.5, cy=239.5, width=640, height=480)


def _on_table(model, x: float, y: float, z_base: float = 0.0) -> np.ndarray:
    """world_from_obj standing upright with its lowest point at height ``z_base``."""
    m = np.eye(4)
    m[:3, 3] = [x, y, z_base - model.bbox_min[2]]
    return m


def tableware_scene(noise_m: float, seed: int = 0) -> tuple[Frame, np.ndarray]:
    """A plate with a cup standing on it, and a bowl, on a table 0.6 m away at 45°; depth noise σ = noise_m."""
    plate, cup, bowl = get_object("plate_medium", 1), get_object("cup_mug", 2), get_object("bowl_medium", 3)
    cam_from_world = look_at(eye=[0.0, -0.45, 0.45], target=[0.0, 0.02, 0.0], up=[0, 0, 1])
    plate_base = _on_table(plate, -0.08, 0.0)
    placed = [
        (plate, plate_base),
        (cup, _on_table(cup, -0.08, 0.01, z_base=0.006)),  # on the plate's flat centre
        (bowl, _on_table(bowl, 0.14, 0.04)),
    ]
    table_v = transform_points(cam_from_world, np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.0]]))
    out = render_scene(INTR, [(m, cam_from_world @ w) for m, w in placed],
                       background=[(table_v, np.array([[0, 1, 2], [0, 2, 3]]))])  # fmt: skip
    depth = out.depth.copy()
    if noise_m:
        depth[depth > 0] += np.random.default_rng(seed).normal(0, noise_m, int((depth > 0).sum()))
    rgb = np.full((*depth.shape, 3), 128, np.uint8)
    return Frame(rgb=rgb, depth=depth.astype(np.float32), intrinsics=INTR), out.instance


@pytest.mark.parametrize("noise_m", [0.0, 0.0015])
def test_plate_cup_on_it_and_bowl_are_three_masks(noise_m: float) -> None:
    frame, instance = tableware_scene(noise_m)
    dets = DepthSegmentDetector().detect(frame=frame, models={})
    assert all(d.obj_id is None and d.label == "object" and d.mask is not None for d in dets)
    for k, name in enumerate(("plate", "cup", "bowl")):
        truth = instance == k
        ious = [(d.mask & truth).sum() / (d.mask | truth).sum() for d in dets]
        assert max(ious) >= 0.8, (name, [round(float(i), 2) for i in ious])
    assert len(dets) == 3
    for d in dets:  # the boxes are the masks' pixel-edge boxes
        ys, xs = np.nonzero(d.mask)
        np.testing.assert_array_equal(d.bbox_xyxy, [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])


def test_the_crease_cuts_a_cup_from_the_book_it_stands_on() -> None:
    """Where the cup's front wall meets the book's top there is no depth jump: only the crease parts them."""
    book = ObjectModel.from_arrays(1, *_box_mesh((0.22, 0.16, 0.04)))
    cup = get_object("cup_mug", 2)
    cam_from_world = look_at(eye=[0.0, -0.45, 0.45], target=[0.0, 0.02, 0.0], up=[0, 0, 1])
    placed = [(book, _on_table(book, 0.0, 0.0)), (cup, _on_table(cup, 0.0, 0.0, z_base=0.04))]
    table_v = transform_points(cam_from_world, np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.0]]))
    out = render_scene(INTR, [(m, cam_from_world @ w) for m, w in placed],
                       background=[(table_v, np.array([[0, 1, 2], [0, 2, 3]]))])  # fmt: skip
    frame = Frame(rgb=np.full((480, 640, 3), 128, np.uint8), depth=out.depth.astype(np.float32), intrinsics=INTR)
    cup_truth = out.instance == 1
    for angle, parted in ((40.0, True), (None, False)):
        dets = DepthSegmentDetector({"crease_angle_deg": angle}).detect(frame=frame, models={})
        best = max((d.mask & cup_truth).sum() / (d.mask | cup_truth).sum() for d in dets)
        assert (best >= 0.8) == parted, (angle, best)


def _box_mesh(extents: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    box = trimesh.creation.box(extents=extents)
    return box.vertices, box.faces


def test_no_valid_depth_is_a_clear_error_and_far_depth_gives_no_segments() -> None:
    frame, _ = tableware_scene(0.0)
    empty = Frame(rgb=frame.rgb, depth=np.zeros_like(frame.depth), intrinsics=INTR)
    with pytest.raises(InputError, match="depth: no valid pixel"):
        DepthSegmentDetector().detect(frame=empty, models={})
    assert DepthSegmentDetector({"max_depth_m": 0.3}).detect(frame=frame, models={}) == []


def test_black_ware_without_depth_is_proposed_from_its_hole_in_the_table() -> None:
    frame, instance = tableware_scene(0.0)
    bowl = instance == 2  # its pixels lose their depth, as black ware's do under a LiDAR
    depthless = Frame(rgb=frame.rgb, depth=np.where(bowl, 0.0, frame.depth).astype(np.float32), intrinsics=INTR)
    dets = DepthSegmentDetector().detect(frame=depthless, models={})
    holes = [d for d in dets if d.extra.get("depthless")]
    assert len(holes) == 1
    (hole,) = holes
    assert (hole.mask & bowl).sum() / (hole.mask | bowl).sum() > 0.95
    assert hole.score < min(d.score for d in dets if not d.extra.get("depthless"))  # after the regions with depth
    assert 0.12 < hole.extra["extent_m"] < 0.2  # the 15 cm bowl, sized from the table's depth round it
    off = DepthSegmentDetector({"depthless": False}).detect(frame=depthless, models={})
    assert not any(d.extra.get("depthless") for d in off) and len(off) == len(dets) - 1
    # a hole on the image border is not enclosed, and a hole inside an object (no support round it) is no object
    ys, xs = np.nonzero(bowl)
    cy, cx = int(np.median(ys)), int(np.median(xs))
    holes_elsewhere = np.zeros_like(bowl)
    holes_elsewhere[cy - 5 : cy + 5, cx - 15 : cx + 15] = True  # in the bowl's wall
    holes_elsewhere[200:260, :30] = True  # on the table, against the image's left edge
    assert (holes_elsewhere[cy - 5 : cy + 5, cx - 15 : cx + 15] & bowl[cy - 5 : cy + 5, cx - 15 : cx + 15]).all()
    patched = Frame(rgb=frame.rgb, depth=np.where(holes_elsewhere, 0.0, frame.depth).astype(np.float32),
                    intrinsics=INTR)  # fmt: skip
    assert not any(d.extra.get("depthless") for d in DepthSegmentDetector().detect(frame=patched, models={}))
