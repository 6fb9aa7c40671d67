"""The papers' object library: sizes, declared symmetries, annotations, determinism."""

from __future__ import annotations

import math

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from posekit.datasets.models import load_models, write_models
from posekit.datasets.objects import (
    BRAKE_PLATE_CORNERS,
    BRAKE_PLATE_THICKNESS,
    LIBRARY,
    PAPER_OBJECTS,
    get_object,
    object_names,
    rotation_symmetries,
    triangulate_polygon,
)
from posekit.datasets.objects.grocery import GROCERY
from posekit.errors import InputError
from posekit.types import ObjectModel

ALL = object_names()


def _distance_to_surface(model: ObjectModel, points: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(model.vertices.astype(np.float32)), o3d.core.Tensor(model.faces.astype(np.uint32))
    )
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, dtype=np.float32))).numpy()


def _moved(model: ObjectModel, obj_from_obj: np.ndarray) -> np.ndarray:
    return model.vertices @ obj_from_obj[:3, :3].T + obj_from_obj[:3, 3]


def _rot_about(axis, angle_rad) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(np.asarray(axis, dtype=float) / np.linalg.norm(axis) * angle_rad).as_matrix()
    return out


@pytest.mark.parametrize("name", ALL)
def test_every_object_is_a_valid_centred_model(name):
    model = get_object(name, 7)
    assert model.obj_id == 7 and model.name == name
    assert model.vertex_colors is not None and model.vertex_colors.shape == model.vertices.shape
    np.testing.assert_allclose(model.bbox_min + 0.5 * model.bbox_size, 0.0, atol=1e-9)  # BOP: centred
    assert 0.005 <= model.diameter <= 1.0
    # every part is a closed surface, so trimesh finds a positive volume
    mesh = trimesh.Trimesh(model.vertices, model.faces, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    ann = model.annotations
    if ann["paper"] is None:  # the grocery items of the cluttered tabletop: no paper's objects
        assert name in GROCERY
    else:
        assert ann["paper"] in PAPER_OBJECTS and name in PAPER_OBJECTS[ann["paper"]]
    assert {"specular", "shininess", "metallic"} <= set(ann["material"])
    assert np.linalg.norm(ann["up_axis"]) == pytest.approx(1.0)


@pytest.mark.parametrize("name", ALL)
def test_declared_symmetries_hold(name):
    model = get_object(name)
    for sym in model.symmetries_discrete:  # exact: a vertex maps onto the surface
        assert _distance_to_surface(model, _moved(model, sym)).max() < 1e-6
    for sym in model.symmetries_continuous:  # faceted revolutions: within 0.5 % of the diameter
        for angle in (0.37, 1.9, 4.4):
            moved = _moved(model, _rot_about(sym["axis"], angle))
            assert _distance_to_surface(model, moved).max() < 0.005 * model.diameter


@pytest.mark.parametrize(
    ("name", "axis", "angle_deg"),
    [
        ("cup_mug", (0, 0, 1), 90),  # the handle breaks the revolution
        ("cup_tea", (0, 0, 1), 180),
        ("brake_plate", (0, 0, 1), 180),  # holes and notch break every turn
        ("brake_plate", (1, 0, 0), 180),
        ("brake_plate", (0, 1, 0), 180),
        ("tool_black", (1, 0, 0), 60),  # hexagonal handle, but the flat blade allows only 180°
        ("tool_yellow", (1, 0, 0), 180),
        ("bit_ph2", (0, 0, 1), 90),  # cross tip (90°) on a hexagonal shank (60°): only 180°
        ("chair_back", (1, 0, 0), 180),  # the tenons are on one edge
    ],
)
def test_undeclared_turns_do_not_hold(name, axis, angle_deg):
    model = get_object(name)
    moved = _moved(model, _rot_about(axis, math.radians(angle_deg)))
    assert _distance_to_surface(model, moved).max() > 1e-3 * model.diameter


def test_symmetry_counts():
    count = {n: (len(get_object(n).symmetries_discrete), len(get_object(n).symmetries_continuous)) for n in ALL}
    assert count["brake_plate"] == (0, 0)
    assert count["tool_black"] == (1, 0) and count["tool_yellow"] == (0, 0) and count["tool_green"] == (0, 0)
    assert count["cup_mug"] == (0, 0) and count["cup_yunomi"] == (0, 1) and count["plate_large"] == (0, 1)
    assert count["board_long"] == (3, 0) and count["chair_leg"] == (3, 0)
    assert count["screw_m4x20"] == (5, 0) and count["bit_hex4"] == (5, 0) and count["bit_slot6"] == (1, 0)


def test_noodle_cups_differ_only_in_the_label():
    cups = [get_object(n) for n in PAPER_OBJECTS["000"]]
    for cup in cups[1:]:
        np.testing.assert_array_equal(cup.vertices, cups[0].vertices)
        np.testing.assert_array_equal(cup.faces, cups[0].faces)
        assert not np.array_equal(cup.vertex_colors, cups[0].vertex_colors)
    # the geometry is a solid of revolution (declared), the print is not: turning the colours
    # by 90° about the axis does not give the same colours
    cup = cups[0]
    assert len(cup.symmetries_continuous) == 1 and cup.annotations["appearance_symmetric"] is False
    rot = _moved(cup, _rot_about((0, 0, 1), math.pi / 2))
    nearest = np.argmin(np.linalg.norm(cup.vertices[None, ::7] - rot[::7, None], axis=-1), axis=1)
    assert np.mean(np.any(cup.vertex_colors[::7][nearest] != cup.vertex_colors[::7], axis=1)) > 0.05


def test_noodle_cup_dimensions():
    cup = get_object("cup_noodle")
    assert cup.bbox_size[2] == pytest.approx(0.105, abs=1e-9)
    assert 0.095 <= cup.bbox_size[0] <= 0.100  # top Ø with the lid rim
    bottom = cup.vertices[cup.vertices[:, 2] < cup.bbox_min[2] + 0.005]  # the foot and the wall above it
    assert 2 * np.linalg.norm(bottom[:, :2], axis=1).max() == pytest.approx(0.068, abs=1e-3)


def test_brake_plate_dimensions_and_keypoints():
    plate = get_object("brake_plate")
    assert plate.bbox_size[2] == pytest.approx(BRAKE_PLATE_THICKNESS, abs=1e-9)  # paper 002: ≈ 8 mm thick
    np.testing.assert_allclose(plate.bbox_size[:2], [0.150, 0.056], atol=1e-9)
    # the farthest vertices are opposite corners of the straight bottom edge, on opposite faces
    assert plate.diameter == pytest.approx(math.hypot(0.150, BRAKE_PLATE_THICKNESS), abs=1e-6)
    kps = plate.annotations["keypoints"]
    assert kps.shape == (5, 3) and len(plate.annotations["keypoint_names"]) == 5
    np.testing.assert_allclose(kps[:4, :2], BRAKE_PLATE_CORNERS, atol=1e-12)
    np.testing.assert_allclose(kps[:, 2], BRAKE_PLATE_THICKNESS / 2, atol=1e-12)  # on the top face
    assert _distance_to_surface(plate, kps).max() < 1e-6
    assert plate.annotations["keypoint_names"][-1] == "reference"


@pytest.mark.parametrize("name", PAPER_OBJECTS["001"])
def test_tool_grasp_points_are_on_the_handle_with_their_normals(name):
    tool = get_object(name)
    grasps = tool.annotations["grasp_points"]
    assert len(grasps) >= 4 and len({g["name"] for g in grasps}) == len(grasps)
    pos = np.array([g["position"] for g in grasps])
    normal = np.array([g["normal"] for g in grasps])
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0)
    assert _distance_to_surface(tool, pos).max() < 5e-4
    assert all(g["kind"] == "parallel" and 0 < g["width"] < 0.085 for g in grasps)
    # a ray out along the normal from just outside meets nothing (the pre-grasp approach is free); from
    # just inside it leaves the solid through the grasped face (rays, not occupancy: the parts overlap)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(tool.vertices.astype(np.float32)), o3d.core.Tensor(tool.faces.astype(np.uint32))
    )
    starts = np.concatenate([pos + 0.0015 * normal, pos - 0.0015 * normal])
    rays = np.concatenate([starts, np.concatenate([normal, normal])], axis=1).astype(np.float32)
    t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    assert np.all(np.isinf(t_hit[: len(grasps)]))
    np.testing.assert_allclose(t_hit[len(grasps) :], 0.0015, atol=1e-5)
    assert tool.vertex_colors is not None


