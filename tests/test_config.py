"""Pipeline validation: every failure names the file, node, field and bad value."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from posekit.config import check_pipeline, read_yaml, validate_pipeline
from posekit.errors import ConfigError

GOOD = """\
name: toy_pipeline
nodes:
  detect: {uses: detectors.blob}
  init:   {uses: estimators.center, inputs: [detect]}
  refine: {uses: refiners.shift, inputs: [init], params: {dz: 0.02}}
  grasp:  {uses: graspers.top, inputs: [refine]}
"""


def problems_of(tmp_path: Path, registry, text: str) -> list[str]:
    path = tmp_path / "pipe.yaml"
    path.write_text(text)
    try:
        data = read_yaml(path)
    except ConfigError as err:
        return [str(p) for p in err.problems]
    _, problems = check_pipeline(data, registry, file=str(path))
    return [str(p) for p in problems]


def test_good_pipeline_validates(tmp_path, registry) -> None:
    path = tmp_path / "pipe.yaml"
    path.write_text(GOOD)
    spec = validate_pipeline(path, registry)
    assert spec.order == ["detect", "init", "refine", "grasp"]
    assert spec.outputs == {"detections": "detect", "poses": "refine", "grasps": "grasp"}


def test_yaml_syntax_error_gives_line(tmp_path, registry) -> None:
    (msg,) = problems_of(tmp_path, registry, "name: x\nnodes:\n  a: {uses: detectors.blob\n  b: [\n")
    assert msg.startswith(f"{tmp_path / 'pipe.yaml'}: line ")
    assert "invalid YAML" in msg
    line = int(msg.split("line ")[1].split(",")[0])
    assert 3 <= line <= 5


def test_python_tag_is_refused_not_executed(tmp_path, registry) -> None:
    marker = tmp_path / "pwned"
    text = f"name: x\nnodes: !!python/object/apply:os.system ['touch {marker}']\n"
    (msg,) = problems_of(tmp_path, registry, text)
    assert "python tags are not allowed" in msg and "line 2" in msg
    assert not marker.exists()


def test_unknown_method_suggests_close_names(tmp_path, registry) -> None:
    (msg,) = problems_of(tmp_path, registry, GOOD.replace("refiners.shift", "refiners.shfit"))
    assert msg == (
        f"{tmp_path / 'pipe.yaml'}: refine: uses: unknown method 'refiners.shfit'; did you mean refiners.shift?"
    )


def test_bad_param_value_names_field_and_value(tmp_path, registry) -> None:
    (msg,) = problems_of(tmp_path, registry, GOOD.replace("dz: 0.02", "dz: lots"))
    assert msg.startswith(f"{tmp_path / 'pipe.yaml'}: refine: params.dz: ")
    assert "'lots'" in msg


def test_unknown_param(tmp_path, registry) -> None:
    (msg,) = problems_of(tmp_path, registry, GOOD.replace("dz: 0.02", "dz: 0.02, dzz: 1"))
    assert msg.startswith(f"{tmp_path / 'pipe.yaml'}: refine: params.dzz: unknown parameter of refiners.shift")
    assert "dz" in msg


def test_unknown_keys_top_level_and_node(tmp_path, registry) -> None:
    text = GOOD.replace("name: toy_pipeline", "name: toy_pipeline\nnodez: 3").replace(
        "{uses: graspers.top, inputs: [refine]}", "{uses: graspers.top, inputs: [refine], param: {a: 1}}"
    )
    msgs = problems_of(tmp_path, registry, text)
    file = tmp_path / "pipe.yaml"
    assert f"{file}: pipeline: nodez: unknown key 'nodez' (allowed: name, description, paper, seed, " in msgs[1]
    assert msgs[0].startswith(f"{file}: grasp: param: unknown key 'param' (allowed: uses, inputs, params, seed)")


def test_missing_name_and_nodes(tmp_path, registry) -> None:
    msgs = problems_of(tmp_path, registry, "description: nothing\n")
    file = tmp_path / "pipe.yaml"
    assert f"{file}: pipeline: name: Field required" in msgs
    assert f"{file}: pipeline: nodes: Field required" in msgs


def test_unknown_input_suggests(tmp_path, registry) -> None:
    (msg,) = problems_of(tmp_path, registry, GOOD.replace("inputs: [detect]", "inputs: [detct]"))
    assert msg == f"{tmp_path / 'pipe.yaml'}: init: inputs: unknown node 'detct'; did you mean detect?"


def test_cycle_is_reported_with_its_path(tmp_path, registry) -> None:
    text = """\
name: cyc
nodes:
  detect: {uses: detectors.blob}
  a: {uses: refiners.shift, inputs: [b]}
  b: {uses: refiners.shift, inputs: [a]}
