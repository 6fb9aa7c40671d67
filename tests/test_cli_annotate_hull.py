"""``posekit annotate visual-hull`` end to end on rendered views of a tools-table tool lying on a ChArUco board."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from posekit.cli import main
from posekit.datasets.objects import get_object
from posekit.geometry import se3
from posekit.geometry.calibration import BoardSpec, render_board_image
from posekit.geometry.render import render_depth
from posekit.types import CameraIntrinsics

INTR = CameraIntrinsics(fx=600.0, fy=600.0, cx=319.5, cy=239.5, width=640, height=480)
BOARD = BoardSpec("charuco", 12, 9, 0.03, marker_m=0.022, dictionary="DICT_4X4_100")
BOARD_ARGS = ["--board-size", "12x9", "--square-mm", "30", "--marker-mm", "22", "--dictionary", "DICT_4X4_100"]
N_VIEWS = 16


def _cam_from_board(azimuth: float, elevation: float, distance: float) -> np.ndarray:
    """A camera looking at the board's centre from above (the board's z points into the board)."""
    target = np.array([0.18, 0.135, 0.0])
    centre = target + distance * np.array(
        [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), -np.sin(elevation)]
    )
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    rot = np.stack([x, np.cross(z, x), z])
    return se3.make_transform(rot, -rot @ centre)


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> tuple[Path, dict[str, list[float]]]:
    """16 rendered views (tool_yellow lying on the board) and each view's true box (pixel edges)."""
    folder = tmp_path_factory.mktemp("hull")
    images = folder / "images"
    images.mkdir()
    tool = get_object("tool_yellow", 1)
    board_from_tool = se3.make_transform(se3.from_euler_xyz_deg([0.0, 0.0, 8.0]), [0.18, 0.135, -0.0161])
    rng = np.random.default_rng(3)
    truth = {}
    for k in range(N_VIEWS):
        cam = _cam_from_board(2 * np.pi * k / N_VIEWS + rng.uniform(-0.1, 0.1), np.radians(rng.uniform(50, 75)),
                              rng.uniform(0.75, 0.85))  # fmt: skip
        rgb = render_board_image(BOARD, INTR, cam, rng=k)
        mask = render_depth(tool, cam @ board_from_tool, INTR) > 0
        ys, xs = np.nonzero(mask)
        shade = 0.75 + 0.25 * xs / INTR.width  # a little light falloff across the tool
        rgb[ys, xs] = (np.array([230.0, 190.0, 30.0]) * shade[:, None]).astype(np.uint8)
        name = f"view_{k:02d}.png"
        truth[name] = [float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)]
        cv2.imwrite(str(images / name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    camera = {"fx": INTR.fx, "fy": INTR.fy, "cx": INTR.cx, "cy": INTR.cy, "width": 640, "height": 480}
    (folder / "camera.json").write_text(json.dumps(camera))
    return folder, truth


def _run(folder: Path, *extra: str, images: str = "images") -> int:
    return main(["annotate", "visual-hull", str(folder / images), "--intrinsics", str(folder / "camera.json"),
                 *BOARD_ARGS, *extra])  # fmt: skip


def _yolo_box(path: Path) -> np.ndarray:
    cls, cx, cy, w, h = path.read_text().split()
    assert cls == "0"
    cx, cy, w, h = float(cx) * 640, float(cy) * 480, float(w) * 640, float(h) * 480
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])


def test_pick_then_carve_writes_boxes_for_every_view(session, tmp_path) -> None:
    folder, truth = session
    out = tmp_path / "out"
    assert _run(folder, "--out", str(out), "--views", "8") == 0
    template = json.loads((out / "boxes.json").read_text())
    chosen = list(template["boxes"])
    assert len(chosen) == 8 and len(set(chosen)) == 8 and all(v is None for v in template["boxes"].values())
    template["boxes"] = {name: truth[name] for name in chosen}  # the user boxes the picked views
    (out / "boxes.json").write_text(json.dumps(template))
    assert _run(folder, "--out", str(out), "--boxes", str(out / "boxes.json"), "--voxel-mm", "3") == 0

    summary = json.loads((out / "summary.json").read_text())
    assert summary["labelled"] == N_VIEWS and summary["skipped"] == [] and summary["reprojected_iou_min"] > 0.9
    assert (summary["train"], summary["val"]) == (15, 1)
    labels = {p.stem: p for p in (out / "labels").rglob("*.txt")}
    assert len(labels) == N_VIEWS and len(list((out / "images").rglob("*.png"))) == N_VIEWS
    grow = []
    for name, box in truth.items():
        got = _yolo_box(labels[Path(name).stem])
        if name in chosen:
            np.testing.assert_allclose(got, box, atol=1e-3)  # the user's own box is kept
        else:
            grow.append((got - box) * [-1, -1, 1, 1])
    grow = np.array(grow)
    assert grow.min() > -3.0  # the hull's box encloses the tool (board-pose noise and 3 mm voxels)
    assert np.median(grow) < 12.0 and grow.max() < 40.0  # and is larger than it, but not by much
    coco = json.loads((out / "annotations" / "train.json").read_text())
    assert len(coco["images"]) == 15 and len(coco["annotations"]) == 15
    assert coco["categories"] == [{"id": 1, "name": "object", "supercategory": "object"}]
    import trimesh

    hull = trimesh.load(out / "hull.ply")
    assert len(hull.faces) > 100 and 0.30 < hull.extents.max() < 0.45  # around the 307 mm tool


def test_bad_annotation_input_gives_clear_errors(session, tmp_path, capsys) -> None:
    folder, truth = session
    names = sorted(truth)
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps({"boxes": {names[0]: truth[names[0]], names[5]: truth[names[5]]}}))
    assert _run(folder, "--out", str(tmp_path / "o1"), "--boxes", str(boxes)) == 2
    assert "2 boxed views, the visual hull needs at least 3" in capsys.readouterr().err

    outside = {n: truth[n] for n in names[:4]}
    outside[names[2]] = [600.0, 10.0, 700.0, 50.0]
    boxes.write_text(json.dumps({"boxes": outside}))
    assert _run(folder, "--out", str(tmp_path / "o2"), "--boxes", str(boxes)) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert str(boxes) in err and f"boxes.{names[2]}" in err and "[600.0, 10.0, 700.0, 50.0]" in err
    assert "outside the 640×480 image" in err

    boxes.write_text(json.dumps({"boxes": {names[0]: [1, 2, 3]}}))
    assert _run(folder, "--out", str(tmp_path / "o3"), "--boxes", str(boxes)) == 2
    assert f"boxes.{names[0]}" in capsys.readouterr().err


def test_images_without_the_board_are_skipped_or_fatal(session, tmp_path, capsys) -> None:
    folder, _ = session
    few = tmp_path / "few"
    (few / "images").mkdir(parents=True)
    shutil.copy(folder / "camera.json", few)
    for name in ("view_00.png", "view_04.png", "view_08.png"):
        shutil.copy(folder / "images" / name, few / "images")
    cv2.imwrite(str(few / "images" / "blank.png"), np.full((480, 640, 3), 90, np.uint8))
    assert _run(few, "--out", str(tmp_path / "pick"), "--views", "3") == 0
    captured = capsys.readouterr()
    assert "board not found, skipped" in captured.err and "blank.png" in captured.err
    assert "blank.png" not in json.loads((tmp_path / "pick" / "boxes.json").read_text())["boxes"]

    assert _run(few, "--out", str(tmp_path / "pick4"), "--views", "4") == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "found in 3 of 4 images, fewer than the 4 needed" in err and "blank.png" in err