def test_tools_have_the_papers_colours():
    def handle_colour(name: str) -> np.ndarray:
        tool = get_object(name)
        pos = tool.annotations["grasp_points"][0]["position"]
        return tool.vertex_colors[np.argmin(np.linalg.norm(tool.vertices - pos, axis=1))].astype(int)

    yellow, green, black = (handle_colour(n) for n in ("tool_yellow", "tool_green", "tool_black"))
    assert yellow[0] > 200 and yellow[1] > 150 and yellow[2] < 60
    assert green[1] > green[0] + 50 and green[1] > green[2] + 50
    assert black.max() < 40


def test_screws_and_bits_are_small_parts():
    for name in ("screw_m3x12", "screw_m4x20", "screw_m5x30"):
        screw = get_object(name)
        size = screw.annotations["size"]
        assert screw.bbox_size[0] == pytest.approx(size["head_diameter_mm"] / 1000, rel=1e-6)
        assert screw.bbox_size[2] == pytest.approx((size["length_mm"] + size["thread_diameter_mm"]) / 1000, rel=1e-6)
    assert get_object("screw_m4x20").annotations["size"]["head_diameter_mm"] == pytest.approx(7.0)  # ISO 4762
    for name in ("bit_ph2", "bit_slot6", "bit_hex4"):
        bit = get_object(name)
        assert bit.bbox_size[2] == pytest.approx(0.025, abs=1e-9)
        shank = bit.vertices[bit.vertices[:, 2] < bit.bbox_min[2] + 0.01]
        assert np.ptp(shank[:, 1]) == pytest.approx(0.00635, abs=1e-6)  # 1/4" hex across flats


