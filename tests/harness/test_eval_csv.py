"""``posekit eval`` on partial results: frames without rows, unknown times, strict metrics.json."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from posekit.datasets.bop import BopDataset
from posekit.datasets.synth import generate
from posekit.errors import DatasetError
from posekit.harness.eval_csv import csv_warnings, evaluate_csv
from posekit.harness.evaluate import strict_metrics, write_metrics_json

N_FRAMES = 4


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("eval-csv") / "retail"
    return generate("retail-fallen", root, scenes=1, frames=N_FRAMES, seed=0, width=160, height=120)


@pytest.fixture(scope="module")
def gt_rows(dataset) -> dict[tuple[int, int], list[tuple[int, np.ndarray]]]:
    """(scene_id, im_id) -> [(obj_id, cam_from_obj)] of every GT instance: estimates that are all right."""
    data = BopDataset(dataset)
    out = {}
    for key in data.keys():
        gt = data.frame(key, load_masks=False).gt
        out[(key.scene_id, key.im_id)] = [(g.obj_id, g.cam_from_obj) for g in gt]
    return out


def write_csv(path: Path, gt_rows, times: dict[tuple[int, int], str]) -> Path:
    """A BOP results CSV with the GT poses of the frames in ``times``, each with its time as written."""
    lines = ["scene_id,im_id,obj_id,score,R,t,time"]
    for key, time in times.items():
        for obj_id, cam_from_obj in gt_rows[key]:
            rot = " ".join(repr(float(v)) for v in cam_from_obj[:3, :3].ravel())
            trans = " ".join(repr(float(v)) for v in cam_from_obj[:3, 3] * 1000.0)
            lines.append(f"{key[0]},{key[1]},{obj_id},1.0,{rot},{trans},{time}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _no_constants(name: str) -> None:
    raise ValueError(f"metrics.json holds {name}, which is not JSON")


def read_strict(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text(), parse_constant=_no_constants)


def evaluate(tmp_path: Path, dataset: Path, gt_rows, times: dict[tuple[int, int], str]) -> dict:
    csv = write_csv(tmp_path / "gt_retail-test.csv", gt_rows, times)
    returned = evaluate_csv(csv, dataset_root=dataset, out_dir=tmp_path / "out")
    written = read_strict(tmp_path / "out")
    assert returned == written
    return written["pipelines"]["gt"]


@pytest.fixture(scope="module")
def full_entry(tmp_path_factory, dataset, gt_rows) -> dict:
    times = {key: "0.5" for key in gt_rows}
    return evaluate(tmp_path_factory.mktemp("full"), dataset, gt_rows, times)


def test_full_csv_has_no_caveats(full_entry) -> None:
    assert full_entry["frames_without_results"] == 0 and full_entry["frames_without_results_first"] == []
    assert full_entry["frames_timed"] == N_FRAMES and full_entry["AR"] > 0.5
    assert full_entry["time_ms"]["frame_median"] == pytest.approx(500.0)
    assert csv_warnings({"pipelines": {"gt": full_entry}}) == []


def test_frames_without_rows_are_misses_and_untimed(tmp_path, dataset, gt_rows, full_entry) -> None:
    # as from `posekit run --limit 2`: only the first two frames ran
    entry = evaluate(tmp_path, dataset, gt_rows, {(0, 0): "0.7", (0, 1): "0.8"})
    assert entry["frames"] == N_FRAMES and entry["frames_without_results"] == 2
    assert entry["frames_without_results_first"] == [{"scene_id": 0, "im_id": 2}, {"scene_id": 0, "im_id": 3}]
    assert entry["frames_timed"] == 2
    # the missing frames still count as misses (BOP), against the same targets
    assert entry["n_targets"] == full_entry["n_targets"]
    per_frame = [len(gt_rows[(0, i)]) for i in range(N_FRAMES)]
    assert entry["AR"] == pytest.approx(full_entry["AR"] * sum(per_frame[:2]) / sum(per_frame), abs=0.05)
    # times only over the frames that ran: never a 0 ms frame
    times = entry["time_ms"]
    assert times["frame_median"] == pytest.approx(750.0)
    objects = [0.7 / per_frame[0] * 1e3, 0.8 / per_frame[1] * 1e3]
    assert times["object_median"] == pytest.approx(float(np.median(objects)))
    assert times["frame_median"] >= times["object_median"]
    (warning,) = csv_warnings({"pipelines": {"gt": entry}})
    assert warning.startswith("2 of 4 frames have no results in the CSV (scene 0 image 2, scene 0 image 3)")
    assert "misses for AR" in warning


def test_rows_for_unknown_scenes_images_and_objects_are_counted_and_warned(tmp_path, dataset, gt_rows, full_entry):
    csv = write_csv(tmp_path / "gt_retail-test.csv", gt_rows, {key: "0.5" for key in gt_rows})
    eye = "1 0 0 0 1 0 0 0 1,0 0 500"
    extra = [f"7,0,1,0.5,{eye},0.5", f"7,1,1,0.5,{eye},0.5", f"0,99,1,0.5,{eye},0.5", f"0,0,777,0.5,{eye},0.5"]
    csv.write_text(csv.read_text() + "\n".join(extra) + "\n")
    entry = evaluate_csv(csv, dataset_root=dataset, out_dir=tmp_path / "out")["pipelines"]["gt"]
    assert entry["rows_unknown"] == {"scene": 2, "image": 1, "object": 1}
    assert entry["rows_unknown_first"][0] == {"line": len(csv.read_text().splitlines()) - 3, "reason": "scene 7"}
    # the known rows score as in the clean CSV
    assert entry["AR"] == pytest.approx(full_entry["AR"]) and entry["n_targets"] == full_entry["n_targets"]
    (warning,) = csv_warnings({"pipelines": {"gt": entry}})
    assert warning.startswith("4 rows of the CSV name no frame or object of the dataset")
    assert "2 with an unknown scene, 1 an unknown image, 1 an unknown object" in warning
    assert f"line {entry['rows_unknown_first'][0]['line']}: scene 7" in warning


def test_non_utf8_csv_is_a_dataset_error_naming_the_line(tmp_path, dataset, gt_rows) -> None:
    csv = write_csv(tmp_path / "gt_retail-test.csv", gt_rows, {(0, 0): "0.5"})
    csv.write_bytes(csv.read_bytes() + b"0,1,1,\xe9\n")
    with pytest.raises(DatasetError, match="not UTF-8") as err:
        evaluate_csv(csv, dataset_root=dataset, out_dir=tmp_path / "out")
    assert err.value.path == str(csv) and err.value.field == f"line {len(csv.read_bytes().splitlines())}"


def test_time_minus_one_is_unknown(tmp_path, dataset, gt_rows, full_entry) -> None:
    entry = evaluate(tmp_path, dataset, gt_rows, {key: "-1" for key in gt_rows})
    assert entry["time_ms"]["frame_median"] is None and entry["time_ms"]["object_median"] is None
    for key in ("time_ms.frame_median", "time_ms.object_median"):
        assert "-1" in entry["reasons"][key] and "unknown" in entry["reasons"][key]
    assert entry["frames_timed"] == 0 and entry["frames_without_results"] == 0
    assert entry["AR"] == pytest.approx(full_entry["AR"])
    (warning,) = csv_warnings({"pipelines": {"gt": entry}})
    assert warning.startswith("4 of the 4 frames with results have no known time")


def test_unknown_times_of_some_frames_are_left_out(tmp_path, dataset, gt_rows) -> None:
    times = {(0, 0): "nan", (0, 1): "inf", (0, 2): "-1", (0, 3): "0.4"}
    entry = evaluate(tmp_path, dataset, gt_rows, times)
    assert entry["frames_timed"] == 1 and entry["frames_without_results"] == 0
    assert entry["time_ms"]["frame_median"] == pytest.approx(400.0)
    assert "time_ms.frame_median" not in entry["reasons"]
    (warning,) = csv_warnings({"pipelines": {"gt": entry}})
    assert warning.startswith("3 of the 4 frames with results have no known time")


def test_all_nan_times_give_strict_json_nulls(tmp_path, dataset, gt_rows) -> None:
    entry = evaluate(tmp_path, dataset, gt_rows, {key: "nan" for key in gt_rows})
    assert entry["time_ms"]["frame_median"] is None and "non-finite" in entry["reasons"]["time_ms.frame_median"]
    assert "NaN" not in (tmp_path / "out" / "metrics.json").read_text()


def test_strict_metrics_nulls_non_finite_values_with_reasons(tmp_path) -> None:
    metrics = {
        "frames": np.int64(3),
        "pipelines": {
            "p": {
                "AR": float("nan"),
                "te_mm_median": np.float32("inf"),
                "per_object": {"1": {"ar": np.float64("nan")}},
                "time_ms": {"frame_median": -math.inf, "stages": {"a": np.array([1.0, np.nan])}},
                "reasons": {"AR": "a reason given before"},
            }
        },
    }
    written = write_metrics_json(tmp_path / "metrics.json", metrics)
    assert written == read_strict(tmp_path) == strict_metrics(metrics)
    entry = written["pipelines"]["p"]
    assert written["frames"] == 3 and entry["AR"] is None and entry["te_mm_median"] is None
    assert entry["per_object"]["1"]["ar"] is None and entry["time_ms"]["frame_median"] is None
    assert entry["time_ms"]["stages"]["a"] == [1.0, None]
    assert entry["reasons"]["AR"] == "a reason given before"
    for key in ("te_mm_median", "per_object.1.ar", "time_ms.frame_median", "time_ms.stages.a.1"):
        assert "not a finite number" in entry["reasons"][key]
    assert math.isnan(metrics["pipelines"]["p"]["AR"])  # the input is left as it was


@pytest.mark.slow
def test_cli_warns_on_stderr(tmp_path, dataset, gt_rows) -> None:
    partial = write_csv(tmp_path / "part_retail-test.csv", gt_rows, {(0, 0): "0.7", (0, 1): "-1"})
    out = tmp_path / "out"
    res = subprocess.run(
        [sys.executable, "-m", "posekit.cli", "eval", str(partial), "--dataset", str(dataset), "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "warning: 2 of 4 frames have no results in the CSV" in res.stderr
    assert "they count as misses for AR" in res.stderr
    assert "warning: 1 of the 2 frames with results have no known time" in res.stderr
    assert "warning" not in res.stdout
    entry = read_strict(out)["pipelines"]["part"]
    assert entry["frames_without_results"] == 2 and entry["frames_timed"] == 1
    assert entry["time_ms"]["frame_median"] == pytest.approx(700.0)
