"""posekit.learn.ssd: priors, offsets, matching, the loss (hard negatives), training, resume, export parity, CLI."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from yolo_toys import RectangleSampler  # noqa: E402

from posekit.errors import ConfigError  # noqa: E402
from posekit.learn.loss import Targets  # noqa: E402
from posekit.learn.ssd import (  # noqa: E402
    PriorConfig,
    SsdLoss,
    build_ssd,
    decode_torch,
    encode_torch,
    export_ssd,
    match_priors,
    ssd_output_json,
    ssd_parity,
)
from posekit.learn.ssd_runtime import decode_offsets, encode_offsets, make_priors  # noqa: E402
from posekit.learn.train import CHECKPOINT, TrainConfig, Trainer, run_training  # noqa: E402
from posekit.learn.validate import sampler_valset  # noqa: E402

TINY = TrainConfig(epochs=2, images_per_epoch=16, batch=8, imgsz=64, workers=0, threads=1, warmup_steps=2, arch="ssd")


def test_priors_tile_every_level_with_the_ssd_scales_and_ratios() -> None:
    priors = make_priors([(4, 4), (2, 2)], (64, 64), (0.2, 0.5, 0.9), ((2.0,), (2.0, 3.0)))
    assert priors.shape == (4 * 4 * 4 + 2 * 2 * 6, 4)
    first = priors[:4]  # cell (0, 0) of level 0: s, sqrt(s·s'), then ratio 2 and 1/2
    np.testing.assert_allclose(first[:, :2], 0.125)
    np.testing.assert_allclose(first[:, 2:], [[0.2, 0.2], [0.1**0.5, 0.1**0.5], [0.2 * 2**0.5, 0.2 / 2**0.5],
                                              [0.2 / 2**0.5, 0.2 * 2**0.5]], rtol=1e-6)  # fmt: skip
    np.testing.assert_allclose(priors[4, :2], [0.375, 0.125])  # the next cell of the row
    level1 = priors[64:70]
    np.testing.assert_allclose(level1[:, :2], 0.25)
    np.testing.assert_allclose(level1[4, 2:], [0.5 * 3**0.5, 0.5 / 3**0.5], rtol=1e-6)
    assert priors.min() >= 0 and priors.max() <= 1
    with pytest.raises(ConfigError, match="need L \\+ 1 scales"):
        make_priors([(4, 4)], (64, 64), (0.2,), ((2.0,),))


def test_offsets_round_trip_in_numpy_and_torch_alike() -> None:
    rng = np.random.default_rng(0)
    priors = np.concatenate([rng.uniform(0.2, 0.8, (50, 2)), rng.uniform(0.05, 0.5, (50, 2))], 1).astype(np.float32)
    lo = rng.uniform(0.0, 0.5, (50, 2))
    boxes = np.concatenate([lo, lo + rng.uniform(0.05, 0.5, (50, 2))], 1)
    offsets = encode_offsets(boxes, priors)
    np.testing.assert_allclose(decode_offsets(offsets, priors), boxes, atol=1e-6)
    t_off = encode_torch(torch.from_numpy(boxes).float(), torch.from_numpy(priors), (0.1, 0.2))
    np.testing.assert_allclose(t_off.numpy(), offsets, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(decode_torch(t_off, torch.from_numpy(priors), (0.1, 0.2)).numpy(), boxes, atol=1e-5)
    # a box equal to its prior encodes to zero; the variances scale the offsets (0.1 centre, 0.2 size)
    same = np.concatenate([priors[:, :2] - priors[:, 2:] / 2, priors[:, :2] + priors[:, 2:] / 2], 1)
    np.testing.assert_allclose(encode_offsets(same, priors), 0.0, atol=1e-5)
    shifted = same + np.array([0.01, 0, 0.01, 0])
    np.testing.assert_allclose(encode_offsets(shifted, priors)[:, 0], 0.01 / (0.1 * priors[:, 2]), rtol=1e-4)


def test_matching_takes_iou_at_least_half_and_the_best_prior_of_every_box() -> None:
    priors = torch.tensor([[0.25, 0.25, 0.5, 0.5], [0.3, 0.25, 0.5, 0.5], [0.75, 0.75, 0.2, 0.2],
                           [0.75, 0.75, 0.5, 0.5], [0.5, 0.5, 0.1, 0.1]])  # fmt: skip
    gt = torch.tensor([[[0.0, 0.0, 0.5, 0.5],  # prior 0 exactly, prior 1 at IoU 0.82
                        [0.6, 0.6, 0.7, 0.7],  # small: no prior reaches 0.5, its best (prior 2) is forced
                        [0.45, 0.45, 0.55, 0.55]]])  # padded (mask False), prior 4 exactly: ignored  # fmt: skip
    mask = torch.tensor([[True, True, False]])
    gt_index, pos = match_priors(priors, gt, mask)
    assert pos[0].tolist() == [True, True, True, False, False]
    assert gt_index[0, :3].tolist() == [0, 0, 1]
    empty_idx, empty_pos = match_priors(priors, torch.zeros(1, 0, 4), torch.zeros(1, 0, dtype=torch.bool))
    assert not empty_pos.any() and empty_idx.shape == (1, 5)


class _Stub:
    """What SsdLoss reads of a model: flatten() and the prior config."""

    def __init__(self, loc: torch.Tensor, conf: torch.Tensor, priors: torch.Tensor) -> None:
        self.out, self.priors = {"loc": loc, "conf": conf, "priors": priors}, PriorConfig()

    def flatten(self, maps):
        return self.out


def test_the_loss_takes_the_hardest_negatives_three_per_positive() -> None:
    n = 20
    centres = torch.linspace(0.05, 0.95, n)
    priors = torch.stack([centres, torch.full((n,), 0.5), torch.full((n,), 0.04), torch.full((n,), 0.04)], 1)
    conf = torch.zeros(1, n, 3)
    conf[0, :, 1] = torch.arange(n, dtype=torch.float32) / 4  # class-1 logit grows: later negatives are harder
    target_prior = priors[2]
    gt = torch.cat([target_prior[:2] - 0.02, target_prior[:2] + 0.02])[None, None] * 64  # one box on prior 2, px
    targets = Targets(gt, torch.tensor([[1]]), torch.tensor([[True]]))
    loss = SsdLoss(_Stub(torch.zeros(1, n, 4), conf, priors))  # type: ignore[arg-type]
    total, parts = loss([torch.zeros(1, 1, 8, 8)], targets)
    ce = torch.nn.functional.cross_entropy(conf[0], torch.zeros(n, dtype=torch.long), reduction="none")
    expected_cls = float(torch.nn.functional.cross_entropy(conf[0, 2:3], torch.tensor([2])) + ce[-3:].sum())
    assert parts["cls"] == pytest.approx(expected_cls, rel=1e-5)  # the positive + the 3 hardest negatives
    assert parts["box"] == pytest.approx(0.0, abs=1e-5)  # the box is its prior: zero offsets
    assert float(total) == pytest.approx(parts["cls"] + parts["box"], rel=1e-5)


def test_box_balance_gives_every_box_the_same_weight_in_the_class_term() -> None:
    """A large box matched by 3 priors and a thin one by 1: balanced, each box's positives weigh 2 in all."""
    from posekit.learn.ssd import _box_balance_weights

    gt_index = torch.tensor([[0, 0, 0, 1, 0, 0]])
    pos = torch.tensor([[True, True, True, True, False, False]])
    w = _box_balance_weights(gt_index, pos, boxes=2)
    np.testing.assert_allclose(w.numpy(), [[2 / 3, 2 / 3, 2 / 3, 2.0, 1.0, 1.0]], rtol=1e-6)
    assert float(w[pos].sum()) == pytest.approx(float(pos.sum()))  # the positives' total is unchanged
    n = 6
    priors = torch.tensor([[0.1, 0.5, 0.2, 0.2]] * 3 + [[0.8, 0.5, 0.04, 0.3]] + [[0.5, 0.1, 0.1, 0.1]] * 2)
    conf = torch.zeros(1, n, 3)
    conf[0, 3, 0] = 4.0  # the thin box's one prior calls it background: its loss is the largest
    stub = _Stub(torch.zeros(1, n, 4), conf, priors)
    gt = torch.tensor([[[0.0, 0.4, 0.2, 0.6], [0.78, 0.35, 0.82, 0.65]]]) * 64
    targets = Targets(gt, torch.tensor([[0, 1]]), torch.tensor([[True, True]]))
    plain = SsdLoss(stub)([torch.zeros(1, 1, 8, 8)], targets)[1]["cls"]  # type: ignore[arg-type]
    balanced = SsdLoss(stub, box_balance=True)([torch.zeros(1, 1, 8, 8)], targets)[1]["cls"]  # type: ignore[arg-type]
    assert balanced > 1.2 * plain  # the thin box's loss now counts as much as the three priors of the large one


