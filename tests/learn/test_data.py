"""posekit.learn.data: the cut-and-paste generator (paper 000 §III-A) and its dataset writer."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from pydantic import ValidationError

from posekit.cli import main
from posekit.errors import ConfigError
from posekit.learn.data import CutPasteConfig, DetectionSampler, cut_out, write_detection_dataset
from posekit.types import ObjectModel

SIZE = (160, 120)
FAST = {
    "shots": {"per_object": 3, "size_px": 64, "distance_m": (0.3, 0.5)},
    "distractor": {"shots": 3, "library": False},
    "textures": ("plain", "brushed"),
}
#: Only the targets: no distractors, no randomisation, no blur.
BARE = {**FAST, "distractors": False, "domain_randomisation": False, "final_blur": False}


def _config(base: dict, **changes) -> CutPasteConfig:
    return CutPasteConfig.model_validate({**base, **changes})


def _box_model(obj_id: int, colour: tuple[int, int, int], *, keypoints: bool = False) -> ObjectModel:
    """A 6 × 4 × 2 cm box of one colour; with keypoints: its top face's corners and centre."""
    mesh = trimesh.creation.box(extents=(0.06, 0.04, 0.02))
    annotations: dict = {"up_axis": [0.0, 0.0, 1.0]}
    if keypoints:
        corners = [[x, y, 0.01] for x, y in ((-0.03, -0.02), (0.03, -0.02), (0.03, 0.02), (-0.03, 0.02))]
        annotations["keypoints"] = np.array([*corners, [0.0, 0.0, 0.01]])
        annotations["keypoint_names"] = ["c0", "c1", "c2", "c3", "centre"]
    colours = np.broadcast_to(np.array(colour, np.uint8), (len(mesh.vertices), 3))
    return ObjectModel.from_arrays(
        obj_id, mesh.vertices, mesh.faces, name=f"box{obj_id}", vertex_colors=colours, annotations=annotations
    )


@pytest.fixture(scope="module")
def models() -> dict[int, ObjectModel]:
    return {1: _box_model(1, (220, 30, 30), keypoints=True), 2: _box_model(2, (30, 30, 220), keypoints=True)}


@pytest.fixture(scope="module")
def sampler(models) -> DetectionSampler:
    return DetectionSampler(models, _config(FAST), seed=7, image_size=SIZE)


def test_same_seed_same_samples_in_any_order(models, sampler):
    again = DetectionSampler(models, _config(FAST), seed=7, image_size=SIZE)
    late = [again.sample(i) for i in (3, 0, 2)]
    for i, b in zip((3, 0, 2), late, strict=True):
        a = sampler.sample(i)
        assert np.array_equal(a.image, b.image) and np.array_equal(a.boxes_xyxy, b.boxes_xyxy)
        assert np.array_equal(a.keypoints, b.keypoints) and np.array_equal(a.classes, b.classes)
    other = DetectionSampler(models, _config(FAST), seed=8, image_size=SIZE)
    assert not np.array_equal(other.sample(0).image, sampler.sample(0).image)


def test_sample_types_and_labels_inside_the_image(sampler):
    assert sampler.class_ids == [1, 2] and sampler.n_keypoints == 5
    assert sampler.keypoint_names == ["c0", "c1", "c2", "c3", "centre"]
    seen = 0
    for i in range(12):
        s = sampler.sample(i)
        m = len(s.classes)
        seen += m
        assert s.image.shape == (SIZE[1], SIZE[0], 3) and s.image.dtype == np.uint8
        assert s.boxes_xyxy.shape == (m, 4) and s.boxes_xyxy.dtype == np.float32
        assert s.classes.dtype == np.int64 and set(s.classes.tolist()) <= {0, 1}
        assert s.keypoints is not None and s.keypoints.shape == (m, 5, 3) and s.keypoints.dtype == np.float32
        b = s.boxes_xyxy
        assert np.all(b[:, :2] >= 0) and np.all(b[:, 2] <= SIZE[0]) and np.all(b[:, 3] <= SIZE[1])
        assert np.all(b[:, 2:] > b[:, :2]) and np.all(s.areas > 0)
        for box, kps in zip(b, s.keypoints, strict=True):
            vis = kps[kps[:, 2] == 2, :2] + 0.5  # pixel centres at +0.5 in the boxes' pixel-edge frame
            assert np.all((vis >= box[:2] - 1) & (vis <= box[2:] + 1))  # on the object's pixels (±1 px)
            out = kps[kps[:, 2] == 0]
            assert np.all((out[:, 0] < -0.5) | (out[:, 0] >= SIZE[0] - 0.5) | (out[:, 1] < -0.5)
                          | (out[:, 1] >= SIZE[1] - 0.5))  # fmt: skip
    assert seen >= 12


