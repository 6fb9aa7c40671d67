"""What ``posekit bench`` prints: the results table at 80 columns, the status line, the ETA."""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Any

import pytest
from rich.console import Console

import posekit.cli as cli
from posekit.harness.observers import StatusLine, eta_seconds, format_rate

NAMES = ("paper000_fibonacci_icp", "paper000_single_icp", "baseline_open3d_icp")


def entry(ar: float, grasp: float | None, place: float, **extra: Any) -> dict[str, Any]:
    """A metrics.json pipeline entry (as posekit.harness.evaluate writes it)."""
    out = {
        "AR": ar, "AR_VSD": 0.89, "AR_MSSD": 0.908, "AR_MSPD": 0.907, "add_s_recall": 0.917, "add_recall": 0.0,
        "te_mm_median": 0.284, "re_deg_median": 0.529, "det": {"tp": 11, "fp": 0, "fn": 1},
        "grasp_success_rate": grasp, "placement_success_rate": place,
        "time_ms": {"frame_median": 2915.5, "object_median": 1093.6, "stages": {}},
        "errors": 0, "frames": 4, "reasons": {},
    }  # fmt: skip
    if grasp is None:
        out["reasons"]["grasp_success_rate"] = "the pipeline plans no grasps"
    out.update(extra)
    return out


def metrics(**extra: Any) -> dict[str, Any]:
    pipelines = {
        NAMES[0]: entry(0.902, 0.75, 0.625, **extra),
        NAMES[1]: entry(0.359, 0.5, 0.25, **extra),
        NAMES[2]: entry(0.913, None, 0.917, **extra),
    }
    return {"dataset": "retailfallen", "split": "test", "frames": 4, "pipelines": pipelines}


def render(m: dict[str, Any], width: int, monkeypatch: pytest.MonkeyPatch) -> str:
    console = Console(file=io.StringIO(), width=width, color_system=None)
    cli._print_metrics(m, console=console)
    return console.file.getvalue()


def header_names(text: str) -> list[str]:
    """The column headers of every rendered table, each header's lines joined."""
    names: list[str] = []
    lines = text.splitlines()
    for start, line in enumerate(lines):
        if not line.startswith("┏"):
            continue
        end = next(i for i in range(start, len(lines)) if lines[i].startswith("┡"))
        cells = [[c.strip() for c in ln.strip("┃").split("┃")] for ln in lines[start + 1 : end]]
        names += ["".join(col) for col in zip(*cells, strict=True)]
    return names


def test_results_table_is_readable_at_80_columns(monkeypatch: pytest.MonkeyPatch) -> None:
    text = render(metrics(frames_without_results=1), 80, monkeypatch)
    assert "…" not in text
    assert all(len(line) <= 80 for line in text.splitlines())
    headers = header_names(text)
    for name in NAMES:  # every pipeline's full name heads its column (wrapped at "_")
        assert name in headers, (name, headers)
    for label in ("AR", "ADD-S", "grasp success", "placement success", "frames w/o results"):
        assert re.search(rf"^│ {re.escape(label)} +│", text, re.M), label
    rows = {ln.split("│")[1].strip(): [c.strip() for c in ln.split("│")[2:-1]] for ln in text.splitlines() if "│" in ln}
    assert rows["AR"] == ["0.902", "0.359", "0.913"]
    assert rows["grasp success"] == ["0.750", "0.500", "–[1]"]  # null: "–" with its reason below
    assert rows["placement success"] == ["0.625", "0.250", "0.917"]
    assert rows["frames w/o results"] == ["1 of 4"] * 3
    assert "[1] the pipeline plans no grasps" in text


def test_results_table_without_the_count_and_on_a_wide_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    narrow = render(metrics(), 80, monkeypatch)
    assert "w/o results" not in narrow  # a bench entry has no such count: no such row
    wide = render(metrics(), 200, monkeypatch)
    assert "…" not in wide
    lines = {ln.split("│")[1].strip(): ln for ln in wide.splitlines() if ln.startswith("│")}
    assert set(lines) == set(NAMES)  # one row per pipeline, full names
    assert "0.750" in lines[NAMES[0]] and "0.625" in lines[NAMES[0]]


def test_eta_is_steady_when_frames_finish_in_bursts() -> None:
    # two workers: nothing for 7 s, then two frames 0.1 s apart; 2 of 4 left
    assert eta_seconds(0, 4, 0.0, 0.0, 5.0) is None
    eta = eta_seconds(2, 4, 0.0, 7.1, 7.1)
    assert eta == pytest.approx(7.1)  # the mean rate since the start, not 2 frames per 0.1 s
    assert eta_seconds(2, 4, 0.0, 7.1, 9.1) == pytest.approx(5.1)  # counts down between frames
    assert eta_seconds(2, 4, 0.0, 7.1, 30.0) == 0.0
    assert format_rate(2.44) == "2.4 frames/s" and format_rate(0.5) == "2.0 s/frame"


def test_status_line_only_on_a_terminal() -> None:
    piped = Console(file=io.StringIO(), width=80)
    with StatusLine(enabled=False, console=piped) as status:
        status.update("evaluating a (1/2)")
    assert piped.file.getvalue() == "" and status.messages == ["evaluating a (1/2)"]
    tty = Console(file=io.StringIO(), width=80, force_terminal=True)
    with StatusLine(enabled=True, console=tty) as status:
        status.update("evaluating a (1/2)")
    assert "evaluating a (1/2)" in tty.file.getvalue()


def test_bench_says_what_runs_after_the_progress_bars(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    import posekit.harness.bench as bench
    from posekit.datasets.bop import BopWriter
    from posekit.datasets.models import write_models
    from posekit.testing import default_scene

    scenes = [default_scene(width=96, height=72, im_id=i) for i in range(2)]
    write_models(scenes[0].models, tmp_path / "data" / "models")
    with BopWriter(tmp_path / "data") as writer:
        for scene in scenes:
            writer.write_frame(scene.frame)
        writer.write_targets()
    pipes = []
    for name in ("gt_a", "gt_b"):
        path = tmp_path / f"{name}.yaml"
        path.write_text(
            f"name: {name}\nnodes:\n  detect: {{uses: detectors.ground_truth}}\n"
            "  init: {uses: estimators.bbox_center, inputs: [detect]}\n"
        )
        pipes.append(path)
    shown: list[StatusLine] = []

    class Recorder(StatusLine):
        def __init__(self, *, enabled: bool, console: Console | None = None) -> None:
            super().__init__(enabled=False)
            shown.append(self)

    monkeypatch.setattr(bench, "StatusLine", Recorder)
    bench.run_bench(pipes, dataset_root=tmp_path / "data", out_dir=tmp_path / "out", progress=False)
    messages = shown[0].messages
    assert messages[1:3] == ["evaluating gt_a (1/2)", "evaluating gt_b (2/2)"]
    assert "writing the report" in messages and any(m.startswith("writing the report: ") for m in messages)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # progress=False (piped): nothing printed


def test_bench_names_its_folder_and_main_files_on_one_line() -> None:
    out = Path("/tmp/bench-out")
    plots = [out / "plots" / f"{stem}.png" for stem in ("cdf_te", "cdf_re", "accuracy_latency")]
    line = cli._written(out, [out / "report.md", out / "report.html", *plots])
    assert line == "wrote /tmp/bench-out: metrics.json, report.md, report.html, 3 images in plots/"
    assert cli._written(out, []) == "wrote /tmp/bench-out: metrics.json"  # --no-report
