"""Tip and axis errors (posekit.metrics.tips) and the tip/axis geometry they rest on (posekit.geometry.tips)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from posekit.datasets.models import load_models, write_models
from posekit.datasets.objects import get_object
from posekit.errors import InputError
from posekit.geometry.camera import project
from posekit.geometry.se3 import from_euler_xyz_deg, make_transform
from posekit.geometry.tips import model_tip_axis, pose_from_tip, project_tip_axis
from posekit.metrics.tips import angle_difference_deg, tip_error_mm, tip_error_px, tip_errors, tip_summary
from posekit.types import CameraIntrinsics

INTR = CameraIntrinsics(fx=384.0, fy=384.0, cx=319.5, cy=239.5, width=640, height=480)


def test_tip_error_px_and_mm() -> None:
    assert tip_error_px([3.0, 4.0], [0.0, 0.0]) == pytest.approx(5.0)
    np.testing.assert_allclose(tip_error_px([[1.0, 1.0], [0.0, 2.0]], [[1.0, 1.0], [0.0, 0.0]]), [0.0, 2.0])
    # 384 px focal length at 0.25 m: a pixel is 0.651 mm
    assert tip_error_mm(1.0, 0.25, 384.0) == pytest.approx(0.25 / 384.0 * 1000.0)
    np.testing.assert_allclose(tip_error_mm([2.0, 4.0], [0.2, 0.3], 400.0), [1.0, 3.0])
    with pytest.raises(InputError, match="focal"):
        tip_error_mm(1.0, 0.25, 0.0)
    with pytest.raises(InputError, match="pixel"):
        tip_error_px([1.0, 2.0, 3.0], [0.0, 0.0, 0.0])


def test_angle_difference_directions_and_lines() -> None:
    assert angle_difference_deg(math.radians(10), math.radians(350)) == pytest.approx(20.0)
    assert angle_difference_deg(math.radians(0), math.radians(180)) == pytest.approx(180.0)
    assert angle_difference_deg(math.radians(0), math.radians(180), period_deg=180) == pytest.approx(0.0)
    assert angle_difference_deg(math.radians(-89), math.radians(89), period_deg=180) == pytest.approx(2.0)
    np.testing.assert_allclose(angle_difference_deg(np.radians([0, 95]), 0.0, period_deg=180), [0, 85])
    with pytest.raises(InputError, match="period"):
        angle_difference_deg(0.0, 0.0, period_deg=0)


def test_library_parts_carry_their_tip_and_axis() -> None:
    screw, bit = get_object("screw_m4x20"), get_object("bit_hex4")
    tip, axis = model_tip_axis(screw)
    np.testing.assert_allclose(axis, [0, 0, -1])  # head -> thread end
    assert tip[2] == pytest.approx(screw.bbox_min[2], abs=1e-9) and np.allclose(tip[:2], 0.0)
    tip, axis = model_tip_axis(bit)
    np.testing.assert_allclose(axis, [0, 0, 1])  # hex holder end -> tip, 25 mm away
    assert tip[2] == pytest.approx(bit.bbox_min[2] + 0.025, abs=1e-9)


def test_tip_annotation_is_millimetres_on_disk(tmp_path) -> None:
    import json

    write_models({1: get_object("screw_m3x12", 1), 2: get_object("bit_ph2", 2)}, tmp_path)
    info = json.loads((tmp_path / "models_info.json").read_text())
    assert info["2"]["posekit"]["tip"][2] == pytest.approx(12.5, abs=1e-6)  # mm, centred frame
    back = load_models(tmp_path)
    for k in (1, 2):
        want = model_tip_axis(get_object(("screw_m3x12", "bit_ph2")[k - 1], k))
        got = model_tip_axis(back[k])
        np.testing.assert_allclose(got[0], want[0], atol=1e-9)
        np.testing.assert_allclose(got[1], want[1], atol=1e-12)


def test_model_without_annotations_falls_back_to_its_longest_box_axis() -> None:
    from posekit.testing.scenes import default_scene

    box = default_scene().models[1]  # 60 × 40 × 100 mm, no tip annotation
    tip, axis = model_tip_axis(box)
    np.testing.assert_allclose(axis, [0, 0, 1])
    np.testing.assert_allclose(tip, [0, 0, 0.05], atol=1e-9)


@pytest.mark.parametrize("direction_deg", [-150.0, -90.0, 0.0, 37.0, 120.0])
def test_pose_from_tip_round_trips_through_the_projection(direction_deg: float) -> None:
    bit = get_object("bit_slot6")
    tip_obj, axis_obj = model_tip_axis(bit)
    uv = np.array([300.0, 260.0])
    pose = pose_from_tip(uv, math.radians(direction_deg), 0.27, tip_obj, axis_obj, INTR)
    got_uv, got_dir, depth = project_tip_axis(pose, tip_obj, axis_obj, INTR)
    np.testing.assert_allclose(got_uv, uv, atol=1e-9)
    assert angle_difference_deg(got_dir, math.radians(direction_deg)) == pytest.approx(0.0, abs=1e-6)
    assert depth == pytest.approx(0.27)
    assert abs((pose[:3, :3] @ axis_obj)[2]) < 1e-9  # the axis is parallel to the image plane
    with pytest.raises(InputError, match="depth"):
        pose_from_tip(uv, 0.0, 0.0, tip_obj, axis_obj, INTR)


def test_tip_errors_against_a_known_pose() -> None:
    screw = get_object("screw_m5x30")
    gt = make_transform(from_euler_xyz_deg([70.0, 10.0, 25.0]), [0.01, -0.005, 0.25])
    tip_obj, axis_obj = model_tip_axis(screw)
    uv, direction, z = project_tip_axis(gt, tip_obj, axis_obj, INTR)
    np.testing.assert_allclose(uv, project((gt[:3, :3] @ tip_obj + gt[:3, 3])[None], INTR)[0])
    exact = tip_errors(uv, direction, gt, screw, INTR)
    assert exact["tip_px"] == pytest.approx(0.0, abs=1e-9) and exact["axis_deg"] == pytest.approx(0.0, abs=1e-6)
    assert exact["flipped"] is False and exact["gt_depth_m"] == pytest.approx(z)
    off = tip_errors(uv + np.array([3.0, 4.0]), direction + math.radians(183.0), gt, screw, INTR)
    assert off["tip_px"] == pytest.approx(5.0)
    assert off["tip_mm"] == pytest.approx(5.0 * z / 384.0 * 1000.0)
    assert off["axis_deg"] == pytest.approx(3.0, abs=1e-6) and off["direction_deg"] == pytest.approx(177.0, abs=1e-6)
    assert off["flipped"] is True
    none = tip_errors(uv, None, gt, screw, INTR)
    assert none["axis_deg"] is None and none["flipped"] is None and none["tip_px"] == pytest.approx(0.0, abs=1e-9)


def test_tip_summary() -> None:
    rows = [
        {"tip_px": float(v), "tip_mm": float(v) / 2, "axis_deg": float(v), "direction_deg": float(v), "flipped": False}
        for v in range(1, 11)
    ]
    rows.append({"tip_px": 100.0, "tip_mm": 50.0, "axis_deg": None, "direction_deg": None, "flipped": None})
    out = tip_summary(rows)
    assert out["n"] == 11
    assert out["tip_px"]["median"] == pytest.approx(6.0) and out["axis_deg"]["median"] == pytest.approx(5.5)
    assert out["axis_deg"]["p90"] == pytest.approx(9.1)
    assert out["flipped"] == 0.0
    assert tip_summary([])["tip_mm"]["median"] is None
