"""Fuzz pipeline YAML: every file validates or gives ConfigErrors naming the file, never another
exception, never a hang, and never a message that echoes a huge value.

A fixed corpus of hostile files plus seeded random edits of a good pipeline; every case is its
own test with a 10 s hang guard. One CLI run checks the exit code (2) over the hostile corpus.
"""

from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import pytest

from posekit.config import check_pipeline, read_yaml
from posekit.errors import ConfigError

SEED = 11
GOOD = """\
name: fuzz_pipeline
seed: 3
frame_timeout_s: 5
nodes:
  detect: {uses: detectors.blob, params: {margin_m: 0.05}}
  init:   {uses: estimators.center, inputs: [detect]}
  refine: {uses: refiners.shift, inputs: [init], params: {dz: 0.02, fail_on_im_ids: [1, 2]}}
  grasp:  {uses: graspers.top, inputs: [refine]}
"""


def _bomb(levels: int) -> str:
    lines = ["name: bomb", "a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, levels)]
    return "\n".join([*lines, f"nodes: {{d: {{uses: detectors.blob, params: {{margin_m: *a{levels - 1}}}}}}}"]) + "\n"


def _chain(n: int) -> str:
    body = ["name: chain", "nodes:", "  n0: {uses: detectors.blob}", "  n1: {uses: estimators.center, inputs: [n0]}"]
    body += [f"  n{i}: {{uses: refiners.shift, inputs: [n{i - 1}]}}" for i in range(2, n)]
    return "\n".join(body) + "\n"


HOSTILE: dict[str, bytes] = {
    "bomb9": _bomb(9).encode(),
    "bomb6": _bomb(6).encode(),
    "recursive": b"name: x\nl: &l [*l]\nnodes: {d: {uses: detectors.blob}}\n",
    "deep_list": b"name: x\nnodes: " + b"[" * 20_000 + b"]" * 20_000 + b"\n",
    "deep_map": b"name: x\nnodes: " + b"{a: " * 5_000 + b"1" + b"}" * 5_000 + b"\n",
    "latin1": "name: caf\xe9\nnodes: {}\n".encode("latin-1"),
    "utf16": GOOD.encode("utf-16"),
    "nul": b"name: x\x00\nnodes: {}\n",
    "empty": b"",
    "scalar": b"42\n",
    "list": b"- a\n- b\n",
    "python_tag": b"name: x\nnodes: !!python/object/apply:os.system ['true']\n",
    "inf_timeout": GOOD.replace("frame_timeout_s: 5", "frame_timeout_s: .inf").encode(),
    "nan_timeout": GOOD.replace("frame_timeout_s: 5", "frame_timeout_s: .nan").encode(),
    "bool_timeout": GOOD.replace("frame_timeout_s: 5", "frame_timeout_s: yes").encode(),
    "negative_seed": GOOD.replace("seed: 3", "seed: -1").encode(),
    "huge_seed": GOOD.replace("seed: 3", "seed: " + "9" * 5_000).encode(),
    "long_name": GOOD.replace("fuzz_pipeline", "a" * 10_000).encode(),
    "reserved_name": GOOD.replace("fuzz_pipeline", "metrics.json").encode(),
    "bool_param": GOOD.replace("dz: 0.02", "dz: true").encode(),
    "bool_in_list": GOOD.replace("[1, 2]", "[true, 2]").encode(),
    "huge_param": GOOD.replace("dz: 0.02", "dz: " + "x" * 100_000).encode(),
    "huge_node_value": b"name: x\nnodes: {d: " + b"y" * 100_000 + b"}\n",
    "huge_unknown_key": GOOD.replace("dz: 0.02", "zz: [" + "1, " * 10_000 + "1]").encode(),
    "unknown_input": GOOD.replace("inputs: [detect]", "inputs: [" + "q" * 5_000 + "]").encode(),
    "cycle": GOOD.replace("inputs: [detect]", "inputs: [grasp]").encode(),
    "duplicate_keys": (GOOD + "name: again\n").encode(),
}


def _mutations(n: int) -> list[str]:
    """Seeded random edits of GOOD: deleted, duplicated or swapped lines and flipped characters."""
    rng = random.Random(SEED)
    alphabet = "{}[]:,&*!|>-#'\" \n\t?%@`0yn~.\\"
    out = []
    for _ in range(n):
        text = list(GOOD)
        for _ in range(rng.randint(1, 6)):
            i = rng.randrange(len(text))
            op = rng.random()
            if op < 0.4:
                text[i] = rng.choice(alphabet)
            elif op < 0.7:
                text.insert(i, rng.choice(alphabet))
            else:
                del text[i]
        lines = "".join(text).split("\n")
        if rng.random() < 0.3:
            j = rng.randrange(len(lines))
            lines.insert(j, lines[rng.randrange(len(lines))])
        out.append("\n".join(lines))
    return out


MUTATIONS = _mutations(80)


def _check(tmp_path: Path, registry, data: bytes) -> None:
    path = tmp_path / "pipe.yaml"
    path.write_bytes(data)
    try:
        parsed = read_yaml(path)
        _, problems = check_pipeline(parsed, registry, file=str(path))
    except ConfigError as err:
        problems = err.problems
    for problem in problems:
        assert isinstance(problem, ConfigError)
        assert str(problem).startswith(str(path)), str(problem)[:300]
        assert len(str(problem)) < 1_000, str(problem)[:300]


@pytest.mark.timeout(10)
@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_hostile_yaml(tmp_path, registry, name) -> None:
    _check(tmp_path, registry, HOSTILE[name])


@pytest.mark.timeout(10)
@pytest.mark.parametrize("index", range(len(MUTATIONS)))
def test_mutated_yaml(tmp_path, registry, index) -> None:
    _check(tmp_path, registry, MUTATIONS[index].encode())


@pytest.mark.timeout(10)
def test_long_chain_validates(tmp_path, registry) -> None:
    # a 3,000-line chain keeps the file fast; tests/test_config.py checks 20,000 nodes as a dict
    path = tmp_path / "chain.yaml"
    path.write_text(_chain(3_000))
    spec, problems = check_pipeline(read_yaml(path), registry, file=str(path))
    assert problems == [] and spec is not None and len(spec.order) == 3_000


@pytest.mark.timeout(30)
def test_cli_validate_hostile_corpus_exits_2(tmp_path) -> None:
    paths = []
    for name, data in sorted(HOSTILE.items()):
        paths.append(tmp_path / f"{name}.yaml")
        paths[-1].write_bytes(data)
    res = subprocess.run(
        [sys.executable, "-m", "posekit.cli", "validate", *map(str, paths)], capture_output=True, text=True, timeout=25
    )
    assert res.returncode == 2, res.stderr[-3000:]
    assert "Traceback" not in res.stderr and len(res.stderr) < 2_000 * len(paths)
