"""Synthetic scenes: GT depth agrees with posekit's renderer, noise follows σ_z, BOP output, determinism."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path as PolygonPath
from scipy.spatial import ConvexHull
from scipy.stats import norm
from textured import COLOR_A, COLOR_B, write_ply, write_texture

from posekit.datasets.bop import BopDataset
from posekit.datasets.objects import get_object
from posekit.datasets.sensors import CAMERA_PRESETS, StructuredLight, TimeOfFlight, get_preset
from posekit.datasets.synth import (
    BRAKE_TABLE2,
    DEPTH_SCALE_MM,
    SCENARIOS,
    Synthesizer,
    _write_scenes,
    footprint_circles,
    generate,
    get_scenario,
    render_frame,
    resting_poses,
    scale_sensor,
    scaled_intrinsics,
)
from posekit.errors import InputError
from posekit.geometry import se3
from posekit.geometry.render import render_depth
from posekit.types import ObjectModel

NAMES = list(SCENARIOS)
WIDTH = 160  # small images keep the suite fast
STEP_M = DEPTH_SCALE_MM / 1000.0


def _world_min_z(model: ObjectModel, base_from_obj: np.ndarray) -> float:
    return float((model.vertices @ base_from_obj[2, :3] + base_from_obj[2, 3]).min())


# --------------------------------------------------------------------------------------------
# (a) the noise-free depth is the GT model rendered at the GT pose
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_noise_free_depth_is_the_gt_render(name, tmp_path):
    out = generate(name, tmp_path / name, frames=1, seed=11, noise=0, width=WIDTH)
    synth = Synthesizer(name, seed=11, noise=0, width=WIDTH)
    result = synth.render(0, 0)
    intr = synth.intrinsics
    # in memory: the very same float32 values on each object's visible pixels
    seen = 0
    for i, inst in enumerate(result.frame.gt):
        mask = result.instance == i
        np.testing.assert_array_equal(mask, inst.mask_visib)
        if mask.any():
            seen += 1
            alone = render_depth(synth.models[inst.obj_id], inst.cam_from_obj, intr)
            np.testing.assert_array_equal(alone[mask], result.depth_clean[mask])
    assert seen >= 1
    # on disk: the uint16 depth is the clean depth rounded to depth_scale
    ds = BopDataset(out)
    (key,) = ds.keys()
    frame = ds.frame(key)
    np.testing.assert_allclose(frame.intrinsics.K, intr.K, rtol=1e-12)
    np.testing.assert_allclose(frame.depth, result.depth_clean, atol=0.5 * STEP_M + 1e-6)
    # the written GT, read back with its models (PLY in mm), renders to the written depth
    models = ds.models()
    for inst in frame.gt:
        mask = inst.mask_visib
        if not mask.any():
            continue
        depth = render_depth(models[inst.obj_id], inst.cam_from_obj, frame.intrinsics)
        close = np.abs(depth[mask] - frame.depth[mask]) <= 0.5 * STEP_M + 1e-5
        assert close.mean() >= 0.99  # silhouette pixels may flip with the float32 mm PLY
    for written, mem in zip(frame.gt, result.frame.gt, strict=True):
        assert written.obj_id == mem.obj_id
        np.testing.assert_allclose(written.cam_from_obj, mem.cam_from_obj, atol=1e-12)
        np.testing.assert_array_equal(written.mask_visib, mem.mask_visib)
        assert written.visib_fract == pytest.approx(mem.visib_fract, abs=1e-12)


# --------------------------------------------------------------------------------------------
# (b) the noisy depth has the sensor model's stated σ_z
# --------------------------------------------------------------------------------------------


def _jitter_moments(z: np.ndarray, lateral_px: float, reach: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and variance of z(p + δ) − z(p) under the sensor's lateral jitter δ (rounded Gaussian
    per axis), exactly from the clean depth, and where the whole window is valid."""
    h, w = z.shape
    k = np.arange(-reach, reach + 1)
    pk = norm.cdf((k + 0.5) / lateral_px) - norm.cdf((k - 0.5) / lateral_px) if lateral_px > 0 else (k == 0) * 1.0
    pk = pk / pk.sum()
    c = (slice(reach, h - reach), slice(reach, w - reach))
    zc = z[c]
    m1, m2, ok = np.zeros_like(zc), np.zeros_like(zc), zc > 0
    for i, dy in enumerate(k):
        for j, dx in enumerate(k):
            d = z[reach + dy : h - reach + dy, reach + dx : w - reach + dx] - zc
            ok &= d > -zc
            m1 += pk[i] * pk[j] * d
            m2 += pk[i] * pk[j] * d * d
    bias, var, good = np.zeros_like(z), np.full_like(z, np.inf), np.zeros(z.shape, dtype=bool)
    bias[c], var[c], good[c] = m1, m2 - m1 * m1, ok
    return bias, var, good


