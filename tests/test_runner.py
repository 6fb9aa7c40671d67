"""The DAG runner: order, timing, fan-out/fan-in, fault isolation, GT hiding, time limits."""

from __future__ import annotations

import numpy as np
import pytest
from toy import PeekingRefiner, box_frame, make_registry

from posekit.runner import load_pipeline
from posekit.worker import IsolatedPipeline

BASE = {
    "name": "toy",
    "nodes": {
        "detect": {"uses": "detectors.blob"},
        "init": {"uses": "estimators.center", "inputs": ["detect"]},
        "refine": {"uses": "refiners.shift", "inputs": ["init"], "params": {"dz": 0.05}},
        "grasp": {"uses": "graspers.top", "inputs": ["refine"]},
    },
}


def test_runs_in_order_and_times_every_node(registry, frames) -> None:
    pipe = load_pipeline(BASE, registry=registry)
    result = pipe(frames[0], {})
    assert result.ok, result.errors
    assert list(result.node_seconds) == ["detect", "init", "refine", "grasp"]
    assert all(s >= 0 for s in result.node_seconds.values())
    assert result.seconds >= sum(result.node_seconds.values()) * 0.99
    (det,) = result.detections
    np.testing.assert_array_equal(det.bbox_xyxy, [48, 32, 80, 64])
    (pose,) = result.poses
    assert pose.cam_from_obj[2, 3] == pytest.approx(0.8 + 0.05, abs=1e-6)  # z of the block + dz
    assert len(result.grasps) == 1
    record = result.to_record()
    assert record["im_id"] == 0 and set(record["node_seconds"]) == set(BASE["nodes"])


def test_failing_node_marks_frame_and_skips_downstream_only(registry, frames) -> None:
    config = {**BASE, "nodes": {**BASE["nodes"]}}
    config["nodes"]["refine"] = {
        "uses": "refiners.shift",
        "inputs": ["init"],
        "params": {"fail_on_im_ids": [1]},
    }
    pipe = load_pipeline(config, registry=registry)
    results = list(pipe.run(frames, {}))
    assert [r.ok for r in results] == [True, False, True, True]
    bad = results[1]
    assert bad.errors["refine"].startswith("RuntimeError: shift fails on frame 000000/000001")
    assert "(at toy.py:" in bad.errors["refine"], "an unexpected error says where it was raised"
    assert bad.errors["grasp"] == "skipped: upstream node 'refine' did not finish"
    assert "grasp" not in bad.node_seconds and bad.poses == [] and bad.grasps == []
    assert len(bad.detections) == 1, "upstream outputs of a failed frame are kept"
    assert all(len(r.poses) == 1 for i, r in enumerate(results) if i != 1)


def test_fan_out_and_fan_in(registry, frames) -> None:
    config = {
        "name": "fan",
        "nodes": {
            "detect": {"uses": "detectors.blob"},
            "init": {"uses": "estimators.center", "inputs": ["detect"]},
            "near": {"uses": "refiners.shift", "inputs": ["init"], "params": {"dz": -0.01, "score": 0.2}},
            "far": {"uses": "refiners.shift", "inputs": ["init"], "params": {"dz": 0.03, "score": 0.7}},
            "pick": {"uses": "selectors.best_score", "inputs": ["near", "far"]},
            "both": {"uses": "refiners.shift", "inputs": ["near", "far"], "params": {"dz": 0.0}},
        },
        "outputs": {"poses": "pick"},
    }
    pipe = load_pipeline(config, registry=registry)
    result = pipe(frames[0], {})
    assert result.ok, result.errors
    (best,) = result.poses
    assert best.score == pytest.approx(0.7) and best.cam_from_obj[2, 3] == pytest.approx(0.83)
    assert len(result.node_outputs["both"]) == 2, "a non-selector fan-in receives the concatenation"


