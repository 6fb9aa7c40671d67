"""Writes a scenario's frames as a BOP dataset (models, images, GT, targets, camera and synth_info)."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from posekit.datasets.bop import BopWriter
from posekit.datasets.models import format_bop_json, write_models
from posekit.datasets.synth.synthesizer import Synthesizer
from posekit.errors import InputError
from posekit.process import opencv_threads
from posekit.types import CameraIntrinsics

#: Depth unit of the written depth images, millimetres (0.1 mm steps, up to 6.55 m).
DEPTH_SCALE_MM = 0.1
_MAX_DEPTH_M = 65535 * DEPTH_SCALE_MM / 1000.0
_TARGET_MIN_VISIB = 0.1  # BOP19 targets: instances at least 10 % visible
_OWNED = ("models", "test", "camera.json", "test_targets_bop19.json", "synth_info.json")


def _prepare_out_dir(out: Path) -> None:
    """Create ``out``; clear a previous synthetic dataset there; refuse to mix with other files."""
    if out.exists() and not out.is_dir():
        raise InputError(f"out_dir: {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not (out / "synth_info.json").is_file():
            raise InputError(
                f"out_dir: {out} is not empty and holds no posekit synthetic dataset; choose an empty folder"
            )
        for name in _OWNED:
            path = out / name
            if path.is_dir():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()
    out.mkdir(parents=True, exist_ok=True)


def _write_scenes(
    settings: dict[str, Any],
    out: str,
    scene_ids: Sequence[int],
    frames: int,
    progress: Callable[[int], None] | None = None,
) -> tuple[list[dict[str, int]], dict[str, Any]]:
    """Render and write whole scenes (each scene's JSON files are its own): the work of one process."""
    synth = Synthesizer(**settings)
    targets: list[dict[str, int]] = []
    labels: dict[str, Any] = {}
    with opencv_threads(1), BopWriter(out, "test") as writer:  # rendering and the writer thread are the parallelism
        for scene_id in scene_ids:
            for im_id in range(frames):
                result = synth.render(scene_id, im_id)
                frame = result.frame
                if frame.depth is not None and float(frame.depth.max(initial=0.0)) >= _MAX_DEPTH_M:
                    frame = replace(frame, depth=np.where(frame.depth < _MAX_DEPTH_M, frame.depth, 0.0))
                writer.write_frame(frame, depth_scale=DEPTH_SCALE_MM)
                counts: dict[int, int] = {}
                for inst in frame.gt or ():
                    if (inst.visib_fract or 0.0) >= _TARGET_MIN_VISIB:
                        counts[inst.obj_id] = counts.get(inst.obj_id, 0) + 1
                targets += [
                    {"im_id": im_id, "inst_count": c, "obj_id": o, "scene_id": scene_id}
                    for o, c in sorted(counts.items())
                ]
                labels[f"{scene_id:06d}/{im_id:06d}"] = result.labels
                if progress is not None:
                    progress(1)
    return targets, labels


def generate(
    scenario: str,
    out_dir: str | os.PathLike[str],
    *,
    scenes: int = 1,
    frames: int = 5,
    seed: int = 0,
    objects: int | Sequence[str] | None = None,
    occlusion: float | None = None,
    noise: float = 1.0,
    meshes: Sequence[str | os.PathLike[str]] = (),
    width: int | None = None,
    height: int | None = None,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Write a synthetic BOP dataset of a scenario.

    Layout: ``models/`` (PLY in mm + ``models_info.json`` with the ``posekit`` annotations),
    ``test/%06d/{rgb,depth,mask_visib}`` with ``scene_camera.json`` (intrinsics, depth_scale,
    extrinsics), ``scene_gt.json``, ``scene_gt_info.json``, then ``test_targets_bop19.json``
    (instances at least 10 % visible), ``camera.json`` and ``synth_info.json`` (the arguments
    and per-frame labels). Depth is uint16 in units of :data:`DEPTH_SCALE_MM`; depths beyond
    its range (6.55 m) are written as 0. The same arguments give the same bytes, whatever
    ``workers`` is.

    Args:
        scenario: a name of :data:`SCENARIOS`.
        out_dir: output folder (created; a previous synthetic dataset there is replaced).
        scenes: number of scenes (arrangements), ≥ 1.
        frames: frames per scene, ≥ 1.
        seed, objects, occlusion, noise, meshes, width, height: see :class:`Synthesizer`.
        workers: processes rendering whole scenes in parallel (at most ``scenes`` are used).
        progress: called as ``progress(frames_done, frames_total)`` as frames are written (per
            frame in one process, per scene with workers) — for a progress bar.

    Returns:
        ``out_dir`` as a Path.

    Raises:
        InputError: a bad argument (named with its value) or a non-empty foreign ``out_dir``.
    """
    settings, mesh_list, objects = _settings(
        scenario, scenes, frames, workers, seed, objects, occlusion, noise, meshes, width, height
    )
    synth = Synthesizer(**settings)  # validates everything before anything is written
    out = Path(out_dir)
    _prepare_out_dir(out)
    write_models(synth.models, out / "models")
    targets, frame_labels = _render_all(settings, out, int(scenes), int(frames), int(workers), progress)
    BopWriter(out, "test").write_targets(targets)
    _write_camera(out, synth.intrinsics)
    _write_info(out, synth, int(scenes), int(frames), objects, mesh_list, frame_labels)
    return out


def _settings(
    scenario: str,
    scenes: int,
    frames: int,
    workers: int,
    seed: int,
    objects: int | Sequence[str] | None,
    occlusion: float | None,
    noise: float,
    meshes: Sequence[str | os.PathLike[str]],
    width: int | None,
    height: int | None,
) -> tuple[dict[str, Any], list[str | os.PathLike[str]], int | list[str] | None]:
    """Check the counts and normalise the arguments: the :class:`Synthesizer` settings (picklable
    for the worker processes), the mesh list and the normalised ``objects``."""
    for label, value in (("scenes", scenes), ("frames", frames), ("workers", workers)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise InputError(f"{label}: expected an integer ≥ 1, got {value!r}")
    if workers > 1 and not isinstance(scenario, str):
        raise InputError(f"scenario: with workers > 1 pass a scenario name, got {type(scenario).__name__}")
    mesh_list = [meshes] if isinstance(meshes, (str, os.PathLike)) else list(meshes)
    if isinstance(objects, (int, np.integer)) and not isinstance(objects, bool):
        objects = int(objects)
    elif isinstance(objects, Sequence) and not isinstance(objects, str):
        objects = list(objects)
    settings: dict[str, Any] = {
        "scenario": scenario,
        "seed": seed,
        "objects": objects,
        "occlusion": occlusion,
        "noise": noise,
        "meshes": [str(m) for m in mesh_list],
        "width": width,
        "height": height,
    }
    return settings, mesh_list, objects  # type: ignore[return-value]


def _render_all(
    settings: dict[str, Any],
    out: Path,
    scenes: int,
    frames: int,
    workers: int,
    progress: Callable[[int, int], None] | None,
) -> tuple[list[dict[str, int]], dict[str, Any]]:
    """Render and write every scene, in this process or in ``workers`` processes: targets and labels."""
    scene_ids = list(range(scenes))
    total = len(scene_ids) * frames
    done = [0]

    def advance(n: int) -> None:
        done[0] += n
        if progress is not None:
            progress(done[0], total)

    n_jobs = min(workers, len(scene_ids))
    if n_jobs == 1:
        return _write_scenes(settings, str(out), scene_ids, frames, advance)
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn, not fork: Open3D's worker threads do not survive a fork
    ctx = multiprocessing.get_context("spawn")
    targets: list[dict[str, int]] = []
    frame_labels: dict[str, Any] = {}
    with ProcessPoolExecutor(max_workers=n_jobs, mp_context=ctx) as pool:
        chunks = [scene_ids[k::n_jobs] for k in range(n_jobs)]
        futures = {pool.submit(_write_scenes, settings, str(out), c, frames): c for c in chunks}
        for future in as_completed(futures):
            rows, labels = future.result()
            targets += rows
            frame_labels.update(labels)
            advance(len(futures[future]) * frames)
    return targets, frame_labels


def _write_camera(out: Path, intr: CameraIntrinsics) -> None:
    """``camera.json``: the intrinsics and depth scale of every frame, as in BOP."""
    camera = {
        "cx": intr.cx,
        "cy": intr.cy,
        "depth_scale": DEPTH_SCALE_MM,
        "fx": intr.fx,
        "fy": intr.fy,
        "height": intr.height,
        "width": intr.width,
    }
    (out / "camera.json").write_text(format_bop_json(camera), encoding="utf-8")


def _write_info(
    out: Path,
    synth: Synthesizer,
    scenes: int,
    frames: int,
    objects: int | list[str] | None,
    mesh_list: list[str | os.PathLike[str]],
    frame_labels: dict[str, Any],
) -> None:
    """``synth_info.json``: the arguments and the per-frame labels."""
    info = {
        "scenario": synth.scenario.name,
        "paper": synth.scenario.paper,
        "preset": synth.preset.name,
        "seed": synth.seed,
        "scenes": scenes,
        "frames": frames,
        "objects": objects,
        "occlusion": synth.occlusion,
        "noise": synth.noise,
        "meshes": [Path(m).name for m in mesh_list],
        "models": {str(i): m.name for i, m in synth.models.items()},
        "labels": dict(sorted(frame_labels.items())),
    }
    (out / "synth_info.json").write_text(json.dumps(info, indent=1, sort_keys=True) + "\n", encoding="utf-8")
