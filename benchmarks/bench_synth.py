"""Frames per second of the synthetic RGB-D generator at 640×480 with 5 objects.

Run ``.venv/bin/python benchmarks/bench_synth.py`` (options: ``--scenario``, ``--frames``,
``--repeats``, ``--workers``, ``--source``, ``--rounds``). Each repeat renders ``--frames`` new
viewpoints; the figures are medians over the repeats:

* ``render``: :meth:`Synthesizer.render` — objects, background, textures, shading, shadows, the
  camera preset's depth noise, RGB noise and the ground truth, in memory;
* ``render noise-free``: the same with ``noise=0`` (no sensor model);
* ``generate``: :func:`generate` end to end (render + BOP files: PNG, masks, JSON), per frame,
  including its per-call set-up (models written, scene layout, textures) spread over the frames;
* ``BOP files``: :class:`BopWriter` alone on already rendered frames, synchronously (encoding and
  writing; ``generate`` overlaps this with rendering on a writer thread);
* a per-stage breakdown of ``render`` (wall-clock ms per frame);
* the reference: the same frames with the static background cast through
  ``render_scene(background=...)``, which rebuilds its BVH for every frame, against the cached
  world-frame background of the generator (a ratio, measured in the same process);
* ``generate, steady state``: the slope of :func:`generate`'s CPU and wall-clock time between
  6 and 24 frames (one process, after a warm-up call), so without its per-call set-up; the goal
  is ≥ 10 frames/s, that is ≤ 100 ms of CPU per frame;
* with ``--workers N``: ``generate`` with N processes, one scene each.

With ``--source OLD_CHECKOUT`` it measures only ``render`` and the steady-state ``generate``, of
both checkouts, in fresh processes (set up as ``posekit synth`` is), alternating between them
for ``--rounds`` rounds, and prints the medians and the ratios.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import textwrap
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from _compare import run_child
from _compare import sources as measured_sources

from posekit.datasets.bop import BopWriter
from posekit.datasets.synth import DEPTH_SCALE_MM, Synthesizer, generate
from posekit.datasets.synth import synthesizer as synth_mod
from posekit.geometry.render import render_scene
from posekit.process import keep_freed_memory

WIDTH, HEIGHT, OBJECTS = 640, 480, 5
GOAL_FPS = 10.0
STEADY_FRAMES = (6, 24)  # generate() is timed at these frame counts; the slope is the per-frame cost


def _cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs from /proc/stat (Linux), to tell a loaded machine."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            values = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (values[7] if len(values) > 7 else 0), sum(values)


def _per_frame(fn: Callable[[int], Any], frames: int, repeats: int, start: int = 1) -> tuple[float, float]:
    """Median over repeats of the mean wall-clock and process-CPU seconds per call of ``fn(im_id)``.

    The CPU time (all threads of this process) is what a frame costs when other jobs share the
    machine; the wall-clock time is what it costs here and now.
    """
    fn(0)  # warm-up: models, stable poses, BVHs, textures
    walls, cpus, im_id = [], [], start
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(frames):
            fn(im_id)
            im_id += 1
        walls.append((time.perf_counter() - t0) / frames)
        cpus.append((time.process_time() - c0) / frames)
    return statistics.median(walls), statistics.median(cpus)


def _naive_background(synth: Synthesizer) -> None:
    """Make scene 0 cast its background through render_scene(background=...) each frame."""
    bg = synth.scene(0).background

    def cast(world_from_cam: np.ndarray, intr: Any) -> tuple[np.ndarray, np.ndarray]:
        verts_cam = (bg.vertices - world_from_cam[:3, 3]) @ world_from_cam[:3, :3]
        out = render_scene(intr, [], background=[(verts_cam, bg.faces)])
        t = np.where(out.depth > 0, out.depth, np.inf).astype(np.float32).reshape(-1)
        return t, out.face.reshape(-1)

    bg.cast = cast  # type: ignore[method-assign]


def _stages(synth: Synthesizer, frames: int) -> dict[str, float]:
    """Wall-clock ms per frame of the stages of render (instrumented copies of the methods)."""
    spent: dict[str, float] = {}

    def timed(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrap(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            spent[name] = spent.get(name, 0.0) + time.perf_counter() - t0
            return out

        return wrap

    state = synth.scene(0)
    synth.renderer.render_scene = timed("objects: render_scene", synth.renderer.render_scene)  # type: ignore[method-assign]
    state.background.cast = timed("background: cast", state.background.cast)  # type: ignore[method-assign]
    synth._materials = timed("albedo, normals, textures", synth._materials)  # type: ignore[method-assign]
    synth._shade = timed("shading + shadows", synth._shade)  # type: ignore[method-assign]
    assert synth.sensor is not None
    sensor_cls = type(synth.sensor)
    apply = sensor_cls.apply
    sensor_cls.apply = timed("depth sensor model", apply)  # type: ignore[method-assign]
    rgb = synth_mod.sensor_rgb
    synth_mod.sensor_rgb = timed("RGB noise", rgb)
    try:
        synth.render(0, 0)
        spent.clear()
        t0 = time.perf_counter()
        for im_id in range(100, 100 + frames):
            synth.render(0, im_id)
        total = time.perf_counter() - t0
    finally:
        synth_mod.sensor_rgb = rgb
        sensor_cls.apply = apply  # type: ignore[method-assign]
    out = {k: 1000 * v / frames for k, v in spent.items()}
    out["other (merge, GT, frame set-up)"] = 1000 * total / frames - sum(out.values())
    out["total"] = 1000 * total / frames
    return out


def _write_only(synth: Synthesizer, frames: int, repeats: int, tmp: Path) -> float:
    """Median over repeats of the seconds per frame :class:`BopWriter` takes (no writer thread)."""
    rendered = [synth.render(0, 500 + i).frame for i in range(frames)]
    times = []
    for r in range(repeats):
        try:
            writer = BopWriter(tmp / f"w{r}", "test", threads=0)  # type: ignore[call-arg]
        except TypeError:  # a writer without background threads
            writer = BopWriter(tmp / f"w{r}", "test")
        t0 = time.perf_counter()
        with writer:
            for frame in rendered:
                writer.write_frame(frame, depth_scale=DEPTH_SCALE_MM)
        times.append((time.perf_counter() - t0) / frames)
    return statistics.median(times)


def _steady_generate(scenario: str, tmp: Path, common: dict[str, Any]) -> tuple[float, float, float]:
    """Seconds per frame of :func:`generate` without its per-call set-up: CPU and wall-clock slope
    between ``STEADY_FRAMES``, after a warm-up call; and the set-up (the wall-clock intercept)."""
    generate(scenario, tmp / "steady-warm", frames=1, **common)
    spent = []
    for n in STEADY_FRAMES:
        t0, c0 = time.perf_counter(), time.process_time()
        generate(scenario, tmp / f"steady-{n}", frames=n, **common)
        spent.append((time.perf_counter() - t0, time.process_time() - c0))
    (n0, n1), ((w0, c0), (w1, c1)) = STEADY_FRAMES, spent
    wall = (w1 - w0) / (n1 - n0)
    return (c1 - c0) / (n1 - n0), wall, w0 - n0 * wall


CHILD = textwrap.dedent(
    """
    import json, sys, tempfile, time
    from pathlib import Path
    try:
        from posekit.process import keep_freed_memory
    except ImportError:  # a checkout from before it
        pass
    else:
        keep_freed_memory()  # as `posekit synth` does
    from posekit.datasets.synth import Synthesizer
    sys.path.insert(0, "benchmarks")
    from bench_synth import OBJECTS, WIDTH, HEIGHT, _per_frame, _steady_generate
    scenario, frames = sys.argv[1], int(sys.argv[2])
    common = {"objects": OBJECTS, "width": WIDTH, "height": HEIGHT, "seed": 1}
    synth = Synthesizer(scenario, **common)
    render_wall, render_cpu = _per_frame(lambda i: synth.render(0, i), frames, 1)
    with tempfile.TemporaryDirectory() as tmp:
        gen_cpu, gen_wall, setup = _steady_generate(scenario, Path(tmp), common)
    import posekit
    times = {"render_wall": render_wall, "render_cpu": render_cpu, "gen_cpu": gen_cpu, "gen_wall": gen_wall}
    print(json.dumps({"file": posekit.__file__, "setup": setup, **times}))
    """
)


def _compare_sources(source: Path, scenario: str, frames: int, rounds: int) -> None:
    """Render and steady-state generate of ``source`` and of this checkout, in alternating fresh
    processes: medians over the rounds (ms per frame) and the before / after ratios."""
    sources = measured_sources(source)
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in sources}
    for _ in range(rounds):
        for name, env in sources.items():
            runs[name].append(run_child(CHILD, [scenario, str(frames)], env, f"the run of {name}"))
    keys = ("render_wall", "render_cpu", "gen_wall", "gen_cpu", "setup")
    med = {name: {k: 1000 * statistics.median(r[k] for r in rs) for k in keys} for name, rs in runs.items()}
    print(f"{scenario}, {WIDTH}×{HEIGHT}, {OBJECTS} objects; medians of {rounds} alternating rounds (fresh processes)")
    print(f"render: {frames} frames after a warm-up; generate: the slope between {STEADY_FRAMES[0]} and "
          f"{STEADY_FRAMES[1]} frames (ms per frame)")  # fmt: skip
    print("| source | render wall | render CPU | generate wall | generate CPU | generate set-up | frames/s (CPU) |")
    print("|---|---|---|---|---|---|---|")
    for name, m in med.items():
        print(f"<!-- {name}: posekit from {runs[name][0]['file']} -->")
        print(
            f"| {name} | {m['render_wall']:.1f} | {m['render_cpu']:.1f} | {m['gen_wall']:.1f} | {m['gen_cpu']:.1f} | "
            f"{m['setup']:.0f} | {1000 / m['gen_cpu']:.2f} |"
        )
    before, after = med["before"], med["this checkout"]
    ratios = ", ".join(f"{k} {before[k] / after[k]:.2f}×" for k in keys[:4])
    goal = "met" if after["gen_cpu"] <= 1000 / GOAL_FPS else "not met"
    print(f"before / after: {ratios}; goal ≥ {GOAL_FPS:g} frames/s of generate CPU: {goal}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="tools-table")
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--workers", type=int, default=0, help="also time generate() with this many processes")
    parser.add_argument("--no-cli-setup", action="store_true", help="skip the allocator set-up `posekit` does")
    parser.add_argument("--source", type=Path, default=None, help="compare with another checkout (fresh processes)")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds with --source")
    args = parser.parse_args()
    if args.source is not None:
        _compare_sources(args.source, args.scenario, args.frames, args.rounds)
        return
    if not args.no_cli_setup:
        keep_freed_memory()  # as `posekit synth` does at start
    common = {"objects": OBJECTS, "width": WIDTH, "height": HEIGHT, "seed": 0}
    load, ticks = os.getloadavg()[0], _cpu_ticks()
    print(f"scenario {args.scenario}, {WIDTH}×{HEIGHT}, {OBJECTS} objects", end="")
    print(f"; median of {args.repeats} repeats × {args.frames} frames")

    synth = Synthesizer(args.scenario, **common)
    s_render = _per_frame(lambda i: synth.render(0, i), args.frames, args.repeats)
    clean = Synthesizer(args.scenario, noise=0.0, **common)
    s_clean = _per_frame(lambda i: clean.render(0, i), args.frames, args.repeats)
    naive = Synthesizer(args.scenario, **common)
    naive.render(0, 0)
    _naive_background(naive)
    s_naive = _per_frame(lambda i: naive.render(0, i), args.frames, args.repeats)

    with tempfile.TemporaryDirectory() as tmp:
        gen_times = []
        generate(args.scenario, Path(tmp) / "warm", frames=1, **common)
        for r in range(args.repeats):
            t0 = time.perf_counter()
            generate(args.scenario, Path(tmp) / f"r{r}", frames=args.frames, **{**common, "seed": r + 1})
            gen_times.append((time.perf_counter() - t0) / args.frames)
        s_gen = statistics.median(gen_times)
        s_write = _write_only(synth, args.frames, args.repeats, Path(tmp))
        s_steady = _steady_generate(args.scenario, Path(tmp), {**common, "seed": 1})
        s_workers = None
        if args.workers > 1:
            n = args.workers
            t0 = time.perf_counter()
            generate(args.scenario, Path(tmp) / "workers", scenes=n, frames=args.frames, workers=n, **common)
            s_workers = (time.perf_counter() - t0) / (n * args.frames)

    for label, (wall, cpu) in (("render", s_render), ("render noise-free", s_clean)):
        print(f"{label:20s} {1 / wall:6.2f} frames/s  ({1000 * wall:6.1f} ms wall, {1000 * cpu:6.1f} ms CPU)")
    print(f"generate (+ files)   {1 / s_gen:6.2f} frames/s  ({1000 * s_gen:6.1f} ms wall)")
    cpu, wall, setup = s_steady
    met = "met" if cpu <= 1 / GOAL_FPS else "not met"
    print(
        f"generate, steady     {1 / cpu:6.2f} frames/s  ({1000 * cpu:6.1f} ms CPU, {1000 * wall:6.1f} ms wall per "
        f"frame; set-up {1000 * setup:.0f} ms): goal ≥ {GOAL_FPS:g} frames/s of CPU {met}"
    )
    print(f"BOP files alone      {1 / s_write:6.2f} frames/s  ({1000 * s_write:6.1f} ms wall, synchronous)")
    if s_workers is not None:
        ms = 1000 * s_workers
        print(f"generate, {args.workers} workers  {1 / s_workers:6.2f} frames/s  ({ms:6.1f} ms, incl. start-up)")
    print(f"reference: background via render_scene(background=...): {1000 * s_naive[0]:6.1f} ms/frame, "
          f"the cached background is {s_naive[0] / s_render[0]:.2f}× as fast "
          f"({s_naive[1] / s_render[1]:.2f}× in CPU time)")  # fmt: skip
    print(
        f"load average (1 min) {load:.2f} at the start, {os.getloadavg()[0]:.2f} now, on {os.cpu_count()} cores", end=""
    )
    now = _cpu_ticks()
    if ticks is not None and now is not None and now[1] > ticks[1]:
        print(f"; {100 * (now[0] - ticks[0]) / (now[1] - ticks[1]):.0f} % of the CPU time was stolen by the hypervisor")
    else:
        print()
    print("stages of render (ms per frame):")
    for name, ms in _stages(Synthesizer(args.scenario, **common), args.frames).items():
        print(f"  {name:34s} {ms:7.1f}")


if __name__ == "__main__":
    main()
