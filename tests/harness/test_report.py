"""report.md / report.html / plots from a tiny BOP dataset and fake prediction records."""

from __future__ import annotations

import html
import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from textured import COLOR_A, COLOR_B, textured_box

from posekit.datasets.albedo import render_albedo
from posekit.datasets.bop import BopDataset, BopWriter
from posekit.datasets.models import write_models
from posekit.geometry.render import render_instance_masks
from posekit.geometry.se3 import axis_angle_to_matrix, from_euler_xyz_deg, make_transform
from posekit.harness.evaluate import evaluate_pipeline, load_eval_images
from posekit.harness.report import draw_overlay, pareto_front, write_reports
from posekit.harness.report.overlays import Panel, overlay_figure
from posekit.metrics.recall import EvalResult
from posekit.testing import default_scene
from posekit.types import CameraIntrinsics, Frame, FrameId, ObjectModel

VSD_REASON = "VSD switched off for this test pipeline"


def write_dataset(root: Path, *, width: int = 160, height: int = 120, n_frames: int = 3) -> BopDataset:
    """Scene 0: ``n_frames`` RGB-D frames of the contract box; scene 1: one depth-only frame."""
    scenes = [default_scene(width=width, height=height, im_id=i) for i in range(n_frames)]
    write_models(scenes[0].models, root / "models")
    with BopWriter(root) as writer:
        for scene in scenes:
            writer.write_frame(scene.frame)
        writer.write_frame(replace(scenes[0].frame, rgb=None, frame_id=FrameId(1, 0)))
        writer.write_targets()
    return BopDataset(root)


def offset_pose(cam_from_obj: np.ndarray, shift_mm: float, angle_deg: float) -> list[list[float]]:
    """The pose moved by ``shift_mm`` along (1, -1, 1)/√3 and turned by ``angle_deg`` about an oblique axis."""
    out = np.array(cam_from_obj, dtype=float)
    axis = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    out[:3, :3] = axis_angle_to_matrix(axis * np.deg2rad(angle_deg)) @ out[:3, :3]
    out[:3, 3] += shift_mm * 1e-3 * np.array([1.0, -1.0, 1.0]) / np.sqrt(3.0)
    return out.tolist()


def grasp_at(cam_from_obj: np.ndarray, width: float = 0.04) -> dict[str, Any]:
    """A parallel grasp at the object's centre, approaching along the camera's +z."""
    cam_from_gripper = np.eye(4)
    cam_from_gripper[:3, 3] = np.asarray(cam_from_obj)[:3, 3]
    pre = cam_from_gripper.copy()
    pre[2, 3] -= 0.1
    return {
        "obj_id": 1,
        "kind": "parallel",
        "score": 0.8,
        "width": width,
        "approach": [0.0, 0.0, 1.0],
        "cam_from_gripper": cam_from_gripper.tolist(),
        "pre_grasp_cam_from_gripper": pre.tolist(),
    }


def record(
    key: FrameId,
    poses: list[Any],
    *,
    grasps: list[Any] = (),
    errors: dict[str, str] | None = None,
    ms: float = 20.0,
    bbox: list[float] = (40.0, 30.0, 100.0, 90.0),
) -> dict[str, Any]:
    """One predictions.jsonl record (as FrameResult.to_record writes it)."""
    return {
        "scene_id": key.scene_id,
        "im_id": key.im_id,
        "detections": [{"obj_id": 1, "label": None, "score": 0.9, "bbox_xyxy": list(bbox)}],
        "poses": [{"obj_id": 1, "score": 0.9, "cam_from_obj": p, "diagnostics": {}} for p in poses],
        "grasps": list(grasps),
        "node_seconds": {"detect": 0.1 * ms * 1e-3, "estimate": 0.7 * ms * 1e-3, "grasp": 0.1 * ms * 1e-3},
        "seconds": ms * 1e-3,
        "errors": dict(errors or {}),
    }


