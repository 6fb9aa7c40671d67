"""Usage errors through the real console script: exit 2, the usage hint and one error line, never a traceback.

Each case runs in a subprocess, as a user's shell runs it, so that a dependency bump that changes how the
CLI library raises its usage errors shows up here.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from posekit.cli import EXIT_INPUT

SCRIPT = Path(sys.executable).with_name("posekit")
COMMAND = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "posekit.cli"]
PIPELINE = str(Path(__file__).resolve().parents[1] / "pipelines" / "paper000_single_icp.yaml")

USAGE_ERRORS = {
    "unknown command": (["plugin"], "No such command 'plugin'"),
    "unknown option": (["plugins", "--jsn"], "No such option: --jsn"),
    "unknown root option": (["--verbose"], "No such option: --verbose"),
    "missing argument": (["run"], "Missing argument"),
    "missing option": (["run", PIPELINE], "Missing option '--dataset'"),
    "frames out of range": (["synth", "retail-fallen", "--out", "{tmp}", "--frames", "0"], "'--frames'"),
    "workers out of range": (
        ["bench", PIPELINE, "--dataset", "{tmp}", "--out", "{tmp}", "--workers", "0"],
        "'--workers'",
    ),
    "occlusion out of range": (["synth", "retail-fallen", "--out", "{tmp}", "--occlusion", "3"], "'--occlusion'"),
    "not a number": (["synth", "retail-fallen", "--out", "{tmp}", "--seed", "abc"], "'--seed'"),
    "validate without files": (["validate"], "Missing argument"),
}


def run_cli(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*COMMAND, *args], capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("case", sorted(USAGE_ERRORS))
def test_usage_error_exits_2_with_hint_and_no_traceback(case: str, tmp_path: Path) -> None:
    args, expected = USAGE_ERRORS[case]
    res = run_cli([a.replace("{tmp}", str(tmp_path / "out")) for a in args])
    text = res.stdout + res.stderr
    assert res.returncode == EXIT_INPUT, text
    assert "Traceback" not in text and "internal error" not in text, text
    assert expected in res.stderr, res.stderr
    assert "Usage: posekit" in res.stderr and "for help." in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) <= 4, "usage, hint and one error line"
    assert not (tmp_path / "out").exists(), "a usage error writes nothing"


def test_no_arguments_prints_help_and_exits_2() -> None:
    res = run_cli([])
    assert res.returncode == EXIT_INPUT
    text = res.stdout + res.stderr
    assert "Traceback" not in text
    assert "Usage: posekit" in text and "bench" in text and "validate" in text


def test_version() -> None:
    from importlib.metadata import version

    res = run_cli(["--version"])
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"posekit {version('posekit')}"


def test_help_exits_0() -> None:
    for args in (["--help"], ["-h"], ["bench", "--help"]):
        res = run_cli(args)
        assert res.returncode == 0, (args, res.stderr)
        assert "Usage: posekit" in res.stdout
