"""``posekit bench`` on broken inputs: unreadable frames, lost workers, edited pipelines, damaged predictions, links."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from toy import write_toy_dataset

from posekit.errors import ConfigError
from posekit.harness.bench import run_bench
from posekit.registry import get_registry

PIPE = """\
name: boxes
nodes:
  detect: {{uses: detectors.ground_truth, params: {{box_noise_px: {noise}}}}}
  init:   {{uses: estimators.bbox_center, inputs: [detect]}}
"""

pytestmark = pytest.mark.timeout(120)


def _pipe(tmp_path: Path, noise: float = 0.0) -> Path:
    path = tmp_path / f"boxes_{noise:g}.yaml"
    path.write_text(PIPE.format(noise=noise))
    return path


def _bench(pipe: Path, data: Path, out: Path, **kw):
    return run_bench([pipe], dataset_root=data, out_dir=out, registry=get_registry(), reports=False, **kw)


def _accuracy(metrics: dict) -> dict:
    return {name: {k: v for k, v in m.items() if k != "time_ms"} for name, m in metrics["pipelines"].items()}


def _records(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "boxes" / "predictions.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict]:
    """A 3-frame toy dataset, its pipeline and the metrics of a clean bench."""
    root = tmp_path_factory.mktemp("clean")
    data = write_toy_dataset(root / "toyset", 3)
    pipe = _pipe(root)
    return data, pipe, _bench(pipe, data, root / "out").metrics


def _corrupt_zero_byte(data: Path) -> None:
    (data / "test" / "000000" / "rgb" / "000001.png").write_bytes(b"")


def _corrupt_truncated(data: Path) -> None:
    path = data / "test" / "000000" / "depth" / "000001.png"
    path.write_bytes(path.read_bytes()[:40])


def _corrupt_fx_zero(data: Path) -> None:
    path = data / "test" / "000000" / "scene_camera.json"
    cams = json.loads(path.read_text())
    cams["1"]["cam_K"][0] = 0.0
    path.write_text(json.dumps(cams))


@pytest.mark.parametrize("corrupt", [_corrupt_zero_byte, _corrupt_truncated, _corrupt_fx_zero])
def test_an_unreadable_frame_is_a_miss_for_each_of_its_targets(corrupt, clean, tmp_path: Path) -> None:
    _, pipe, good = clean
    broken = write_toy_dataset(tmp_path / "toyset", 3)
    corrupt(broken)
    metrics = _bench(pipe, broken, tmp_path / "out").metrics["pipelines"]["boxes"]
    ref = good["pipelines"]["boxes"]
    assert metrics["n_targets"] == ref["n_targets"] == 3, "the frame's targets stay in the denominator"
    assert metrics["errors"] == 1 and metrics["frames"] == 3
    assert metrics["AR"] <= ref["AR"] and metrics["add_s_recall"] <= ref["add_s_recall"]
    assert metrics["det"]["fn"] >= ref["det"]["fn"] + 1
    errors = [r["errors"] for r in _records(tmp_path / "out") if r["im_id"] == 1]
    assert errors and "dataset" in errors[0]


def _rewrite(path: Path, edit) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")


def test_resume_reruns_frames_lost_to_a_worker_and_keeps_plugin_failures(clean, tmp_path: Path) -> None:
    data, pipe, good = clean
    out = tmp_path / "out"
    _bench(pipe, data, out)
    preds = out / "boxes" / "predictions.jsonl"

    def break_records(lines: list[str]) -> list[str]:
        recs = [json.loads(x) for x in lines]
        messages = ["worker process killed by SIGKILL", "timed out after 5 s (frame limit)", "RuntimeError: failed"]
        for rec, message in zip(recs, messages, strict=True):
            rec.update(poses=[], detections=[], errors={"init": message})
        return [json.dumps(r) for r in recs]

    _rewrite(preds, break_records)
    res = _bench(pipe, data, out, resume=True)
    latest = {r["im_id"]: r for r in _records(out)}
    assert not latest[0]["errors"] and not latest[1]["errors"], "lost frames are run again"
    assert latest[2]["errors"] == {"init": "RuntimeError: failed"}, "a plugin failure is kept"
    assert len(_records(out)) == 5
    assert any("2 frame(s) lost to a dead or timed-out worker" in w for w in res.warnings)
    assert res.metrics["pipelines"]["boxes"]["n_targets"] == good["pipelines"]["boxes"]["n_targets"]


def test_resume_refuses_an_edited_pipeline_unless_forced(clean, tmp_path: Path) -> None:
    data, pipe, _ = clean
    out = tmp_path / "out"
    _bench(pipe, data, out, limit=2)
    edited = _pipe(tmp_path, noise=4.0)  # the same name, another config
    with pytest.raises(ConfigError, match=r"changed since.*--resume --force") as info:
        _bench(edited, data, out, resume=True)
    assert "boxes" in str(info.value) and str(edited) in str(info.value)
    assert len(_records(out)) == 2, "a refused resume loses nothing"
    _bench(edited, data, out, resume=True, force=True)
    assert sorted(r["im_id"] for r in _records(out)) == [0, 1, 2], "forced: restarted afresh"
    effective = json.loads((out / "boxes" / "effective_config.json").read_text())
    assert effective["nodes"]["detect"]["params"]["box_noise_px"] == 4.0
    _bench(edited, data, out, resume=True)  # now unchanged: resumes
    assert len(_records(out)) == 3


def test_resume_with_a_garbage_middle_line_reports_it_and_reruns_the_frame(clean, tmp_path: Path) -> None:
    data, pipe, good = clean
    out = tmp_path / "out"
    _bench(pipe, data, out)
    preds = out / "boxes" / "predictions.jsonl"
    _rewrite(preds, lambda lines: [lines[0], "{garbage, not json", lines[2], "[1, 2]"])
    with open(preds, "a") as handle:
        handle.write('{"scene_id": 0, "im_')  # a torn last line, repaired as before
    res = _bench(pipe, data, out, resume=True)
    assert any(f"{preds}: line(s) 2, 4 are not prediction records: skipped" in w for w in res.warnings), res.warnings
    assert _accuracy(res.metrics) == _accuracy(good)


def test_bench_cli_reports_an_edited_pipeline_with_exit_2(clean, tmp_path: Path) -> None:
    import subprocess

    data, pipe, _ = clean
    out = tmp_path / "out"
    _bench(pipe, data, out, limit=1)
    edited = _pipe(tmp_path, noise=2.0)
    cmd = [sys.executable, "-m", "posekit.cli", "bench", str(edited), "--dataset", str(data), "--out", str(out)]
    res = subprocess.run([*cmd, "--resume", "--no-report"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    assert "--force" in res.stderr and "Traceback" not in res.stderr


def test_links_planted_in_out_are_not_followed(clean, tmp_path: Path) -> None:
    data, pipe, _ = clean
    out = tmp_path / "out"
    outside = tmp_path / "outside"
    outside.mkdir()
    (out / "boxes").mkdir(parents=True)
    targets = {}
    for rel in ("metrics.json", "report.md", "report.html", "boxes/predictions.jsonl", "boxes/effective_config.json",
                "boxes/boxes_toyset-test.csv"):  # fmt: skip
        target = outside / rel.replace("/", "_")
        target.write_text("precious\n")
        (out / rel).symlink_to(target)
        targets[rel] = target
    (out / "plots").symlink_to(outside)
    run_bench([pipe], dataset_root=data, out_dir=out, registry=get_registry(), resume=True)
    assert all(t.read_text() == "precious\n" for t in targets.values())
    assert sorted(p.name for p in outside.iterdir()) == sorted(t.name for t in targets.values())
    for rel in targets:
        assert (out / rel).is_file() and not (out / rel).is_symlink(), rel
    assert (out / "plots").is_dir() and not (out / "plots").is_symlink()


def test_capped_and_recycled_workers_give_the_same_scores(clean, tmp_path: Path) -> None:
    data, pipe, good = clean
    res = _bench(pipe, data, tmp_path / "out", workers=2, worker_memory="8G", recycle_every=1)
    assert _accuracy(res.metrics) == _accuracy(good)
    with pytest.raises(ConfigError, match="--recycle-every"):
        _bench(pipe, data, tmp_path / "out2", recycle_every=0)


def test_run_does_not_follow_links_planted_in_out(clean, tmp_path: Path) -> None:
    from posekit.harness.run import run_pipeline_on_dataset

    data, pipe, _ = clean
    out, target = tmp_path / "out", tmp_path / "precious.txt"
    out.mkdir()
    target.write_text("precious\n")
    for name in ("predictions.jsonl", "effective_config.json", "boxes_toyset-test.csv"):
        (out / name).symlink_to(target)
    run_pipeline_on_dataset(pipe, dataset_root=data, out_dir=out, registry=get_registry())
    assert target.read_text() == "precious\n"
    assert all(
        (out / n).is_file() and not (out / n).is_symlink() for n in ("predictions.jsonl", "effective_config.json")
    )
    assert not (out / "boxes_toyset-test.csv").is_symlink()