def test_ground_truth_is_hidden_from_non_oracle_stages(frames) -> None:
    registry = make_registry()
    config = {
        "name": "oracle",
        "nodes": {
            "detect": {"uses": "detectors.ground_truth"},
            "init": {"uses": "estimators.center", "inputs": ["detect"]},
            "peek": {"uses": "refiners.peek", "inputs": ["init"]},
        },
    }
    PeekingRefiner.seen.clear()
    result = load_pipeline(config, registry=registry)(frames[0], {})
    assert result.ok, result.errors
    assert len(result.detections) == 1 and result.detections[0].extra == {"gt_index": 0}
    assert PeekingRefiner.seen == [False]


def test_effective_config_fills_defaults(registry) -> None:
    eff = load_pipeline(BASE, registry=registry).effective_config()
    assert eff["nodes"]["refine"]["params"] == {"dz": 0.05, "score": None, "fail_on_im_ids": []}
    assert eff["nodes"]["detect"]["params"] == {"margin_m": 0.05, "min_area_px": 0}
    assert eff["nodes"]["detect"]["distribution"] == "posekit-tests"
    assert eff["order"] == ["detect", "init", "refine", "grasp"]


def test_stage_checks_inputs_for_direct_calls(registry) -> None:
    from posekit import InputError
    from posekit.types import Frame

    det = registry.build("detectors.blob")
    empty = Frame(rgb=None, depth=np.zeros((96, 128), np.float32), intrinsics=box_frame().intrinsics)
    with pytest.raises(InputError, match=r"BlobDetector: frame 000000/000000: depth: no valid pixel"):
        det.detect(frame=empty, models={})
    with pytest.raises(TypeError, match="keyword arguments only"):
        det.detect(empty, {})


def registry_factory():
    """Picklable factory: how a worker process builds the toy registry."""
    return make_registry()


@pytest.mark.slow
def test_worker_time_limit_kills_hung_frame_and_goes_on(frames) -> None:
    config = {**BASE, "nodes": {**BASE["nodes"]}}
    config["nodes"]["refine"] = {"uses": "refiners.sleepy", "inputs": ["init"], "params": {"on": [2]}}
    with IsolatedPipeline(
        config, {}, timeout_s=3.0, registry_factory=sleepy_registry, order=list(config["nodes"])
    ) as iso:
        results = list(iso.run(frames))
    assert [r.ok for r in results] == [True, True, False, True]
    hung = results[2]
    assert hung.errors["refine"] == "timed out after 3 s (frame limit)"
    assert hung.errors["grasp"] == "not run: the frame stopped at node 'refine'"
    assert 2.9 < hung.seconds < 60
    assert iso.restarts == 1
    assert [len(r.poses) for r in results] == [1, 1, 0, 1]


def sleepy_registry():
    from pydantic import Field

    from posekit import Refiner, StageParams

    registry = make_registry()

    class Sleepy(Refiner):
        class Params(StageParams):
            on: list[int] = Field(default_factory=list)

        def refine(self, *, frame, hypotheses, models):
            import time

            if frame.frame_id.im_id in self.params.on:
                time.sleep(3600)
            return list(hypotheses)

    registry.add(Sleepy, name="refiners.sleepy")
    return registry


@pytest.mark.slow
def test_worker_crash_is_recorded(frames) -> None:
    config = {**BASE, "nodes": {**BASE["nodes"]}}
    config["nodes"]["refine"] = {"uses": "refiners.crash", "inputs": ["init"], "params": {"on": [0]}}
    with IsolatedPipeline(config, {}, timeout_s=60, registry_factory=crashing_registry) as iso:
        results = list(iso.run(frames[:2]))
    assert results[0].errors["refine"].startswith("worker process died (exit code")
    assert results[1].ok and len(results[1].poses) == 1