@pytest.mark.parametrize("name", NAMES)
def test_noisy_depth_error_matches_sigma_z(name):
    """On pixels away from depth edges and not dropped, the axial error has the stated σ_z.

    Structured light (Kinect, Carmine) also jitters pixels laterally; its known contribution
    (computed exactly from the clean depth) is removed, and only pixels where the sensor's own
    noise is at least a quarter of the variance are used.
    """
    sensor_type = get_preset(SCENARIOS[name].preset).sensor
    synth = Synthesizer(name, seed=5, width=320 if isinstance(sensor_type, StructuredLight) else 200)
    sensor = synth.sensor
    assert sensor is not None
    err2, jit, sig2 = [], [], []
    for im_id in range(2):
        result = synth.render(0, im_id)
        z = result.depth_clean.astype(np.float64)
        noisy = result.frame.depth.astype(np.float64)
        sigma = np.asarray(sensor.sigma_z(np.where(z > 0, z, 1.0)))
        if isinstance(sensor, TimeOfFlight):  # documented: noise grows on dark (low-IR) surfaces
            ir = result.albedo.astype(np.float64) @ np.asarray(sensor.ir_weights)
            sigma = sigma * np.minimum(np.sqrt(sensor.reference_reflectance / np.maximum(ir, 1e-6)), 4.0)
        bias, jvar, ok = _jitter_moments(z, sensor.lateral_sigma_px)
        ok &= (noisy > 0) & (jvar <= 3 * sigma**2)
        ok &= (z > sensor.min_range_m + 5 * sigma) & (z < sensor.max_range_m - 5 * sigma)
        for dy in range(-2, 3):  # away from depth edges (the sensor's own edge criterion)
            for dx in range(-2, 3):
                ok &= np.abs(np.roll(z, (dy, dx), axis=(0, 1)) - z) <= sensor.edge_jump_ratio * z
        err2.append((noisy - z - bias)[ok] ** 2)
        jit.append(jvar[ok])
        sig2.append(sigma[ok] ** 2)
    e2, j, s2 = (np.concatenate(a) for a in (err2, jit, sig2))
    assert len(e2) >= 500
    axial = math.sqrt(e2.mean() - j.mean())
    stated = math.sqrt(s2.mean())
    assert axial == pytest.approx(stated, rel=0.2)


def test_noise_scales_sigma_z_and_zero_is_clean():
    for preset in CAMERA_PRESETS.values():
        doubled = scale_sensor(preset.sensor, 2.0)
        assert doubled is not None
        base = float(preset.sensor.sigma_z(1.0))
        # structured light's total σ includes the 1/8-px disparity steps, which do not scale
        tol = 0.06 if isinstance(preset.sensor, StructuredLight) else 1e-9
        assert float(doubled.sigma_z(1.0)) == pytest.approx(2 * base, rel=tol)
        assert scale_sensor(preset.sensor, 1.0) is preset.sensor
        assert scale_sensor(preset.sensor, 0.0) is None
    clean = render_frame("small-parts", noise=0, width=96)
    np.testing.assert_array_equal(clean.frame.depth, clean.depth_clean)
    noisy = render_frame("small-parts", noise=1, width=96)
    np.testing.assert_array_equal(noisy.depth_clean, clean.depth_clean)  # geometry does not depend on noise
    assert not np.array_equal(noisy.frame.depth, clean.frame.depth)
    assert not np.array_equal(noisy.frame.rgb, clean.frame.rgb)


def test_dark_tableware_drops_out_on_the_l515():
    """Paper 003: the L515 loses red and black tableware (the IR proxy of the sensor model)."""
    ratio = []
    for seed in range(3):
        result = render_frame("tableware", objects=["bowl_small", "bowl_medium"], occlusion=0.0, seed=seed, width=200)
        valid = {}
        for i, inst in enumerate(result.frame.gt):
            mask = result.instance == i
            if mask.sum() > 20:
                valid[inst.obj_id] = float((result.frame.depth[mask] > 0).mean())
        if len(valid) == 2:
            ratio.append(valid[1] / valid[2])  # dark red bowl_small vs white bowl_medium
    assert ratio and max(ratio) < 0.5