def test_the_loss_falls_on_a_tiny_batch_in_a_few_steps() -> None:
    from posekit.learn.train import collate, prepare_sample

    sampler = RectangleSampler(2, 64, seed=1)
    images, targets = collate([prepare_sample(sampler.sample(i), 64, 0) for i in range(8)])
    torch.manual_seed(0)
    net = build_ssd(2, seed=0)
    loss = SsdLoss(net)
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        total, _parts = loss(net(images), targets)
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(float(total.detach()))
    assert all(np.isfinite(losses)) and np.mean(losses[-3:]) < 0.5 * np.mean(losses[:3])


def test_ssd_resume_after_an_interrupted_epoch_gives_the_same_weights(tmp_path: Path) -> None:
    def trainer(out: Path, config: TrainConfig = TINY) -> Trainer:
        return Trainer(config, num_classes=2, num_keypoints=0, sampler=RectangleSampler(2, 64, seed=1), out_dir=out)

    straight = trainer(tmp_path / "a")
    straight.fit()

    class KilledError(Exception):
        pass

    def kill(step: int, parts: dict[str, float]) -> None:
        if victim.epoch == 1:
            raise KilledError

    victim = trainer(tmp_path / "b")
    with pytest.raises(KilledError):
        victim.fit(on_step=kill)
    resumed = trainer(tmp_path / "b")
    assert resumed.fit(resume=True).resumed_from == 1
    a, b = straight.ema.module.state_dict(), resumed.ema.module.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(ConfigError, match=r"another run \(arch: checkpoint 'ssd', now 'yolo'\)"):
        trainer(tmp_path / "b", replace(TINY, arch="yolo")).fit(resume=True)
    assert torch.load(tmp_path / "b" / CHECKPOINT, weights_only=False)["config"]["arch"] == "ssd"