"""
    (msg,) = problems_of(tmp_path, registry, text)
    assert msg.startswith(f"{tmp_path / 'pipe.yaml'}: ")
    assert ": inputs: cycle " in msg
    assert msg.endswith(("a -> b -> a", "b -> a -> b"))


def test_edge_types(tmp_path, registry) -> None:
    text = GOOD.replace("{uses: estimators.center, inputs: [detect]}", "{uses: refiners.shift, inputs: [detect]}")
    msgs = problems_of(tmp_path, registry, text)
    assert (
        f"{tmp_path / 'pipe.yaml'}: init: inputs: refiners.shift consumes poses, but 'detect' "
        "(detectors.blob) produces detections"
    ) in msgs


def test_detector_takes_no_inputs_and_others_need_them(tmp_path, registry) -> None:
    text = GOOD.replace(
        "detect: {uses: detectors.blob}",
        "detect0: {uses: detectors.blob}\n  detect: {uses: detectors.blob, inputs: [detect0]}",
    )
    msgs = problems_of(tmp_path, registry, text)
    assert any("detect: inputs: detectors.blob is a detector and reads only the frame" in m for m in msgs)
    msgs = problems_of(tmp_path, registry, GOOD.replace("inputs: [detect]", "inputs: []"))
    assert any("init: inputs: estimators.center consumes detections; give it inputs" in m for m in msgs)


def test_ambiguous_outputs_need_a_choice(tmp_path, registry) -> None:
    text = GOOD + "  refine2: {uses: refiners.shift, inputs: [init]}\n"
    (msg,) = problems_of(tmp_path, registry, text)
    assert "pipeline: outputs.poses: several nodes produce final poses (refine, refine2)" in msg
    assert problems_of(tmp_path, registry, text + "outputs: {poses: refine2}\n") == []


def test_selector_fan_in_types(tmp_path, registry) -> None:
    text = """\
name: fan
nodes:
  detect: {uses: detectors.blob}
  init: {uses: estimators.center, inputs: [detect]}
  a: {uses: refiners.shift, inputs: [init]}
  b: {uses: refiners.shift, inputs: [init], params: {dz: -0.01}}
  pick: {uses: selectors.best_score, inputs: [a, b]}