def crashing_registry():
    from pydantic import Field

    from posekit import Refiner, StageParams

    registry = make_registry()

    class Crash(Refiner):
        class Params(StageParams):
            on: list[int] = Field(default_factory=list)

        def refine(self, *, frame, hypotheses, models):
            import os

            if frame.frame_id.im_id in self.params.on:
                os._exit(13)
            return list(hypotheses)

    registry.add(Crash, name="refiners.crash")
    return registry


def exiting_registry(exc: type[BaseException]):
    from pydantic import Field

    from posekit import Refiner, StageParams

    registry = make_registry()

    class Exiting(Refiner):
        class Params(StageParams):
            on: list[int] = Field(default_factory=list)

        def refine(self, *, frame, hypotheses, models):
            if frame.frame_id.im_id in self.params.on:
                raise exc(3) if exc is SystemExit else exc()
            return list(hypotheses)

    registry.add(Exiting, name="refiners.exiting")
    return registry


EXITING = {
    **BASE,
    "nodes": {**BASE["nodes"], "refine": {"uses": "refiners.exiting", "inputs": ["init"], "params": {"on": [1]}}},
}


def test_plugin_system_exit_is_that_nodes_failure(frames) -> None:
    pipe = load_pipeline(EXITING, registry=exiting_registry(SystemExit))
    results = list(pipe.run(frames[:3], {}))
    assert results[0].ok and results[2].ok
    assert results[1].errors["refine"].startswith("SystemExit: 3")
    assert results[1].errors["grasp"] == "skipped: upstream node 'refine' did not finish"


def test_keyboard_interrupt_in_run_keeps_finished_frames(tmp_path, capsys) -> None:
    import json

    from toy import write_toy_dataset

    from posekit.datasets.bop import read_results_csv
    from posekit.harness.run import run_pipeline_on_dataset

    dataset = write_toy_dataset(tmp_path / "toyset", n_frames=3)
    config = {**EXITING, "nodes": {**EXITING["nodes"], "detect": {"uses": "detectors.ground_truth"}}}
    pipe = load_pipeline(config, registry=exiting_registry(KeyboardInterrupt))
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_pipeline_on_dataset(pipe, dataset_root=dataset, out_dir=out, registry=pipe.registry)
    records = [json.loads(line) for line in (out / "predictions.jsonl").read_text().splitlines()]
    assert [r["im_id"] for r in records] == [0]
    (csv,) = out.glob("*.csv")
    assert [r["im_id"] for r in read_results_csv(csv)] == [0]
    assert "interrupted: kept 1 of 3 frames" in capsys.readouterr().err


def test_what_a_node_leaves_out_is_recorded_with_its_reason(registry, frames) -> None:
    from posekit.harness.evaluate import diagnostic_counts
    from posekit.harness.report.tables import diagnostics_table, table_markdown

    config = {**BASE, "nodes": {**BASE["nodes"]}}
    config["nodes"]["detect"] = {"uses": "detectors.blob", "params": {"min_area_px": 5000}}  # the block has 1024
    pipe = load_pipeline(config, registry=registry)
    result = pipe(frames[0], {})
    assert result.ok and result.detections == []
    assert result.diagnostics == {"detect": [{"reason": "rejected by size", "area_px": 1024}]}
    record = result.to_record()
    assert record["diagnostics"] == {"detect": [{"reason": "rejected by size", "area_px": 1024}]}
    # the records are per call: a call that leaves nothing out clears them
    stage = pipe.nodes["detect"]
    assert stage.last_diagnostics
    stage.params = stage.Params(min_area_px=0)
    stage.detect(frame=frames[1], models={})
    assert stage.last_diagnostics == []
    counts = diagnostic_counts([record, record, {"diagnostics": {}}])
    assert counts == {"detect": {"rejected by size": 2}}
    table = diagnostics_table({"toy": {"diagnostics": counts, "frames": 3}})
    assert table is not None and "rejected by size" in table_markdown(table) and "0.7" in table_markdown(table)
    assert diagnostics_table({"toy": {"diagnostics": {}, "frames": 3}}) is None