def fake_bench(dataset: BopDataset) -> dict[str, Any]:
    """Records, metrics and evaluations of two pipelines: "good" and "bad" (errors, a null metric)."""
    keys = dataset.keys()
    gt0 = {k: dataset.frame(k, load_masks=False).gt[0] for k in keys}
    gts = {k: g.cam_from_obj for k, g in gt0.items()}
    records = {
        "good": [
            record(k, [offset_pose(gts[k], 2.0, 1.0)], grasps=[grasp_at(gts[k])], ms=12.0, bbox=gt0[k].bbox_visib_xyxy)
            for k in keys
        ],
        "bad": [
            record(keys[0], [], errors={"estimate": "InputError: depth: all zero in the detection box"}, ms=30.0),
            record(keys[1], [offset_pose(gts[keys[1]], 45.0, 30.0)], ms=60.0),
            record(keys[2], [offset_pose(gts[keys[2]], 8.0, 4.0)], ms=50.0),
            record(keys[3], [offset_pose(gts[keys[3]], 25.0, 10.0)], ms=40.0),
        ],
    }
    models = dataset.models()
    images = load_eval_images(dataset, keys)
    metrics: dict[str, Any] = {"dataset": "tiny", "split": "test", "frames": len(keys), "pipelines": {}}
    evaluations = {}
    for name, recs in records.items():
        entry, result = evaluate_pipeline(recs, images, models, targets=dataset.targets())
        metrics["pipelines"][name] = entry
        evaluations[name] = result
    bad = metrics["pipelines"]["bad"]
    bad["AR_VSD"] = bad["AR"] = None  # as evaluate_pipeline reports a metric it cannot compute
    bad["reasons"].update(ar_vsd=VSD_REASON, ar="AR needs ar_vsd")
    return {"metrics": metrics, "evaluations": evaluations, "records": records, "models": models}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[BopDataset, dict[str, Any]]:
    dataset = write_dataset(tmp_path_factory.mktemp("tiny-bop"))
    return dataset, fake_bench(dataset)


def assert_self_contained(text: str) -> list[str]:
    """No external reference in the HTML; returns the <img> tags (all data URIs)."""
    low = text.lower()
    for bad in ('src="http', "src='http", 'href="http', "<script", "<link", "url(http", "@import"):
        assert bad not in low, bad
    imgs = re.findall(r"<img\b[^>]*>", text)
    for tag in imgs:
        assert re.search(r'src="data:image/(png|jpeg);base64,[A-Za-z0-9+/=]+"', tag), tag[:80]
    return imgs


