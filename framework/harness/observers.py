"""Observers on the runner's pluggy hooks: per-node timing, a progress bar and a status line."""

from __future__ import annotations

import time
from collections import defaultdict
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
)
from rich.text import Text

from posekit.hookspecs import hookimpl

__all__ = ["ProgressObserver", "StageTimer", "StatusLine", "eta_seconds", "format_rate", "stderr_console"]


class StageTimer:
    """Collects each node's seconds and error count (``posekit_stage_finished``)."""

    def __init__(self) -> None:
        self.seconds: dict[tuple[str, str], list[float]] = defaultdict(list)
        self.errors: dict[tuple[str, str], int] = defaultdict(int)

    @hookimpl
    def posekit_stage_finished(
        self, pipeline: str, node: str, frame_id: Any, seconds: float, error: str | None
    ) -> None:
        self.seconds[(pipeline, node)].append(seconds)
        if error is not None:
            self.errors[(pipeline, node)] += 1

    def median_ms(self, pipeline: str) -> dict[str, float]:
        """node -> median wall time in ms, for one pipeline."""
        return {n: float(np.median(s)) * 1e3 for (p, n), s in self.seconds.items() if p == pipeline}

    def error_counts(self, pipeline: str) -> dict[str, int]:
        return {n: c for (p, n), c in self.errors.items() if p == pipeline}


def eta_seconds(done: int, total: int, started: float, last: float, now: float) -> float | None:
    """Seconds left, from the mean rate since the start; None before the first frame.

    Workers finish frames in bursts (two within a few ms after seconds of nothing), so the rate
    over the last few frames swings wildly. The mean rate since ``started`` (which includes the
    workers' start-up) is steady; between two frames the estimate counts down from ``last``.

    Args:
        done, total: frames finished and frames in all.
        started, last, now: clock readings (s) at the start, at the last finished frame, and now.
    """
    if done <= 0:
        return None
    rate = done / max(last - started, 1e-9)
    return max(0.0, (total - done) / rate - max(now - last, 0.0))


def format_rate(frames_per_s: float) -> str:
    """ "2.4 frames/s", or "1.7 s/frame" when slower than one frame a second."""
    if frames_per_s >= 1.0:
        return f"{frames_per_s:.1f} frames/s"
    return f"{1.0 / frames_per_s:.1f} s/frame" if frames_per_s > 0 else ""


class _SmoothRemainingColumn(ProgressColumn):
    """The ETA of :func:`eta_seconds` (the task's fields ``t_start``, ``t_last``)."""

    max_refresh = 0.5

    def render(self, task: Any) -> Text:
        eta = eta_seconds(
            int(task.completed),
            int(task.total or 0),
            task.fields.get("t_start", 0.0),
            task.fields.get("t_last", 0.0),
            time.monotonic(),
        )
        if task.finished:
            return Text("done", style="progress.remaining")
        if eta is None:
            return Text("eta -:--:--", style="progress.remaining")
        minutes, seconds = divmod(round(eta), 60)
        hours, minutes = divmod(minutes, 60)
        return Text(f"eta {hours:d}:{minutes:02d}:{seconds:02d}", style="progress.remaining")


def stderr_console() -> Console:
    return Console(stderr=True)


class ProgressObserver:
    """A rich progress bar (on stderr) advanced by ``posekit_frame_finished``; silent when disabled."""

    def __init__(self, total: int, description: str, *, enabled: bool, console: Console | None = None) -> None:
        self.enabled = enabled
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            _SmoothRemainingColumn(),
            console=console or stderr_console(),
            disable=not enabled,
            transient=False,
        )
        now = time.monotonic()
        self.task = self.progress.add_task(description, total=total, rate="", t_start=now, t_last=now)
        self.errors = 0

    @hookimpl
    def posekit_frame_finished(self, pipeline: str, frame_id: Any, result: Any) -> None:
        self.errors += bool(getattr(result, "errors", None))
        now = time.monotonic()
        self.progress.advance(self.task)
        task = self.progress.tasks[0]
        elapsed = now - task.fields["t_start"]
        rate = format_rate(task.completed / elapsed) if elapsed > 0 else ""
        if self.errors:
            rate += f" [red]{self.errors} with errors"
        self.progress.update(self.task, rate=rate, t_last=now)

    def __enter__(self) -> ProgressObserver:
        now = time.monotonic()  # the clock starts when the frames start, not at construction
        self.progress.update(self.task, t_start=now, t_last=now)
        self.progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.progress.stop()


class StatusLine:
    """A spinner with one line of text ("evaluating X (2/3)") on stderr while long steps run
    without a progress bar; silent when disabled (output piped).

    ``messages`` keeps every text shown, in order, whether enabled or not.
    """

    def __init__(self, *, enabled: bool, console: Console | None = None) -> None:
        self.enabled = enabled
        self.messages: list[str] = []
        self._console = console
        self._status: Any = None

    def update(self, message: str) -> None:
        self.messages.append(message)
        if self._status is not None:
            self._status.update(message)

    def __enter__(self) -> StatusLine:
        if self.enabled:
            console = self._console or stderr_console()
            self._status = console.status(self.messages[-1] if self.messages else "working", spinner="dots")
            self._status.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._status is not None:
            self._status.stop()
            self._status = None
