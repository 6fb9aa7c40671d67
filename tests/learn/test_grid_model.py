"""Paper 003's grid network: RMSNorm, low-rank attention, the paper's size, a tiny training run, ONNX parity."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from posekit.learn.grid_data import GridDataConfig, GridSamples, mask_cells, render_grid_samples  # noqa: E402
from posekit.learn.grid_model import (  # noqa: E402
    PAPER_CONFIG,
    GridNetConfig,
    GridPoseNet,
    LowRankAttention,
    LowRankLinear,
    RMSNorm,
    parameter_count,
)
from posekit.learn.grid_train import GridTrainConfig, GridTrainer, export_grid_onnx, grid_parity  # noqa: E402
from posekit.learn.rotation_train import symmetry_rotations  # noqa: E402

TINY = GridNetConfig(grid=8, patch=2, dim=32, depth=2, heads=4, rank=8, ffn=64, slots=2)


def test_rmsnorm_scales_to_unit_rms_without_centring() -> None:
    norm = RMSNorm(6)
    with torch.no_grad():
        norm.weight.copy_(torch.arange(1.0, 7.0))
    x = torch.tensor([[3.0, 3.0, 3.0, 3.0, 3.0, 3.0], [1.0, -2.0, 3.0, -4.0, 5.0, -6.0]])
    y = norm(x)
    rms = x.pow(2).mean(dim=1, keepdim=True).sqrt()
    torch.testing.assert_close(y, x / rms * torch.arange(1.0, 7.0), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(norm(10.0 * x), y, rtol=1e-5, atol=1e-5)  # scale-invariant
    assert not torch.allclose(y.mean(dim=1), torch.zeros(2))  # no mean subtraction (a constant row stays constant)


def test_low_rank_linear_is_the_product_of_its_factors() -> None:
    layer = LowRankLinear(40, 30, rank=5)
    assert parameter_count(layer) == 40 * 5 + 5 * 30 + 30  # vs 40 · 30 + 30 full-rank
    x = torch.randn(7, 40)
    w = layer.up.weight @ layer.down.weight  # (30, 40), rank ≤ 5
    torch.testing.assert_close(layer(x), x @ w.T + layer.up.bias, rtol=1e-5, atol=1e-5)
    assert torch.linalg.matrix_rank(w) == 5


def test_low_rank_attention_matches_a_by_hand_multi_head_attention() -> None:
    torch.manual_seed(0)
    att = LowRankAttention(dim=8, heads=2, rank=3).eval()
    x = torch.randn(2, 5, 8)
    q, k, v = att.q(x), att.k(x), att.v(x)
    heads = []
    for h in range(2):
        s = slice(4 * h, 4 * h + 4)
        w = torch.softmax(q[..., s] @ k[..., s].transpose(1, 2) / 2.0, dim=-1)
        heads.append(w @ v[..., s])
    torch.testing.assert_close(att(x), att.o(torch.cat(heads, dim=-1)), rtol=1e-5, atol=1e-6)
    perm = torch.tensor([3, 0, 4, 1, 2])  # self-attention is equivariant to the token order
    torch.testing.assert_close(att(x[:, perm]), att(x)[:, perm], rtol=1e-5, atol=1e-6)


def test_the_paper_size_has_9_66_million_parameters() -> None:
    n = parameter_count(GridPoseNet(10, PAPER_CONFIG))  # the paper's ten tableware types
    assert abs(n - 9.66e6) / 9.66e6 < 0.02, n
    cfg = PAPER_CONFIG
    assert (cfg.depth, cfg.dim, cfg.heads) == (8, 256, 16)


def test_outputs_have_their_shapes_and_the_translation_follows_the_object() -> None:
    torch.manual_seed(0)
    net = GridPoseNet(3, TINY).eval()
    grid = torch.zeros(2, 8, 8, 7)
    grid[..., 2] = -1.0
    grid[..., 6] = 1.0
    grid[0, ..., 5] = 0.5
    grid[1, ..., 5] = 0.9
    with torch.no_grad():
        rot, t, size, logits = net(grid, torch.zeros(2, 21))
    assert rot.shape == (2, 3, 9) and t.shape == (2, 3) and size.shape == (2, 3) and logits.shape == (2, 3)
    assert (size > 0).all()
    # the same surface 0.4 m farther: the network sees the same relative geometry, only the origin token differs
    assert abs(float(t[1, 2] - t[0, 2]) - 0.4) < 0.2


def _samples() -> GridSamples:
    cfg = GridDataConfig(grid=8, min_points=30)
    return render_grid_samples(cfg, seed=3, frames=3, obj_ids=list(range(1, 11)))


def test_a_tiny_grid_network_trains_with_falling_loss_in_under_a_minute(tmp_path: Path, monkeypatch) -> None:
    from posekit.datasets.synth import Synthesizer
    from posekit.learn import grid_train

    monkeypatch.setitem(grid_train.CONFIGS, "tiny", TINY)
    start = time.perf_counter()
    samples = _samples()
    assert len(samples) >= 16 and samples.grids.shape[1:] == (8, 8, 7)
    models = [Synthesizer("tableware").models[o] for o in range(1, 11)]
    cfg = GridTrainConfig(size="tiny", epochs=12, batch=16, lr=3e-3, seed=0)
    trainer = GridTrainer(cfg, 10, samples, samples, symmetry_rotations(models), tmp_path)
    history = trainer.fit()
    losses = [h["loss"] for h in history]
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:2]), losses
    assert time.perf_counter() - start < 60
    path = export_grid_onnx(trainer.net, tmp_path / "model.onnx")
    assert grid_parity(trainer.net, path, samples) < 1e-4


def test_training_resumes_to_the_same_weights(tmp_path: Path, monkeypatch) -> None:
    from posekit.learn import grid_train

    monkeypatch.setitem(grid_train.CONFIGS, "tiny", TINY)
    rng = np.random.default_rng(0)
    n = 32
    samples = GridSamples(rng.normal(size=(n, 8, 8, 7)).astype(np.float32), rng.normal(size=(n, 21)).astype(np.float32),
                          rng.integers(0, 2, n), np.tile(np.eye(3, dtype=np.float32), (n, 1, 1)),
                          rng.normal(size=(n, 3)).astype(np.float32), np.full((n, 3), 0.1, np.float32),
                          np.arange(n))  # fmt: skip
    syms = torch.eye(3).repeat(2, 1, 1, 1)
    cfg = GridTrainConfig(size="tiny", epochs=2, batch=8, seed=1)
    whole = GridTrainer(cfg, 2, samples, samples, syms, tmp_path / "a")
    (tmp_path / "a").mkdir()
    whole.fit()
    (tmp_path / "b").mkdir()
    first = GridTrainer(GridTrainConfig(**{**cfg.__dict__}), 2, samples, samples, syms, tmp_path / "b")
    first.train_epoch()
    first.epoch = 1
    first.history.append({"epoch": 1})
    first.save()
    resumed = GridTrainer(cfg, 2, samples, samples, syms, tmp_path / "b")
    resumed.load()
    resumed.fit()
    for a, b in zip(whole.net.state_dict().values(), resumed.net.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)
    other = GridTrainer(GridTrainConfig(size="tiny", epochs=2, batch=8, seed=2), 2, samples, samples, syms,
                        tmp_path / "b")  # fmt: skip
    with pytest.raises(Exception, match="seed: checkpoint 1, now 2"):
        other.load()


def test_grid_masking_zeroes_at_most_the_asked_share() -> None:
    grids = np.ones((200, 16, 16, 7), np.float32)
    masked = mask_cells(grids, np.random.default_rng(0), 0.3)
    dropped = (masked[..., 6] == 0).mean(axis=(1, 2))
    assert dropped.max() <= 0.3 + 1 / 16 and dropped.mean() > 0.05
    assert np.all((masked == 0) | (masked == 1)) and np.all(grids == 1)  # a copy; whole cells zeroed


def test_cli_train_grid_transformer_passes_the_recipe_and_refuses_bad_options(monkeypatch, tmp_path, capsys) -> None:
    from posekit.cli import main
    from posekit.learn import grid_train

    seen = {}

    def fake_train(models, config, out, **kw):
        seen.update(models=[m.name for m in models], config=config, command=kw["command"])
        return {"val_rotation_median_deg": 5.5, "val_translation_median_mm": 4.0, "val_category_accuracy": 0.97}

    monkeypatch.setattr(grid_train, "train_grid_transformer", fake_train)
    assert main(["train", "grid-transformer", "--out", str(tmp_path)]) == 0
    assert len(seen["models"]) == 10 and seen["models"][0] == "plate_small"  # tableware by default
    cfg = seen["config"]
    assert (cfg.size, cfg.epochs, cfg.train_frames, cfg.batch) == ("small", 40, 1200, 64)
    assert "posekit train grid-transformer" in seen["command"] and "--scenario tableware" in seen["command"]
    assert "5.5 deg, translation 4.0 mm, category accuracy 0.97" in capsys.readouterr().out
    assert main(["train", "grid-transformer", "--out", str(tmp_path), "--size", "huge"]) == 2
    assert "size" in capsys.readouterr().err
    assert main(["train", "grid-transformer", "--out", str(tmp_path), "--scenario", "nowhere"]) == 2
    assert "nowhere" in capsys.readouterr().err
