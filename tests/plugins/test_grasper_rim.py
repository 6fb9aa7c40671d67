"""graspers.rim: a rim pinch on tableware from its pose, checked by the harness's grasp outcome on the true mesh."""

from __future__ import annotations

import numpy as np
import pytest

from posekit.datasets.models import sample_points
from posekit.datasets.objects.library import get_object
from posekit.geometry.rim import rim_of_mesh
from posekit.geometry.se3 import from_euler_xyz_deg, make_transform
from posekit.metrics.grasp import check_parallel
from posekit.plugins.graspers.rim import RimGrasper
from posekit.testing.scenes import default_scene
from posekit.types import PoseDiagnostics, PoseHypothesis

DOWN = (0.0, 0.0, 1.0)  # a camera looking straight down: gravity along its +z


def _upright(z_m: float = 0.6, tilt_deg: float = 0.0) -> np.ndarray:
    """cam_from_obj of an upright object under a downward camera: the object's +z towards the camera."""
    return make_transform(from_euler_xyz_deg([180.0 + tilt_deg, 0.0, 20.0]), [0.03, -0.02, z_m])


@pytest.mark.parametrize(
    "name", ["bowl_medium", "bowl_small", "cup_mug", "cup_yunomi", "plate_small", "plate_medium", "plate_large"]
)
def test_every_rim_grasp_of_an_exact_pose_works_on_the_real_object(name: str) -> None:
    model = get_object(name, 1)
    pose = PoseHypothesis(obj_id=1, cam_from_obj=_upright())
    grasper = RimGrasper({"gravity_cam": DOWN, "robot_cam": (0.0, 0.0, 0.0)})
    frame = default_scene().frame
    grasps = grasper.plan(frame=frame, poses=[pose], models={1: model})
    assert len(grasps) >= 8
    pts, _ = sample_points(model, 20000, np.random.default_rng(0))
    ok = [check_parallel(g, pts, pose.cam_from_obj, np.array(DOWN)) for g in grasps]
    assert all(o.success for o in ok), [o.reason for o in ok if not o.success][:3]
    if name.startswith("plate"):
        return  # the edge pinch: test_plates_get_an_edge_pinch_under_the_lip
    g = grasps[0]
    np.testing.assert_allclose(g.approach, [0.0, 0.0, 1.0], atol=1e-9)  # down the rim normal
    np.testing.assert_allclose(g.pre_grasp_cam_from_gripper[:3, 3], g.cam_from_gripper[:3, 3] - [0, 0, 0.10], atol=1e-9)
    # the TCP is on the rim circle, its closing direction radial
    local = g.obj_from_gripper
    assert local is not None
    rim = rim_of_mesh(model.vertices)
    assert rim.radius_m == pytest.approx(
        0.5 * min(model.bbox_size[:2]), abs=0.004
    )  # the wall's middle, not its outside
    assert np.hypot(*(local[:2, 3] - rim.centre[:2])) == pytest.approx(rim.radius_m, abs=1e-9)
    radial = (local[:2, 3] - rim.centre[:2]) / rim.radius_m
    assert abs(local[:2, 0] @ radial) == pytest.approx(1.0, abs=1e-9)


def test_cups_keep_away_from_the_handle_and_plates_lift_the_tcp() -> None:
    grasper = RimGrasper({"gravity_cam": DOWN, "robot_cam": (0.0, 0.0, 0.0), "rim_points": 8})
    frame = default_scene().frame
    pose = PoseHypothesis(obj_id=1, cam_from_obj=_upright())
    mug = grasper.plan(frame=frame, poses=[pose], models={1: get_object("cup_mug", 1)})
    centre = rim_of_mesh(get_object("cup_mug", 1).vertices).centre
    angles = [np.degrees(np.arctan2(*(g.obj_from_gripper[1::-1, 3] - centre[1::-1]))) % 360 for g in mug]
    assert sorted(round(a) for a in angles) == [45, 90, 135, 225, 270, 315]  # not 0° or 180° (the handle axis)