def test_classes_match_the_pasted_objects(models):
    """Red boxes are class 0 and blue boxes class 1; on a plain background every object pixel is in a box."""
    s_cfg = _config(BARE, backgrounds=False, transforms=False, objects_per_image=(1, 2))
    sampler = DetectionSampler(models, s_cfg, seed=3, image_size=SIZE)
    plain = np.array(s_cfg.plain_colour)
    for i in range(8):
        s = sampler.sample(i)
        img = s.image.astype(int)
        covered = np.zeros(img.shape[:2], bool)  # the boxes, grown by the antialiased edge (3 px)
        for box, cls in zip(s.boxes_xyxy.astype(int), s.classes, strict=True):
            patch = img[box[1] : box[3], box[0] : box[2]]
            obj = np.abs(patch - plain).sum(axis=2) > 30
            red, blue = patch[obj][:, 0].mean(), patch[obj][:, 2].mean()
            assert (red > blue) == (cls == 0)
            covered[max(box[1] - 3, 0) : box[3] + 3, max(box[0] - 3, 0) : box[2] + 3] = True
        assert not np.any((np.abs(img - plain).sum(axis=2) > 30) & ~covered)


def _far_from(boxes: list[np.ndarray], margin: int) -> np.ndarray:
    keep = np.ones((SIZE[1], SIZE[0]), bool)
    for b in np.concatenate(boxes).astype(int):
        keep[max(b[1] - margin, 0) : b[3] + margin, max(b[0] - margin, 0) : b[2] + margin] = False
    return keep


def test_each_switch_changes_only_its_part(models):
    base = dict(FAST, distractors=False)
    runs = {
        name: DetectionSampler(models, _config(base, **({name: False} if name else {})), seed=5, image_size=SIZE)
        for name in ("", "backgrounds", "final_blur", "transforms")
    }
    for i in range(4):
        ref = runs[""].sample(i)
        for name in ("backgrounds", "final_blur"):  # the same objects in the same places
            s = runs[name].sample(i)
            assert np.array_equal(s.boxes_xyxy, ref.boxes_xyxy) and np.array_equal(s.keypoints, ref.keypoints)
            assert not np.array_equal(s.image, ref.image)
        s = runs["transforms"].sample(i)  # other objects, the same background far from them
        far = _far_from([ref.boxes_xyxy, s.boxes_xyxy], 12)
        assert np.array_equal(s.image[far], ref.image[far])
    plain = DetectionSampler(models, _config(BARE, backgrounds=False), seed=5, image_size=SIZE).sample(1)
    far = _far_from([plain.boxes_xyxy], 4)
    assert np.all(plain.image[far] == np.array(CutPasteConfig().plain_colour, np.uint8))


def test_distractors_only_add_objects(models):
    with_d = DetectionSampler(models, _config(FAST, domain_randomisation=False), seed=9, image_size=SIZE)
    without = DetectionSampler(models, _config(FAST, domain_randomisation=False, distractors=False), seed=9,
                               image_size=SIZE)  # fmt: skip
    for i in range(4):
        a, b = with_d.sample(i), without.sample(i)
        assert np.array_equal(a.classes, b.classes)  # a distractor never displaces nor hides a target
        assert np.all(a.boxes_xyxy[:, :2] >= b.boxes_xyxy[:, :2]) and np.all(a.boxes_xyxy[:, 2:] <= b.boxes_xyxy[:, 2:])


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_written_dataset_is_the_same_for_any_worker_count(tmp_path, sampler):
    one = write_detection_dataset(sampler, tmp_path / "one", 10, 3, workers=1)
    two = write_detection_dataset(sampler, tmp_path / "two", 10, 3, workers=2)
    a, b = _files(one), _files(two)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == ["dataset.yaml"]  # only its absolute path differs
    assert a["dataset.yaml"].replace(b"/one", b"/two") == b["dataset.yaml"]
    assert len([k for k in a if k.startswith("images/train/")]) == 10 and "labels/val/000002.txt" in a
    again = write_detection_dataset(sampler, tmp_path / "one", 10, 3)  # a previous output is replaced
    assert _files(again) == a