# --------------------------------------------------------------------------------------------
# Scenes: placement, extrinsics, masks
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_objects_rest_on_a_support_in_the_base_frame(name):
    synth = Synthesizer(name, seed=2, noise=0, width=160 if name == "small-parts" else 96)
    heights = {0.0, 0.42}  # the table / floor / line, and the shop shelf's board
    if name == "retail-boxes":
        heights = {0.0, 0.22}  # the shop table and the display shelf on its back
    for im_id in range(2):
        result = synth.render(0, im_id)
        frame = result.frame
        assert frame.base_from_cam is not None
        for inst in frame.gt:
            model = synth.models[inst.obj_id]
            base_from_obj = frame.base_from_cam @ inst.cam_from_obj
            z = _world_min_z(model, base_from_obj)
            if name == "small-parts" and result.labels["instances"][0] == "held":
                assert z > 0.2  # held in the gripper, well above the bench
                break
            if name == "cluttered-table":  # on the cloth, which sags up to 3.5 cm and is creased ±6 mm
                assert -0.042 < z < 0.007, (model.name, z)
                continue
            assert min(abs(z - h) for h in heights) < 1e-9, (model.name, z)
        assert any(inst.visib_fract > 0 for inst in frame.gt)  # the camera sees the objects


def test_placements_do_not_interpenetrate():
    for name in ("chair-parts", "tableware", "tools-table"):
        synth = Synthesizer(name, seed=4, width=96, objects=6, occlusion=1.0)
        placed = synth.scene(0).layout.placements
        assert sum(p.annotated for p in placed) == 6
        for i, a in enumerate(placed):
            # each model's footprint lies in its circles
            xy = (a.model.vertices @ a.world_from_obj[:3, :3].T + a.world_from_obj[:3, 3])[:, :2]
            inside = np.linalg.norm(xy[:, None] - a.circles[None, :, :2], axis=-1) <= a.circles[None, :, 2] + 1e-9
            assert inside.any(axis=1).all()
            for b in placed[i + 1 :]:
                d = np.linalg.norm(a.circles[:, None, :2] - b.circles[None, :, :2], axis=-1)
                assert np.all(d >= a.circles[:, None, 2] + b.circles[None, :, 2])


@given(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), min_size=3, max_size=40), st.floats(0.01, 2.0))
@settings(max_examples=40, deadline=None)
def test_footprint_circles_cover_the_hull(points, stretch):
    pts = np.asarray(points) * [stretch, 1.0]
    if np.linalg.matrix_rank(pts - pts.mean(axis=0), tol=1e-6) < 2:
        return
    circles = footprint_circles(pts)
    hull = pts[ConvexHull(pts).vertices]
    rng = np.random.default_rng(0)
    sample = rng.uniform(pts.min(axis=0), pts.max(axis=0), (500, 2))
    sample = np.concatenate([sample[PolygonPath(hull).contains_points(sample)], hull])
    covered = np.linalg.norm(sample[:, None] - circles[None, :, :2], axis=-1) <= circles[None, :, 2] + 1e-9
    assert covered.any(axis=1).all()


def test_resting_poses_of_a_box_and_a_cup():
    box = ObjectModel.from_arrays(1, trimesh.creation.box((0.1, 0.2, 0.3)).vertices, trimesh.creation.box().faces)
    poses = resting_poses(box)
    assert len(poses) == 6
    assert sum(p.probability for p in poses) == pytest.approx(1.0)
    assert {p.kind for p in poses} == {"standing", "upside_down", "lying"}
    cup = get_object("cup_noodle")
    kinds = [p.kind for p in resting_poses(cup)]
    assert kinds.count("standing") == 1 and kinds.count("upside_down") == 1 and kinds.count("lying") > 10
    for p in resting_poses(cup):
        np.testing.assert_allclose(p.rotation @ p.rotation.T, np.eye(3), atol=1e-9)


