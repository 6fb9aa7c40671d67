"""Fuzz ``posekit bench``: damaged predictions files, resumes after damage, corrupt frames (seeded).

Each case must finish within 10 s, raise nothing but a posekit error, and leave the scores of the
good frames as in a clean run.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest
from toy import write_toy_dataset

from posekit.harness.bench import read_records, run_bench
from posekit.registry import get_registry

PIPE = """\
name: fuzzed
nodes:
  detect: {uses: detectors.ground_truth}
  init:   {uses: estimators.bbox_center, inputs: [detect]}
"""
N_FRAMES = 6
SEED = 20261217
CASES = 300

pytestmark = pytest.mark.timeout(10)


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("fuzz-bench")
    data = write_toy_dataset(root / "toyset", N_FRAMES)
    pipe = root / "fuzzed.yaml"
    pipe.write_text(PIPE)
    out = root / "clean"
    result = _bench(pipe, data, out)
    lines = (out / "fuzzed" / "predictions.jsonl").read_bytes()
    return {"data": data, "pipe": pipe, "metrics": result.metrics, "lines": lines, "root": root}


def _bench(pipe: Path, data: Path, out: Path, **kw):
    return run_bench([pipe], dataset_root=data, out_dir=out, registry=get_registry(), reports=False, **kw)


def _accuracy(metrics: dict) -> dict:
    return {name: {k: v for k, v in m.items() if k != "time_ms"} for name, m in metrics["pipelines"].items()}


def _poses(out: Path) -> dict[int, list]:
    """im_id -> the poses of the frame's latest record."""
    return {
        r["im_id"]: [p["cam_from_obj"] for p in r["poses"]] for r in read_records(out / "fuzzed" / "predictions.jsonl")
    }


_JUNK = [b"", b"garbage", b"{", b"[1, 2]", b"null", b'{"scene_id": "0", "im_id": 1}', b'{"scene_id": true, "im_id": 0}',
         b"\xff\xfe\x00", b"{" * 5000 + b"}" * 5000, b'{"scene_id": 0}', b"1e999", b"\x00" * 64]  # fmt: skip


def _mutate(data: bytes, rng: random.Random) -> bytes:
    """A damaged copy of a predictions file: flipped bytes, cut, junk lines or swapped lines."""
    lines = data.split(b"\n")
    kind = rng.randrange(4)
    if kind == 0:
        raw = bytearray(data)
        for _ in range(rng.randint(1, 8)):
            raw[rng.randrange(len(raw))] = rng.randrange(256)
        return bytes(raw)
    if kind == 1:
        return data[: rng.randrange(len(data))]
    if kind == 2:
        lines.insert(rng.randrange(len(lines)), rng.choice(_JUNK))
        return b"\n".join(lines)
    rng.shuffle(lines)
    return b"\n".join(lines)


def test_read_records_never_crashes_on_damaged_files(clean, tmp_path: Path) -> None:
    from posekit.datasets.bop import BopDataset
    from posekit.harness.evaluate import evaluate_pipeline, load_eval_images

    dataset = BopDataset(clean["data"])
    images, models = load_eval_images(dataset, list(dataset.keys())), dataset.models()
    rng = random.Random(SEED)
    path = tmp_path / "predictions.jsonl"
    handled = 0
    for case in range(CASES):
        path.write_bytes(_mutate(clean["lines"], rng))
        bad: list[int] = []
        records = read_records(path, repair=True, bad_lines=bad)
        assert all(isinstance(r["scene_id"], int) and isinstance(r["im_id"], int) for r in records)
        assert path.read_bytes() == b"" or path.read_bytes().endswith(b"\n"), "a torn last line is cut"
        if case % 20 == 0:  # what is kept also evaluates (every 20th case: evaluation takes 50 ms)
            evaluate_pipeline(records, images, models, targets=dataset.targets())
        handled += 1
    assert handled == CASES


@pytest.mark.parametrize("case", [1, 2])
def test_resume_after_damage_gives_the_clean_scores(case: int, clean, tmp_path: Path) -> None:
    rng = random.Random(SEED + case)
    out = tmp_path / "out"
    (out / "fuzzed").mkdir(parents=True)
    (out / "fuzzed" / "config.sha256").write_text((clean["root"] / "clean" / "fuzzed" / "config.sha256").read_text())
    damaged = clean["lines"]
    for _ in range(3):
        damaged = _mutate(damaged, rng)
    lost = b'{"scene_id":0,"im_id":%d,"poses":[],"detections":[],"errors":{"init":"worker process killed by SIGKILL"}}'
    damaged = damaged.rstrip(b"\n") + b"\n" + lost % rng.randrange(N_FRAMES) + b"\n"
    (out / "fuzzed" / "predictions.jsonl").write_bytes(damaged)
    result = _bench(clean["pipe"], clean["data"], out, resume=True)
    clean_poses = _poses(clean["root"] / "clean")
    poses = _poses(out)
    assert set(poses) == set(range(N_FRAMES))
    # a line still valid after damage but with other numbers is kept as the user's data: compare the
    # scores only when every complete line left is a clean one or junk
    clean_lines = clean["lines"].split(b"\n")
    if all(line in clean_lines or line in _JUNK for line in damaged.split(b"\n")[:-2]):
        assert _accuracy(result.metrics) == _accuracy(clean["metrics"])
        assert poses == clean_poses


def _zero_byte(folder: Path, stem: str) -> None:
    (folder / "rgb" / f"{stem}.png").write_bytes(b"")


def _truncated(folder: Path, stem: str) -> None:
    path = folder / "depth" / f"{stem}.png"
    path.write_bytes(path.read_bytes()[:50])


def _random_bytes(folder: Path, stem: str) -> None:
    (folder / "rgb" / f"{stem}.png").write_bytes(random.Random(SEED).randbytes(300))


def _wrong_size(folder: Path, stem: str) -> None:
    import cv2
    import numpy as np

    cv2.imwrite(str(folder / "rgb" / f"{stem}.png"), np.zeros((10, 10, 3), np.uint8))


def _fx_zero(folder: Path, stem: str) -> None:
    cams = json.loads((folder / "scene_camera.json").read_text())
    cams[str(int(stem))]["cam_K"][0] = 0.0
    (folder / "scene_camera.json").write_text(json.dumps(cams))


CORRUPTIONS = [_zero_byte, _truncated, _random_bytes, _wrong_size, _fx_zero]


def test_corrupt_frames_are_misses_and_leave_the_good_frames_alone(clean, tmp_path: Path) -> None:
    data = write_toy_dataset(tmp_path / "toyset", N_FRAMES)
    folder = data / "test" / "000000"
    for im_id, corrupt in enumerate(CORRUPTIONS, 1):
        corrupt(folder, f"{im_id:06d}")
    out = tmp_path / "out"
    metrics = _bench(clean["pipe"], data, out).metrics["pipelines"]["fuzzed"]
    ref = clean["metrics"]["pipelines"]["fuzzed"]
    assert metrics["n_targets"] == ref["n_targets"] == N_FRAMES
    assert metrics["errors"] == len(CORRUPTIONS) and metrics["frames"] == N_FRAMES
    assert metrics["AR"] <= ref["AR"]
    assert _poses(out)[0] == _poses(clean["root"] / "clean")[0], "the good frame scores as in the clean run"