def test_coco_and_yolo_files_agree(tmp_path, sampler):
    out = write_detection_dataset(sampler, tmp_path / "ds", 6, 2)
    classes = json.loads((out / "classes.json").read_text())
    assert [c["obj_id"] for c in classes["classes"]] == [1, 2]
    assert "kpt_shape: [5, 3]" in (out / "dataset.yaml").read_text()
    for split, n in (("train", 6), ("val", 2)):
        coco = json.loads((out / "annotations" / f"{split}.json").read_text())
        assert {c["id"] for c in coco["categories"]} == {1, 2}
        assert all(c["keypoints"] == classes["keypoint_names"] for c in coco["categories"])
        images = {im["id"]: im for im in coco["images"]}
        assert len(images) == n and len({a["id"] for a in coco["annotations"]}) == len(coco["annotations"])
        for pos in range(n):
            anns = [a for a in coco["annotations"] if a["image_id"] == pos + 1]
            rows = (out / "labels" / split / f"{pos:06d}.txt").read_text().splitlines()
            assert images[pos + 1]["file_name"] == f"{pos:06d}.jpg" and len(rows) == len(anns)
            assert (out / "images" / split / f"{pos:06d}.jpg").is_file()
            for ann, row in zip(anns, rows, strict=True):
                vals = [float(v) for v in row.split()]
                assert len(vals) == 5 + 15 and 0 <= vals[0] < 2 and ann["category_id"] == [1, 2][int(vals[0])]
                x, y, w, h = ann["bbox"]
                assert np.allclose(vals[1:5], [(x + w / 2) / SIZE[0], (y + h / 2) / SIZE[1], w / SIZE[0], h / SIZE[1]],
                                   atol=1e-4)  # fmt: skip
                assert 0 < ann["area"] <= w * h and len(ann["keypoints"]) == 15
                assert ann["num_keypoints"] == sum(v > 0 for v in ann["keypoints"][2::3])
                assert all(0.0 <= v <= 1.0 for v in vals[1:5] + vals[5::3] + vals[6::3])
                assert set(vals[7::3]) <= {0.0, 1.0, 2.0}


