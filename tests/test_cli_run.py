"""``posekit run`` end to end on a BOP folder, with plugins that raise, hang, and a broken frame."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from toy import plugin_env, write_toy_dataset

from posekit.datasets.bop import read_results_csv

PIPELINE = """\
name: cli_run_test
frame_timeout_s: 4
nodes:
  detect: {uses: detectors.ground_truth}
  init:   {uses: estimators.example_box_center, inputs: [detect]}
  flaky:  {uses: refiners.example_flaky, inputs: [init], params: {fail_on_im_ids: [1]}}
  sleepy: {uses: refiners.example_sleepy, inputs: [flaky], params: {sleep_on_im_ids: [2]}}
"""


@pytest.fixture
def dataset(tmp_path) -> Path:
    return write_toy_dataset(tmp_path / "toyset")


@pytest.mark.slow
def test_run_survives_raising_and_hanging_plugins_and_a_broken_frame(tmp_path, dataset, plugin_site) -> None:
    (dataset / "test" / "000000" / "depth" / "000004.png").write_bytes(b"not a png")
    pipe = tmp_path / "cli_run_test.yaml"
    pipe.write_text(PIPELINE)
    out = tmp_path / "out"
    res = subprocess.run(
        [sys.executable, "-m", "posekit.cli", "run", str(pipe), "--dataset", str(dataset), "--out", str(out)],
        capture_output=True, text=True, env=plugin_env(plugin_site), timeout=300,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    records = [json.loads(line) for line in (out / "predictions.jsonl").read_text().splitlines()]
    assert [r["im_id"] for r in records] == [0, 1, 2, 3, 4]
    ok, failed, hung, ok2, broken = records
    for rec in (ok, ok2):
        assert rec["errors"] == {} and len(rec["poses"]) == 1
        assert rec["poses"][0]["cam_from_obj"][2][3] == pytest.approx(0.8, abs=1e-4)
        assert set(rec["node_seconds"]) == {"detect", "init", "flaky", "sleepy"}
    assert failed["errors"]["flaky"].startswith("RuntimeError: example_flaky fails on purpose")
    assert failed["errors"]["sleepy"] == "skipped: upstream node 'flaky' did not finish"
    assert hung["errors"] == {"sleepy": "timed out after 4 s (frame limit)"}
    assert 3.9 < hung["seconds"] < 60
    assert "000004.png" in broken["errors"]["dataset"] and broken["poses"] == []

    (csv,) = out.glob("*.csv")
    assert csv.name == "cli-run-test_toyset-test.csv"
    rows = read_results_csv(csv)
    assert sorted(r["im_id"] for r in rows) == [0, 3]
    eff = json.loads((out / "effective_config.json").read_text())
    assert eff["nodes"]["init"]["params"] == {"window_px": 5}
    assert eff["nodes"]["init"]["distribution"] == "posekit-example-plugin"
    assert "5 frames, 3 with errors" in res.stdout


def test_run_reports_bad_dataset_with_exit_2(tmp_path) -> None:
    pipe = tmp_path / "p.yaml"
    pipe.write_text("name: p\nnodes:\n  detect: {uses: detectors.ground_truth}\n")
    res = subprocess.run(
        [sys.executable, "-m", "posekit.cli", "run", str(pipe), "--dataset", str(tmp_path / "nowhere"),
         "--out", str(tmp_path / "o")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert res.returncode == 2
    assert "nowhere" in res.stderr


@pytest.mark.parametrize("command", ["run", "bench"])
@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "-inf", "1e300"])
def test_frame_timeout_must_be_a_positive_finite_number(tmp_path, capsys, command, value) -> None:
    from posekit.cli import main

    pipe = tmp_path / "p.yaml"
    pipe.write_text("name: p\nnodes:\n  detect: {uses: detectors.ground_truth}\n")
    args = [command, str(pipe), "--dataset", str(tmp_path / "ds"), "--out", str(tmp_path / "o")]
    assert main([*args, "--frame-timeout", value]) == 2
    err = capsys.readouterr().err
    assert "--frame-timeout" in err and "expected a number of seconds > 0" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["run", "bench", "eval"])
def test_out_that_is_a_file_is_a_clear_error(tmp_path, capsys, command) -> None:
    from posekit.cli import main

    first = tmp_path / "p.yaml"
    first.write_text("name: p\nnodes:\n  detect: {uses: detectors.ground_truth}\n")
    taken = tmp_path / "taken.txt"
    taken.write_text("keep me\n")
    for out in (taken, taken / "sub"):
        code = main([command, str(first), "--dataset", str(tmp_path / "ds"), "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2, err
        assert "--out" in err and "is a file, not a folder" in err and "taken.txt" in err
    assert taken.read_text() == "keep me\n"


@pytest.mark.parametrize("command", ["run", "bench", "eval"])
def test_malformed_targets_stop_before_any_frame(tmp_path, capsys, dataset, command) -> None:
    from posekit.cli import main

    targets = dataset / "test_targets_bop19.json"
    targets.write_text(targets.read_text().replace('"inst_count": 1', '"inst_count": "one"', 1))
    pipe = tmp_path / "p.yaml"
    pipe.write_text("name: p\nnodes:\n  detect: {uses: detectors.ground_truth}\n")
    csv = tmp_path / "p_toyset-test.csv"
    csv.write_text("scene_id,im_id,obj_id,score,R,t,time\n")
    first = csv if command == "eval" else pipe
    out = tmp_path / "out"
    assert main([command, str(first), "--dataset", str(dataset), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{targets}: 0.inst_count: expected an integer, got 'one'" in err
    assert not list(tmp_path.rglob("predictions.jsonl")) and not list(tmp_path.rglob("metrics.json"))