def test_plates_get_an_edge_pinch_under_the_lip() -> None:
    grasper = RimGrasper({"gravity_cam": DOWN, "robot_cam": (0.0, 0.0, 0.0), "rim_points": 8})
    pose = PoseHypothesis(obj_id=1, cam_from_obj=_upright())
    plate = get_object("plate_medium", 1)
    grasps = grasper.plan(frame=default_scene().frame, poses=[pose], models={1: plate})
    assert len(grasps) == 8
    for g in grasps:
        local = g.obj_from_gripper
        assert abs(local[2, 2]) < 1e-9 and abs(local[2, 0]) == pytest.approx(
            1.0
        )  # horizontal approach, closing along z
        radial = local[:2, 3] / np.linalg.norm(local[:2, 3])
        assert local[:2, 2] @ radial == pytest.approx(-1.0)  # towards the centre
        bottom = plate.bbox_min[2]
        assert local[2, 3] == pytest.approx(bottom + 0.001 + 0.01 + 0.01, abs=1e-9)  # lower finger 1 mm up
        assert g.width == pytest.approx(0.02)


def test_without_a_model_the_estimated_size_is_used_and_a_plate_on_its_edge_gets_none() -> None:
    grasper = RimGrasper({"gravity_cam": DOWN, "robot_cam": (0.0, 0.0, 0.0)})
    frame = default_scene().frame
    bowl = get_object("bowl_medium", 1)
    extra = {"size_m": bowl.bbox_size.tolist(), "category": "bowl_medium"}
    pose = PoseHypothesis(obj_id=1, cam_from_obj=_upright(), diagnostics=PoseDiagnostics(extra=extra))
    free = grasper.plan(frame=frame, poses=[pose], models={})
    with_model = grasper.plan(frame=frame, poses=[pose], models={1: bowl})
    assert len(free) == len(with_model) == 16
    np.testing.assert_allclose(free[0].cam_from_gripper, with_model[0].cam_from_gripper, atol=5e-3)  # box ≈ mesh rim
    plate_extra = {"size_m": [0.2, 0.2, 0.02], "category": "plate"}
    on_edge = PoseHypothesis(
        obj_id=1, cam_from_obj=_upright(tilt_deg=90.0), diagnostics=PoseDiagnostics(extra=plate_extra)
    )
    assert grasper.plan(frame=frame, poses=[on_edge], models={}) == []
    no_size = PoseHypothesis(obj_id=1, cam_from_obj=_upright())
    assert grasper.plan(frame=frame, poses=[no_size], models={}) == []
    far = RimGrasper({"gravity_cam": DOWN, "robot_cam": (0.0, 0.0, 0.0), "reach_radius_m": 0.3})
    assert far.plan(frame=frame, poses=[pose], models={1: bowl}) == []


def test_the_library_annotates_the_rim_and_it_survives_bop_files(tmp_path) -> None:
    from posekit.datasets.bop import BopDataset
    from posekit.datasets.synth import generate
    from posekit.geometry.rim import Rim

    mug = get_object("cup_mug", 1)
    rim = Rim.from_dict(mug.annotations["rim"])
    assert rim.centre[0] < mug.center[0] - 0.005  # the handle at +x pushes the box centre off the rim's
    generate("tableware", tmp_path / "t", scenes=1, frames=1, seed=0)
    read = BopDataset(tmp_path / "t").models()
    stored = [m for m in read.values() if m.annotations.get("category") == "cup" and "rim" in m.annotations]
    assert len(stored) == 4  # the four cups of the scenario
    centres = [Rim.from_dict(m.annotations["rim"]).centre for m in stored]
    assert min(np.abs(c - rim.centre).max() for c in centres) < 1e-6


@pytest.mark.parametrize("name", ["cup_yunomi", "cup_mug", "bowl_medium"])
def test_a_lying_cup_is_pinched_at_the_top_of_its_rim_and_the_grasp_works(name: str) -> None:
    model = get_object(name, 1)
    # lying on its side under the downward camera: its axis horizontal, the rim's top towards the camera
    R = from_euler_xyz_deg([180.0, 0.0, 0.0])[:3, :3] @ from_euler_xyz_deg([90.0, 0.0, 0.0])[:3, :3]
    lying = make_transform(R, [0.02, 0.0, 0.6])
    pose = PoseHypothesis(obj_id=1, cam_from_obj=lying)
    grasps = RimGrasper({"gravity_cam": DOWN, "robot_cam": (0.0, 0.0, 0.0)}).plan(
        frame=default_scene().frame, poses=[pose], models={1: model}
    )
    assert grasps
    pts, _ = sample_points(model, 20000, np.random.default_rng(0))
    down = np.array(DOWN)
    for g in grasps:
        assert abs(g.approach @ down) < 1e-9  # horizontal, into the opening
        assert abs(g.cam_from_gripper[:3, 0] @ down) > 0.8  # closing across the top wall, about vertically
    outcome = check_parallel(grasps[0], pts, lying, down)
    assert outcome.success, outcome.reason


