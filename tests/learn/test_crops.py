"""Second keypoint pass: crop geometry, crop-mode training data, the L1 keypoint term and the plugin's refinement."""

from __future__ import annotations

import json

import numpy as np
import pytest

from posekit.errors import ConfigError, InputError
from posekit.learn.crops import (
    box_to_crop,
    crop_affine,
    crop_fill_mid,
    crop_image,
    from_crop,
    refine_keypoints,
    to_crop,
)
from posekit.learn.runtime import load_yolo, read_model_json
from posekit.learn.validate import ValSet, crop_valset
from posekit.plugins.detectors.onnx_keypoints import OnnxKeypointDetector
from posekit.testing.toy_models import write_toy_pose_model
from posekit.types import CameraIntrinsics, Frame

K_PTS = 5


def test_crop_affine_centres_the_box_at_the_fill() -> None:
    box = np.array([100.0, 50.0, 220.0, 110.0])  # 120 × 60 px
    a = crop_affine(box, 256, 0.6)
    b = box_to_crop(box, a)
    np.testing.assert_allclose(0.5 * (b[:2] + b[2:]), [128.0, 128.0])  # centred
    assert b[2] - b[0] == pytest.approx(0.6 * 256)  # the longest side is fill × size
    assert b[3] - b[1] == pytest.approx(0.3 * 256)
    pts = np.array([[3.0, 4.0], [150.5, 80.25]])
    np.testing.assert_allclose(from_crop(to_crop(pts, a), a), pts)
    assert crop_fill_mid((0.5, 0.7)) == pytest.approx(0.6)
    with pytest.raises(InputError, match="fill"):
        crop_affine(box, 256, 1.5)


def test_crop_image_puts_a_pixel_where_to_crop_says() -> None:
    img = np.zeros((720, 1280, 3), np.uint8)
    img[80, 160] = 255
    for fill, size in ((1.0, 200), (0.5, 64)):  # enlarging (k = 1.67) and shrinking (k = 0.27)
        a = crop_affine(np.array([100.0, 50.0, 220.0, 110.0]), size, fill)
        c = crop_image(img, a, size, pad_value=0).astype(float)[..., 0]
        ys, xs = np.nonzero(c)
        w = c[ys, xs]
        centroid = np.array([(xs * w).sum(), (ys * w).sum()]) / w.sum()
        np.testing.assert_allclose(centroid, to_crop(np.array([160.0, 80.0]), a), atol=0.15)


def test_unrotate_undoes_np_rot90() -> None:
    from posekit.learn.crops import unrotate

    img = np.zeros((8, 8))
    img[2, 5] = 1.0  # pixel x = 5, y = 2
    for turns in range(4):
        y, x = np.argwhere(np.rot90(img, turns))[0]
        np.testing.assert_allclose(unrotate(np.array([x, y], float), turns, 8), [5.0, 2.0])


def test_crop_image_pads_outside_the_frame() -> None:
    img = np.full((100, 100, 3), 7, np.uint8)
    a = crop_affine(np.array([80.0, 80.0, 100.0, 100.0]), 40, 0.5)  # a corner box: the crop overhangs
    c = crop_image(img, a, 40)
    assert c.shape == (40, 40, 3) and c[0, 0, 0] == 7 and c[-1, -1, 0] == 114
    far = crop_affine(np.array([500.0, 500.0, 520.0, 520.0]), 40, 0.5)
    assert np.all(crop_image(img, far, 40) == 114)


def test_crop_valset_maps_boxes_and_keypoints() -> None:
    img = np.zeros((200, 300, 3), np.uint8)
    boxes = np.array([[50.0, 60.0, 110.0, 100.0], [200.0, 20.0, 240.0, 60.0]])
    kps = np.array([[[60.0, 70.0], [100.0, 90.0]], [[210.0, 30.0], [230.0, 50.0]]])
    val = ValSet([img], [boxes], [np.array([1, 1])], [kps], source="toy")
    crops = crop_valset(val, 64, 0.5)
    assert len(crops) == 2 and crops.images[0].shape == (64, 64, 3)
    for i in range(2):
        assert len(crops.boxes[i]) == 1  # the other box's centre is outside this crop
        a = crop_affine(boxes[i], 64, 0.5)
        np.testing.assert_allclose(crops.keypoints[i][0], to_crop(kps[i], a))
        np.testing.assert_allclose(crops.boxes[i][0], box_to_crop(boxes[i], a))