def summary_rows(md: str) -> dict[str, list[str]]:
    """Pipeline -> cells of the Markdown summary table."""
    section = md.split("## Summary", 1)[1].split("\n## ", 1)[0]
    lines = [ln for ln in section.splitlines() if ln.startswith("| ")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header[0] == "Pipeline" and "AR" in header
    rows = {}
    for line in lines[1:]:
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        rows[cells[0]] = dict(zip(header, cells, strict=True))
    return rows


def test_two_pipelines_report(tiny: tuple[BopDataset, dict[str, Any]], tmp_path: Path) -> None:
    dataset, bench = tiny
    paths = write_reports(tmp_path, dataset=dataset, **bench)
    md_path, html_path = tmp_path / "report.md", tmp_path / "report.html"
    assert paths[:2] == [md_path, html_path]
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)
    pngs = sorted((tmp_path / "plots").glob("*.png"))
    jpgs = sorted((tmp_path / "plots").glob("*.jpg"))
    assert sorted(paths[2:]) == sorted(pngs + jpgs)
    assert all(p.read_bytes()[:2] == b"\xff\xd8" for p in jpgs) and all(p.name.startswith("overlay_") for p in jpgs)

    md, page = md_path.read_text(), html_path.read_text()
    imgs = assert_self_contained(page)
    # accuracy/latency + 3 CDFs + per-object + stages + 3 sample frames + 1 worst set per pipeline
    n_expected = 1 + 3 + 1 + 1 + math.ceil(6 / 2) + 2
    assert len(imgs) == len(pngs) + len(jpgs) == n_expected
    assert len(jpgs) == 3 + 2  # the overlays
    for name in ("good", "bad"):
        assert name in page and name in md
    assert "Report problems" not in md, md.split("Report problems")[-1]

    rows = summary_rows(md)
    assert list(rows) == ["good", "bad"]
    good, bad = rows["good"], rows["bad"]
    assert good["AR"].strip("*").replace(".", "").isdigit()
    assert bad["AR_VSD"].startswith("– [") and bad["AR"].startswith("– [")
    assert good["Frames with errors"] == "0 of 4" and bad["Frames with errors"] == "1 of 4"
    assert VSD_REASON in md and VSD_REASON in page
    note = re.search(r"\[(\d+)\]", bad["AR_VSD"]).group(1)
    assert re.search(rf"^\[{note}\] {VSD_REASON}", md, re.M)
    # every null metric shows "–" with the reason metrics.json gives, never a number
    columns = {"AR": "AR", "AR_VSD": "AR_VSD", "add_s_recall": "ADD-S", "te_mm_median": "te median (mm)"}
    columns.update(grasp_success_rate="Grasp success", placement_success_rate="Placement success")
    n_null = 0
    for name, entry in bench["metrics"]["pipelines"].items():
        for key, header in columns.items():
            cell = rows[name][header]
            if entry.get(key) is None:
                n_null += 1
                why = entry["reasons"].get(key) or entry["reasons"].get(key.lower())
                num = re.fullmatch(r"– \[(\d+)\]", cell).group(1)
                assert re.search(rf"^\[{num}\] {re.escape(why)}", md, re.M), (name, key, why)
                assert html.escape(why) in page
            else:
                assert re.fullmatch(r"\**\d+\.\d+\**", cell), (name, key, cell)
    assert n_null >= 2
    for table_header in ("| Object | Pipeline |", "| Pipeline | detect | estimate | grasp | whole frame |"):
        assert table_header in md
    for stem in ("cdf_te", "cdf_re", "cdf_adds", "accuracy_latency", "per_object_ar", "stage_times"):
        assert f"](plots/{stem}.png)" in md
    errors = md.split("## Errors", 1)[1]
    assert "| bad | 000000/000000 | estimate | InputError: depth: all zero" in errors
    assert "000000/000000" in page.split("<h2>Errors</h2>", 1)[1]


def test_empty_pipeline_only(tiny: tuple[BopDataset, dict[str, Any]], tmp_path: Path) -> None:
    """One pipeline, no poses at all, every metric null: the report still renders, with reasons."""
    dataset, bench = tiny
    keys = dataset.keys()
    recs = [record(k, [], errors={"detect": "RuntimeError: boom"}) for k in keys]
    entry, result = evaluate_pipeline(recs, load_eval_images(dataset, keys), bench["models"])
    null_entry = {"errors": len(keys), "frames": len(keys), "reasons": {"AR": "nothing ran"}, "time_ms": {}}
    for metrics_entry, evaluation in ((entry, result), (null_entry, EvalResult())):
        metrics = {"dataset": "tiny", "split": "test", "frames": len(keys), "pipelines": {"empty": metrics_entry}}
        out = tmp_path / str(len(metrics_entry))
        paths = write_reports(
            out,
            metrics=metrics,
            evaluations={"empty": evaluation},
            records={"empty": recs},
            dataset=dataset,
            models=bench["models"],
            max_overlays=2,
        )
        md, page = paths[0].read_text(), paths[1].read_text()
        assert "Report problems" not in md
        assert len(assert_self_contained(page)) == len(paths) - 2
        row = summary_rows(md)["empty"]
        assert row["te median (mm)"].startswith("– [") and row["ms / object"].startswith("– [")
        assert row["AR"] == ("0.000" if evaluation is result else "– [1]")  # every target missed: 0, not null
        assert "RuntimeError: boom" in md
    assert "nothing ran" in md