def test_export_matches_torch_and_the_layout_json(tmp_path: Path) -> None:
    net = build_ssd(3, seed=0).eval()
    path = tmp_path / "model.onnx"
    export_ssd(net, path, input_size=(96, 64), class_names=["a", "b", "c"])
    blob = np.random.default_rng(0).uniform(0, 1, (1, 3, 64, 96)).astype(np.float32)
    parity = ssd_parity(net, path, blob)
    assert parity["scores"] < 1e-5 and parity["coords_px"] < 1e-3
    out = ssd_output_json(net, (96, 64))
    n = (8 * 12 + 4 * 6 + 2 * 3) * 6
    assert out["boxes"]["shape"] == [1, n, 4] and out["scores"]["shape"] == [1, n, 4]
    assert out["scores"]["background_index"] == 0 and out["decoded"] is True and out["variances"] == [0.1, 0.2]
    with torch.no_grad():
        boxes, scores = net.inference(torch.from_numpy(blob))
    np.testing.assert_allclose(scores.sum(-1).numpy(), 1.0, atol=1e-5)  # softmax incl. the background
    assert boxes.min() >= 0 and boxes.max() <= 1


def test_a_whole_ssd_run_writes_a_model_the_plugin_loads(tmp_path: Path) -> None:
    import trimesh

    from posekit.plugins.detectors.ssd_onnx import SsdOnnxDetector
    from posekit.types import CameraIntrinsics, Frame, FrameId, ObjectModel

    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    models = {o: ObjectModel.from_arrays(o, box.vertices, box.faces, name=n) for o, n in ((3, "red"), (5, "green"))}
    sampler = RectangleSampler(2, 64, seed=2)
    val = sampler_valset(sampler, range(1000, 1004), [3, 5])
    run_training(replace(TINY, epochs=1), source=SimpleNamespace(models=models), out_dir=tmp_path, sampler=sampler,
                 val=val, command="posekit train detector --arch ssd ...")  # fmt: skip
    doc = json.loads((tmp_path / "model.json").read_text())
    assert doc["kind"] == "detector" and doc["arch"]["name"] == "ssd" and doc["training"]["config"]["arch"] == "ssd"
    assert doc["output"]["layout"] == "ssd" and doc["output"]["scores"]["shape"][2] == 3
    assert doc["arch"]["priors"]["variances"] == [0.1, 0.2] and doc["input"]["width"] == 64
    assert doc["metrics"]["onnx_parity_max_abs"]["max_abs"] < 1e-4 and doc["metrics"]["map50"] is not None
    det = SsdOnnxDetector({"model_path": str(tmp_path), "conf_threshold": 0.0})
    assert det._model is not None and det._model.class_obj_ids == (3, 5)
    intr = CameraIntrinsics(fx=50.0, fy=50.0, cx=32, cy=32, width=64, height=64)
    frame = Frame(rgb=sampler.sample(7).image, depth=None, intrinsics=intr, frame_id=FrameId(0, 0))
    found = det.detect(frame=frame, models=models)
    assert found and all(d.obj_id in (3, 5) for d in found)


def test_config_and_cli_take_the_ssd_arch(monkeypatch, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"arch: expected one of \['yolo', 'ssd'\], got 'rcnn'"):
        TrainConfig(arch="rcnn")
    with pytest.raises(ConfigError, match="arch: expected 'yolo' for a keypoint model"):
        TrainConfig(kind="keypoints", arch="ssd")
    import posekit.learn.train as train_module
    from posekit.cli import main

    seen = {}

    def fake_run(config, **kw):
        seen.update(config=config, command=kw["command"])
        return SimpleNamespace(history=[])

    monkeypatch.setattr(train_module, "run_training", fake_run)
    monkeypatch.setattr(train_module, "resolve_source", lambda models, scenario: None)
    assert main(["train", "detector", "--arch", "ssd", "--scenario", "tools-table", "--out", str(tmp_path)]) == 0
    assert seen["config"].arch == "ssd" and "--arch ssd" in seen["command"]
    assert (seen["config"].epochs, seen["config"].imgsz) == (30, 384)  # the SSD recipe
    assert main(["train", "detector", "--scenario", "tools-table", "--out", str(tmp_path)]) == 0
    assert seen["config"].arch == "yolo" and "--arch" not in seen["command"]
