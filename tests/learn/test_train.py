"""posekit.learn.train: a tiny model learns, resuming after a kill gives the same weights, a whole run's outputs."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from yolo_toys import RectangleSampler  # noqa: E402

from posekit.errors import ConfigError  # noqa: E402
from posekit.learn.train import CHECKPOINT, TrainConfig, Trainer, prepare_sample, run_training  # noqa: E402
from posekit.learn.validate import sampler_valset  # noqa: E402

TINY = TrainConfig(epochs=2, images_per_epoch=16, batch=8, imgsz=64, workers=0, threads=1, warmup_steps=2)


def _trainer(out: Path, config: TrainConfig = TINY, **kw) -> Trainer:
    sampler = RectangleSampler(2, 64, seed=1, keypoints=config.kind == "keypoints")
    nk = 5 if config.kind == "keypoints" else 0
    return Trainer(config, num_classes=2, num_keypoints=nk, sampler=sampler, out_dir=out, **kw)


def _weights(trainer: Trainer) -> dict[str, torch.Tensor]:
    return {**{f"m.{k}": v for k, v in trainer.model.state_dict().items()},
            **{f"e.{k}": v for k, v in trainer.ema.module.state_dict().items()}}  # fmt: skip


def test_a_tiny_model_trains_with_the_loss_falling(tmp_path: Path) -> None:
    config = replace(TINY, epochs=1, images_per_epoch=96, lr=4e-3)
    losses: list[float] = []
    trainer = _trainer(tmp_path, config)
    trainer.fit(on_step=lambda i, parts: losses.append(parts["total"]))
    assert len(losses) == 12 and all(np.isfinite(losses))
    assert np.mean(losses[-3:]) < 0.5 * np.mean(losses[:3])


def test_resume_after_an_interrupted_epoch_gives_the_same_weights(tmp_path: Path) -> None:
    config = replace(TINY, epochs=3, kind="keypoints")
    straight = _trainer(tmp_path / "a", config)
    straight.fit()

    class KilledError(Exception):
        pass

    def kill_in_epoch_2(step: int, parts: dict[str, float]) -> None:
        if victim.epoch == 1 and step == 1:
            raise KilledError

    victim = _trainer(tmp_path / "b", config)
    with pytest.raises(KilledError):
        victim.fit(on_step=kill_in_epoch_2)
    assert torch.load(tmp_path / "b" / CHECKPOINT, weights_only=False)["epoch"] == 1
    with pytest.raises(ConfigError, match="pass --resume to continue it"):
        _trainer(tmp_path / "b", config).fit()
    resumed = _trainer(tmp_path / "b", config)
    result = resumed.fit(resume=True)
    assert result.resumed_from == 1 and resumed.epoch == 3
    a, b = _weights(straight), _weights(resumed)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert [h["loss_total"] for h in straight.history] == [h["loss_total"] for h in resumed.history]
    with pytest.raises(ConfigError, match=r"another run \(imgsz: checkpoint 64, now 96"):
        _trainer(tmp_path / "b", replace(config, imgsz=96)).fit(resume=True)


def test_resume_refuses_a_checkpoint_of_other_training_data(tmp_path: Path) -> None:
    from posekit.learn.data.config import CutPasteConfig

    def trainer(config: CutPasteConfig) -> Trainer:
        sampler = RectangleSampler(2, 64, seed=1)
        sampler.config = config  # what a DetectionSampler carries: the generator's settings
        return Trainer(replace(TINY, epochs=2), num_classes=2, num_keypoints=0, sampler=sampler, out_dir=tmp_path)

    class KilledError(Exception):
        pass

    def kill_in_epoch_2(step: int, parts: dict[str, float]) -> None:
        if first.epoch == 1:
            raise KilledError

    first = trainer(CutPasteConfig())
    with pytest.raises(KilledError):
        first.fit(on_step=kill_in_epoch_2)
    with pytest.raises(ConfigError, match=r"another run \(data.backgrounds: checkpoint True, now False\)"):
        trainer(CutPasteConfig(backgrounds=False)).fit(resume=True)
    assert trainer(CutPasteConfig()).fit(resume=True).resumed_from == 1


def test_worker_processes_give_the_same_batches(tmp_path: Path) -> None:
    config = replace(TINY, epochs=1)
    inline = _trainer(tmp_path / "a", config)
    inline.fit()
    spawned = _trainer(tmp_path / "b", replace(config, workers=1))
    spawned.fit()
    a, b = _weights(inline), _weights(spawned)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_prepare_sample_letterboxes_other_sizes() -> None:
    sample = RectangleSampler(1, 64).sample(0)
    wide = replace(sample, image=np.zeros((32, 64, 3), np.uint8), keypoints=np.zeros((len(sample.boxes_xyxy), 5, 3)))
    image, boxes, classes, kpts = prepare_sample(wide, 128, 5)
    assert image.shape == (128, 128, 3) and image[0, 0, 0] == 114  # scale 2, 32 px grey bands
    np.testing.assert_allclose(boxes[:, 1], sample.boxes_xyxy[:, 1] * 2 + 32)
    assert kpts.shape == (len(boxes), 5, 3) and classes.dtype == np.int64


def test_config_is_checked() -> None:
    with pytest.raises(ConfigError, match=r"imgsz: expected a multiple of 32, ≥ 32, got 100"):
        TrainConfig(imgsz=100)
    with pytest.raises(ConfigError, match=r"kind: expected one of"):
        TrainConfig(kind="rotation")


def test_a_whole_run_writes_model_onnx_json_and_curve(tmp_path: Path) -> None:
    from types import SimpleNamespace

    import trimesh

    from posekit.learn.runtime import load_yolo
    from posekit.plugins.detectors.yolo_onnx import YoloOnnxDetector
    from posekit.types import ObjectModel

    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    models = {o: ObjectModel.from_arrays(o, box.vertices, box.faces, name=n) for o, n in ((3, "red"), (5, "green"))}
    sampler = RectangleSampler(2, 64, seed=2)
    val = sampler_valset(sampler, range(1000, 1004), [3, 5])
    result = run_training(replace(TINY, epochs=1), source=SimpleNamespace(models=models), out_dir=tmp_path,
                          sampler=sampler, val=val, command="posekit train detector ...")  # fmt: skip
    assert len(result.history) == 1
    doc = json.loads((tmp_path / "model.json").read_text())
    assert doc["kind"] == "detector" and doc["size"] == "nano" and doc["input"]["pad_value"] == 114
    assert [(c["name"], c["obj_id"]) for c in doc["classes"]] == [("red", 3), ("green", 5)]
    assert doc["training"]["command"] == "posekit train detector ..." and doc["training"]["seed"] == 0
    assert doc["metrics"]["onnx_parity_max_abs"]["max_abs"] < 1e-4 and "map50" in doc["metrics"]
    assert (tmp_path / "curve.png").stat().st_size > 1000
    model = load_yolo(tmp_path)
    assert model.class_obj_ids == (3, 5) and model.input_size == (64, 64)
    YoloOnnxDetector({"model_path": str(tmp_path)})  # builds: the folder is a valid model


def test_cli_train_without_torch_says_to_install_the_learn_extra(monkeypatch, capsys, tmp_path: Path) -> None:
    from posekit.cli import main

    monkeypatch.setitem(sys.modules, "torch", None)
    assert main(["train", "detector", "--scenario", "retail-fallen", "--out", str(tmp_path)]) == 2
    assert "install the learn extra" in capsys.readouterr().err.replace("\n", " ")


def test_cli_train_rejects_a_bad_kind_and_no_models(capsys, tmp_path: Path) -> None:
    from posekit.cli import main

    assert main(["train", "segmenter", "--scenario", "retail-fallen", "--out", str(tmp_path)]) == 2
    kinds = "['detector', 'keypoints', 'rotation', 'grid-transformer', 'pape']"
    assert f"kind: expected one of {kinds}, got 'segmenter'" in capsys.readouterr().err
    assert main(["train", "detector", "--out", str(tmp_path)]) == 2
    assert "give --models" in capsys.readouterr().err


def test_scenario_valset_reuses_its_rendering_only_for_the_same_settings(tmp_path: Path) -> None:
    from posekit.datasets.objects import get_object
    from posekit.learn.validate import scenario_valset

    models = {1: get_object("cup_noodle")}
    root = tmp_path / "val"
    kw = dict(class_obj_ids=[1], models=models, scenes=1, frames=1)
    first = scenario_valset("retail-fallen", root, seed=1, **kw)
    stamp = (root / "synth_info.json").stat().st_mtime_ns
    again = scenario_valset("retail-fallen", root, seed=1, **kw)
    assert (root / "synth_info.json").stat().st_mtime_ns == stamp  # reused, not rendered again
    np.testing.assert_array_equal(again.images[0], first.images[0])
    other = scenario_valset("retail-fallen", root, seed=2, **kw)  # another seed: rendered afresh
    assert json.loads((root / "synth_info.json").read_text())["seed"] == 2
    assert not np.array_equal(other.images[0], first.images[0])