"""
    assert problems_of(tmp_path, registry, text) == []
    bad = text.replace("inputs: [a, b]", "inputs: [a, detect]")
    (msg,) = [m for m in problems_of(tmp_path, registry, bad) if "pick" in m]
    assert "pick: inputs: a selector's inputs must all be of one type" in msg


def test_several_problems_reported_at_once(tmp_path, registry) -> None:
    text = GOOD.replace("refiners.shift", "refiners.nope").replace("graspers.top", "graspers.nah")
    msgs = problems_of(tmp_path, registry, text)
    assert len(msgs) == 2 and "refine: uses" in msgs[0] and "grasp: uses" in msgs[1]
    with pytest.raises(ConfigError) as info:
        validate_pipeline(read_yaml_path(tmp_path, text), registry)
    assert len(info.value.problems) == 2
    assert str(info.value).count("\n") == 1


def read_yaml_path(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "pipe.yaml"
    path.write_text(text)
    return path


def test_cli_validate_exit_codes(tmp_path) -> None:
    good = tmp_path / "ok.yaml"
    good.write_text("name: ok\nnodes:\n  detect: {uses: detectors.ground_truth}\n")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nnodes:\n  detect: {uses: detectors.ground_truth, params: {score: 7}}\n")
    run = [sys.executable, "-m", "posekit.cli", "validate"]
    ok = subprocess.run([*run, str(good)], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    res = subprocess.run([*run, str(good), str(bad)], capture_output=True, text=True)
    assert res.returncode == 2
    assert f"{bad}: detect: params.score: Input should be less than or equal to 1 (got 7)" in res.stderr
    missing = subprocess.run([*run, str(tmp_path / "nope.yaml")], capture_output=True, text=True)
    assert missing.returncode == 2 and "nope.yaml: cannot read" in missing.stderr


# -- hostile YAML: bounded in time and memory, always a ConfigError (exit 2) -----------------------


def alias_bomb(levels: int = 9) -> str:
    lines = ["name: bomb", "a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]")
    lines.append(f"nodes: {{detect: {{uses: detectors.blob, params: {{margin_m: *a{levels - 1}}}}}}}")
    return "\n".join(lines) + "\n"


@pytest.mark.timeout(10)
def test_alias_bomb_is_rejected_before_expansion(tmp_path, registry) -> None:
    (msg,) = problems_of(tmp_path, registry, alias_bomb(9))
    assert "aliases expand to more than" in msg and msg.startswith(str(tmp_path / "pipe.yaml"))


@pytest.mark.timeout(10)
def test_small_aliases_still_work_and_got_is_truncated(tmp_path, registry) -> None:
    msgs = problems_of(tmp_path, registry, alias_bomb(4))  # 6,561 values: within the budget
    (msg,) = [m for m in msgs if "detect: params.margin_m" in m]
    assert "got [" in msg and len(msg) < 300


def test_recursive_alias_is_rejected(tmp_path, registry) -> None:
    (msg,) = problems_of(tmp_path, registry, "name: x\nloop: &l [*l]\nnodes: {a: {uses: detectors.blob}}\n")
    assert "recursive" in msg


@pytest.mark.timeout(10)
def test_deep_nesting_is_a_config_error(tmp_path, registry) -> None:
    (msg,) = problems_of(tmp_path, registry, "name: x\nnodes: " + "[" * 5000 + "]" * 5000 + "\n")
    assert ("nested deeper than" in msg or "maximum nesting depth" in msg) and "line 2" in msg


def test_non_utf8_file_is_a_config_error(tmp_path) -> None:
    path = tmp_path / "latin1.yaml"
    path.write_bytes("name: x\ndescription: caf\xe9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin1.yaml: line 2: not UTF-8 text: byte 0xe9"):
        read_yaml(path)


@pytest.mark.timeout(20)
def test_long_chain_validates_in_linear_time(registry) -> None:
    nodes = {"n0": {"uses": "detectors.blob"}, "n1": {"uses": "estimators.center", "inputs": ["n0"]}}
    for i in range(2, 20_000):
        nodes[f"n{i}"] = {"uses": "refiners.shift", "inputs": [f"n{i - 1}"]}
    spec = validate_pipeline({"name": "chain", "nodes": nodes}, registry)
    assert spec.order[:3] == ["n0", "n1", "n2"] and len(spec.order) == 20_000


def test_toposort_keeps_rounds_in_declaration_order() -> None:
    from posekit.config import _toposort

    order, cycle = _toposort({"c": ["a", "b"], "b": [], "d": ["b"], "a": [], "e": ["c"]})
    assert order == ["b", "a", "c", "d", "e"] and cycle == []
    _, cycle = _toposort({"a": ["c"], "b": ["a"], "c": ["b"], "d": []})
    assert cycle[0] == cycle[-1] and set(cycle) == {"a", "b", "c"}


# -- values that validate today but fail later ----------------------------------------------------


@pytest.mark.parametrize(
    ("line", "field", "words"),
    [
        ("frame_timeout_s: .inf", "frame_timeout_s", "finite"),
        ("frame_timeout_s: true", "frame_timeout_s", "valid number"),
        ("seed: -1", "seed", "greater than or equal to 0"),
        ("seed: true", "seed", "valid integer"),
        ("seed: 1.5", "seed", "valid integer"),
    ],
)
def test_top_level_values_that_would_fail_at_run(tmp_path, registry, line, field, words) -> None:
    (msg,) = problems_of(tmp_path, registry, GOOD + line + "\n")
    assert f"pipeline: {field}: " in msg and words in msg


def test_long_name_is_rejected_and_echo_is_short(tmp_path, registry) -> None:
    (msg,) = problems_of(tmp_path, registry, GOOD.replace("toy_pipeline", "a" * 10_000))
    assert "pipeline: name: " in msg and "at most 100 characters" in msg and len(msg) < 400


@pytest.mark.parametrize("name", ["metrics.json", "report.html", "report.md", "plots", "Plots"])
def test_reserved_output_names_are_rejected(tmp_path, registry, name) -> None:
    (msg,) = problems_of(tmp_path, registry, GOOD.replace("toy_pipeline", name))
    assert "pipeline: name: " in msg and "reserved for a bench output" in msg


def test_bool_is_not_a_number_in_params(tmp_path, registry) -> None:
    (msg,) = problems_of(tmp_path, registry, GOOD.replace("{dz: 0.02}", "{dz: true}"))
    assert "refine: params.dz: " in msg and "got a boolean" in msg
    node_seed = GOOD.replace("inputs: [refine]}", "inputs: [refine], seed: false}")
    (msg,) = problems_of(tmp_path, registry, node_seed)
    assert "grasp: seed: " in msg


@pytest.mark.parametrize("key", ["on", "off", "yes", "no", "y", "true"])
def test_yaml11_boolean_words_are_read_as_node_names(tmp_path, registry, key) -> None:
    text = GOOD.replace("detect:", f"{key}:").replace("inputs: [detect]", f"inputs: [{key!r}]")
    assert problems_of(tmp_path, registry, text) == []
    spec = validate_pipeline(read_yaml_path(tmp_path, text), registry)
    assert spec.order[0] == key


@pytest.mark.timeout(60)
def test_cli_validate_hostile_files_exit_2(tmp_path) -> None:
    cases = {
        "bomb.yaml": alias_bomb(9).encode(),
        "deep.yaml": ("name: x\nnodes: " + "{a: " * 3000 + "1" + "}" * 3000 + "\n").encode(),
        "latin1.yaml": "name: caf\xe9\n".encode("latin-1"),
        "inf.yaml": b"name: x\nframe_timeout_s: .inf\nnodes: {d: {uses: detectors.ground_truth}}\n",
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
    run = [sys.executable, "-m", "posekit.cli", "validate", *(str(tmp_path / n) for n in cases)]
    res = subprocess.run(run, capture_output=True, text=True, timeout=50)
    assert res.returncode == 2, res.stderr[-2000:]
    assert len(res.stderr) < 5000 and "Traceback" not in res.stderr
    for name in cases:
        assert f"{tmp_path / name}: " in res.stderr
