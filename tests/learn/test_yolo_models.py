"""posekit.learn.models, loss and export: shapes, presets, the assigner, and the torch → ONNX Runtime round trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from posekit.errors import ConfigError  # noqa: E402
from posekit.learn.export import export_onnx, onnx_parity, write_model_json  # noqa: E402
from posekit.learn.loss import LossConfig, Targets, YoloLoss, bbox_ciou, task_aligned_assign  # noqa: E402
from posekit.learn.models import PRESETS, build_model, count_parameters, make_anchors  # noqa: E402
from posekit.learn.runtime import create_session, expected_anchors, load_yolo, read_model_json  # noqa: E402


def test_presets_sizes() -> None:
    nano, small = (count_parameters(build_model(3, s)) for s in ("nano", "small"))
    assert 1.0e6 < nano < 2.0e6 and small > 3 * nano
    pose = count_parameters(build_model(1, "nano", num_keypoints=5))
    assert pose > count_parameters(build_model(1, "nano"))
    with pytest.raises(ConfigError, match="unknown size preset 'huge'"):
        build_model(1, "huge")
    assert set(PRESETS) == {"nano", "small"}


@pytest.mark.parametrize(("nk", "size"), [(0, (64, 64)), (5, (96, 64))])
def test_inference_layout(nk: int, size: tuple[int, int]) -> None:
    net = build_model(3, "nano", num_keypoints=nk).eval()
    w, h = size
    with torch.no_grad():
        out = net.inference(torch.rand(2, 3, h, w))
        maps = net(torch.rand(1, 3, h, w))
    assert out.shape == (2, 4 + 3 + 3 * nk, expected_anchors(w, h))
    assert [m.shape[2:] for m in maps] == [(h // 8, w // 8), (h // 16, w // 16), (h // 32, w // 32)]
    scores = out[:, 4:7]
    assert scores.min() >= 0 and scores.max() <= 1  # after the sigmoid
    assert (out[:, 2:4] > 0).all()  # widths and heights
    if nk:
        vis = out[:, 7 + 2 :: 3]
        assert vis.min() >= 0 and vis.max() <= 1


def test_same_seed_same_weights() -> None:
    a, b, c = build_model(2, seed=3), build_model(2, seed=3), build_model(2, seed=4)
    wa, wb, wc = (next(m.parameters()).detach() for m in (a, b, c))
    assert torch.equal(wa, wb) and not torch.equal(wa, wc)


def test_anchor_grid() -> None:
    anchors, strides = make_anchors([(2, 3), (1, 2)], (8, 16))
    assert anchors.tolist()[:4] == [[0.5, 0.5], [1.5, 0.5], [2.5, 0.5], [0.5, 1.5]]
    assert strides[:, 0].tolist() == [8] * 6 + [16] * 2


def test_ciou_of_equal_boxes_is_one_and_falls_with_offset() -> None:
    a = torch.tensor([[10.0, 10.0, 30.0, 40.0]])
    assert bbox_ciou(a, a).item() == pytest.approx(1.0, abs=1e-6)
    shifted = a + torch.tensor([5.0, 0.0, 5.0, 0.0])
    assert bbox_ciou(a, shifted).item() < 0.6


def test_task_aligned_assigner_picks_anchors_inside_the_boxes() -> None:
    anchors, strides = make_anchors([(8, 8)], (8,))
    px = anchors * strides  # 64 anchors on a 64×64 image
    boxes = torch.tensor([[[0.0, 0.0, 24.0, 24.0], [32.0, 32.0, 64.0, 64.0], [0.0, 0.0, 0.0, 0.0]]])
    targets = Targets(boxes, torch.tensor([[0, 1, 0]]), torch.tensor([[True, True, False]]))
    pred = boxes[0, [0]].expand(64, 4).clone()  # every anchor predicts the first box
    pred[px[:, 0] > 32] = boxes[0, 1]
    scores = torch.full((1, 64, 2), 0.5)
    gt_index, fg, target_scores, target_boxes = task_aligned_assign(
        scores, pred[None], px, targets, LossConfig(top_k=4)
    )
    assert fg.sum() == 8  # top 4 per real box, the padded box takes none
    inside0 = (px[:, 0] < 24) & (px[:, 1] < 24)
    assert fg[0][gt_index[0] == 0].sum() == 4 and inside0[fg[0] & (gt_index[0] == 0)].all()
    assert (target_scores[0, fg[0]].amax(-1) > 0).all() and (target_scores[0, ~fg[0]] == 0).all()
    assert torch.equal(target_boxes[0, fg[0] & (gt_index[0] == 1)][0], boxes[0, 1])
    assert (target_scores[0, fg[0] & (gt_index[0] == 1)].argmax(-1) == 1).all()


def test_loss_is_finite_with_and_without_boxes_and_backpropagates() -> None:
    net = build_model(2, "nano", num_keypoints=5)
    loss = YoloLoss(net)
    images = torch.rand(2, 3, 64, 64)
    kp = torch.rand(2, 1, 5, 3) * 40 + 10
    kp[..., 2] = 2
    targets = Targets(torch.tensor([[[10.0, 12.0, 40.0, 50.0]], [[0.0, 0.0, 0.0, 0.0]]]), torch.tensor([[1], [0]]),
                      torch.tensor([[True], [False]]), kp)  # fmt: skip
    total, parts = loss(net(images), targets)
    assert torch.isfinite(total) and set(parts) == {"cls", "box", "dfl", "kpt", "kobj"}
    total.backward()
    assert all(p.grad is not None for p in net.kpt_head.parameters())
    empty = Targets(torch.zeros(2, 0, 4), torch.zeros(2, 0, dtype=torch.long), torch.zeros(2, 0, dtype=torch.bool))
    total, parts = YoloLoss(build_model(2))(build_model(2)(images), empty)
    assert torch.isfinite(total) and parts["box"] == 0


@pytest.mark.parametrize("nk", [0, 5])
def test_export_round_trip_torch_and_onnxruntime_agree(tmp_path: Path, nk: int) -> None:
    net = build_model(2 if nk == 0 else 1, "nano", num_keypoints=nk, seed=1)
    net.train()
    for _ in range(2):  # move the BN statistics off their defaults
        net(torch.rand(2, 3, 96, 96))
    net.eval()
    names = ["cup", "mug"] if nk == 0 else ["plate"]
    path = export_onnx(net, tmp_path / "model.onnx", input_size=(96, 64), class_names=names)
    blob = np.random.default_rng(0).random((1, 3, 64, 96), dtype=np.float32)
    parity = onnx_parity(net, path, blob)
    assert parity["max_abs"] < 1e-4 and parity["scores"] < 1e-5
    session = create_session(path)
    (out,) = session.run(None, {"images": blob})
    assert out.shape == (1, 4 + len(names) + 3 * nk, expected_anchors(96, 64))
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["task"] == ("pose" if nk else "detect") and meta["imgsz"] == "[64, 96]"
    assert meta["names"] == str(dict(enumerate(names))) and (("kpt_shape" in meta) == bool(nk))
    write_model_json(tmp_path, net=net, kind="keypoints" if nk else "detector", input_size=(96, 64),
                     classes=[(n, i + 3) for i, n in enumerate(names)], keypoint_names=[f"k{i}" for i in range(nk)],
                     training={"seed": 1}, metrics={"map50": None})  # fmt: skip
    info = read_model_json(tmp_path / "model.json")
    assert info.class_obj_ids == tuple(range(3, 3 + len(names))) and info.num_keypoints == nk
    doc = json.loads((tmp_path / "model.json").read_text())
    assert doc["output"]["shape"] == list(out.shape) and doc["onnx"]["sha256"]
    model = load_yolo(tmp_path)  # the folder: model.onnx + model.json
    assert model.num_keypoints == nk and model.input_size == (96, 64)


def test_the_keypoint_export_runs_through_detectors_onnx_keypoints(tmp_path: Path) -> None:
    """posekit's pose export in the layout the existing ONNX keypoint detector reads, unchanged."""
    from posekit.plugins.detectors.onnx_keypoints import OnnxKeypointDetector
    from posekit.testing.scenes import default_plate_scene

    net = build_model(1, "nano", num_keypoints=5, seed=2).eval()
    with torch.no_grad():  # a confident head: every anchor scores high, so detections come out
        net.cls_head[0][-1].bias.fill_(4.0)
    path = export_onnx(net, tmp_path / "model.onnx", input_size=(320, 320), class_names=["brake_plate"])
    frame = default_plate_scene().frame.without_gt()
    theirs = OnnxKeypointDetector({"model_path": str(path), "input_size": 320, "class_to_obj_id": {0: 1}})
    found = theirs.detect(frame=frame, models={})
    ours = load_yolo(path, class_obj_ids=[1]).predict(frame.rgb, conf_threshold=0.25, iou_threshold=0.7)
    assert len(found) == len(ours) > 0
    np.testing.assert_allclose([d.bbox_xyxy for d in found], ours.boxes_xyxy, atol=0.05)
    # both map keypoints back as pixel centres, the exact inverse of the letterbox
    np.testing.assert_allclose([d.keypoints for d in found], ours.keypoints[..., :2], atol=0.05)


def test_model_paths_resolve_to_the_shipped_models_when_not_found_locally(tmp_path: Path, monkeypatch) -> None:
    from posekit.learn import runtime
    from posekit.learn.runtime import resolve_model_path, shipped_models_dir

    assert (shipped_models_dir() / "__init__.py").is_file()  # the posekit.models package
    shipped = tmp_path / "shipped"
    (shipped / "scene-x" / "detector").mkdir(parents=True)
    monkeypatch.setattr(runtime, "shipped_models_dir", lambda: shipped)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    assert resolve_model_path("models/scene-x/detector") == shipped / "scene-x" / "detector"
    assert resolve_model_path("scene-x/detector") == shipped / "scene-x" / "detector"
    (work / "models" / "scene-x" / "detector").mkdir(parents=True)  # a local folder of that name wins
    assert resolve_model_path("models/scene-x/detector") == Path("models/scene-x/detector")
    with pytest.raises(ConfigError, match=r"model not found: models/nope/detector \(looked in .*work and in the"):
        resolve_model_path("models/nope/detector")
    absolute = tmp_path / "absent.onnx"
    assert resolve_model_path(absolute) == absolute  # absolute paths are never redirected