def test_kinds_are_chosen_by_weight_whatever_their_drop_probability():
    # the screwdriver stands on its handle end with drop probability ~0.015: the scenes and the
    # RotationCNN's training crops must still stand it up as often as the kind weights say
    from posekit.datasets.synth.resting import choose_resting_pose
    from posekit.learn.rotation_data import RotationDataConfig, resting_rotation

    tool = get_object("tool_black")
    assert sum(p.probability for p in resting_poses(tool) if p.kind == "standing") < 0.05
    rng = np.random.default_rng(0)
    kinds = [choose_resting_pose(tool, rng, {"standing": 0.25, "lying": 0.75}).kind for _ in range(2000)]
    assert kinds.count("standing") / len(kinds) == pytest.approx(0.25, abs=0.03)
    assert "upside_down" not in kinds
    up = np.array(tool.annotations["up_axis"])
    # the crops' camera has a horizontal x axis (roll <= 8°): a standing tool's up axis is across it
    # (|x| < 0.15); a lying tool's, horizontal at a uniform yaw, is so 2·asin(0.15)/π ≈ 9.6 % of the time
    config, across = RotationDataConfig(), []
    for _ in range(1000):
        rot, _ = resting_rotation(tool, config, rng)
        across.append(abs((rot @ up)[0]) < 0.15)
    assert np.mean(across) == pytest.approx(0.25 + 0.75 * 0.096, abs=0.05)


def test_masks_and_visib_fract_under_occlusion(tmp_path):
    out = generate("chair-parts", tmp_path / "occ", frames=3, seed=3, occlusion=1.0, noise=0, width=WIDTH)
    ds = BopDataset(out)
    models = ds.models()
    fractions = []
    for key in ds.keys():
        frame = ds.frame(key)
        rows = ds.gt_raw(key)
        assert rows is not None
        for inst, row in zip(frame.gt, rows, strict=True):
            full = render_depth(models[inst.obj_id], inst.cam_from_obj, frame.intrinsics) > 0
            visible = inst.mask_visib
            assert not np.any(visible & ~full)  # visible ⊆ unoccluded silhouette (± silhouette pixels)
            expected = visible.sum() / full.sum() if full.any() else 0.0
            assert inst.visib_fract == pytest.approx(expected, abs=0.02)
            assert row["px_count_visib"] == int(visible.sum())
            fractions.append(inst.visib_fract)
    assert min(fractions) < 0.95  # clutter and occluders hide parts of the objects
    assert all(0.0 <= f <= 1.0 for f in fractions)
    # the targets list instances at least 10 % visible
    targets = ds.targets()
    assert targets is not None
    n_visible = sum(f >= 0.1 for f in fractions)
    assert sum(t["inst_count"] for t in targets) == n_visible
    # no occlusion: no clutter and no occluder
    clean = Synthesizer("chair-parts", seed=3, occlusion=0.0, width=64)
    assert all(p.annotated for p in clean.scene(0).layout.placements)


def test_user_meshes_are_added(tmp_path):
    mesh_path = tmp_path / "widget.ply"
    trimesh.creation.box((60.0, 40.0, 25.0)).export(mesh_path)  # millimetres on disk
    out = generate("tableware", tmp_path / "user", frames=2, objects=2, meshes=[mesh_path], noise=0, width=96)
    ds = BopDataset(out)
    models = ds.models()
    user_id = max(models)
    assert user_id == len(SCENARIOS["tableware"].objects) + 1
    np.testing.assert_allclose(np.sort(models[user_id].bbox_size), [0.025, 0.04, 0.06], atol=1e-6)
    for key in ds.keys():
        frame = ds.frame(key)
        assert sum(inst.obj_id == user_id for inst in frame.gt) == 1
        assert len(frame.gt) == 3
    info = json.loads((out / "synth_info.json").read_text())
    assert info["meshes"] == ["widget.ply"] and info["models"][str(user_id)] == "widget"


def test_objects_by_name():
    result = render_frame("tools-table", objects=["tool_black", "brake_plate"], width=96, noise=0)
    assert sorted(inst.obj_id for inst in result.frame.gt) == [1, 2]


# --------------------------------------------------------------------------------------------
# Paper 002: Table 2
# --------------------------------------------------------------------------------------------