def test_overlay_on_depth_when_rgb_is_missing(tiny: tuple[BopDataset, dict[str, Any]]) -> None:
    dataset, bench = tiny
    frame = dataset.frame(FrameId(1, 0))
    assert frame.rgb is None and frame.gt[0].mask_visib is not None
    gt = frame.gt[0].cam_from_obj
    drawn = draw_overlay(
        frame, bench["models"], poses=[{"obj_id": 1, "cam_from_obj": offset_pose(gt, 10.0, 5.0)}], grasps=[grasp_at(gt)]
    )
    image = drawn.image
    assert image.shape == (*frame.shape, 3) and image.dtype == np.uint8
    assert "no RGB: drawn on the depth" in drawn.notes
    grey = image[..., 0] == image[..., 2]
    assert len(np.unique(image[grey])) > 10  # the depth is visible (not a flat image)
    coloured = ~grey | (image[..., 0] != image[..., 1])
    assert 0 < coloured.mean() < 0.5  # contours and grasp drawn on a grey depth image
    x0, y0, x1, y1 = drawn.box
    ys, xs = np.nonzero(frame.gt[0].mask_visib)  # the box holds the GT silhouette
    assert x0 <= xs.min() and y0 <= ys.min() and x1 > xs.max() and y1 > ys.max()
    big = draw_overlay(frame, bench["models"], scale=2)  # small images are drawn enlarged
    assert big.image.shape == (2 * frame.shape[0], 2 * frame.shape[1], 3)
    assert abs(big.box[0] - 2 * x0) <= 2 and abs(big.box[3] - 2 * y1) <= 2


def test_pareto_front() -> None:
    points = {"fast": (1.0, 0.4), "slow_good": (10.0, 0.9), "dominated": (5.0, 0.3), "tie": (1.0, 0.4)}
    assert pareto_front(points) == ["fast", "tie", "slow_good"]
    assert pareto_front({}) == []


# --------------------------------------------------------------------------------------------
# What a robotics engineer reads: chosen grasps, readable axes and labels, names, ADD, failures
# --------------------------------------------------------------------------------------------


def test_overlay_draws_the_chosen_grasp_of_each_object(tiny: tuple[BopDataset, dict[str, Any]]) -> None:
    from posekit.harness.report import chosen_grasps

    dataset, bench = tiny
    frame = dataset.frame(FrameId(0, 0))
    gt = frame.gt[0].cam_from_obj
    grasps = []
    for obj_id, score, dx in ((1, 0.2, -0.01), (1, 0.9, 0.0), (1, 0.5, 0.01), (2, 0.3, 0.02), (2, 0.4, -0.02)):
        g = grasp_at(gt, width=0.03)
        g.update(obj_id=obj_id, score=score)
        g["cam_from_gripper"][0][3] += dx
        grasps.append(g)
    poses = [{"obj_id": 1, "cam_from_obj": offset_pose(gt, 2.0, 1.0)}]
    assert chosen_grasps(grasps, poses) == [1, 4]  # the best score of each object
    models = bench["models"]
    drawn = draw_overlay(frame, models, poses=poses, grasps=grasps, other_grasps="none", scale=4)
    assert drawn.chosen_grasps == [1, 4]
    only_best = draw_overlay(frame, models, poses=poses, grasps=[grasps[1], grasps[4]], other_grasps="none", scale=4)
    assert np.array_equal(drawn.image, only_best.image)  # the 3 other candidates are not drawn
    faint = draw_overlay(frame, models, poses=poses, grasps=grasps, scale=4)
    assert faint.chosen_grasps == [1, 4] and not np.array_equal(faint.image, drawn.image)
    # the chosen grasps are drawn in full on top: their pixels match the plain drawing there
    purple = np.all(only_best.image == np.array([204, 121, 167], dtype=np.uint8), axis=2)
    assert purple.sum() > 20 and np.array_equal(faint.image[purple], only_best.image[purple])
    # two instances of one object keep one grasp each (the nearest pose owns a grasp)
    far = np.array(gt, dtype=float)
    far[0, 3] += 0.2
    two = [*poses, {"obj_id": 1, "cam_from_obj": far.tolist()}]
    g_far = grasp_at(far, width=0.03)
    g_far["score"] = 0.1
    assert chosen_grasps([*grasps[:3], g_far], two) == [1, 3]


