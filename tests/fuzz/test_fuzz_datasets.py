"""Fuzz the BOP reader and the results CSV with corrupted files: never a traceback, always a
DatasetError naming the broken file, and the frames (or rows) that were not touched read as before.

A fixed corpus plus a seeded random one; every case is its own test with a 10 s hang guard.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from toy import write_toy_dataset

from posekit.datasets.bop import BopDataset, read_results_csv
from posekit.errors import DatasetError
from posekit.types import FrameId

SEED = 11
BROKEN_IM = 2  # the frame whose files are corrupted; the others must read as in the clean set
SCENE = Path("test") / "000000"
JSON_FILES = (
    SCENE / "scene_camera.json",
    SCENE / "scene_gt.json",
    SCENE / "scene_gt_info.json",
    Path("test_targets_bop19.json"),
    Path("models") / "models_info.json",
)
IMAGE_FILES = (
    SCENE / "rgb" / f"{BROKEN_IM:06d}.png",
    SCENE / "depth" / f"{BROKEN_IM:06d}.png",
    SCENE / "mask_visib" / f"{BROKEN_IM:06d}_000000.png",
)

pytestmark = pytest.mark.timeout(10)


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    return write_toy_dataset(tmp_path_factory.mktemp("fuzz-ds") / "toyset")


def _snapshot(frame: Any) -> dict[str, Any]:
    return {
        "rgb": frame.rgb,
        "depth": frame.depth,
        "K": frame.intrinsics.K,
        "gt": [(g.obj_id, g.cam_from_obj, g.mask_visib, g.bbox_visib_xyxy, g.visib_fract) for g in frame.gt or ()],
    }


@pytest.fixture(scope="module")
def baseline(clean) -> dict[FrameId, dict[str, Any]]:
    ds = BopDataset(clean)
    return {key: _snapshot(ds.frame(key)) for key in ds.keys()}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if a is None or b is None:
        return a is b
    return bool(np.array_equal(np.asarray(a), np.asarray(b)))


def _read_everything(
    root: Path, broken: Path, baseline: dict[FrameId, dict[str, Any]], *, local: bool
) -> list[DatasetError]:
    """Open the dataset and read every frame and the models; only DatasetError may come out.

    Each error names the broken file (or its folder). When only BROKEN_IM was corrupted (``local``),
    every other frame reads exactly as in the clean set."""
    named = {str(broken), str(broken.parent), str(broken.parent.parent)}
    errors: list[DatasetError] = []
    try:
        ds = BopDataset(root)
    except DatasetError as err:
        assert err.path in named, err
        return [err]
    for key in ds.keys():
        try:
            snap = _snapshot(ds.frame(key))
        except DatasetError as err:
            assert err.path in named, err
            errors.append(err)
            continue
        if local and key.im_id != BROKEN_IM:
            assert _same(list(snap.values()), list(baseline[key].values())), key
    try:
        ds.models()
    except DatasetError as err:
        assert broken.parent.name == "models", err
        errors.append(err)
    return errors


# --------------------------------------------------------------------------------------------
# the corpus: (file, name, how to corrupt it)
# --------------------------------------------------------------------------------------------


def _png(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    assert ok
    return data.tobytes()


IMAGE_MUTATIONS = {
    "zero_bytes": lambda data, rng: b"",
    "truncated": lambda data, rng: data[: len(data) // 2],
    "header_only": lambda data, rng: data[:16],
    "text": lambda data, rng: b"not an image\n",
    "random_bytes": lambda data, rng: rng.integers(0, 256, 512, dtype=np.uint8).tobytes(),
    "flipped_bytes": lambda data, rng: bytes(b ^ 0xFF if 40 < i < 80 else b for i, b in enumerate(data)),
    "one_by_one": lambda data, rng: _png(np.zeros((1, 1), np.uint8)),
    "wrong_size": lambda data, rng: _png(np.zeros((7, 9, 3), np.uint8)),
    "rgba_16bit": lambda data, rng: _png(np.zeros((96, 128, 4), np.uint16)),
    "jpeg_bytes": lambda data, rng: cv2.imencode(".jpg", np.zeros((96, 128, 3), np.uint8))[1].tobytes(),
    "directory": None,
}

JSON_MUTATIONS = {
    "zero_bytes": lambda text: "",
    "truncated": lambda text: text[: len(text) // 2],
    "not_utf8": lambda text: "\udcff" + text,
    "deep_nesting": lambda text: "[" * 100_000 + "]" * 100_000,
    "huge_int": lambda text: "1" * 5000,
    "null": lambda text: "null",
    "number": lambda text: "42",
    "empty_list": lambda text: "[]",
    "empty_object": lambda text: "{}",
    "nan": lambda text: text.replace("1.0", "NaN", 1).replace("0.1", "NaN", 1),
    "strings": lambda text: text.replace("0", '"0"', 3),
}


def _cam(entry_edit):
    return SCENE / "scene_camera.json", lambda raw: entry_edit(raw[str(BROKEN_IM)])


def _gt(entry_edit, name="scene_gt.json"):
    return SCENE / name, lambda raw: entry_edit(raw[str(BROKEN_IM)][0])


def _set(key, value):
    return lambda entry: entry.__setitem__(key, value)


def _set_k(index, value):
    return lambda entry: entry["cam_K"].__setitem__(index, value)


FIELD_EDITS = {
    "cam_K_fx_zero": _cam(_set_k(0, 0.0)),
    "cam_K_fy_negative": _cam(_set_k(4, -500.0)),
    "cam_K_nan": _cam(_set_k(2, float("nan"))),
    "cam_K_inf": _cam(_set_k(0, float("inf"))),
    "cam_K_string": _cam(_set_k(0, "500")),
    "cam_K_bool": _cam(_set_k(0, True)),
    "cam_K_short": _cam(lambda e: e["cam_K"].pop()),
    "cam_K_nested": _cam(_set("cam_K", [[500, 0, 63.5], [0, 500, 47.5], [0, 0, 1]])),
    "cam_K_missing": _cam(lambda e: e.pop("cam_K")),
    "depth_scale_zero": _cam(_set("depth_scale", 0)),
    "depth_scale_string": _cam(_set("depth_scale", "0.1")),
    "cam_R_w2c_alone": _cam(_set("cam_R_w2c", [1, 0, 0, 0, 1, 0, 0, 0, 1])),
    "R_m2c_not_rotation": _gt(_set("cam_R_m2c", [2, 0, 0, 0, 1, 0, 0, 0, 1])),
    "R_m2c_short": _gt(_set("cam_R_m2c", [1, 0, 0])),
    "t_m2c_nan": _gt(_set("cam_t_m2c", [0, 0, float("nan")])),
    "obj_id_string": _gt(_set("obj_id", "1")),
    "obj_id_negative": _gt(_set("obj_id", -1)),
    "obj_id_float": _gt(_set("obj_id", 1.5)),
    "gt_missing_t": _gt(lambda e: e.pop("cam_t_m2c")),
    "bbox_short": _gt(_set("bbox_visib", [1, 2]), "scene_gt_info.json"),
    "visib_string": _gt(_set("visib_fract", "high"), "scene_gt_info.json"),
    "info_not_list": (SCENE / "scene_gt_info.json", lambda raw: raw.__setitem__(str(BROKEN_IM), {"a": 1})),
    "gt_key_unicode": (SCENE / "scene_gt.json", lambda raw: raw.__setitem__("\u0662", raw.pop(str(BROKEN_IM)))),
}


def _json_edit(path: Path, edit) -> None:
    raw = json.loads(path.read_text())
    edit(raw)
    path.write_text(json.dumps(raw))  # NaN and inf as JSON's NaN / Infinity, as a careless writer would


def _copy(clean: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(clean, tmp_path / "toyset"))


@pytest.mark.parametrize("name", sorted(IMAGE_MUTATIONS))
@pytest.mark.parametrize("rel", IMAGE_FILES, ids=lambda p: p.parent.name)
def test_corrupt_image(clean, baseline, tmp_path, rel, name) -> None:
    root = _copy(clean, tmp_path)
    target = root / rel
    mutate = IMAGE_MUTATIONS[name]
    if mutate is None:
        target.unlink()
        target.mkdir()
    else:
        target.write_bytes(mutate(target.read_bytes(), np.random.default_rng(SEED)))
    errors = _read_everything(root, target, baseline, local=True)
    if name not in ("flipped_bytes", "jpeg_bytes", "rgba_16bit") or rel.parent.name == "depth":
        assert errors, f"{rel} {name} was read without an error"


@pytest.mark.parametrize("name", sorted(JSON_MUTATIONS))
@pytest.mark.parametrize("rel", JSON_FILES, ids=lambda p: p.name)
def test_broken_json(clean, baseline, tmp_path, rel, name) -> None:
    root = _copy(clean, tmp_path)
    target = root / rel
    text = JSON_MUTATIONS[name](target.read_text())
    target.write_bytes(text.encode("utf-8", "surrogateescape"))
    _read_everything(root, target, baseline, local=False)


@pytest.mark.parametrize("name", sorted(FIELD_EDITS))
def test_bad_field(clean, baseline, tmp_path, name) -> None:
    rel, edit = FIELD_EDITS[name]
    root = _copy(clean, tmp_path)
    _json_edit(root / rel, edit)
    errors = _read_everything(root, root / rel, baseline, local=True)
    assert errors, f"{name} was read without an error"


def _random_json_edits(n: int) -> list[tuple[int, int, str]]:
    """Seeded (file index, offset, replacement) triples: a few characters of a JSON file overwritten."""
    rng = np.random.default_rng(SEED)
    alphabet = [*'{}[]",:0123456789.-eE ntruefalsNI\\', "\u0660", "\x00"]
    return [
        (int(rng.integers(len(JSON_FILES))), int(rng.integers(1 << 30)), "".join(rng.choice(alphabet, 3)))
        for _ in range(n)
    ]


@pytest.mark.parametrize(("file_index", "offset", "chars"), _random_json_edits(40))
def test_random_json_bytes(clean, baseline, tmp_path, file_index, offset, chars) -> None:
    root = _copy(clean, tmp_path)
    target = root / JSON_FILES[file_index]
    text = target.read_text()
    at = offset % len(text)
    target.write_text(text[:at] + chars + text[at + len(chars) :])
    _read_everything(root, target, baseline, local=False)


# --------------------------------------------------------------------------------------------
# the results CSV
# --------------------------------------------------------------------------------------------

EYE = "1 0 0 0 1 0 0 0 1,0 0 500"
GOOD_ROWS = [f"0,{i},1,0.9,{EYE},0.25" for i in range(5)]

GARBAGE_LINES = {
    "non_utf8": b"0,1,1,\xff\xfe,0.1",
    "latin1": "0,1,1,0.5,caf\xe9,0 0 0,1".encode("latin-1"),
    "nul": b"0,1,1,0.5\x00,1 0 0 0 1 0 0 0 1,0 0 500,0.1",
    "few_fields": b"0,1,1",
    "many_fields": b"0,1,1,0.5,1 0 0 0 1 0 0 0 1,0 0 500,0.1,extra",
    "words": b"scene,image,object,score,rotation,translation,seconds",
    "unicode_digits": "\u0660,1,1,0.5,1 0 0 0 1 0 0 0 1,0 0 500,0.1".encode(),
    "underscore_int": b"1_0,1,1,0.5,1 0 0 0 1 0 0 0 1,0 0 500,0.1",
    "nan_score": b"0,1,1,nan,1 0 0 0 1 0 0 0 1,0 0 500,0.1",
    "nan_rotation": b"0,1,1,0.5,nan 0 0 0 1 0 0 0 1,0 0 500,0.1",
    "not_a_rotation": b"0,1,1,0.5,1 1 0 0 1 0 0 0 1,0 0 500,0.1",
    "mirror": b"0,1,1,0.5,-1 0 0 0 1 0 0 0 1,0 0 500,0.1",
    "short_t": b"0,1,1,0.5,1 0 0 0 1 0 0 0 1,0 500,0.1",
    "huge_field": b"0,1,1," + b"9" * 200_000 + b",1 0 0 0 1 0 0 0 1,0 0 500,0.1",
    "huge_int": b"0,1," + b"1" * 5000 + b",0.5,1 0 0 0 1 0 0 0 1,0 0 500,0.1",
    "open_quote": b'0,1,1,"0.5,1 0 0 0 1 0 0 0 1,0 0 500,0.1',
    "bom_midway": "\ufeff0,1,1,0.5,1 0 0 0 1 0 0 0 1,0 0 500,0.1".encode(),
}


def _csv(tmp_path: Path, lines: list[bytes]) -> Path:
    path = tmp_path / "fuzz_toyset-test.csv"
    path.write_bytes(b"\n".join([b"scene_id,im_id,obj_id,score,R,t,time", *lines]) + b"\n")
    return path


def _check_csv(path: Path, good_line_numbers: list[int]) -> None:
    """Either a DatasetError naming the file and a line, or the good rows read exactly as written."""
    try:
        rows = read_results_csv(path)
    except DatasetError as err:
        assert err.path == str(path) and (err.field or "").startswith("line "), err
        return
    by_line = {r["line"]: r for r in rows}
    for i, line_no in enumerate(good_line_numbers):
        row = by_line[line_no]
        assert (row["scene_id"], row["im_id"], row["obj_id"], row["score"], row["time"]) == (0, i, 1, 0.9, 0.25)
        assert row["cam_from_obj"][2, 3] == 0.5


@pytest.mark.parametrize("name", sorted(GARBAGE_LINES))
def test_garbage_csv_row(tmp_path, name) -> None:
    lines = [r.encode() for r in GOOD_ROWS]
    lines.insert(2, GARBAGE_LINES[name])
    path = _csv(tmp_path, lines)
    with pytest.raises(DatasetError) as err:
        read_results_csv(path)
    assert err.value.path == str(path) and (err.value.field or "").startswith("line "), err.value
    if name != "open_quote":  # an open quote runs on to the end of the file
        assert err.value.field.split(".")[0] == "line 4", err.value


def _random_csv_lines(n: int) -> list[bytes]:
    rng = np.random.default_rng(SEED)
    alphabet = np.frombuffer(b'0123456789 ,.-+eEnaif"\r\t\x00\xff\xc3', dtype=np.uint8)
    return [rng.choice(alphabet, int(rng.integers(1, 60))).tobytes() for _ in range(n)]


@pytest.mark.parametrize("garbage", _random_csv_lines(40))
def test_random_csv_line(tmp_path, garbage) -> None:
    lines = [r.encode() for r in GOOD_ROWS]
    lines.insert(2, garbage)
    path = _csv(tmp_path, lines)
    if b"\n" in garbage.replace(b"\r", b"\n"):
        _check_csv(path, [])  # a line break inside the garbage moves the line numbers
    else:
        _check_csv(path, [2, 3, 5, 6, 7])


# --------------------------------------------------------------------------------------------
# the command line: exit 2 with the file named, never 1; good frames keep their results
# --------------------------------------------------------------------------------------------

PIPELINE = """\
name: fuzz
nodes:
  detect: {uses: detectors.ground_truth}
  init: {uses: estimators.bbox_center, inputs: [detect]}