def test_brake_plate_poses_follow_table2():
    synth = Synthesizer("brake-plates", seed=1, noise=0, width=128)
    for im_id, (name, (_, angles_deg)) in enumerate(BRAKE_TABLE2.items()):
        result = synth.render(0, im_id)
        assert result.labels["poses"] == [name]
        frame = result.frame
        (inst,) = frame.gt
        base_from_obj = frame.base_from_cam @ inst.cam_from_obj
        np.testing.assert_allclose(se3.euler_xyz_deg(base_from_obj[:3, :3]), angles_deg, atol=1e-9)
        assert _world_min_z(synth.models[1], base_from_obj) == pytest.approx(0.0, abs=1e-12)  # rests on the line
        # the camera hangs 750 mm above the line, looking straight down
        base_from_cam = frame.base_from_cam
        assert base_from_cam[2, 3] == pytest.approx(0.750, abs=1e-9)
        assert base_from_cam[:3, 2] @ [0.0, 0.0, -1.0] > math.cos(math.radians(2))
    assert synth.intrinsics.fx == pytest.approx(get_preset("d435").intrinsics.fx * 128 / 1280)
    # the native size is the paper's 1280 × 720 D435 stream
    assert Synthesizer("brake-plates").intrinsics.width == 1280


# --------------------------------------------------------------------------------------------
# Output files and determinism
# --------------------------------------------------------------------------------------------


def _hashes(root) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_same_seed_gives_the_same_bytes(tmp_path):
    kwargs = {"scenes": 2, "frames": 2, "occlusion": 0.6, "width": 80}
    a = _hashes(generate("tools-table", tmp_path / "a", seed=7, **kwargs))
    b = _hashes(generate("tools-table", tmp_path / "b", seed=7, **kwargs))
    assert a == b
    for part in ("models/models_info.json", "test/000001/rgb/000001.png", "test/000000/depth/000000.png"):
        assert part in a
    assert {"test_targets_bop19.json", "camera.json", "synth_info.json", "test/000000/scene_gt_info.json"} <= set(a)
    c = _hashes(generate("tools-table", tmp_path / "c", seed=8, **kwargs))
    assert c["test/000000/rgb/000000.png"] != a["test/000000/rgb/000000.png"]
    # regenerating into the same folder replaces the previous dataset
    again = _hashes(generate("tools-table", tmp_path / "a", seed=7, **kwargs))
    assert again == a


def test_scenes_split_across_workers_write_the_same_bytes(tmp_path):
    """What each worker process of ``generate(workers=n)`` does: whole scenes, in any order."""
    kwargs = {"scenes": 2, "frames": 1, "width": 48, "seed": 2}
    one = generate("brake-plates", tmp_path / "one", **kwargs)
    settings = {"scenario": "brake-plates", "seed": 2, "width": 48}
    split = tmp_path / "split"
    for scene_ids in ([1], [0]):  # two "workers", the second scene first
        _write_scenes(settings, str(split), scene_ids, 1)
    for part in ("test/000000", "test/000001"):
        a, b = _hashes(one / part), _hashes(split / part)
        assert a == b and "rgb/000000.png" in a


def test_a_frame_does_not_depend_on_the_frames_before_it():
    first = Synthesizer("retail-fallen", seed=9, width=64).render(1, 2)
    synth = Synthesizer("retail-fallen", seed=9, width=64)
    synth.render(0, 0)
    synth.render(1, 0)
    later = synth.render(1, 2)
    np.testing.assert_array_equal(first.frame.rgb, later.frame.rgb)
    np.testing.assert_array_equal(first.frame.depth, later.frame.depth)