@pytest.mark.parametrize("name", ["plate_small", "plate_medium", "plate_large"])
def test_plates_can_take_a_suction_cup_on_the_well_instead(name: str) -> None:
    from posekit.metrics.grasp import check_suction

    model = get_object(name, 1)
    pose = PoseHypothesis(obj_id=1, cam_from_obj=_upright())
    grasper = RimGrasper({"gravity_cam": DOWN, "robot_cam": (0.0, 0.0, 0.0), "plate_grasp": "suction"})
    (g,) = grasper.plan(frame=default_scene().frame, poses=[pose], models={1: model})
    assert g.kind == "suction" and g.width == 0.0
    np.testing.assert_allclose(g.approach, [0.0, 0.0, 1.0], atol=1e-9)  # down the plate's normal
    pts, normals = sample_points(model, 20000, np.random.default_rng(0))
    outcome = check_suction(g, pts, normals, pose.cam_from_obj)
    assert outcome.success, outcome.reason
    bowl = get_object("bowl_medium", 1)  # not a plate: the rim pinch as before
    assert all(h.kind == "parallel" for h in grasper.plan(frame=default_scene().frame, poses=[pose], models={1: bowl}))


def test_the_edge_pinch_keeps_the_lower_finger_out_from_under_the_lip() -> None:
    from posekit.geometry.rim import Rim, band_reach_m

    plate = get_object("plate_small", 1)  # underside from (0.049, 0.004) up to (0.076, 0.014) m, edge 0.080 m
    rim = Rim.from_dict(plate.annotations["rim"])
    bottom = rim.centre[2] - rim.height_m
    # the underside is a straight cone in the profile: it reaches 0.013 m over the bottom at r = 0.0733 m
    reach = band_reach_m(plate.vertices, plate.faces, rim.centre[:2], bottom + 0.001, bottom + 0.013)
    assert reach == pytest.approx(0.049 + (0.013 - 0.004) * 0.027 / 0.010, abs=2e-4)
    assert band_reach_m(plate.vertices, plate.faces, rim.centre[:2], bottom + 0.02, bottom + 0.03) == 0.0
    grasper = RimGrasper({"gravity_cam": DOWN, "robot_cam": (0.0, 0.0, 0.0), "rim_points": 8})
    (g, *_) = grasper.plan(frame=default_scene().frame, poses=[PoseHypothesis(obj_id=1, cam_from_obj=_upright())],
                           models={1: plate})  # fmt: skip
    tip = np.hypot(*(g.obj_from_gripper[:2, 3] - rim.centre[:2])) - 0.02  # half the 40 mm finger inside the TCP
    assert tip == pytest.approx(reach, abs=1e-9)
    deep = RimGrasper({"gravity_cam": DOWN, "robot_cam": (0.0, 0.0, 0.0), "support_margin_m": 0.006})
    assert deep.plan(frame=default_scene().frame, poses=[PoseHypothesis(obj_id=1, cam_from_obj=_upright())],
                     models={1: plate}) == []  # fmt: skip  # no room under the lip: no edge pinch


def test_a_tilted_plate_estimate_is_pinched_where_the_tilt_moves_the_lip_least() -> None:
    plate = get_object("plate_medium", 1)
    tilted = PoseHypothesis(obj_id=1, cam_from_obj=_upright(tilt_deg=3.0))  # tipped about the camera's x
    grasper = RimGrasper({"gravity_cam": DOWN, "robot_cam": (0.0, 0.0, 0.0)})
    grasps = grasper.plan(frame=default_scene().frame, poses=[tilted], models={1: plate})
    levels = [abs(g.approach @ np.array(DOWN)) for g in grasps]
    assert levels[0] == pytest.approx(min(levels), abs=1e-12) and levels[0] < 1e-9  # on the tilt's axis
    assert max(levels) == pytest.approx(np.sin(np.radians(3.0)), abs=1e-6)
