"""PAPE (paper 004): kernels against their formulas, the confidence rate, view sets, search and the two stages."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from posekit import modelcache
from posekit.datasets.objects import get_object
from posekit.datasets.synth.synthesizer import Synthesizer
from posekit.errors import ConfigError, InputError
from posekit.features import pape_coarse, pape_model, pape_search, pape_views
from posekit.features.pape import (
    confidence_rate,
    depth_kernel,
    edge_features,
    feature_weight,
    hue_kernel,
    orientation_kernel,
)
from posekit.plugins.detectors.ground_truth import GroundTruthDetector
from posekit.plugins.detectors.pape import PapeDetector
from posekit.plugins.estimators.pape import PapeEstimator

FAST = {"azimuth_step_deg": 15.0, "elevation_step_deg": 15.0}
FAST_GRID = pape_views.ViewGrid(azimuth_step_deg=30.0, elevation_step_deg=30.0, coarse_every=1)


def _centre_error(model, a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm((a[:3, :3] - b[:3, :3]) @ model.center + a[:3, 3] - b[:3, 3]))


def test_orientation_kernel_is_von_mises_on_the_half_circle() -> None:
    kappa = 3.0
    assert orientation_kernel(0.2, 0.2 + math.pi, kappa) == pytest.approx(1.0)  # θ and θ + π are one orientation
    assert orientation_kernel(0.0, math.pi / 2, kappa) == pytest.approx(math.exp(-2 * kappa))
    d = np.linspace(-1.0, 1.0, 7)
    np.testing.assert_allclose(orientation_kernel(d, 0.0, kappa), np.exp(kappa * (np.cos(2 * d) - 1)))


def test_depth_and_hue_kernels() -> None:
    np.testing.assert_allclose(depth_kernel(1.00, 1.03, 0.03, 0.3), math.exp(-0.5))
    assert depth_kernel(np.nan, 1.0, 0.03, 0.3) == pytest.approx(0.3)  # C₃ without depth
    assert hue_kernel(0.98, 0.02, 2.0, 0.5) == pytest.approx(hue_kernel(0.0, 0.04, 2.0, 0.5))  # hue wraps
    assert hue_kernel(0.1, np.nan, 2.0, 0.5) == pytest.approx(0.5)  # C₅ for grey
    assert feature_weight(64, 0.125) == pytest.approx(64**-0.125)
    assert feature_weight(0, 1.0) == 0.0


def test_confidence_rate_is_a_product_of_logistics() -> None:
    c, g = np.array([0.4, 0.5]), np.array([-10.0, -4.0])
    y = np.array([[0.4, 0.5], [0.2, 0.9], [np.nan, 0.5]])
    want = [0.25, 1 / (1 + math.exp(-10 * (0.4 - 0.2))) / (1 + math.exp(-4 * (0.5 - 0.9))), 0.5]
    np.testing.assert_allclose(confidence_rate(y, c, g), want)
    # a larger distance never raises the confidence
    ys = np.stack([np.linspace(0, 1, 11), np.full(11, 0.3)], axis=1)
    assert np.all(np.diff(confidence_rate(ys, c, g)) < 0)


def test_edge_features_of_a_rectangle_have_its_orientations() -> None:
    img = np.zeros((120, 160, 3), np.uint8)
    cv2.rectangle(img, (40, 30), (120, 90), (200, 180, 60), -1)
    feats = edge_features(img, np.full((120, 160), 1.5, np.float32))
    top = np.abs(feats.points[:, 1] - 30) < 2
    left = np.abs(feats.points[:, 0] - 40) < 2
    assert top.sum() > 40 and left.sum() > 30
    horizontal = np.minimum(feats.orientation[top & ~left], math.pi - feats.orientation[top & ~left])
    assert np.median(horizontal) < math.radians(5)
    assert np.median(np.abs(feats.orientation[left & ~top] - math.pi / 2)) < math.radians(5)
    np.testing.assert_allclose(feats.depth_m, 1.5)
    assert np.nanmedian(feats.hue) == pytest.approx(
        cv2.cvtColor(img[60:61, 80:81], cv2.COLOR_RGB2HSV_FULL)[0, 0, 0] / 256, abs=0.02
    )


def test_look_at_rotation_is_upright_and_defined_at_the_top() -> None:
    for az, el in ((0.3, 0.0), (2.0, 0.7), (4.0, math.pi / 2)):
        R = pape_views.look_at_rotation(az, el)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        cam = -R.T @ np.array([0.0, 0.0, 1.0])  # the camera's position direction
        assert math.asin(cam[2]) == pytest.approx(el, abs=1e-9)
        assert R[0, 2] == pytest.approx(0.0, abs=1e-12)  # image x stays horizontal


def test_view_set_round_trip_and_bad_meshes() -> None:
    model = get_object("board_wide", 5)
    views = pape_views.render_views(model, FAST_GRID)
    assert len(views) > 10 and views.count.min() > 20
    again = pape_views.ViewSet.from_arrays(views.to_arrays())
    np.testing.assert_array_equal(again.points, views.points)
    assert again.distance_m == views.distance_m
    with pytest.raises(InputError, match="no faces"):
        pape_views.render_views(dataclasses.replace(model, faces=np.zeros((0, 3), np.int64)), FAST_GRID)


@pytest.fixture(scope="module")
def rendered_view():
    """A chair-back training view rendered farther away and off-centre: (model, views, pose, rgb, depth, intr)."""
    from posekit.datasets.shaded import shade_render, shot_lights
    from posekit.datasets.textures import sensor_rgb
    from posekit.geometry.render import ModelRenderer
    from posekit.types import CameraIntrinsics

    model = get_object("chair_back", 3)
    views = pape_views.render_views(model, FAST_GRID)
    intr = CameraIntrinsics(fx=572.0, fy=572.0, cx=319.5, cy=239.5, width=640, height=480)
    v = int(np.flatnonzero((views.elevation_deg == 60) & (views.rest == 0))[2])
    pose = views.cam_from_obj[v].copy()
    pose[:3, 3] += np.array([0.1, -0.05, 0.5])
    out = ModelRenderer().render_scene(intr, [(model, pose)], uvs=True)
    lights, ambient = shot_lights(None, False)
    rgb = sensor_rgb(shade_render(model, out, intr, pose[:3, :3], lights, ambient), np.random.default_rng(0), noise=0.0)
    depth = np.where(out.depth > 0, out.depth, 3.0).astype(np.float32)
    return model, views, pose, rgb, depth, intr


def test_search_recovers_a_rendered_view(rendered_view) -> None:
    """The rendered view is found at its view, scale and place."""
    model, views, pose, rgb, depth, intr = rendered_view
    settings = pape_search.SearchSettings(candidates=6)
    scene = pape_search.prepare_scene(rgb, depth, intr, settings, np.random.default_rng(0))
    best = pape_search.search_object(scene, views, settings)[0]
    found = pape_search.hypothesis_pose(scene, views, best, model.center)
    assert _centre_error(model, found, pose) < 0.01
    cos = (np.trace(found[:3, :3].T @ pose[:3, :3]) - 1) / 2
    assert math.degrees(math.acos(np.clip(cos, -1, 1))) < 8.0
    assert best.confidence > 0.8


def test_min_confidence_leaves_out_exactly_the_hypotheses_below_it(rendered_view) -> None:
    """The cues stop early only for hypotheses that stay below the threshold: the others are untouched."""
    _, views, _, rgb, depth, intr = rendered_view
    settings = pape_search.SearchSettings(candidates=6)
    scene = pape_search.prepare_scene(rgb, depth, intr, settings, np.random.default_rng(0))
    every = pape_search.search_object(scene, views, settings)
    kept = pape_search.search_object(scene, views, settings, min_confidence=0.5)
    assert 0 < len(kept) < len(every)
    above = [h for h in every if h.confidence >= 0.5]
    assert [(h.view, h.alpha, h.scale, h.confidence, h.distance_m) for h in kept] == [
        (h.view, h.alpha, h.scale, h.confidence, h.distance_m) for h in above
    ]
    for a, b in zip(kept, above, strict=True):
        np.testing.assert_array_equal(a.cues, b.cues)


def _exhaustive_refine(scene, views, hyp, settings):
    """The precision search without the preemptive pass: every grid cell scored on all points."""
    reach = (1.5 * views.azimuth_step_deg, 1.5 * views.elevation_step_deg)
    d_alpha, d_sc, d_t = (
        math.radians(0.5 * settings.alpha_step_deg),
        0.5 * settings.scale_step,
        0.75 * settings.vote_cell_px,
    )
    step3 = np.array([-1.0, 0.0, 1.0])
    shifts = np.stack(np.meshgrid(step3, step3, indexing="ij"), axis=-1).reshape(-1, 2)
    best = hyp
    for _ in range(settings.refine_rounds):
        cand = pape_search._neighbours(views, best.view, reach)
        alpha = best.alpha + d_alpha * step3
        scale = np.clip(best.scale + d_sc * step3, *settings.scale)
        centre = best.center_px[None] + d_t * shifts
        scores = pape_search.grid_scores(scene, views, cand, alpha, scale, centre, settings)
        vi, ai, si, ti = np.unravel_index(int(np.argmax(scores)), scores.shape)
        best = pape_search.Hypothesis(int(cand[vi]), alpha[ai], scale[si], centre[ti], scores[vi, ai, si, ti])
        reach = (views.azimuth_step_deg, views.elevation_step_deg)
        d_alpha, d_sc, d_t = 0.5 * d_alpha, 0.5 * d_sc, 0.5 * d_t
    return best


def test_preemptive_pass_off_is_the_exhaustive_precision_search(rendered_view) -> None:
    """K = 0 or M = 0 gives exactly the exhaustive search; with the pass on, the kept cells are scored exactly."""
    _, views, _, rgb, depth, intr = rendered_view
    settings = pape_search.SearchSettings(candidates=6)
    scene = pape_search.prepare_scene(rgb, depth, intr, settings, np.random.default_rng(0))
    peaks = pape_coarse.coarse_search(scene, views, settings, np.flatnonzero(views.coarse))
    hyps = [pape_search.Hypothesis(v, a, sc, np.array([x, y]), score) for score, v, a, sc, x, y in peaks]
    assert len(hyps) == 6
    for off in ({"preempt_points": 0}, {"preempt_cells": 0}):
        plain = dataclasses.replace(settings, **off)
        for h in hyps:
            got, want = pape_search._refine(scene, views, h, plain), _exhaustive_refine(scene, views, h, plain)
            assert (got.view, got.alpha, got.scale, got.score) == (want.view, want.alpha, want.scale, want.score)
            np.testing.assert_array_equal(got.center_px, want.center_px)
    # with the pass on, a grid's chosen cell is the best of its M cells on all points, scored as the grid would be
    h = hyps[0]
    cand = pape_search._neighbours(views, h.view, (views.azimuth_step_deg, views.elevation_step_deg))
    step3 = np.array([-1.0, 0.0, 1.0])
    grid = (cand, h.alpha + 0.1 * step3, h.scale + 0.05 * step3, h.center_px[None] + 3.0 * np.stack([step3, step3], 1))
    full = pape_search.grid_scores(scene, views, *grid, settings)
    first = pape_search.grid_scores(scene, views, *grid, settings, points=settings.preempt_points)
    for m in (1, 5, full.size - 1):
        cell, score = pape_search._best_cell(scene, views, grid, dataclasses.replace(settings, preempt_cells=m))
        kept = np.argsort(-first.ravel(), kind="stable")[:m]
        assert np.ravel_multi_index(cell, full.shape) == kept[np.argmax(full.ravel()[kept])]
        assert score == pytest.approx(full[cell], rel=1e-9)


@pytest.fixture(scope="module")
def two_parts():
    synth = Synthesizer("chair-parts", seed=2, objects=["board_wide", "chair_leg"])
    return synth.render(0, 0).frame, synth.models


def test_detector_finds_and_poses_the_parts(two_parts) -> None:
    frame, models = two_parts
    dets = PapeDetector(FAST).detect(frame=frame, models=models)
    assert sorted(d.obj_id for d in dets) == sorted(g.obj_id for g in frame.gt)
    for det in dets:
        gt = next(g for g in frame.gt if g.obj_id == det.obj_id)
        box, ref = det.bbox_xyxy, gt.bbox_visib_xyxy
        inter = max(0, min(box[2], ref[2]) - max(box[0], ref[0])) * max(0, min(box[3], ref[3]) - max(box[1], ref[1]))
        union = np.prod(box[2:] - box[:2]) + np.prod(ref[2:] - ref[:2]) - inter
        assert inter / union > 0.8
        assert det.score >= 0.5 and det.mask is not None and det.mask[gt.mask_visib].mean() > 0.8
        assert _centre_error(models[det.obj_id], np.asarray(det.extra["cam_from_obj"]), gt.cam_from_obj) < 0.02
    poses = PapeEstimator(FAST).estimate(frame=frame, detections=dets, models=models)
    assert [p.obj_id for p in poses] == [d.obj_id for d in dets]


def test_estimator_searches_inside_oracle_boxes(two_parts) -> None:
    frame, models = two_parts
    boxes = GroundTruthDetector().detect(frame=frame, models=models)
    poses = PapeEstimator(FAST).estimate(frame=frame, detections=boxes, models=models)
    assert len(poses) == len(boxes)
    for pose in poses:
        gt = next(g for g in frame.gt if g.obj_id == pose.obj_id)
        assert _centre_error(models[pose.obj_id], pose.cam_from_obj, gt.cam_from_obj) < 0.02


def test_no_detection_without_the_part() -> None:
    synth = Synthesizer("chair-parts", seed=4, objects=["chair_back"])
    frame = synth.render(0, 0).frame
    other = {9: get_object("board_long", 9)}  # a part that is not in the scene
    assert PapeDetector(FAST).detect(frame=frame, models=other) == []


def test_trained_folder_is_checked_against_the_mesh(tmp_path) -> None:
    model = get_object("board_wide", 1)
    pape_model.write_view_sets({1: model}, tmp_path, FAST_GRID)
    params = PapeDetector.Params(model_path=str(tmp_path))
    loaded = pape_model.load_view_sets({1: model}, params)
    assert len(loaded[1]) > 10
    other = get_object("chair_seat", 1)
    with pytest.raises(ConfigError, match="another mesh"):
        pape_model.load_view_sets({1: other}, params)
    with pytest.raises(ConfigError, match=r"obj_000002\.npz"):
        pape_model.load_view_sets({2: get_object("chair_leg", 2)}, params)


def test_views_are_cached_by_mesh_content(monkeypatch) -> None:
    calls = []
    real = pape_model.render_views

    def counting(model, grid, **kw):
        calls.append(model.name)
        return real(model, grid, **kw)

    monkeypatch.setattr(pape_model, "render_views", counting)
    monkeypatch.setattr(modelcache, "_PERSISTENT", {})
    params = PapeDetector.Params(azimuth_step_deg=45.0, elevation_step_deg=45.0)
    pape_model.load_view_sets({1: get_object("board_long", 1)}, params)
    pape_model.load_view_sets({3: get_object("board_long", 3)}, params)  # another load, same mesh
    assert calls == ["board_long"]
    monkeypatch.setattr(modelcache, "_PERSISTENT", {})  # memory gone: the disk entry is read back
    pape_model.load_view_sets({1: get_object("board_long", 1)}, params)
    assert calls == ["board_long"]
    pape_model.load_view_sets({1: get_object("board_wide", 1)}, params)
    assert calls == ["board_long", "board_wide"]


def test_cli_train_pape_writes_a_folder_the_stages_read(capsys, tmp_path) -> None:
    """``posekit train pape`` renders a folder of meshes; its folder is what ``model_path`` reads."""
    import trimesh

    from posekit import load_models
    from posekit.cli import main

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    trimesh.creation.box((0.20, 0.10, 0.02)).export(meshes / "plate.ply")
    out = tmp_path / "pape"
    assert main(["train", "pape", "--models", str(meshes), "--out", str(out)]) == 0
    assert (out / "model.json").is_file() and (out / "obj_000001.npz").is_file()
    assert "obj_000001.npz" in capsys.readouterr().out
    models = load_models(meshes)
    views = pape_model.load_view_sets(models, PapeDetector.Params(model_path=str(out)))
    assert len(views[1]) > 100