def test_bop_files(tmp_path):
    calls = []
    out = generate("small-parts", tmp_path / "bop", frames=2, width=96, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(1, 2), (2, 2)]
    camera = json.loads((out / "camera.json").read_text())
    assert camera["width"] == 96 and camera["depth_scale"] == DEPTH_SCALE_MM
    scene_camera = json.loads((out / "test" / "000000" / "scene_camera.json").read_text())
    assert set(scene_camera["0"]) == {"cam_K", "depth_scale", "cam_R_w2c", "cam_t_w2c"}
    info = json.loads((out / "models" / "models_info.json").read_text())
    assert "posekit" in info["1"] and "material" in info["1"]["posekit"]
    assert len(info["1"]["symmetries_discrete"]) >= 1  # screws and bits
    ds = BopDataset(out)
    assert len(ds) == 2 and ds.frame(ds.keys()[0]).rgb.dtype == np.uint8


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"scenario": "retail"}, "unknown; known: retail-fallen, tools-table"),
        ({"objects": ["cup_noodle", "spoon"]}, "'spoon' is not in the library"),
        ({"objects": 0}, "objects: expected a count"),
        ({"objects": "cup_noodle"}, "objects: expected a count or a list"),
        ({"noise": -1.0}, "noise: expected a number ≥ 0"),
        ({"noise": float("nan")}, "noise"),
        ({"noise": True}, "noise"),
        ({"occlusion": 1.5}, r"occlusion: expected a number in \[0, 1\]"),
        ({"width": 4}, "width: expected an integer ≥ 8"),
        ({"seed": -1}, "seed"),
        ({"scenes": 0}, "scenes: expected an integer ≥ 1"),
        ({"frames": 1.5}, "frames"),
        ({"meshes": ["/nonexistent/part.ply"]}, "not found"),
    ],
)
def test_bad_arguments_raise_input_error(tmp_path, kwargs, match):
    args = {"scenario": "tools-table", "out_dir": tmp_path / "x", "frames": 1, "width": 32, **kwargs}
    with pytest.raises(InputError, match=match):
        generate(args.pop("scenario"), args.pop("out_dir"), **args)


def test_refuses_a_foreign_non_empty_folder(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        generate("tools-table", tmp_path, frames=1, width=32)
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_scenarios_and_presets():
    presets = {s.name: s.preset for s in SCENARIOS.values()}
    assert presets["brake-plates"] == "d435" and presets["tableware"] == "l515"
    assert presets["chair-parts"] == "kinect-v1" and presets["retail-fallen"] == "carmine-1.09"
    assert {s.paper for s in SCENARIOS.values()} == {"000", "001", "002", "003", "004"}
    assert get_scenario("tableware") is SCENARIOS["tableware"]
    intr = scaled_intrinsics(get_preset("kinect-v1").intrinsics, 320, 200)
    assert (intr.width, intr.height) == (320, 200) and intr.fx == pytest.approx(572.4114 / 2)


# --------------------------------------------------------------------------------------------
# textured user meshes
# --------------------------------------------------------------------------------------------


def test_a_textured_user_mesh_is_rendered_with_its_texture(tmp_path):
    write_ply(tmp_path / "box.ply")
    write_texture(tmp_path / "box.png")
    synth = Synthesizer(
        "retail-fallen", seed=1, noise=0, width=160, objects=1, occlusion=0.0, meshes=[tmp_path / "box.ply"]
    )
    model = synth.models[max(synth.models)]
    assert model.texture is not None and model.name == "box"
    result = synth.render(0, 0)
    (gt,) = [g for g in result.frame.gt if g.obj_id == model.obj_id]
    assert gt.mask_visib.sum() > 100
    albedo = np.rint(result.albedo[gt.mask_visib] * 255)
    # the label's two colours, each on a good part of the box (a vertex-colour box would be one blend)
    for colour in (COLOR_A, COLOR_B):
        assert np.all(albedo == colour, axis=1).mean() > 0.2
    # and written as a textured BOP model
    root = generate("retail-fallen", tmp_path / "bop", frames=1, seed=1, width=96, meshes=[tmp_path / "box.ply"])
    written = BopDataset(root).models()[model.obj_id]
    np.testing.assert_array_equal(written.texture, model.texture)


def test_retail_boxes_stand_in_touching_groups_on_the_table_and_the_shelf():
    from posekit.datasets.synth.resting import _hull_xy
    from posekit.datasets.synth.touching import polygons_overlap

    for seed in (0, 1):
        placed = Synthesizer("retail-boxes", seed=seed, width=96).scene(0).layout.placements
        groups: dict[str, list[np.ndarray]] = {}
        for p in placed:
            if p.annotated:
                hull = _hull_xy(p.model.vertices @ p.world_from_obj[:3, :3].T + p.world_from_obj[:3, 3])
                groups.setdefault(p.label, []).append(hull)
        assert set(groups) == {"on_shelf", "on_table"}
        for hulls in groups.values():
            for i, a in enumerate(hulls):
                others = hulls[:i] + hulls[i + 1 :]
                assert not any(polygons_overlap(a, b, -1e-6) for b in others)  # no interpenetration
                if others:  # each touches a neighbour: within 2 mm (and a little for the hull's rounding)
                    assert any(polygons_overlap(a, b, 0.0025) for b in others)
