"""``posekit plugins`` reads at 100 columns: whole method names in the list, params with their one-line meaning."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

import posekit.cli.methods as methods
from posekit.registry import get_registry


@pytest.fixture
def console(monkeypatch) -> Console:
    out = Console(file=io.StringIO(), width=100, color_system=None)
    monkeypatch.setattr(methods, "out_console", out)
    return out


def test_list_keeps_every_name_whole_at_100_columns(console) -> None:
    methods.plugins_cmd(names=None, stage=None, params=False, as_json=False)
    text = console.file.getvalue()
    assert max(len(line) for line in text.splitlines()) <= 100
    for name in get_registry().names():
        assert any(line.startswith(f"│ {name} ") for line in text.splitlines()), name
    assert "posekit plugins METHOD" in text


def test_method_params_show_default_and_description(console) -> None:
    methods.plugins_cmd(names=["refiners.multistart_icp"], stage=None, params=False, as_json=False)
    text = console.file.getvalue()
    assert "refiners.multistart_icp (refiner, paper 000)" in text
    assert "│ n " in text and "number of directions N" in text


def test_every_param_description_is_one_short_line() -> None:
    too_long = []
    for method in get_registry().describe():
        for key, prop in method["params_schema"].get("properties", {}).items():
            text = prop.get("description", "")
            if "\n" in text or len(text) > 120:
                too_long.append(f"{method['name']}.{key}: {len(text)} chars")
    assert not too_long, "descriptions are one line of at most 120 characters:\n" + "\n".join(too_long)
