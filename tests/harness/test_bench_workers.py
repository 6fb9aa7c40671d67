"""Bench worker processes: how a death is reported, the memory cap and recycling."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from pydantic import Field
from toy import box_frame

from posekit import Refiner, StageParams
from posekit.errors import ConfigError
from posekit.registry import Registry
from posekit.worker import IsolatedPipeline, is_infrastructure_error, parse_memory

pytestmark = pytest.mark.timeout(120)


class KillerRefiner(Refiner):
    """Kills its own process with ``signal_number`` on the frames it is told to."""

    class Params(StageParams):
        on_im_ids: list[int] = Field(default_factory=list)
        signal_number: int = int(signal.SIGKILL)

    def refine(self, *, frame, hypotheses, models):
        if frame.frame_id.im_id in self.params.on_im_ids:
            os.kill(os.getpid(), self.params.signal_number)
        return list(hypotheses)


class GreedyRefiner(Refiner):
    """Allocates and touches ``mib`` MiB on the frames it is told to."""

    class Params(StageParams):
        on_im_ids: list[int] = Field(default_factory=list)
        mib: int = 1024

    def refine(self, *, frame, hypotheses, models):
        if frame.frame_id.im_id in self.params.on_im_ids:
            block = np.ones(self.params.mib * 2**20, dtype=np.uint8)
            assert block.sum() > 0
        return list(hypotheses)


def worker_registry() -> Registry:
    """Built-ins plus the two test refiners (module level: the worker process imports it)."""
    registry = Registry()
    registry.load_builtins()
    registry.add(KillerRefiner, name="refiners.test_killer", summary="test", distribution="posekit-tests")
    registry.add(GreedyRefiner, name="refiners.test_greedy", summary="test", distribution="posekit-tests")
    return registry


def _config(refiner: str, **params) -> dict:
    return {
        "name": "workers",
        "nodes": {
            "detect": {"uses": "detectors.ground_truth"},
            "init": {"uses": "estimators.bbox_center", "inputs": ["detect"]},
            "refine": {"uses": refiner, "inputs": ["init"], "params": params},
        },
    }


def _models() -> dict:
    import trimesh

    from posekit.types import ObjectModel

    mesh = trimesh.creation.box(extents=(0.032, 0.032, 0.04))
    return {1: ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)}


def _iso(config: dict, **kw) -> IsolatedPipeline:
    return IsolatedPipeline(config, _models(), registry_factory=worker_registry, timeout_s=60, **kw)


@pytest.mark.parametrize(("signum", "name"), [(signal.SIGKILL, "SIGKILL"), (signal.SIGSEGV, "SIGSEGV")])
def test_a_dead_worker_is_reported_with_its_signal(signum, name) -> None:
    with _iso(_config("refiners.test_killer", on_im_ids=[1], signal_number=int(signum))) as iso:
        results = [iso(box_frame(i)) for i in range(3)]
    message = results[1].errors["refine"]
    assert message == f"worker process killed by {name}", message
    assert "exit code None" not in message and is_infrastructure_error(message)
    assert not results[0].errors and not results[2].errors, "a fresh worker takes the next frame"


def test_the_memory_cap_turns_a_greedy_plugin_into_that_frame_s_error() -> None:
    with _iso(_config("refiners.test_greedy", on_im_ids=[0], mib=4096), memory_bytes=parse_memory("1G")) as iso:
        results = [iso(box_frame(i)) for i in range(2)]
    assert "MemoryError" in results[0].errors["refine"], results[0].errors
    assert not is_infrastructure_error(results[0].errors["refine"]), "a plugin failure, kept on resume"
    assert not results[1].errors and iso.starts == 1


def test_a_worker_is_recycled_every_n_frames() -> None:
    with _iso(_config("refiners.test_greedy"), recycle_every=2) as iso:
        results = [iso(box_frame(i)) for i in range(5)]
    assert all(not r.errors and r.poses for r in results)
    assert iso.starts == 3 and iso.restarts == 0


@pytest.mark.parametrize(
    ("text", "size"), [("2G", 2 * 2**30), ("512M", 512 * 2**20), ("1.5g", int(1.5 * 2**30)), ("4GiB", 4 * 2**30),
                       (str(2**30), 2**30), (None, None)],
)  # fmt: skip
def test_parse_memory(text, size) -> None:
    assert parse_memory(text) == size


@pytest.mark.parametrize("text", ["", "lots", "-2G", "2X", "0", "10K", "nan"])
def test_a_bad_memory_size_is_a_config_error(text) -> None:
    with pytest.raises(ConfigError, match=r"--worker-memory.*memory size"):
        parse_memory(text)


def test_bench_cli_takes_the_worker_options(tmp_path) -> None:
    cmd = [sys.executable, "-m", "posekit.cli", "bench", "--help"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env={**os.environ, "COLUMNS": "200"})
    for option in ("--force", "--worker-memory", "--recycle-every"):
        assert option in res.stdout
    cmd = [sys.executable, "-m", "posekit.cli", "bench", "x.yaml", "--dataset", str(tmp_path), "--out", str(tmp_path)]
    res = subprocess.run([*cmd, "--worker-memory", "lots"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--worker-memory" in res.stderr and "Traceback" not in res.stderr


def test_a_script_without_a_main_guard_fails_at_once_with_a_reason(tmp_path) -> None:
    """The spawned worker re-runs the script's top level; the worker says why, the parent does not hang."""
    from posekit.datasets.synth import generate

    root = generate("retail-fallen", tmp_path / "set", scenes=1, frames=1, seed=0)
    pipeline = os.path.join(os.path.dirname(__file__), "..", "..", "pipelines", "paper000_single_icp_gt.yaml")
    script = tmp_path / "unguarded.py"
    script.write_text(
        "from posekit.harness.bench import run_bench\n"
        f"run_bench([{pipeline!r}], dataset_root={str(root)!r}, out_dir={str(tmp_path / 'out')!r}, workers=1)\n"
    )
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=100)
    assert res.returncode != 0
    assert 'call run_bench under `if __name__ == "__main__":`' in res.stderr
    assert "worker for pipeline 'paper000_single_icp_gt' did not start: worker process died" in res.stderr
