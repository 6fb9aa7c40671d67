"""RotationCNN (paper 001 §IV-A): crops along the box ray, the symmetric loss, a tiny run, the export, the session."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from posekit.errors import ConfigError
from posekit.geometry.se3 import from_euler_xyz_deg
from posekit.learn.rotation import RotationSession, box_crop, camera_rotation, ray_rotation
from posekit.testing.toy_models import write_rotation_folder

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])


def test_ray_rotation_turns_the_optical_axis_onto_the_ray() -> None:
    for uv in ([319.5, 239.5], [20.0, 400.0], [630.0, 10.0]):
        R = ray_rotation(K, np.array(uv))
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        ray = np.linalg.solve(K, [uv[0], uv[1], 1.0])
        np.testing.assert_allclose(R[:, 2], ray / np.linalg.norm(ray), atol=1e-12)
    np.testing.assert_allclose(ray_rotation(K, np.array([319.5, 239.5])), np.eye(3))


def test_box_crop_puts_a_point_where_the_virtual_camera_sees_it() -> None:
    rgb = np.zeros((480, 640, 3), np.uint8)
    box = np.array([400.0, 300.0, 480.0, 360.0])  # off centre: the virtual camera is turned
    point_cam = np.linalg.solve(K, [455.0, 340.0, 1.0]) * 0.8  # a dot inside the box
    rgb[340, 455] = 255
    crop, R_ray = box_crop(rgb, K, box, size_px=64, margin=1.2)
    assert crop.shape == (64, 64, 3)
    f_virtual = 0.5 * (K[0, 0] + K[1, 1]) * 64 / (1.2 * 80.0)
    K_virtual = np.array([[f_virtual, 0.0, 31.5], [0.0, f_virtual, 31.5], [0.0, 0.0, 1.0]])
    expected = K_virtual @ (R_ray.T @ point_cam)
    expected = expected[:2] / expected[2]
    bright = np.argwhere(crop[..., 0] == crop[..., 0].max())
    np.testing.assert_allclose(bright.mean(axis=0)[::-1], expected, atol=1.0)
    # the box's centre (pixel-edge box 400..480: pixel-centre coordinate 439.5) → the crop centre
    centre = K_virtual @ (R_ray.T @ np.linalg.solve(K, [439.5, 329.5, 1.0]))
    np.testing.assert_allclose(centre[:2] / centre[2], [31.5, 31.5], atol=1e-9)


def test_camera_rotation_undoes_the_ray() -> None:
    R_cam = from_euler_xyz_deg([30.0, -20.0, 75.0])
    R_ray = ray_rotation(K, np.array([100.0, 50.0]))
    np.testing.assert_allclose(camera_rotation(R_ray.T @ R_cam, R_ray), R_cam, atol=1e-12)


def test_session_projects_the_outputs_to_rotations(tmp_path) -> None:
    raw = np.stack([from_euler_xyz_deg([10.0, 20.0, 30.0]) * 1.7 + 0.05, -np.eye(3)])  # scaled, skewed, a reflection
    write_rotation_folder(tmp_path, rotations=raw, classes=[("a", 1), ("b", 2)], size_px=32)
    session = RotationSession(tmp_path, threads=1)
    out = session.predict(np.zeros((3, 32, 32, 3), np.uint8), np.array([0, 1, 0]))
    assert out.shape == (3, 3, 3)
    for R in out:
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(out[0], from_euler_xyz_deg([10.0, 20.0, 30.0]), atol=0.03)
    assert session.margin == pytest.approx(1.2) and session.size_px == 32


def test_session_refuses_a_model_it_cannot_use(tmp_path) -> None:
    folder = write_rotation_folder(tmp_path / "m", rotations=np.eye(3)[None], classes=[("a", 1)], size_px=32)
    doc = json.loads((folder / "model.json").read_text())
    (folder / "model.json").write_text(json.dumps({**doc, "crop": {"margin": 9.0}}))
    with pytest.raises(ConfigError, match=r"crop\.margin.*9\.0"):
        RotationSession(folder)
    (folder / "model.json").write_text(json.dumps({**doc, "input": {**doc["input"], "width": 48, "height": 48}}))
    with pytest.raises(ConfigError, match="input of shape"):
        RotationSession(folder)
    (folder / "model.json").write_text(json.dumps({**doc, "classes": doc["classes"] * 2}))
    with pytest.raises(ConfigError, match=r"classes\[1\]"):
        RotationSession(folder)
    (folder / "model.json").write_text(json.dumps({**doc, "kind": "detector", "crop": None}))
    with pytest.raises(ConfigError, match="expected 'rotation'"):
        RotationSession(folder)
    (folder / "model.json").unlink()
    with pytest.raises(ConfigError, match=r"needs its model\.json"):
        RotationSession(folder)


def test_symmetric_loss_is_zero_on_any_equivalent_rotation() -> None:
    from posekit.datasets.objects import get_object
    from posekit.learn.rotation_train import symmetric_l2, symmetry_rotations

    cup = get_object("cup_noodle", 1)  # continuous symmetry about its axis
    syms = symmetry_rotations([cup])
    assert syms.shape[1] > 8
    R = torch.as_tensor(from_euler_xyz_deg([20.0, 10.0, -40.0]), dtype=torch.float32)
    turned = R @ syms[0, 3]
    pred = turned.reshape(1, 1, 9)
    assert float(symmetric_l2(pred, R[None], torch.tensor([0]), syms)) == pytest.approx(0.0, abs=1e-10)
    other = torch.as_tensor(from_euler_xyz_deg([100.0, 0.0, 0.0]), dtype=torch.float32).reshape(1, 1, 9)
    assert float(symmetric_l2(other, R[None], torch.tensor([0]), syms)) > 0.5


def test_a_tiny_rotation_cnn_trains_exports_and_resumes(tmp_path) -> None:
    from posekit.datasets.objects import get_object
    from posekit.learn.rotation_train import RotationTrainConfig, train_rotation

    models = [get_object("tool_green", 1), get_object("tool_black", 2)]
    cfg = RotationTrainConfig(epochs=2, train_crops=48, val_crops=8, batch=8, width=8, workers=1, lr=3e-3,
                              data={"size_px": 64, "augment": False})  # fmt: skip
    start = time.perf_counter()
    first = train_rotation(models, cfg, tmp_path, progress=False)
    assert time.perf_counter() - start < 60
    history = json.loads((tmp_path / "model.json").read_text())["training"]["history"]
    assert len(history) == 2 and history[1]["loss"] < history[0]["loss"]
    assert first["onnx_parity_max_abs"] < 1e-4
    session = RotationSession(tmp_path, threads=1)
    assert session.info.class_obj_ids == (1, 2) and session.size_px == 64
    crops = np.load(tmp_path / "crops" / "val.npz")
    R = session.predict(crops["images"], crops["classes"])
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-6)
    more = RotationTrainConfig(**{**cfg.__dict__, "epochs": 3})
    with pytest.raises(ConfigError, match="epochs: checkpoint 2, now 3"):
        train_rotation(models, more, tmp_path, resume=True)
    again = train_rotation(models, cfg, tmp_path, resume=True)  # nothing left to train: same weights, re-exported
    assert again["loss"] == pytest.approx(first["loss"])


def test_cli_train_rotation_passes_the_recipe_and_refuses_bad_options(monkeypatch, tmp_path, capsys) -> None:
    import posekit.learn.rotation_train as rotation_train
    from posekit.cli import main

    seen = {}

    def fake_train(models, config, out, **kw):
        seen.update(models=[m.name for m in models], config=config, command=kw["command"], init=kw["init_checkpoint"])
        return {"val_mean_deg": 12.5, "val_mean_deg_by_class": {"tool_yellow": 12.5}}

    monkeypatch.setattr(rotation_train, "train_rotation", fake_train)
    assert main(["train", "rotation", "--scenario", "tools-table", "--out", str(tmp_path)]) == 0
    assert seen["models"] == ["tool_yellow", "tool_green", "tool_black"]
    assert (seen["config"].epochs, seen["config"].train_crops, seen["config"].batch) == (16, 20000, 64)
    assert seen["config"].data == {"backgrounds": True, "augment": True}
    assert "posekit train rotation" in seen["command"] and "12.5 deg" in capsys.readouterr().out
    assert main(["train", "rotation", "--scenario", "tools-table", "--out", str(tmp_path), "--pretrain",
                 "--data-variant", "renders", "--epochs", "2"]) == 0  # fmt: skip
    assert "tool_yellow" not in seen["models"] and len(seen["models"]) > 10  # the library's other shapes
    assert seen["config"].data == {"backgrounds": False, "augment": False}
    assert "--data-variant=renders" in seen["command"]
    assert main(["train", "rotation", "--scenario", "tools-table", "--out", str(tmp_path), "--data-variant", "x"]) == 2
    assert "data_variant" in capsys.readouterr().err
    missing = tmp_path / "none.pt"
    assert main(["train", "rotation", "--scenario", "tools-table", "--out", str(tmp_path), "--init", str(missing)]) == 2
    assert "none.pt: no such checkpoint" in capsys.readouterr().err


def test_turning_a_crop_turns_its_label_the_same_way() -> None:
    from posekit.learn.rotation_train import turn_batch

    size, c = 64, 31.5
    images = torch.zeros(1, 3, size, size)
    images[0, :, 19:22, 39:42] = 1.0  # a blob centred at pixel (u, v) = (40, 20)
    R = torch.as_tensor(from_euler_xyz_deg([10.0, 20.0, 30.0]), dtype=torch.float32)[None]
    gen = torch.Generator().manual_seed(3)
    turned, label = turn_batch(images, R, gen, max_roll_deg=90.0, jitter=0.0)
    roll = label[0] @ R[0].T  # Rz(θ)
    theta = float(torch.atan2(roll[1, 0], roll[0, 0]))
    np.testing.assert_allclose(roll.numpy(), from_euler_xyz_deg([0.0, 0.0, np.degrees(theta)]), atol=1e-5)
    assert abs(theta) > 0.05
    weights = turned[0, 0].numpy()
    rows, cols = np.indices(weights.shape)
    found = np.array([(cols * weights).sum(), (rows * weights).sum()]) / weights.sum()
    # a camera point turned by Rz(θ) projects to the pixel turned by θ about the centre (x right, y down)
    expected = c + np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]]) @ (
        np.array([40.0, 20.0]) - c
    )
    np.testing.assert_allclose(found, expected, atol=0.3)