def test_cdf_uses_a_log_axis_when_errors_span_decades() -> None:
    from posekit.harness.report import error_cdf_figure

    rng = np.random.default_rng(0)
    colors = {"fine": "C0", "coarse": "C1", "flipped": "C2"}
    series = {
        "fine": (0.3 * (1 + 0.1 * rng.random(20)), 20),
        "coarse": (1.8 * (1 + 0.1 * rng.random(20)), 20),
        "flipped": (96.0 * (1 + 0.1 * rng.random(20)), 20),
    }
    fig = error_cdf_figure(series, title="re", xlabel="re (°)", colors=colors)
    ax = fig.axes[0]
    assert ax.get_xscale() == "log"
    lo, hi = ax.get_xlim()
    assert 0 < lo < 0.3 and hi > 96.0 * 1.1
    # 0.3° and 1.8° are far apart on the axis, not squashed against it
    fig.canvas.draw()
    px = ax.transData.transform([[0.33, 0.5], [1.98, 0.5]])[:, 0]
    assert px[1] - px[0] > 0.2 * ax.get_window_extent().width
    narrow = {"fine": series["fine"], "coarse": series["coarse"]}
    ax2 = error_cdf_figure(narrow, title="re", xlabel="re (°)", colors=colors).axes[0]
    assert ax2.get_xscale() == "linear" and ax2.get_xlim()[1] <= 1.1 * np.percentile(series["coarse"][0], 95) + 1e-9


def test_accuracy_latency_labels_do_not_overlap() -> None:
    from matplotlib.text import Text

    from posekit.harness.report import _palette, accuracy_latency_figure

    names = ["paper000_fibonacci_icp", "paper000_single_icp", "baseline_open3d_icp", "paper000_random_icp"]
    points = dict(zip(names, [(100.0, 0.90), (108.0, 0.905), (116.0, 0.90), (104.0, 0.89)], strict=True))
    fig = accuracy_latency_figure(points, colors=dict(zip(names, _palette(4), strict=True)))
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    labels = {t.get_text(): Text.get_window_extent(t, renderer) for t in ax.texts}
    assert set(labels) == set(names)
    boxes = list(labels.values())
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b), (a, b)
    marker_r = 4.0 * fig.dpi / 72  # the markers (s=70) are ~8 pt across
    axes_box = ax.get_window_extent(renderer)
    for lat, acc in points.values():
        x, y = ax.transData.transform((lat, acc))
        for box in boxes:
            assert not (
                box.x0 < x + marker_r and box.x1 > x - marker_r and box.y0 < y + marker_r and box.y1 > y - marker_r
            )
    for box in boxes:
        assert axes_box.x0 <= box.x0 and box.x1 <= axes_box.x1 and axes_box.y0 <= box.y0 and box.y1 <= axes_box.y1