def test_tableware_sizes_and_categories():
    cats = {n: get_object(n).annotations["category"] for n in PAPER_OBJECTS["003"]}
    assert sorted(set(cats.values())) == ["bowl", "cup", "plate"]
    diameters = [get_object(n).bbox_size[0] for n in ("plate_small", "plate_medium", "plate_large")]
    assert (
        diameters == sorted(diameters) and diameters[0] == pytest.approx(0.16) and diameters[-1] == pytest.approx(0.27)
    )
    assert get_object("cup_mug").bbox_size[2] == pytest.approx(0.095)


def test_annotations_survive_a_bop_round_trip(tmp_path):
    models = {1: get_object("brake_plate", 1), 2: get_object("tool_yellow", 2), 3: get_object("cup_noodle", 3)}
    write_models(models, tmp_path)
    back = load_models(tmp_path)
    np.testing.assert_allclose(back[1].annotations["keypoints"], models[1].annotations["keypoints"], atol=1e-9)
    g0, g1 = back[2].annotations["grasp_points"][0], models[2].annotations["grasp_points"][0]
    np.testing.assert_allclose(g0["position"], g1["position"], atol=1e-9)
    np.testing.assert_allclose(g0["normal"], g1["normal"], atol=1e-12)
    assert back[3].vertex_colors is not None and np.array_equal(back[3].vertex_colors, models[3].vertex_colors)
    assert len(back[3].symmetries_continuous) == 1 and back[1].symmetries_discrete == ()
    np.testing.assert_allclose(back[1].vertices, models[1].vertices, atol=1e-7)


def test_library_and_lookup():
    assert set(LIBRARY) == set(ALL)
    assert LIBRARY["chair_leg"]().obj_id == 1
    assert get_object("chair_leg", 3) is get_object("chair_leg", 3)  # cached, deterministic
    a, b = LIBRARY["cup_mug"](), LIBRARY["cup_mug"]()
    np.testing.assert_array_equal(a.vertices, b.vertices)
    with pytest.raises(InputError, match=r"not in the library; known: .*brake_plate"):
        get_object("brake_pad")
    with pytest.raises(InputError, match="obj_id"):
        get_object("chair_leg", 0)


def test_rotation_symmetries_form_a_cyclic_group():
    syms = rotation_symmetries((0, 0, 1), 6, offset=(0.1, 0.2, 0.0))
    assert len(syms) == 5
    np.testing.assert_allclose(np.linalg.matrix_power(syms[0], 6), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(syms[0] @ [0.1, 0.2, 0.5, 1.0], [0.1, 0.2, 0.5, 1.0], atol=1e-12)  # the axis stays


def test_triangulate_polygon_with_holes_has_the_right_area():
    outer = np.array([[0, 0], [1, 0], [1, 1], [0.5, 0.6], [0, 1]], dtype=float)  # non-convex
    hole = np.array([[0.2, 0.2], [0.2, 0.4], [0.4, 0.4], [0.4, 0.2]], dtype=float)
    verts, faces = triangulate_polygon(outer, [hole], max_edge=0.05)
    tri = verts[faces]
    cross = (tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1]) - (tri[:, 1, 1] - tri[:, 0, 1]) * (
        tri[:, 2, 0] - tri[:, 0, 0]
    )
    assert np.all(cross > 0)  # counter-clockwise
    assert 0.5 * cross.sum() == pytest.approx(0.8 - 0.04, rel=1e-9)
