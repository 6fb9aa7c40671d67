"""detectors.depth_clusters: support planes out, clusters classified by model size (and colour)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posekit.geometry.camera import depth_to_point_map
from posekit.geometry.planes import find_support_planes, fit_planes_ransac, on_support
from posekit.geometry.render import render_scene
from posekit.geometry.se3 import look_at, transform_points
from posekit.metrics.detection import box_iou
from posekit.plugins.detectors.depth_clusters import DepthClusterDetector, size_cost
from posekit.testing import check_contract
from posekit.types import CameraIntrinsics, Frame, ObjectModel

INTR = CameraIntrinsics(fx=450.0, fy=450.0, cx=159.5, cy=119.5, width=320, height=240)


def models() -> dict[int, ObjectModel]:
    cup = trimesh.creation.cylinder(radius=0.045, height=0.11, sections=48)
    box = trimesh.creation.box(extents=(0.16, 0.06, 0.04))
    return {
        1: ObjectModel.from_arrays(
            1, cup.vertices, cup.faces, vertex_colors=np.tile([200, 30, 30], (len(cup.vertices), 1))
        ),
        2: ObjectModel.from_arrays(2, box.vertices, box.faces),
        3: ObjectModel.from_arrays(
            3, cup.vertices, cup.faces, vertex_colors=np.tile([30, 30, 200], (len(cup.vertices), 1))
        ),
    }


def table_scene(noise_m: float = 0.0, seed: int = 0) -> tuple[Frame, list[np.ndarray], np.ndarray]:
    cam_from_world = look_at(eye=[0.0, -0.45, 0.45], target=[0.05, 0.0, 0.0], up=[0, 0, 1])
    world_from_objs = []
    for pos in ([0.0, 0.0, 0.055], [0.16, 0.05, 0.02]):
        m = np.eye(4)
        m[:3, 3] = pos
        world_from_objs.append(m)
    cams = [cam_from_world @ w for w in world_from_objs]
    table_v = transform_points(cam_from_world, np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.0]]))
    out = render_scene(INTR, [(models()[1], cams[0]), (models()[2], cams[1])],
                       background=[(table_v, np.array([[0, 1, 2], [0, 2, 3]]))])  # fmt: skip
    depth = out.depth.copy()
    if noise_m:
        depth[depth > 0] += np.random.default_rng(seed).normal(0, noise_m, int((depth > 0).sum()))
    rgb = np.full((*depth.shape, 3), 120, np.uint8)
    rgb[out.instance == 0] = (200, 30, 30)
    rgb[out.instance == 1] = (90, 160, 60)
    return Frame(rgb=rgb, depth=depth.astype(np.float32), intrinsics=INTR), cams, out.instance


@pytest.mark.parametrize("noise_m", [0.0, 0.002])
def test_finds_both_objects_with_the_right_classes_and_masks(noise_m) -> None:
    frame, _, instance = table_scene(noise_m)
    dets = DepthClusterDetector().detect(frame=frame, models=models())
    by_id = {d.obj_id: d for d in dets}
    assert set(by_id) == {1, 2}, [d.extra for d in dets]
    for obj_id, inst in ((1, 0), (2, 1)):
        gt = instance == inst
        iou = (by_id[obj_id].mask & gt).sum() / (by_id[obj_id].mask | gt).sum()
        assert iou > 0.8, (obj_id, iou)


def test_colour_breaks_a_size_tie() -> None:
    frame, _, _ = table_scene()
    dets = DepthClusterDetector().detect(frame=frame, models=models())
    cup = next(d for d in dets if d.obj_id in (1, 3))
    assert cup.obj_id == 1 and sorted(cup.extra["candidates"]) == [1, 3]
    no_colour = DepthClusterDetector({"use_color": False}).detect(frame=frame, models=models())
    assert {d.obj_id for d in no_colour} >= {2}


def test_nothing_fits_nothing_is_detected() -> None:
    # a rod fits neither the cup nor the box (a model larger than the visible table, 0.6 m, would make the
    # table too small to count as its support: see min_support_diameters)
    frame, _, _ = table_scene()
    rod = trimesh.creation.box(extents=(0.35, 0.01, 0.01))
    assert (
        DepthClusterDetector().detect(frame=frame, models={9: ObjectModel.from_arrays(9, rod.vertices, rod.faces)})
        == []
    )


def _box(world_from_cam_inv: np.ndarray, size, centre) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.box(extents=size)
    return transform_points(world_from_cam_inv, mesh.vertices + np.asarray(centre)), mesh.faces


def shelf_scene(noise_m: float = 0.0, seed: int = 0) -> tuple[Frame, np.ndarray]:
    """A red cup standing on a shelf board 1 cm in front of the shelf's back panel, seen from the aisle.

    World: floor z = 0; a 10 cm shelf base and a 2 cm board (top at z = 0.43) 0.4 m deep from x = 0,
    1.2 m wide; back panel at x = 0.40..0.42; a wall behind. The board's and base's front faces are
    vertical strips (the "shelf edges"). Returns the frame and the cup's visible mask.
    """
    cam_from_world = look_at(eye=[-0.8, 0.1, 1.0], target=[0.25, 0.0, 0.35], up=[0, 0, 1])
    background = [
        _box(cam_from_world, (3.0, 3.0, 0.02), (0.2, 0.0, -0.01)),  # floor
        _box(cam_from_world, (0.4, 1.2, 0.10), (0.2, 0.0, 0.05)),  # shelf base
        _box(cam_from_world, (0.4, 1.2, 0.02), (0.2, 0.0, 0.42)),  # shelf board
        _box(cam_from_world, (0.02, 1.2, 1.4), (0.41, 0.0, 0.7)),  # back panel
        _box(cam_from_world, (0.02, 3.0, 2.0), (0.45, 0.0, 1.0)),  # wall
    ]
    world_from_cup = np.eye(4)
    world_from_cup[:3, 3] = [0.345, 0.0, 0.43 + 0.055]
    out = render_scene(INTR, [(models()[1], cam_from_world @ world_from_cup)], background=background)
    depth = out.depth.copy()
    if noise_m:
        depth[depth > 0] += np.random.default_rng(seed).normal(0, noise_m, int((depth > 0).sum()))
    rgb = np.full((*depth.shape, 3), 200, np.uint8)  # white shelf
    rgb[out.instance == 0] = (200, 30, 30)
    return Frame(rgb=rgb, depth=depth.astype(np.float32), intrinsics=INTR), out.instance == 0


def _box_iou(box: np.ndarray, mask: np.ndarray) -> float:
    ys, xs = np.nonzero(mask)
    gt = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)
    return float(box_iou(box[None], gt[None])[0, 0])


@pytest.mark.parametrize("noise_m", [0.0, 0.002])
def test_cup_on_a_shelf_in_front_of_the_back_panel(noise_m) -> None:
    frame, cup = shelf_scene(noise_m)
    dets = DepthClusterDetector().detect(frame=frame, models=models())
    # the right class, a tight box, and nothing on the shelf edges (board and base front faces, back panel)
    assert [d.obj_id for d in dets] == [1], [(d.obj_id, d.bbox_xyxy, d.extra) for d in dets]
    assert _box_iou(dets[0].bbox_xyxy, cup) >= 0.8
    assert (dets[0].mask & cup).sum() / (dets[0].mask | cup).sum() > 0.8


def test_supports_are_large_object_faces_are_not() -> None:
    frame, _, _ = table_scene()
    points = depth_to_point_map(frame.depth, frame.intrinsics)
    found = find_support_planes(points[::4, ::4], frame.depth[::4, ::4] > 0, np.random.default_rng(0),
                                max_planes=10, distance_m=0.01, min_fraction=0.005, iterations=200,
                                depth_jump=0.03, min_extent_m=0.26, margin_m=0.02)  # fmt: skip
    table = found[0]
    assert table.is_support
    assert table.extent_m[0] > 0.5  # the visible table; the image border cuts it
    faces = found[1:]
    assert faces and all(not f.is_support and f.extent_m[0] <= 0.175 for f in faces)  # box and cup faces
    # the table's rectangle holds the table's pixels, not the objects'
    on = on_support(points, table, distance_m=0.01, margin_m=0.02)
    _, _, instance = table_scene()
    assert on[instance == -1].mean() > 0.95 and on[instance >= 0].mean() < 0.15


def test_ransac_recovers_a_plane_and_is_seeded() -> None:
    rng = np.random.default_rng(1)
    xy = rng.uniform(-1, 1, (3000, 2))
    plane_pts = np.column_stack([xy, 1.0 + 0.2 * xy[:, 0] + rng.normal(0, 0.002, 3000)])
    clutter = rng.uniform([-1, -1, 0.3], [1, 1, 0.8], (500, 3))
    pts = np.vstack([plane_pts, clutter])
    (plane,) = fit_planes_ransac(pts, np.random.default_rng(0), max_planes=2, distance_m=0.01, min_fraction=0.3,
                                 iterations=100)  # fmt: skip
    expected = np.array([0.2, 0.0, -1.0]) / np.linalg.norm([0.2, 0.0, -1.0])
    assert abs(abs(plane[:3] @ expected) - 1) < 1e-4 and plane[3] > 0
    again = fit_planes_ransac(pts, np.random.default_rng(0), max_planes=2, distance_m=0.01, min_fraction=0.3,
                              iterations=100)  # fmt: skip
    np.testing.assert_array_equal(plane, again[0])


def test_size_cost_picks_the_visible_face_pair() -> None:
    assert size_cost(np.array([0.16, 0.04]), np.array([0.06, 0.16, 0.04])) == pytest.approx(0.0)
    assert size_cost(np.array([0.16, 0.04]), np.array([0.32, 0.08, 0.08])) == pytest.approx(1.0)


def test_contract() -> None:
    check_contract(DepthClusterDetector)


@pytest.fixture(scope="module")
def retail_frame():
    from posekit.datasets.synth import Synthesizer, render_frame

    synth = render_frame("retail-fallen", scene_id=0, im_id=0, seed=0)  # the demo's first frame
    return synth.frame, synth.labels["instances"], Synthesizer(scenario="retail-fallen", seed=0).models


def test_retail_fallen_cup_on_the_shelf_is_found(retail_frame) -> None:
    frame, kinds, retail_models = retail_frame
    on_shelf = frame.gt[kinds.index("on_shelf")]
    dets = DepthClusterDetector().detect(frame=frame, models=retail_models)
    det_boxes = np.array([d.bbox_xyxy for d in dets]).reshape(-1, 4)
    iou = box_iou(det_boxes, np.array([g.bbox_visib_xyxy for g in frame.gt]))
    best = {int(np.argmax(iou[:, k])): k for k in range(len(frame.gt))}
    assert iou[:, kinds.index("on_shelf")].max() >= 0.5
    assert dets[int(np.argmax(iou[:, kinds.index("on_shelf")]))].obj_id == on_shelf.obj_id
    # every detection is one of the cups, with its class (no shelf edges, no clutter)
    assert len(dets) == len(frame.gt) and all(iou[i].max() >= 0.5 for i in range(len(dets)))
    assert all(dets[i].obj_id == frame.gt[k].obj_id for i, k in best.items())


def _carton_models() -> dict[int, ObjectModel]:
    out = {}
    for obj_id, color in ((1, (200, 30, 30)), (2, (30, 60, 200))):
        mesh = trimesh.creation.box(extents=(0.06, 0.10, 0.16))
        out[obj_id] = ObjectModel.from_arrays(
            obj_id, mesh.vertices, mesh.faces, vertex_colors=np.tile(color, (len(mesh.vertices), 1))
        )
    return out


def touching_cartons_scene() -> tuple[Frame, np.ndarray]:
    """A red and a blue 6 × 10 × 16 cm carton standing side by side on a table, touching, fronts flush."""
    cam_from_world = look_at(eye=[0.0, -0.55, 0.45], target=[0.0, 0.0, 0.06], up=[0, 0, 1])
    cams = []
    for x in (-0.03, 0.03):
        m = np.eye(4)
        m[:3, 3] = [x, 0.0, 0.08]
        cams.append(cam_from_world @ m)
    table_v = transform_points(cam_from_world, np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.0]]))
    cartons = _carton_models()
    out = render_scene(INTR, [(cartons[1], cams[0]), (cartons[2], cams[1])],
                       background=[(table_v, np.array([[0, 1, 2], [0, 2, 3]]))])  # fmt: skip
    rgb = np.full((*out.depth.shape, 3), 120, np.uint8)
    rgb[out.instance == 0] = (200, 30, 30)
    rgb[out.instance == 1] = (30, 60, 200)
    return Frame(rgb=rgb, depth=out.depth.astype(np.float32), intrinsics=INTR), out.instance


def test_touching_cartons_are_split_by_colour_and_a_merge_says_why() -> None:
    frame, instance = touching_cartons_scene()
    dets = DepthClusterDetector().detect(frame=frame, models=_carton_models())
    by_id = {d.obj_id: d for d in dets}
    assert set(by_id) == {1, 2}, [(d.obj_id, d.extra) for d in dets]
    for obj_id, inst in ((1, 0), (2, 1)):
        gt = instance == inst
        assert (by_id[obj_id].mask & gt).sum() / (by_id[obj_id].mask | gt).sum() > 0.8
    # without the split the pair is one cluster; seen square-on it is too wide for either carton's box
    plain = DepthClusterDetector({"split_regions": False, "use_views": False})
    assert plain.detect(frame=frame, models=_carton_models()) == []
    reasons = [d["reason"] for d in plain.last_diagnostics if d["area_px"] > 1000]
    assert reasons == ["rejected by size"], plain.last_diagnostics


def test_without_the_split_a_merged_pair_matches_a_diagonal_view_only_by_half_its_colour() -> None:
    # a carton seen across its vertical edge is as wide as the flush pair, so only colour tells them apart
    frame, _ = touching_cartons_scene()
    dets = DepthClusterDetector({"split_regions": False}).detect(frame=frame, models=_carton_models())
    assert len(dets) <= 1
    for det in dets:
        assert det.extra["color_overlap"] <= 0.6, det.extra


def test_a_cluster_the_colour_of_the_background_is_background() -> None:
    # the box model is half table-grey, half red; its cluster in the image is all table-grey: it shares
    # half its colours with the model's views but all of them with the table around it
    frame, _, instance = table_scene()
    box = trimesh.creation.box(extents=(0.16, 0.06, 0.04)).subdivide().subdivide()
    colours = np.where(box.vertices[:, :1] > 0, [[200, 30, 30]], [[120, 120, 120]]).astype(np.uint8)
    two_tone = {**models(), 2: ObjectModel.from_arrays(2, box.vertices, box.faces, vertex_colors=colours)}
    rgb = frame.rgb.copy()
    rgb[instance == 1] = 120
    grey = Frame(rgb=rgb, depth=frame.depth, intrinsics=frame.intrinsics)
    det = DepthClusterDetector()
    assert {d.obj_id for d in det.detect(frame=grey, models=two_tone)} == {1}
    assert any(n["reason"] == "the colour of the background" for n in det.last_diagnostics)
    assert {
        d.obj_id for d in DepthClusterDetector({"background_color": False}).detect(frame=grey, models=two_tone)
    } == {
        1,
        2,
    }
    rgb = rgb.copy()
    rgb[(instance == 1) & (np.arange(rgb.shape[1])[None, :] % 2 == 0)] = (200, 30, 30)  # its own two colours
    half = Frame(rgb=rgb, depth=frame.depth, intrinsics=frame.intrinsics)
    assert {d.obj_id for d in det.detect(frame=half, models=two_tone)} == {1, 2}