def test_objects_are_named(tiny: tuple[BopDataset, dict[str, Any]], tmp_path: Path) -> None:
    import json
    import shutil

    from posekit.harness.report import object_label, object_names

    dataset, bench = tiny
    root = tmp_path / "named"
    shutil.copytree(dataset.root, root)
    (root / "synth_info.json").write_text(json.dumps({"models": {"1": "brake_plate"}}))
    named = BopDataset(root)
    models = named.models()
    assert models[1].name == "obj_000001"  # the BOP file stem says nothing
    assert object_names(models, named) == {1: "brake_plate"}
    assert object_label(1, object_names(models, named)) == "brake_plate (1)"
    annotated = {1: replace(models[1], annotations={**models[1].annotations, "name": "plate_A"})}
    assert object_names(annotated, named) == {1: "plate_A"}  # models_info's posekit name wins
    assert object_label(1, object_names(models)) == "obj 1"
    paths = write_reports(tmp_path / "out", dataset=named, max_overlays=2, **{**bench, "models": models})
    md, page = paths[0].read_text(), paths[1].read_text()
    assert "| brake_plate (1) | good |" in md and "<td>brake_plate (1)</td>" in page
    assert "obj_000001" not in md and "obj_000001" not in page


def test_add_note_only_for_symmetric_objects(tiny: tuple[BopDataset, dict[str, Any]], tmp_path: Path) -> None:
    dataset, bench = tiny
    plain = {1: replace(bench["models"][1], symmetries_discrete=(), symmetries_continuous=())}
    paths = write_reports(tmp_path / "plain", dataset=dataset, max_overlays=0, **{**bench, "models": plain})
    assert "not symmetry-aware" not in paths[0].read_text() and "not symmetry-aware" not in paths[1].read_text()
    axis = {"axis": np.array([0.0, 0.0, 1.0]), "offset": np.zeros(3)}
    sym = {1: replace(bench["models"][1], symmetries_continuous=(axis,))}
    paths = write_reports(tmp_path / "sym", dataset=dataset, max_overlays=0, **{**bench, "models": sym})
    md, page = paths[0].read_text(), paths[1].read_text()
    summary = md.split("## Summary", 1)[1].split("\n## ", 1)[0]
    assert "ADD is not symmetry-aware" in summary and "Read ADD-S for symmetric objects" in summary
    assert 'id="add-note"' in page and "ADD is not symmetry-aware" in page


def test_failed_grasps_and_placements_are_listed_with_reasons(
    tiny: tuple[BopDataset, dict[str, Any]], tmp_path: Path
) -> None:
    from posekit.harness.report import instance_outcomes

    dataset, bench = tiny
    keys = dataset.keys()
    gts = {k: dataset.frame(k, load_masks=False).gt[0].cam_from_obj for k in keys}
    models = bench["models"]

    def missed(k: FrameId) -> dict[str, Any]:
        g = grasp_at(gts[k])
        g["cam_from_gripper"][0][3] += 0.3  # 30 cm beside the object: the fingers close on air
        return g

    records = {
        "miss": [record(k, [offset_pose(gts[k], 0.1, 0.05)], grasps=[missed(k)]) for k in keys[:3]]
        + [record(keys[3], [offset_pose(gts[keys[3]], 25.0, 10.0)], grasps=[missed(keys[3])])]
    }
    images = load_eval_images(dataset, keys)
    entry, result = evaluate_pipeline(records["miss"], images, models, targets=dataset.targets())
    entry["frames_without_results"] = 1
    assert entry["grasp_success_rate"] == 0.0 and 0.0 < entry["placement_success_rate"] < 1.0
    outs = result.instances  # the evaluation keeps each instance's outcome beside the rates
    assert len(outs) == 4 and all(o.grasp_ok is False for o in outs)
    assert sum(o.placement_ok for o in outs) / 4 == entry["placement_success_rate"]
    assert "instances" not in entry  # metrics.json keeps the rates only
    frame = lambda k: dataset.frame(FrameId(*k), load_masks=False)  # noqa: E731
    assert instance_outcomes("miss", records["miss"], frame, models) == outs
    metrics = {"dataset": "tiny", "split": "test", "frames": len(keys), "pipelines": {"miss": entry}}
    paths = write_reports(
        tmp_path, metrics=metrics, evaluations={"miss": result}, records=records, dataset=dataset, models=models,
        max_overlays=0,
    )  # fmt: skip
    md, page = paths[0].read_text(), paths[1].read_text()
    section = md.split("## Grasp and placement failures", 1)[1].split("\n## ", 1)[0]
    assert "miss: grasp failed on 4 of 4, placement failed on 1 of 4 instance(s)" in section
    assert "| miss | 000000/000000 | obj 1 | ✗ no contact: the fingers close on nothing | ✓ ok |" in section
    far = re.escape(str(keys[3]))
    assert re.search(rf"\| miss \| {far} \| obj 1 \| ✗ no contact[^|]*\| ✗ a corner moves [\d.]+ mm", section)
    html_section = page.split('<h2 id="failures">', 1)[1].split("<h2>", 1)[0]
    assert "no contact: the fingers close on nothing" in html_section and str(keys[3]) in html_section
    rows = summary_rows(md)
    assert rows["miss"]["Frames without results"] == "1 of 4"