def test_crop_mode_sampler_centres_one_target_at_the_fill() -> None:
    from posekit.datasets.objects import brake_plate
    from posekit.learn.data import DetectionSampler
    from posekit.learn.data.config import CutPasteConfig, ShotConfig

    config = CutPasteConfig(crop_fill=(0.5, 0.7), crop_jitter=0.05, distractors=False, shots=ShotConfig(per_object=4))
    sampler = DetectionSampler({1: brake_plate(1)}, config, seed=3, image_size=(128, 128))
    sides, centres = [], []
    for i in range(12):
        s = sampler.sample(i)
        assert s.image.shape == (128, 128, 3)
        if len(s.boxes_xyxy):
            assert len(s.boxes_xyxy) == 1 and s.keypoints is not None and s.keypoints.shape == (1, K_PTS, 3)
            b = s.boxes_xyxy[0]
            sides.append(max(b[2] - b[0], b[3] - b[1]) / 128)
            centres.append(0.5 * (b[:2] + b[2:]) / 128)
    assert len(sides) >= 10
    # the visible box: at most the silhouette's (occluder patches may shrink it)
    assert max(sides) <= 0.72 and np.median(sides) >= 0.45
    assert np.abs(np.asarray(centres) - 0.5).max() <= 0.2
    again = DetectionSampler({1: brake_plate(1)}, config, seed=3, image_size=(128, 128)).sample(0)
    np.testing.assert_array_equal(again.image, sampler.sample(0).image)  # seeded


def test_crop_fill_is_validated() -> None:
    from pydantic import ValidationError

    from posekit.learn.data.config import CutPasteConfig
    from posekit.learn.train import TrainConfig

    with pytest.raises(ValidationError, match="crop_fill"):
        CutPasteConfig(crop_fill=(0.5, 1.2))
    with pytest.raises(ConfigError, match="crop_fill"):
        TrainConfig(kind="detector", crop_fill=(0.5, 0.7))


def test_l1_keypoint_term_pulls_a_far_keypoint() -> None:
    torch = pytest.importorskip("torch")
    from posekit.learn.loss import LossConfig, Targets, YoloLoss
    from posekit.learn.models import build_model

    net = build_model(1, "nano", num_keypoints=2, seed=0)
    x = torch.zeros(1, 3, 64, 64)
    boxes = torch.tensor([[[8.0, 8.0, 56.0, 56.0]]])
    kps = torch.tensor([[[[10.0, 10.0, 2.0], [54.0, 54.0, 2.0]]]])
    targets = Targets(boxes, torch.zeros(1, 1, dtype=torch.long), torch.ones(1, 1, dtype=torch.bool), kps)
    _, plain = YoloLoss(net)(net(x), targets)
    _, with_l1 = YoloLoss(net, LossConfig(kpt_l1=1.0))(net(x), targets)
    assert "kpt_l1" not in plain and with_l1["kpt_l1"] > 0
    assert with_l1["kpt"] == pytest.approx(plain["kpt"])


# -- the plugin's second pass ------------------------------------------------------------------


def _crop_model(
    tmp_path, size: int, kps_crop: np.ndarray, box_crop: np.ndarray, fill: float | None = 0.6, mirror: bool = False
):
    """A toy crop model: one constant detection at ``box_crop`` (cx, cy, w, h) with ``kps_crop`` (K, 2)."""
    kps = np.concatenate([kps_crop, np.ones((len(kps_crop), 1))], axis=1)[None]
    path = write_toy_pose_model(tmp_path / "crop.onnx", input_size=size, boxes_cxcywh=box_crop[None],
                                class_ids=np.array([0]), scores=np.array([0.9]), keypoints=kps, num_classes=1,
                                brightness_anchor=False)  # fmt: skip
    doc = {"kind": "keypoints", "input": {"width": size, "height": size},
           "classes": [{"index": 0, "name": "plate", "obj_id": 1}],
           "keypoints": {"names": [f"k{i}" for i in range(len(kps_crop))]}}  # fmt: skip
    if fill is not None:
        doc["crop"] = {"fill": fill}
    if mirror:
        doc["keypoints"]["mirror"] = {"permutation": [1, 0, 3, 2, 4], "polygon": [0, 1, 2, 3], "image_sign": -1}
    path.with_suffix(".json").write_text(json.dumps(doc))
    return path


