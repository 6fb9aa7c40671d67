"""BOP reader and writer: round trip, determinism, laziness, every DatasetError, results CSV."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from posekit.datasets import bop
from posekit.datasets.bop import (
    BopDataset,
    BopWriter,
    depth_from_uint16,
    depth_to_uint16,
    read_results_csv,
    results_csv_name,
    write_results_csv,
)
from posekit.datasets.models import write_models
from posekit.errors import DatasetError, InputError
from posekit.types import CameraIntrinsics, Frame, FrameId, GroundTruthInstance, ObjectModel

W, H = 40, 30
DEPTH_SCALE = 0.1


def random_pose(rng: np.random.Generator) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    # dyadic metres: exact through the × 1000 → mm → ÷ 1000 of the BOP files
    out[:3, 3] = rng.integers(-512, 1024, size=3) / 1024.0
    return out


def make_frame(scene_id: int, im_id: int, rng: np.random.Generator, *, n_gt: int = 2, extrinsics: bool = True) -> Frame:
    intr = CameraIntrinsics(fx=50.0 + im_id, fy=51.5, cx=19.5, cy=14.25, width=W, height=H)
    rgb = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    raw = rng.integers(0, 40000, size=(H, W)).astype(np.uint16)
    raw[rng.random((H, W)) < 0.1] = 0  # missing depth
    depth = depth_from_uint16(raw, DEPTH_SCALE)  # on the depth_scale grid
    gt = []
    for idx in range(n_gt):
        mask = np.zeros((H, W), bool)
        x0, y0 = rng.integers(0, W // 2), rng.integers(0, H // 2)
        mask[y0 : y0 + 5 + idx, x0 : x0 + 7] = True
        ys, xs = np.nonzero(mask)
        gt.append(
            GroundTruthInstance(
                obj_id=1 + idx % 2,
                cam_from_obj=random_pose(rng),
                bbox_visib_xyxy=np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float),
                mask_visib=mask,
                visib_fract=float(rng.random()),
            )
        )
    return Frame(
        rgb=rgb,
        depth=depth,
        intrinsics=intr,
        base_from_cam=random_pose(rng) if extrinsics else None,
        frame_id=FrameId(scene_id, im_id),
        gt=tuple(gt),
    )


def make_frames(n_scenes: int = 2, n_frames: int = 3, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    return [
        make_frame(s, i * 5, rng, n_gt=1 + (i % 3), extrinsics=i % 2 == 0)
        for s in range(1, n_scenes + 1)
        for i in range(n_frames)
    ]


def write_dataset(root, frames, split: str = "test", **kwargs) -> None:
    with BopWriter(root, split) as writer:
        for frame in frames:
            writer.write_frame(frame, **kwargs)
        writer.write_targets()


@pytest.fixture
def dataset_root(tmp_path):
    root = tmp_path / "ds"
    write_dataset(root, make_frames())
    return root


# --------------------------------------------------------------------------------------------
# Round trip
# --------------------------------------------------------------------------------------------


def test_depth_conversion_is_exact_on_the_grid():
    raw = np.arange(0, 65536, 7, dtype=np.uint16).reshape(1, -1)
    for scale in (0.1, 1.0, 0.05, 0.0625):
        depth = depth_from_uint16(raw, scale)
        assert depth.dtype == np.float32
        np.testing.assert_array_equal(depth_to_uint16(depth, scale), raw)
    assert depth_from_uint16(np.array([[1000]], np.uint16), 1.0)[0, 0] == pytest.approx(1.0)
    with pytest.raises(InputError, match="larger depth_scale"):
        depth_to_uint16(np.array([[7.0]]), 0.1)


def test_round_trip_is_bit_identical(dataset_root):
    frames = make_frames()
    ds = BopDataset(dataset_root)
    assert ds.keys() == [f.frame_id for f in frames]
    assert len(ds) == len(frames)
    for want, got in zip(frames, ds, strict=True):
        assert got.frame_id == want.frame_id
        np.testing.assert_array_equal(got.rgb, want.rgb)
        assert got.depth.dtype == np.float32
        np.testing.assert_array_equal(got.depth, want.depth)
        np.testing.assert_array_equal(got.intrinsics.K, want.intrinsics.K)
        assert (got.intrinsics.width, got.intrinsics.height) == (W, H)
        if want.base_from_cam is None:
            assert got.base_from_cam is None
        else:  # stored inverted (cam_R_w2c, cam_t_w2c): exact up to the double inversion
            np.testing.assert_allclose(got.base_from_cam, want.base_from_cam, rtol=0, atol=1e-12)
        assert len(got.gt) == len(want.gt)
        for g, w in zip(got.gt, want.gt, strict=True):
            assert g.obj_id == w.obj_id
            np.testing.assert_array_equal(g.cam_from_obj, w.cam_from_obj)
            np.testing.assert_array_equal(g.mask_visib, w.mask_visib)
            np.testing.assert_array_equal(g.bbox_visib_xyxy, w.bbox_visib_xyxy)
            assert g.visib_fract == w.visib_fract


def test_writer_is_deterministic(tmp_path):
    write_dataset(tmp_path / "a", make_frames(seed=4))
    write_dataset(tmp_path / "b", make_frames(seed=4))
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) > 10
    for rel in files_a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_written_layout_and_json_are_bop(dataset_root):
    scene = dataset_root / "test" / "000001"
    assert (scene / "rgb" / "000000.png").is_file()
    assert (scene / "depth" / "000005.png").is_file()
    assert (scene / "mask_visib" / "000005_000001.png").is_file()
    depth = cv2.imread(str(scene / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16
    cam = json.loads((scene / "scene_camera.json").read_text())
    assert sorted(cam, key=int) == ["0", "5", "10"]
    assert len(cam["0"]["cam_K"]) == 9 and cam["0"]["depth_scale"] == DEPTH_SCALE
    assert "cam_R_w2c" in cam["0"] and "cam_R_w2c" not in cam["5"]
    gt = json.loads((scene / "scene_gt.json").read_text())
    assert set(gt["0"][0]) == {"cam_R_m2c", "cam_t_m2c", "obj_id"}
    info = json.loads((scene / "scene_gt_info.json").read_text())
    x, y, w, h = info["5"][1]["bbox_visib"]
    mask = cv2.imread(str(scene / "mask_visib" / "000005_000001.png"), cv2.IMREAD_UNCHANGED)
    ys, xs = np.nonzero(mask)
    assert (x, y, x + w, y + h) == (xs.min(), ys.min(), xs.max(), ys.max())
    assert info["5"][1]["px_count_visib"] == int((mask > 0).sum())
    targets = json.loads((dataset_root / "test_targets_bop19.json").read_text())
    assert set(targets[0]) == {"im_id", "inst_count", "obj_id", "scene_id"}


def test_targets_and_models(dataset_root, tmp_path):
    ds = BopDataset(dataset_root)
    targets = ds.targets()
    frames = make_frames()
    expected = sum(len({g.obj_id for g in f.gt}) for f in frames)
    assert len(targets) == expected
    first = targets[0]
    assert first == {"im_id": 0, "inst_count": 1, "obj_id": 1, "scene_id": 1}
    assert sum(t["inst_count"] for t in targets) == sum(len(f.gt) for f in frames)
    # no targets file → None
    empty = tmp_path / "no_targets"
    with BopWriter(empty) as writer:
        writer.write_frame(frames[0])
    assert BopDataset(empty).targets() is None
    # models through load_models on ROOT/models (and models_eval)
    mesh = trimesh.creation.box((0.1, 0.2, 0.3))
    model = ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)
    write_models({1: model}, dataset_root / "models_eval")
    models = BopDataset(dataset_root, models_subdir="models_eval").models()
    assert list(models) == [1]
    np.testing.assert_allclose(models[1].bbox_size, [0.1, 0.2, 0.3], atol=1e-6)


def test_explicit_targets(tmp_path):
    with BopWriter(tmp_path) as writer:
        path = writer.write_targets([{"scene_id": 2, "im_id": 3, "obj_id": 4, "inst_count": 1}])
    assert json.loads(path.read_text()) == [{"im_id": 3, "inst_count": 1, "obj_id": 4, "scene_id": 2}]
    with pytest.raises(InputError, match=r"targets\[0\]"):
        BopWriter(tmp_path).write_targets([{"scene_id": 2}])


def test_split_type_and_jpg(tmp_path):
    frames = make_frames(1, 2)
    write_dataset(tmp_path, frames, split="test_primesense", rgb_format="jpg")
    ds = BopDataset(tmp_path, "test", split_type="primesense")
    assert (tmp_path / "test_primesense" / "000001" / "rgb" / "000000.jpg").is_file()
    frame = ds.frame(ds.keys()[0])
    assert frame.rgb.shape == (H, W, 3)
    np.testing.assert_array_equal(frame.depth, frames[0].depth)
    ramp = np.linspace(0, 1, W)[None, :, None] * np.array([200, 100, 50])
    smooth = Frame(
        rgb=np.broadcast_to(ramp, (H, W, 3)).astype(np.uint8), depth=None, intrinsics=frames[0].intrinsics,
        frame_id=FrameId(9, 0),
    )  # fmt: skip
    with BopWriter(tmp_path, "val") as writer:
        writer.write_frame(smooth, rgb_format="jpg")
    got = BopDataset(tmp_path, "val").frame(FrameId(9, 0))
    # lossy, but close, and in RGB order (a BGR swap would be off by up to 200 levels)
    assert np.abs(got.rgb.astype(int) - smooth.rgb).max() <= 8
    assert got.depth is None and got.gt is None


def test_gray_images_and_raw_bop_fields(tmp_path):
    scene = tmp_path / "test" / "000003"
    (scene / "gray").mkdir(parents=True)
    gray = (np.arange(H * W).reshape(H, W) % 251).astype(np.uint8)
    cv2.imwrite(str(scene / "gray" / "000007.tif"), gray)
    cam = {"7": {"cam_K": [100, 0, 20, 0, 100, 15, 0, 0, 1], "depth_scale": 1.0,
                 "cam_R_w2c": [0, -1, 0, 1, 0, 0, 0, 0, 1], "cam_t_w2c": [10, 20, 30]}}  # fmt: skip
    gt = {"7": [{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [1, 2, 1000], "obj_id": 3}]}
    info = {"7": [{"bbox_visib": [10, 20, 30, 5], "visib_fract": 0.5, "px_count_visib": 150}]}
    for name, content in (("scene_camera", cam), ("scene_gt", gt), ("scene_gt_info", info)):
        (scene / f"{name}.json").write_text(json.dumps(content))
    ds = BopDataset(tmp_path)
    frame = ds.frame(FrameId(3, 7))
    np.testing.assert_array_equal(frame.rgb, np.repeat(gray[:, :, None], 3, axis=2))
    assert frame.depth is None
    # base_from_cam = cam_from_world⁻¹, mm → m
    cam_from_world = np.eye(4)
    cam_from_world[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    cam_from_world[:3, 3] = [0.01, 0.02, 0.03]
    np.testing.assert_allclose(frame.base_from_cam, np.linalg.inv(cam_from_world), atol=1e-15)
    (inst,) = frame.gt
    assert inst.obj_id == 3 and inst.visib_fract == 0.5 and inst.mask_visib is None
    np.testing.assert_array_equal(inst.cam_from_obj[:3, 3], [0.001, 0.002, 1.0])
    np.testing.assert_array_equal(inst.bbox_visib_xyxy, [10, 20, 41, 26])  # BOP x, y, w, h → pixel-edge xyxy
    assert ds.gt_raw(FrameId(3, 7))[0]["px_count_visib"] == 150
    assert ds.camera(FrameId(3, 7))["depth_scale"] == 1.0


# --------------------------------------------------------------------------------------------
# Laziness
# --------------------------------------------------------------------------------------------


def test_construction_opens_no_image(tmp_path, monkeypatch):
    frames = make_frames(n_scenes=3, n_frames=12, seed=1)
    write_dataset(tmp_path, frames)
    calls = []
    real_imread = cv2.imread

    def counting_imread(path, *args):
        calls.append(path)
        return real_imread(path, *args)

    monkeypatch.setattr(cv2, "imread", counting_imread)
    ds = BopDataset(tmp_path)
    assert len(ds) == 36 and len(ds.keys()) == 36
    ds.camera(ds.keys()[5])
    ds.gt_raw(ds.keys()[5])
    assert calls == []
    frame = ds.frame(ds.keys()[5])
    assert len(calls) == 2 + len(frame.gt)  # rgb, depth and one mask per instance
    calls.clear()
    ds.frame(ds.keys()[5], load_masks=False)
    assert len(calls) == 2


def test_scene_gt_is_read_on_first_access_only(dataset_root):
    (dataset_root / "test" / "000002" / "scene_gt.json").write_text("{ broken")
    ds = BopDataset(dataset_root)  # scene_gt of scene 2 not read yet
    ds.frame(FrameId(1, 0))  # scene 1 is fine
    with pytest.raises(DatasetError, match="malformed JSON"):
        ds.frame(FrameId(2, 0))


# --------------------------------------------------------------------------------------------
# DatasetError cases
# --------------------------------------------------------------------------------------------


def edit_json(path, edit) -> None:
    content = json.loads(path.read_text())
    edit(content)
    path.write_text(json.dumps(content))


def test_missing_split_folder(tmp_path):
    with pytest.raises(DatasetError, match="split folder not found") as err:
        BopDataset(tmp_path, "test")
    assert err.value.path == str(tmp_path / "test")


def test_missing_scene_camera(dataset_root):
    path = dataset_root / "test" / "000002" / "scene_camera.json"
    path.unlink()
    with pytest.raises(DatasetError, match="file not found") as err:
        BopDataset(dataset_root)
    assert err.value.path == str(path)


def test_missing_cam_k(dataset_root):
    path = dataset_root / "test" / "000001" / "scene_camera.json"
    edit_json(path, lambda c: c["5"].pop("cam_K"))
    with pytest.raises(DatasetError) as err:
        BopDataset(dataset_root)
    assert str(err.value) == f"{path}: 5.cam_K: missing"
    assert err.value.field == "5.cam_K"


def test_bad_cam_k_shape(dataset_root):
    path = dataset_root / "test" / "000001" / "scene_camera.json"
    edit_json(path, lambda c: c["10"].update(cam_K=[1, 0, 0, 0, 1, 0]))
    with pytest.raises(DatasetError) as err:
        BopDataset(dataset_root)
    assert str(err.value) == f"{path}: 10.cam_K: expected 9 numbers, got 6"
    assert err.value.path == str(path) and err.value.field == "10.cam_K"


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (lambda c: c["0"].update(depth_scale=0), "0.depth_scale", "expected a number > 0"),
        (lambda c: c["0"].update(cam_K="K"), "0.cam_K", "expected 9 numbers"),
        (lambda c: c["0"].pop("cam_t_w2c"), "0.cam_t_w2c", "missing"),
        (lambda c: c["0"].update(cam_R_w2c=[1] * 9), "0.cam_R_w2c", "not a proper rotation"),
        (lambda c: c.update(abc={}), "abc", "integer image id"),
    ],
)
def test_bad_scene_camera_fields(dataset_root, edit, field, message):
    path = dataset_root / "test" / "000001" / "scene_camera.json"
    edit_json(path, edit)
    with pytest.raises(DatasetError, match=message) as err:
        BopDataset(dataset_root)
    assert err.value.path == str(path) and err.value.field == field


@pytest.mark.parametrize(
    ("name", "edit", "field", "message"),
    [
        ("scene_gt", lambda c: c["5"][1].update(cam_R_m2c=[1] * 8), "5.1.cam_R_m2c", "expected 9 numbers, got 8"),
        ("scene_gt", lambda c: c["5"][0].pop("obj_id"), "5.0.obj_id", "missing"),
        ("scene_gt", lambda c: c["5"][0].update(obj_id="one"), "5.0.obj_id", "integer"),
        ("scene_gt", lambda c: c["5"][0].update(cam_t_m2c=[0, 0, float("nan")]), "5.0.cam_t_m2c", "finite"),
        ("scene_gt_info", lambda c: c["5"][0].update(bbox_visib=[1, 2, 3]), "5.0.bbox_visib", "expected 4 numbers"),
        ("scene_gt_info", lambda c: c["5"].pop(), "5", "expected a list of 2 entries"),
    ],
)
def test_bad_gt_fields(dataset_root, name, edit, field, message):
    path = dataset_root / "test" / "000001" / f"{name}.json"
    edit_json(path, edit)
    ds = BopDataset(dataset_root)
    with pytest.raises(DatasetError, match=message) as err:
        ds.frame(FrameId(1, 5))
    assert err.value.path == str(path) and err.value.field == field


def test_missing_depth_image(dataset_root):
    path = dataset_root / "test" / "000001" / "depth" / "000005.png"
    path.unlink()
    ds = BopDataset(dataset_root)
    with pytest.raises(DatasetError, match="image file not found") as err:
        ds.frame(FrameId(1, 5))
    assert err.value.path == str(path) and err.value.field == "depth"


def test_corrupt_or_wrong_size_images(dataset_root):
    scene = dataset_root / "test" / "000001"
    (scene / "rgb" / "000000.png").write_bytes(b"not a png")
    cv2.imwrite(str(scene / "depth" / "000005.png"), np.zeros((H + 1, W), np.uint16))
    cv2.imwrite(str(scene / "mask_visib" / "000010_000000.png"), np.zeros((H, W + 2), np.uint8))
    ds = BopDataset(dataset_root)
    with pytest.raises(DatasetError, match="cannot decode image") as err:
        ds.frame(FrameId(1, 0))
    assert err.value.path == str(scene / "rgb" / "000000.png")
    with pytest.raises(DatasetError, match=r"rgb is 40×30 but depth is 40×31"):
        ds.frame(FrameId(1, 5))
    with pytest.raises(DatasetError, match=r"mask is 42×30") as err:
        ds.frame(FrameId(1, 10))
    assert err.value.path == str(scene / "mask_visib" / "000010_000000.png")


def test_malformed_json_names_the_path(dataset_root):
    path = dataset_root / "test" / "000001" / "scene_camera.json"
    path.write_text(path.read_text()[:-5])
    with pytest.raises(DatasetError, match=r"malformed JSON: .* at line \d+ column \d+") as err:
        BopDataset(dataset_root)
    assert str(err.value).startswith(str(path) + ": ")
    targets = dataset_root / "test_targets_bop19.json"
    path.unlink()
    ds = BopDataset(dataset_root, scene_ids=[2])
    assert [k.scene_id for k in ds.keys()] == [2, 2, 2]
    edit_json(targets, lambda t: t[1].update(obj_id=None))
    with pytest.raises(DatasetError, match="expected an integer") as err:
        BopDataset(dataset_root, scene_ids=[2])
    assert err.value.field == "1.obj_id"


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (lambda t: t.__setitem__(0, [1, 2]), "0", "expected an object"),
        (lambda t: t[2].update(scene_id="1"), "2.scene_id", "expected an integer"),
        (lambda t: t[2].update(im_id=True), "2.im_id", "expected an integer"),
        (lambda t: t[1].update(im_id=-3), "1.im_id", "expected an integer >= 0, got -3"),
        (lambda t: t[1].update(inst_count=0), "1.inst_count", "expected an integer >= 1, got 0"),
        (lambda t: t.append(dict(t[0])), "last", "same scene_id, im_id and obj_id as entry 0"),
    ],
)
def test_malformed_targets_are_found_when_the_dataset_opens(dataset_root, edit, field, message):
    # run and bench open the dataset before any frame runs: a broken targets file stops them there
    path = dataset_root / "test_targets_bop19.json"
    edit_json(path, edit)
    with pytest.raises(DatasetError, match=message) as err:
        BopDataset(dataset_root)
    if field == "last":
        field = str(len(json.loads(path.read_text())) - 1)
    assert err.value.path == str(path) and err.value.field == field


def test_targets_file_that_is_not_a_list_or_not_json(dataset_root):
    path = dataset_root / "test_targets_bop19.json"
    path.write_text('{"im_id": 0}')
    with pytest.raises(DatasetError, match="expected a list, got dict") as err:
        BopDataset(dataset_root)
    assert err.value.path == str(path)
    path.write_bytes(b"\xff\xfe[")
    with pytest.raises(DatasetError, match="cannot read") as err:
        BopDataset(dataset_root)
    assert err.value.path == str(path)


def test_targets_are_read_once_and_copied(dataset_root):
    ds = BopDataset(dataset_root)
    first = ds.targets()
    first[0]["obj_id"] = 99
    (dataset_root / "test_targets_bop19.json").unlink()
    assert ds.targets()[0]["obj_id"] == 1


def test_unicode_digit_folders_and_keys_are_not_scenes(dataset_root):
    # '٠٠٠٠٠٠' (Arabic-Indic digits) passes str.isdigit() and int() reads it as 0
    split = dataset_root / "test"
    fake = split / ("\u0660" * 5 + "\u0661")  # int() gives 1: scene 1 would be read twice
    fake.mkdir()
    (fake / "scene_camera.json").write_text((split / "000001" / "scene_camera.json").read_text())
    ds = BopDataset(dataset_root)
    assert [k.scene_id for k in ds.keys()] == [1, 1, 1, 2, 2, 2]
    path = split / "000001" / "scene_camera.json"
    edit_json(path, lambda cams: cams.update({"\u0661": cams["0"]}))
    with pytest.raises(DatasetError, match="expected an integer image id key") as err:
        BopDataset(dataset_root)
    assert err.value.path == str(path) and err.value.field == "\u0661"


def test_missing_scene_ids_and_unknown_frame(dataset_root):
    with pytest.raises(DatasetError, match=r"scene folders not found: \[7\]"):
        BopDataset(dataset_root, scene_ids=[1, 7])
    ds = BopDataset(dataset_root)
    with pytest.raises(DatasetError, match="no frame 000001/000003"):
        ds.frame(FrameId(1, 3))


def test_writer_rejects_bad_input(tmp_path):
    frame = make_frames(1, 1)[0]
    with BopWriter(tmp_path) as writer:
        writer.write_frame(frame)
        with pytest.raises(InputError, match="written twice"):
            writer.write_frame(frame)
        with pytest.raises(InputError, match="rgb_format"):
            writer.write_frame(frame, rgb_format="bmp")
        far = Frame(
            rgb=None, depth=np.full((H, W), 8.0, np.float32), intrinsics=frame.intrinsics, frame_id=FrameId(2, 1)
        )
        with pytest.raises(InputError, match="pass a larger depth_scale"):
            writer.write_frame(far)
        writer.write_frame(far, depth_scale=1.0)  # 8 m fits at 1 mm steps
        with pytest.raises(InputError, match="rgb=False, depth=True but the scene's other frames have rgb and depth"):
            writer.write_frame(Frame(rgb=None, depth=far.depth, intrinsics=frame.intrinsics, frame_id=FrameId(1, 9)))
    np.testing.assert_array_equal(BopDataset(tmp_path).frame(FrameId(2, 1)).depth, far.depth)


# --------------------------------------------------------------------------------------------
# Results CSV
# --------------------------------------------------------------------------------------------


def test_results_csv_round_trip(tmp_path):
    rng = np.random.default_rng(7)
    rows = [
        {"scene_id": 1, "im_id": 2, "obj_id": 5, "score": 0.9, "cam_from_obj": random_pose(rng), "time": 0.25},
        {"scene_id": 1, "im_id": 2, "obj_id": 6, "score": 0.1, "cam_from_obj": random_pose(rng), "time": 0.25},
        {"scene_id": 3, "im_id": 0, "obj_id": 5, "score": 1.0, "cam_from_obj": np.eye(4)},
    ]
    path = write_results_csv(tmp_path / results_csv_name("posekit-icp", "tless"), rows)
    assert path.name == "posekit-icp_tless-test.csv"
    lines = path.read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
    fields = lines[1].split(",")
    assert len(fields) == 7 and len(fields[4].split()) == 9 and len(fields[5].split()) == 3
    np.testing.assert_allclose([float(v) for v in fields[5].split()], rows[0]["cam_from_obj"][:3, 3] * 1000)
    back = read_results_csv(path)
    assert len(back) == 3
    for want, got in zip(rows, back, strict=True):
        assert {k: got[k] for k in ("scene_id", "im_id", "obj_id", "score")} == {
            k: want[k] for k in ("scene_id", "im_id", "obj_id", "score")
        }
        np.testing.assert_array_equal(got["cam_from_obj"][:3, :3], want["cam_from_obj"][:3, :3])
        np.testing.assert_allclose(got["cam_from_obj"][:3, 3], want["cam_from_obj"][:3, 3], rtol=1e-15)
        assert got["time"] == want.get("time", -1.0)


def test_results_csv_errors(tmp_path):
    pose = np.eye(4)
    with pytest.raises(InputError, match="one time per image"):
        write_results_csv(
            tmp_path / "a.csv",
            [
                {"scene_id": 1, "im_id": 1, "obj_id": 1, "score": 1, "cam_from_obj": pose, "time": 1.0},
                {"scene_id": 1, "im_id": 1, "obj_id": 2, "score": 1, "cam_from_obj": pose, "time": 2.0},
            ],
        )
    with pytest.raises(InputError, match="cam_from_obj"):
        write_results_csv(tmp_path / "a.csv", [{"scene_id": 1, "im_id": 1, "obj_id": 1, "score": 1}])
    with pytest.raises(InputError, match="rotation"):
        write_results_csv(
            tmp_path / "a.csv", [{"scene_id": 1, "im_id": 1, "obj_id": 1, "score": 1, "cam_from_obj": 2 * pose}]
        )
    bad = tmp_path / "bad.csv"
    bad.write_text(
        "scene_id,im_id,obj_id,score,R,t,time\n1,2,3,0.5,1 0 0 0 1 0 0 0 1,0 0 0,0.1\n1,2,3,0.5,1 0 0,0 0 0,0.1\n"
    )
    with pytest.raises(DatasetError, match="expected 9 numbers, got 3") as err:
        read_results_csv(bad)
    assert err.value.field == "line 3.R" and err.value.path == str(bad)
    bad.write_text("1,2,3,x,1 0 0 0 1 0 0 0 1,0 0 0,0.1\n")
    with pytest.raises(DatasetError, match="bad number") as err:
        read_results_csv(bad)
    assert err.value.field == "line 1"
    bad.write_text("1,2,3\n")
    with pytest.raises(DatasetError, match="7 comma-separated"):
        read_results_csv(bad)
    with pytest.raises(DatasetError, match="not found"):
        read_results_csv(tmp_path / "nothere.csv")


def test_results_csv_unknown_times_and_bad_scores(tmp_path):
    # BOP's time -1 (unknown) and a nan or inf time are read as written; callers treat them as unknown
    path = tmp_path / "t.csv"
    eye = "1 0 0 0 1 0 0 0 1,0 0 500"
    path.write_text(f"1,0,3,0.5,{eye},-1\n1,1,3,0.5,{eye},nan\n1,2,3,0.5,{eye},inf\n")
    times = [r["time"] for r in read_results_csv(path)]
    assert times[0] == -1.0 and math.isnan(times[1]) and times[2] == math.inf
    for score in ("nan", "inf"):
        path.write_text(f"1,0,3,0.5,{eye},0.1\n1,0,4,{score},{eye},0.1\n")
        with pytest.raises(DatasetError, match="finite score") as err:
            read_results_csv(path)
        assert err.value.field == "line 2.score" and err.value.path == str(path)


def test_results_csv_name():
    assert results_csv_name("ppf", "lmo") == "ppf_lmo-test.csv"
    assert results_csv_name("ppf", "tless", "val") == "ppf_tless-val.csv"
    with pytest.raises(InputError, match=r"'my_method' contains '_'.*'my-method'"):
        results_csv_name("my_method", "lmo")
    with pytest.raises(InputError, match="empty"):
        results_csv_name("", "lmo")


def test_module_exports():
    assert set(bop.__all__) >= {"BopDataset", "BopWriter", "read_results_csv", "write_results_csv", "results_csv_name"}


def test_results_csv_bad_bytes_and_rows_name_the_file_and_line(tmp_path):
    eye = "1 0 0 0 1 0 0 0 1,0 0 500"
    path = tmp_path / "r.csv"
    path.write_bytes(f"scene_id,im_id,obj_id,score,R,t,time\n1,0,3,0.5,{eye},0.1\n".encode() + b"1,\xff\xfe,3\n")
    with pytest.raises(DatasetError, match="not UTF-8 text") as err:
        read_results_csv(path)
    assert err.value.path == str(path) and err.value.field == "line 3"
    # a rotation that is not one is named by its line, not by its index among the estimates
    path.write_text(f"1,0,3,0.5,{eye},0.1\n1,0,3,0.5,2 0 0 0 1 0 0 0 1,0 0 500,0.1\n")
    with pytest.raises(DatasetError, match="not a proper rotation") as err:
        read_results_csv(path)
    assert err.value.path == str(path) and err.value.field == "line 2.R"
    # Unicode digits, which int() would take, and a field past the csv module's size limit
    path.write_text(f"\u0661,0,3,0.5,{eye},0.1\n")
    with pytest.raises(DatasetError, match="bad number") as err:
        read_results_csv(path)
    assert err.value.field == "line 1"
    path.write_text(f"1,0,3,0.5,{eye},0.1\n1,0,3,{'9' * 200_000},{eye},0.1\n")
    with pytest.raises(DatasetError, match="line 2") as err:
        read_results_csv(path)
    assert err.value.path == str(path)


def test_results_csv_with_a_utf8_bom_header(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text("\ufeffscene_id,im_id,obj_id,score,R,t,time\n1,0,3,0.5,1 0 0 0 1 0 0 0 1,0 0 500,0.1\n")
    (row,) = read_results_csv(path)
    assert row["obj_id"] == 3 and row["cam_from_obj"][2, 3] == pytest.approx(0.5)
