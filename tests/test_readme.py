"""The README's code blocks work: YAML validates, Python runs, TOML parses, shell lines name real options."""

from __future__ import annotations

import re
import shlex
import sys
import textwrap
import tomllib
import types
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
FENCE = re.compile(r"^(?P<indent>[ \t]*)```(?P<lang>[a-z]*)\n(?P<body>.*?)^(?P=indent)```$", re.M | re.S)


def blocks(lang: str, section: str | None = None) -> list[str]:
    """Code blocks of one language, dedented, optionally only under the ``## section`` heading."""
    text = README.read_text()
    if section is not None:
        start = text.index(f"## {section}\n")
        end = text.find("\n## ", start + 1)
        text = text[start : end if end >= 0 else None]
    found = [textwrap.dedent(m["body"]) for m in FENCE.finditer(text) if m["lang"] == lang]
    assert found, f"no {lang} block in README{f' section {section!r}' if section else ''}"
    return found


def test_every_yaml_block_validates() -> None:
    from posekit.config import check_pipeline
    from posekit.registry import get_registry
    from posekit.runner import Pipeline

    registry = get_registry()
    for i, text in enumerate(blocks("yaml")):
        spec, problems = check_pipeline(yaml.safe_load(text), registry, file=f"README yaml block {i}")
        assert not problems, "\n".join(str(p) for p in problems)
        Pipeline(spec, registry)  # every node builds, as posekit validate checks


def test_toml_block_declares_the_entry_point_group() -> None:
    (text,) = blocks("toml")
    data = tomllib.loads(text)
    assert "posekit.plugins" in data["project"]["entry-points"]


def _posekit_commands(text: str) -> list[list[str]]:
    """Each shell command of a bash block that runs posekit, as argv after the program name."""
    commands = []
    for line in text.replace("\\\n", " ").splitlines():
        argv = shlex.split(line, comments=True)
        if argv and argv[0].endswith("posekit"):
            commands.append(argv[1:])
    return commands


def test_shell_lines_use_real_commands_and_options() -> None:
    import typer

    from posekit.cli import app

    group = typer.main.get_command(app)
    checked = 0
    for text in blocks("bash"):
        for argv in _posekit_commands(text):
            name = argv[0]
            assert name in group.commands, f"README runs unknown command: posekit {' '.join(argv)}"
            known = {o for p in group.commands[name].params for o in (*p.opts, *p.secondary_opts)}
            for token in argv[1:]:
                if token.startswith("--"):
                    assert token.split("=")[0] in known, f"posekit {name} has no option {token}"
            checked += 1
    assert checked >= 8


@pytest.fixture(scope="module")
def readme_workdir(tmp_path_factory) -> Path:
    """A folder laid out as the README assumes: ``pipelines/`` and ``data/retailfallen`` from posekit synth."""
    from posekit.datasets.synth import generate

    work = tmp_path_factory.mktemp("readme")
    (work / "pipelines").symlink_to(ROOT / "pipelines")
    generate("retail-fallen", work / "data" / "retailfallen", scenes=1, frames=1, seed=0)
    return work


@pytest.mark.slow
def test_from_python_blocks_run(readme_workdir: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(readme_workdir)
    for text in blocks("python", "From Python (robot code)"):
        namespace: dict = {"__name__": "__readme__"}
        exec(compile(text, "README.md", "exec"), namespace)
        assert namespace["result"].poses, "the pipeline finds the cups"
    assert "cam_from_obj" not in capsys.readouterr().err


def test_rgb_from_read_frame_matches_the_readme_conversion(readme_workdir: Path) -> None:
    import cv2
    import numpy as np

    import posekit

    frame = posekit.read_frame(readme_workdir / "data" / "retailfallen", scene_id=0, im_id=0)
    bgr = cv2.imread(str(readme_workdir / "data/retailfallen/test/000000/rgb/000000.png"))
    np.testing.assert_array_equal(frame.rgb, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    raw = cv2.imread(str(readme_workdir / "data/retailfallen/test/000000/depth/000000.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and frame.depth.dtype == np.float32
    assert 0.2 < float(np.median(frame.depth[frame.depth > 0])) < 5.0, "metres, not millimetres"


def test_read_frame_errors_name_the_scene_and_frame(readme_workdir: Path) -> None:
    import posekit

    data = readme_workdir / "data" / "retailfallen"
    with pytest.raises(posekit.DatasetError, match=r"no im_id 7 in scene 0"):
        posekit.read_frame(data, scene_id=0, im_id=7)
    with pytest.raises(posekit.DatasetError, match=r"scene folders not found: \[3\]"):
        posekit.read_frame(data, scene_id=3, im_id=0)


def test_plugin_authoring_blocks_run(monkeypatch) -> None:
    """Steps 1 and 2 as modules of a package ``mypkg``, found through step 3's entry point, tested by step 4."""
    from importlib.metadata import EntryPoint

    import posekit.registry as registry_module
    from posekit.registry import Registry

    method, hook, contract = blocks("python", "Writing a plugin package")
    ((ep_name, ep_value),) = tomllib.loads(blocks("toml")[0])["project"]["entry-points"]["posekit.plugins"].items()
    package = types.ModuleType("mypkg")
    package.__path__ = []
    refiner_module = types.ModuleType("mypkg.refiner")
    exec(compile(method, "README.md (mypkg/refiner.py)", "exec"), refiner_module.__dict__)
    monkeypatch.setitem(sys.modules, "mypkg", package)
    monkeypatch.setitem(sys.modules, "mypkg.refiner", refiner_module)
    hook_module = types.ModuleType("mypkg.posekit_plugin")
    exec(compile(hook, "README.md (mypkg/posekit_plugin.py)", "exec"), hook_module.__dict__)

    monkeypatch.setitem(sys.modules, "mypkg.posekit_plugin", hook_module)

    registry = Registry()
    registry.load_builtins()
    registry.load_entry_points([EntryPoint(name=ep_name, value=ep_value, group="posekit.plugins")])
    assert not registry.load_errors, registry.load_errors
    assert registry.get("refiners.mine").load() is refiner_module.MyRefiner
    monkeypatch.setattr(registry_module, "_DEFAULT", registry)

    test_module: dict = {"__name__": "test_mypkg"}
    exec(compile(contract, "README.md (tests/test_contract.py)", "exec"), test_module)
    test_module["test_contract"]()

    stage = refiner_module.MyRefiner({"step_m": 0.01})
    assert stage.params.step_m == 0.01
    with pytest.raises(Exception, match="stp_m"):
        refiner_module.MyRefiner({"stp_m": 0.01})