"""


def _run(tmp_path: Path, root: Path, capsys) -> tuple[int, str, dict[int, list[str]]]:
    from posekit.cli import main

    pipe = tmp_path / "fuzz.yaml"
    pipe.write_text(PIPELINE)
    out = tmp_path / f"out-{len(list(tmp_path.glob('out-*')))}"
    code = main(["run", str(pipe), "--dataset", str(root), "--out", str(out)])
    err = capsys.readouterr().err
    rows: dict[int, list[str]] = {}
    for csv in out.glob("*.csv"):
        for line in csv.read_text().splitlines()[1:]:
            fields = line.split(",")
            rows.setdefault(int(fields[1]), []).append(",".join(fields[:6]))  # without the time
    return code, err, rows


@pytest.mark.parametrize("name", ["truncated", "zero_bytes", "wrong_size", "directory"])
def test_run_keeps_good_frames_of_a_dataset_with_a_corrupt_image(clean, tmp_path, capsys, name) -> None:
    code, err, clean_rows = _run(tmp_path, clean, capsys)
    assert code == 0, err
    root = _copy(clean, tmp_path)
    target = root / IMAGE_FILES[0]
    mutate = IMAGE_MUTATIONS[name]
    if mutate is None:
        target.unlink()
        target.mkdir()
    else:
        target.write_bytes(mutate(target.read_bytes(), np.random.default_rng(SEED)))
    code, err, rows = _run(tmp_path, root, capsys)
    assert code == 0, err
    assert BROKEN_IM not in rows
    assert rows == {k: v for k, v in clean_rows.items() if k != BROKEN_IM}


@pytest.mark.parametrize("name", ["non_utf8", "not_a_rotation", "huge_field", "few_fields"])
def test_eval_of_a_garbage_csv_exits_2_naming_file_and_line(clean, tmp_path, capsys, name) -> None:
    from posekit.cli import main

    lines = [r.encode() for r in GOOD_ROWS]
    lines.insert(2, GARBAGE_LINES[name])
    path = _csv(tmp_path, lines)
    assert main(["eval", str(path), "--dataset", str(clean), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert f"error: {path}: line 4" in err