def test_markdown_escapes_raw_html_from_plugin_errors(tiny: tuple[BopDataset, dict[str, Any]], tmp_path: Path) -> None:
    dataset, bench = tiny
    keys = dataset.keys()
    evil = "RuntimeError: <script>alert(1)</script> <img src=x onerror=alert(2)> a|b"
    records = {"evil": [record(k, [], errors={"estimate": evil}) for k in keys]}
    entry, result = evaluate_pipeline(records["evil"], load_eval_images(dataset, keys), bench["models"])
    metrics = {"dataset": "tiny", "split": "test", "frames": len(keys), "pipelines": {"evil": entry}}
    write_reports(
        tmp_path, metrics=metrics, evaluations={"evil": result}, records=records, dataset=dataset,
        models=bench["models"],
    )  # fmt: skip
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert "<script" not in md.lower() and "<img src=x" not in md
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in md and "a\\|b" in md
    assert "<script" not in (tmp_path / "report.html").read_text(encoding="utf-8").lower()


def test_overlay_blends_the_estimated_models_colours_inside_its_silhouette_only() -> None:
    intr = CameraIntrinsics(fx=300.0, fy=300.0, cx=79.5, cy=59.5, width=160, height=120)
    model = textured_box()
    cam_from_obj = make_transform(from_euler_xyz_deg([20.0, -30.0, 15.0]), [0.0, 0.0, 0.5])
    frame = Frame(rgb=np.full((120, 160, 3), 128, np.uint8), depth=None, intrinsics=intr)
    poses = [{"obj_id": 1, "cam_from_obj": cam_from_obj.tolist()}]
    coloured = draw_overlay(frame, {1: model}, poses=poses).image
    plain = draw_overlay(frame, {1: model}, poses=poses, model_colors=False).image
    silhouette = render_instance_masks(intr, [(model, cam_from_obj)])[0]
    differ = np.any(coloured != plain, axis=2)
    assert silhouette.sum() > 500 and not differ[~silhouette].any()  # the contours are the same drawing
    assert differ[silhouette].mean() > 0.7
    # away from the contour: 60 % the model's own colours (both label colours), 40 % the image
    inner = cv2.erode(silhouette.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    albedo, _ = render_albedo(model, cam_from_obj, intr)
    expected = 0.4 * 128 + 0.6 * 255 * albedo[inner]
    np.testing.assert_allclose(coloured[inner], expected, atol=1.0)
    blended = {tuple(c) for c in coloured[inner]}
    for colour in (COLOR_A, COLOR_B):
        assert tuple(np.rint(0.4 * 128 + 0.6 * np.array(colour)).astype(np.uint8)) in blended
    # a model without colours of its own keeps its contour only
    bare = ObjectModel.from_arrays(1, model.vertices, model.faces)
    assert np.array_equal(draw_overlay(frame, {1: bare}, poses=poses).image, plain)
    legend = overlay_figure([Panel("estimate", coloured)], title="frame", model_colors=True).legends[0]
    assert [t.get_text() for t in legend.get_texts()][-1] == "model colours at the estimate"