def _photo(rng: np.random.Generator, colour, size=(240, 180)) -> tuple[np.ndarray, np.ndarray]:
    """A shaded, striped shape on a plain dark cloth with noise, and its true mask."""
    w, h = size
    truth = np.zeros((h, w), np.uint8)
    cv2.ellipse(truth, (w // 2 + 10, h // 2), (w // 4, h // 4), 20, 0, 360, 1, -1)
    cv2.rectangle(truth, (w // 4, h // 3), (w // 4 + 30, h // 3 + 60), 1, -1)
    img = np.full((h, w, 3), 35.0)
    obj = np.array(colour, float) * np.linspace(0.7, 1.2, w)[:, None]
    img = np.where(truth[..., None] > 0, obj[None, :, :], img)
    img[(truth > 0) & (np.arange(w)[None, :] % 24 < 5)] *= 0.6
    img = np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)
    return img, truth > 0


def test_grabcut_cut_out_recovers_the_mask():
    rng = np.random.default_rng(0)
    for colour in ((200, 40, 40), (60, 130, 200)):
        image, truth = _photo(rng, colour)
        mask = cut_out(image)
        assert (mask & truth).sum() / (mask | truth).sum() > 0.9
    assert not cut_out(np.full((60, 80, 3), 90, np.uint8)).any()


def test_photos_alone_make_the_classes(tmp_path):
    rng = np.random.default_rng(1)
    for name, colour in (("mug", (200, 40, 40)), ("can", (60, 130, 200))):
        (tmp_path / name).mkdir()
        cv2.imwrite(str(tmp_path / name / "a.png"), cv2.cvtColor(_photo(rng, colour)[0], cv2.COLOR_RGB2BGR))
    sampler = DetectionSampler({}, _config(BARE, photos_dir=tmp_path), seed=0, image_size=SIZE)
    assert sampler.names == ["can", "mug"] and sampler.n_keypoints == 0
    s = sampler.sample(0)
    assert len(s.classes) >= 1 and s.keypoints is None


def test_scenario_source():
    from posekit.learn.data import detection_source

    src = detection_source(scenario="brake-plates", size=(640, 360))
    assert [m.name for m in src.models.values()] == ["brake_plate"] and src.image_size == (640, 360)
    config = src.config()
    assert config.shots.max_tilt_deg == 60.0 and config.shots.per_object == CutPasteConfig().shots.per_object
    assert src.models[1].annotations["keypoint_names"][-1] == "reference"
    cups = detection_source(scenario="retail-fallen")
    assert list(cups.models) == [1, 2, 3] and cups.image_size == (640, 480)


def test_bad_settings_are_named(models, tmp_path):
    with pytest.raises(ValidationError, match="low <= high"):
        CutPasteConfig.model_validate({"transform": {"scale": (2.0, 1.0)}})
    with pytest.raises(ValidationError, match="textures"):
        CutPasteConfig.model_validate({"textures": ["marble"]})
    with pytest.raises(ConfigError, match="class_ids"):
        DetectionSampler(models, _config(FAST), class_ids=[3], image_size=SIZE)
    with pytest.raises(ConfigError, match="twice"):
        DetectionSampler(models, _config(FAST), class_ids=[1, 1], image_size=SIZE)
    with pytest.raises(ConfigError, match="no classes"):
        DetectionSampler({}, _config(FAST))
    (tmp_path / "junk.txt").write_text("x")
    with pytest.raises(ConfigError, match="not empty"):
        write_detection_dataset(DetectionSampler(models, _config(BARE), image_size=SIZE), tmp_path, 1, 0)


def test_cli_bad_input_exits_2(tmp_path, capsys):
    out = str(tmp_path / "out")
    assert main(["synth-detection", "--models", str(tmp_path / "missing"), "--out", out]) == 2
    assert "missing" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    args = ["synth-detection", "--scenario", "retail-fallen", "--backgrounds", str(tmp_path / "empty"), "--out", out]
    assert main(args) == 2
    assert "--backgrounds" in capsys.readouterr().err
    broken = tmp_path / "meshes"
    broken.mkdir()
    (broken / "part.ply").write_text("ply\nformat ascii 1.0\nend_header\n")
    assert main(["synth-detection", "--models", str(broken), "--out", out]) == 2
    assert "part.ply" in capsys.readouterr().err
    assert main(["synth-detection", "--scenario", "nowhere", "--out", out]) == 2
    assert main(["synth-detection", "--scenario", "retail-fallen", "--size", "640by480", "--out", out]) == 2


def test_cli_writes_the_layout(tmp_path, models):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    for obj_id, model in models.items():
        mesh = trimesh.Trimesh(model.vertices * 1000.0, model.faces, vertex_colors=model.vertex_colors, process=False)
        mesh.export(meshes / f"obj_{obj_id:06d}.ply")
    out = tmp_path / "data"
    cmd = [sys.executable, "-m", "posekit.cli", "synth-detection", "--models", str(meshes), "--out", str(out),
           "--train", "3", "--val", "2", "--size", "128x96", "--seed", "4", "--shots", "4",
           "--no-distractors", "--no-backgrounds", "--no-randomisation"]  # fmt: skip
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    for rel in ("images/train/000002.jpg", "images/val/000001.jpg", "labels/train/000000.txt",
                "labels/val/000001.txt", "annotations/train.json", "annotations/val.json", "dataset.yaml",
                "classes.json", "generator.json"):  # fmt: skip
        assert (out / rel).is_file(), rel
    assert cv2.imread(str(out / "images/train/000000.jpg")).shape == (96, 128, 3)
    generator = json.loads((out / "generator.json").read_text())
    assert generator["seed"] == 4 and generator["config"]["backgrounds"] is False
