"""Grasp outcome checks on hand-made cases: contact, width, approach and support collisions, suction, slot."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

from posekit.datasets.models import sample_points
from posekit.datasets.objects import get_object
from posekit.geometry.se3 import from_euler_xyz_deg, make_transform
from posekit.metrics.grasp import ParallelGripper, check_parallel, check_placement, check_suction
from posekit.types import Grasp, ObjectModel

GRAVITY = np.array([0.0, 1.0, 0.0])  # image down
LYING = np.eye(4)
LYING[:3, :3] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]  # cup axis along camera x
LYING[:3, 3] = [0.0, 0.0, 0.6]


def cup() -> ObjectModel:
    mesh = trimesh.creation.cylinder(radius=0.045, height=0.11, sections=64)
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)


def grasp_at(position, approach, closing, width=0.10, kind="parallel", back=0.1) -> Grasp:
    z = np.asarray(approach, float) / np.linalg.norm(approach)
    x = np.asarray(closing, float) / np.linalg.norm(closing)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    pose[:3, 3] = position
    pre = pose.copy()
    pre[:3, 3] = pose[:3, 3] - back * z
    return Grasp(obj_id=1, cam_from_gripper=pose, approach=z, width=width, score=1.0, pre_grasp_cam_from_gripper=pre,
                 kind=kind)  # fmt: skip


POINTS, NORMALS = sample_points(cup(), 20000, np.random.default_rng(0))
WIDE = ParallelGripper(max_width_m=0.12)  # the 90 mm cup needs more than a 2F-85


def test_top_grasp_on_a_lying_cup_succeeds() -> None:
    # TCP 3 cm above the axis: the 4 cm fingers reach 1 cm past it and the palm clears the cup
    outcome = check_parallel(grasp_at([0, -0.03, 0.6], [0, 1, 0], [0, 0, 1]), POINTS, LYING, GRAVITY, WIDE)
    assert outcome.success, outcome.reason
    assert abs(outcome.closing_width_m - 2 * np.sqrt(0.045**2 - 0.01**2)) < 0.001  # the chord at the fingertips
    # at the axis, the palm would be inside the cup
    deep = check_parallel(grasp_at([0, 0, 0.6], [0, 1, 0], [0, 0, 1]), POINTS, LYING, GRAVITY, WIDE)
    assert not deep.success and deep.reason == "approach collision: the palm hits the object"


def test_opening_too_small_collides() -> None:
    outcome = check_parallel(grasp_at([0, -0.03, 0.6], [0, 1, 0], [0, 0, 1], width=0.085), POINTS, LYING, GRAVITY, WIDE)
    assert not outcome.success and "approach collision" in outcome.reason


def test_missed_object_has_no_contact() -> None:
    outcome = check_parallel(grasp_at([0.0, 0.0, 0.75], [0, 1, 0], [1, 0, 0]), POINTS, LYING, GRAVITY)
    assert not outcome.success and outcome.reason.startswith("no contact")


def test_approach_from_below_hits_the_support() -> None:
    outcome = check_parallel(grasp_at([0, 0.03, 0.6], [0, -1, 0], [0, 0, 1]), POINTS, LYING, GRAVITY, WIDE)
    assert not outcome.success and outcome.reason.startswith("support collision")


def box_model() -> ObjectModel:
    mesh = trimesh.creation.box(extents=(0.15, 0.06, 0.008))
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)


def test_suction_on_a_flat_face_and_on_a_tilted_one() -> None:
    pts, normals = sample_points(box_model(), 20000, np.random.default_rng(1))
    flat = np.eye(4)
    flat[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # object +z (top face) towards camera -y... up
    flat[:3, 3] = [0, 0.2, 0.75]
    top = flat[:3, :3] @ [0, 0, 0.004] + flat[:3, 3]
    ok = check_suction(grasp_at(top, [0, 1, 0], [1, 0, 0], width=0.0, kind="suction"), pts, normals, flat)
    assert ok.success, ok.reason
    tilt = np.radians(40)
    tilted = flat.copy()
    tilted[:3, :3] = flat[:3, :3] @ np.array(
        [[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]]
    )
    bad = check_suction(grasp_at(top, [0, 1, 0], [1, 0, 0], width=0.0, kind="suction"), pts, normals, tilted)
    assert not bad.success and "tilted" in bad.reason
    miss = check_suction(
        grasp_at(top + np.array([0.3, 0, 0]), [0, 1, 0], [1, 0, 0], kind="suction"), pts, normals, flat
    )
    assert not miss.success and miss.reason == "no surface under the cup"


def test_slot_placement_tolerance() -> None:
    model = box_model()
    gt = np.eye(4)
    assert check_placement(gt, gt, model).success
    shifted = gt.copy()
    shifted[0, 3] = 0.0018
    assert check_placement(shifted, gt, model).success  # 1 mm of clearance per side + 1 mm of lead-in
    shifted[0, 3] = 0.0022
    out = check_placement(shifted, gt, model)
    assert not out.success and "along x" in out.reason
    yawed = gt.copy()
    a = np.radians(2.0)  # 2° of yaw moves the 75 mm corners by ~2.6 mm
    yawed[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    out = check_placement(yawed, gt, model)
    assert not out.success and 0.0025 < out.details["corner_shift_y_m"] < 0.0027
    tilted = gt.copy()
    tilted[:3, :3] = from_euler_xyz_deg([0.0, 2.0, 0.0])  # the far end 2.6 mm up: it jams on the seat
    out = check_placement(tilted, gt, model)
    assert not out.success and "along z" in out.reason


#: Paper 002's absolute pose errors (mm and degrees: px, py, pz, rx, ry, rz) per scenario: Table 4
#: (the analytic method, every plate placed) and Table 6 (YOLO + PnP/RANSAC, none placed).
PAPER_002_TABLE_4 = [(1.0, 1.0, 0.0, 0.0, 0.4, 0.3), (1.5, 1.0, 0.0, 0.5, 0.8, 0.5),
                     (1.0, 1.3, 0.0, 0.4, 0.0, 0.2), (1.4, 1.7, 0.0, 0.3, 0.4, 0.1)]  # fmt: skip
PAPER_002_TABLE_6 = [(2.0, 1.0, 2.0, 2.1, 0.2, 1.2), (3.0, 7.0, 3.0, 2.5, 3.4, 0.6),
                     (5.0, 7.0, 1.0, 0.9, 0.2, 0.7), (4.0, 2.0, 7.0, 0.1, 2.4, 0.2)]  # fmt: skip


def _placements(errors: tuple[float, ...]) -> list[bool]:
    """Whether the brake plate goes into the slot, for every sign of the six absolute errors."""
    plate = get_object("brake_plate", 1)
    gt = np.eye(4)
    out = []
    for signs in itertools.product((-1.0, 1.0), repeat=6):
        e = np.asarray(errors) * signs
        est = gt @ make_transform(from_euler_xyz_deg(e[3:]), e[:3] * 1e-3)  # errors in the tool/plate frame
        out.append(check_placement(est, gt, plate).success)
    return out


@pytest.mark.parametrize("errors", PAPER_002_TABLE_4)
def test_the_paper_002_table_4_errors_place_the_plate(errors: tuple[float, ...]) -> None:
    assert all(_placements(errors))


@pytest.mark.parametrize("errors", PAPER_002_TABLE_6)
def test_the_paper_002_table_6_errors_miss_the_slot(errors: tuple[float, ...]) -> None:
    assert not any(_placements(errors))


def test_slot_placement_honours_symmetry() -> None:
    mesh = trimesh.creation.cylinder(radius=0.045, height=0.11, sections=64)
    model = ObjectModel.from_arrays(1, mesh.vertices, mesh.faces, symmetries_continuous=[{"axis": [0, 0, 1]}])
    gt = np.eye(4)
    spun = gt.copy()
    a = np.radians(30.0)  # a turn about the symmetry axis changes nothing
    spun[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    assert check_placement(spun, gt, model).success
    asymmetric = ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)
    assert not check_placement(spun, gt, asymmetric).success