def test_plugin_second_pass_maps_the_crop_keypoints_back(tmp_path) -> None:
    width, height, size = 1280, 720, 320
    r = size / width
    offset = np.array([0.0, (size - round(height * r)) // 2])
    box_px = np.array([400.0, 300.0, 520.0, 360.0])
    lb = box_px.reshape(2, 2) * r + offset
    first = write_toy_pose_model(tmp_path / "first.onnx", input_size=size,
                                 boxes_cxcywh=np.concatenate([lb.mean(0), lb[1] - lb[0]])[None],
                                 class_ids=np.array([0]), scores=np.array([0.9]),
                                 keypoints=np.full((1, K_PTS, 3), 160.0), num_classes=1)  # fmt: skip
    rng = np.random.default_rng(0)
    kps_crop = rng.uniform(40, 88, (K_PTS, 2))
    crop = _crop_model(tmp_path, 128, kps_crop, np.array([64.0, 64.0, 76.8, 38.4]))
    intr = CameraIntrinsics(fx=900.0, fy=900.0, cx=639.5, cy=359.5, width=width, height=height)
    frame = Frame(rgb=np.zeros((height, width, 3), np.uint8), depth=None, intrinsics=intr)
    det = OnnxKeypointDetector({"model_path": str(first), "refine_model_path": str(crop), "refine_rotations": 1})
    (d,) = det.detect(frame=frame, models={})
    assert d.extra["refined"]
    a = crop_affine(d.bbox_xyxy, 128, 0.6)
    np.testing.assert_allclose(d.keypoints, from_crop(kps_crop, a), atol=1e-3)
    plain = OnnxKeypointDetector({"model_path": str(first)}).detect(frame=frame, models={})[0]
    assert not plain.extra["refined"] and not np.allclose(plain.keypoints, d.keypoints)
    # a crop detection that misses the first-pass box keeps the first pass's keypoints
    off = _crop_model(tmp_path, 128, kps_crop, np.array([12.0, 12.0, 10.0, 10.0]))
    (kept,) = OnnxKeypointDetector(
        {"model_path": str(first), "refine_model_path": str(off), "refine_rotations": 1}
    ).detect(frame=frame, models={})
    assert not kept.extra["refined"]
    np.testing.assert_allclose(kept.keypoints, plain.keypoints)


def test_plugin_refuses_a_model_that_is_not_a_crop_model(tmp_path) -> None:
    crop = _crop_model(tmp_path, 128, np.zeros((K_PTS, 2)), np.array([64.0, 64.0, 50.0, 50.0]), fill=None)
    first = _crop_model(tmp_path / "..", 128, np.zeros((K_PTS, 2)), np.array([64.0, 64.0, 50.0, 50.0]))
    with pytest.raises(ConfigError, match="not a crop keypoint model") as err:
        OnnxKeypointDetector({"model_path": str(first), "refine_model_path": str(crop)})
    assert err.value.field == "params.refine_model_path"
    with pytest.raises(ConfigError, match=r"refine_model_path|not found"):
        OnnxKeypointDetector({"model_path": str(first), "refine_model_path": str(tmp_path / "missing")})
    with pytest.raises(InputError, match="not a crop keypoint model"):
        refine_keypoints(load_yolo(crop), np.zeros((10, 10, 3), np.uint8), np.zeros((1, 4)))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"kind": "keypoints", "input": {"width": 8, "height": 8},
                               "classes": [{"index": 0, "obj_id": 1}], "keypoints": {"names": ["a"]},
                               "crop": {"fill": 2}}))  # fmt: skip
    with pytest.raises(ConfigError, match=r"crop\.fill"):
        read_model_json(bad)


# -- the heatmap keypoint head of the crop model -----------------------------------------------


def test_heatmap_head_exports_the_same_keypoints_on_every_anchor(tmp_path) -> None:
    torch = pytest.importorskip("torch")
    from posekit.learn.export import export_onnx, onnx_parity
    from posekit.learn.models import build_model
    from posekit.learn.runtime import create_session

    net = build_model(1, "nano", num_keypoints=K_PTS, seed=1, keypoint_head="heatmap")
    net.train()
    net(torch.rand(2, 3, 64, 64))  # move the BN statistics off their defaults
    net.eval()
    assert net.arch()["keypoint_head"] == "heatmap"
    path = export_onnx(net, tmp_path / "model.onnx", input_size=(64, 64), class_names=["plate"])
    blob = np.random.default_rng(0).random((1, 3, 64, 64), dtype=np.float32)
    assert onnx_parity(net, path, blob)["max_abs"] < 1e-4
    (out,) = create_session(path).run(None, {"images": blob})
    assert out.shape[1] == 4 + 1 + 3 * K_PTS
    kp_rows = out[0, 5:]
    np.testing.assert_allclose(kp_rows, kp_rows[:, :1].repeat(kp_rows.shape[1], axis=1))  # one object per image
    p = net.flatten(net(torch.from_numpy(blob)))
    w = p["heat"].softmax(-1)
    np.testing.assert_allclose(p["kpt_agg"][..., :2].detach(), (w[..., None] * p["heat_xy"]).sum(2).detach(), rtol=1e-5)
    with pytest.raises(ConfigError, match="keypoint_head"):
        build_model(1, "nano", num_keypoints=2, keypoint_head="mesh")


def test_heatmap_loss_trains_the_central_targets_keypoints() -> None:
    torch = pytest.importorskip("torch")
    from posekit.learn.loss import LossConfig, Targets, YoloLoss
    from posekit.learn.models import build_model

    torch.manual_seed(0)
    net = build_model(1, "nano", num_keypoints=2, seed=0, keypoint_head="heatmap")
    x = torch.rand(2, 3, 64, 64)
    # image 0 has two targets: the central one (its keypoints) is the one trained; image 1 has none
    boxes = torch.tensor([[[16.0, 16.0, 48.0, 48.0], [0.0, 0.0, 8.0, 8.0]], [[0.0, 0.0, 0.0, 0.0]] * 2])
    kps = torch.zeros(2, 2, 2, 3)
    kps[0, 0] = torch.tensor([[20.0, 22.0, 2.0], [44.0, 40.0, 1.0]])
    kps[0, 1] = torch.tensor([[2.0, 2.0, 2.0], [6.0, 6.0, 2.0]])
    mask = torch.tensor([[True, True], [False, False]])
    targets = Targets(boxes, torch.zeros(2, 2, dtype=torch.long), mask, kps)
    loss = YoloLoss(net, LossConfig(kpt_l1=10.0))
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3)
    first = None
    for _ in range(30):
        total, parts = loss(net(x), targets)
        first = first or parts
        opt.zero_grad()
        total.backward()
        opt.step()
    assert {"heat", "kpt_l1", "kobj"} <= set(parts) and "kpt" not in parts
    assert parts["kpt_l1"] < 0.5 * first["kpt_l1"] and parts["heat"] < first["heat"]
    net.eval()
    with torch.no_grad():
        agg = net.flatten(net(x))["kpt_agg"][0, :, :2]
    err = (agg - kps[0, 0, :, :2]).norm(dim=-1)
    assert float(err.max()) < float((kps[0, 1, :, :2] - kps[0, 0, :, :2]).norm(dim=-1).min())  # not the corner box's


def test_second_pass_relabels_keypoints_by_their_winding(tmp_path) -> None:
    """A crop model trained modulo the plate's mirror: a set that winds the wrong way is relabelled."""
    from posekit.geometry.keypoints import signed_area

    face_up = np.array([[40.0, 80.0], [90.0, 80.0], [80.0, 50.0], [50.0, 50.0], [65.0, 65.0]])  # BL BR TR TL ref
    assert signed_area(face_up[:4]) < 0  # image y runs down: a front-facing plate winds negatively
    mirrored = face_up[[1, 0, 3, 2, 4]]
    rgb = np.zeros((720, 1280, 3), np.uint8)
    box = np.array([[500.0, 300.0, 620.0, 360.0]])
    for kps, name in ((face_up, "a"), (mirrored, "b")):
        (tmp_path / name).mkdir()
        path = _crop_model(tmp_path / name, 128, kps, np.array([64.0, 64.0, 76.8, 38.4]), mirror=True)
        out, ok = refine_keypoints(load_yolo(path), rgb, box, rotations=1)
        assert ok.all()
        np.testing.assert_allclose(out[0, :, :2], from_crop(face_up, crop_affine(box[0], 128, 0.6)), atol=1e-3)


def test_trainer_gives_the_mirror_to_the_model_and_its_ema(tmp_path) -> None:
    pytest.importorskip("torch")
    from posekit.geometry.keypoints import KeypointMirror
    from posekit.learn.train import TrainConfig, Trainer

    mirror = KeypointMirror((1, 0, 3, 2, 4), (0, 1, 2, 3), -1)
    config = TrainConfig(kind="keypoints", imgsz=64, crop_fill=(0.5, 0.7), workers=0)
    trainer = Trainer(config, num_classes=1, num_keypoints=5, sampler=None, out_dir=tmp_path, keypoint_mirror=mirror)
    assert trainer.model.heatmap and trainer.model.keypoint_mirror is mirror
    assert trainer.ema.module.keypoint_mirror == mirror  # validation relabels with the EMA weights
