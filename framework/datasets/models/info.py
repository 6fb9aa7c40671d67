"""BOP ``models_info.json`` entries and model folders, millimetres on disk and metres in memory.

The ``posekit`` key of an entry carries the annotations BOP lacks: ``keypoints`` (K, 3) and
``keypoint_names``, ``grasp_points`` (``position``, ``normal``, ...), ``reference_images`` (paths
relative to the models folder on disk, absolute once loaded); other keys pass through unchanged.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from posekit.datasets.models.bop_json import _number, _numbers, format_bop_json
from posekit.errors import DatasetError, InputError
from posekit.types import ObjectModel, check_rigid

MODELS_INFO = "models_info.json"
_MM = 1000.0  # millimetres per metre


def _parse_annotations(raw: Any, *, path: Path, field: str) -> dict[str, Any]:
    """The ``posekit`` key of one models_info entry, millimetres → metres."""
    if not isinstance(raw, Mapping):
        raise DatasetError(f"expected an object, got {raw!r:.80}", path=str(path), field=field)
    out: dict[str, Any] = dict(raw)
    if "keypoints" in raw:
        kps = raw["keypoints"]
        if not isinstance(kps, list):
            raise DatasetError(f"expected a list of [x, y, z], got {kps!r:.80}", path=str(path), field=field)
        rows = [_numbers(k, 3, path=path, field=f"{field}.keypoints.{i}") for i, k in enumerate(kps)]
        out["keypoints"] = (np.stack(rows) if rows else np.zeros((0, 3))) / _MM
    if "keypoint_names" in raw:
        names = raw["keypoint_names"]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise DatasetError(
                f"expected a list of strings, got {names!r:.80}", path=str(path), field=f"{field}.keypoint_names"
            )
        if "keypoints" in out and len(names) != len(out["keypoints"]):
            raise DatasetError(
                f"{len(names)} names for {len(out['keypoints'])} keypoints",
                path=str(path),
                field=f"{field}.keypoint_names",
            )
        out["keypoint_names"] = list(names)
    if "grasp_points" in raw:
        grasps = raw["grasp_points"]
        if not isinstance(grasps, list):
            raise DatasetError(
                f"expected a list of objects, got {grasps!r:.80}", path=str(path), field=f"{field}.grasp_points"
            )
        parsed = []
        for i, g in enumerate(grasps):
            where = f"{field}.grasp_points.{i}"
            if not isinstance(g, Mapping) or "position" not in g:
                raise DatasetError(f"expected an object with 'position', got {g!r:.80}", path=str(path), field=where)
            item = dict(g)
            item["position"] = _numbers(g["position"], 3, path=path, field=f"{where}.position") / _MM
            if "normal" in g:
                normal = _numbers(g["normal"], 3, path=path, field=f"{where}.normal")
                norm = float(np.linalg.norm(normal))
                if norm < 1e-9:
                    raise DatasetError("zero normal", path=str(path), field=f"{where}.normal")
                item["normal"] = normal / norm
            parsed.append(item)
        out["grasp_points"] = parsed
    if "reference_images" in raw:
        refs = raw["reference_images"]
        if not isinstance(refs, list) or not all(isinstance(r, str) for r in refs):
            raise DatasetError(
                f"expected a list of paths, got {refs!r:.80}", path=str(path), field=f"{field}.reference_images"
            )
        out["reference_images"] = [str((path.parent / r).resolve()) for r in refs]
    return out


def _annotations_to_info(annotations: Mapping[str, Any], relative_to: Path | None) -> dict[str, Any]:
    """Inverse of :func:`_parse_annotations`: metres → millimetres, arrays → lists."""
    out: dict[str, Any] = {k: _jsonable(v) for k, v in annotations.items()}
    if "keypoints" in annotations:
        out["keypoints"] = (np.asarray(annotations["keypoints"], dtype=np.float64) * _MM).tolist()
    if "grasp_points" in annotations:
        out["grasp_points"] = [
            {
                **{k: _jsonable(v) for k, v in g.items()},
                "position": (np.asarray(g["position"], dtype=np.float64) * _MM).tolist(),
            }
            for g in annotations["grasp_points"]
        ]
    if "reference_images" in annotations and relative_to is not None:
        out["reference_images"] = [
            Path(os.path.relpath(Path(r).resolve(), relative_to.resolve())).as_posix()
            for r in annotations["reference_images"]
        ]
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def _apply_info(model: ObjectModel, info: Any, *, path: Path, field: str) -> ObjectModel:
    """Overlay one models_info entry (millimetres) on a loaded model."""
    if not isinstance(info, Mapping):
        raise DatasetError(f"expected an object, got {info!r:.80}", path=str(path), field=field)
    changes: dict[str, Any] = {}
    if "diameter" in info:
        changes["diameter"] = _number(info["diameter"], path=path, field=f"{field}.diameter", positive=True) / _MM
    box_keys = [f"{k}_{a}" for k in ("min", "size") for a in "xyz"]
    if all(k in info for k in box_keys):
        vals = [_number(info[k], path=path, field=f"{field}.{k}") / _MM for k in box_keys]
        changes["bbox_min"] = np.array(vals[:3])
        changes["bbox_size"] = np.array(vals[3:])
    if "symmetries_discrete" in info:
        syms = info["symmetries_discrete"]
        if not isinstance(syms, list):
            raise DatasetError(
                f"expected a list, got {syms!r:.80}", path=str(path), field=f"{field}.symmetries_discrete"
            )
        mats = []
        for i, s in enumerate(syms):
            where = f"{field}.symmetries_discrete.{i}"
            mat = _numbers(s, 16, path=path, field=where).reshape(4, 4)
            mat[:3, 3] /= _MM
            try:
                mats.append(check_rigid(where, mat))
            except InputError as err:
                raise DatasetError(str(err).split(": ", 1)[-1], path=str(path), field=where) from err
        changes["symmetries_discrete"] = tuple(mats)
    if "symmetries_continuous" in info:
        syms = info["symmetries_continuous"]
        if not isinstance(syms, list):
            raise DatasetError(
                f"expected a list, got {syms!r:.80}", path=str(path), field=f"{field}.symmetries_continuous"
            )
        cont = []
        for i, s in enumerate(syms):
            where = f"{field}.symmetries_continuous.{i}"
            if not isinstance(s, Mapping) or "axis" not in s:
                raise DatasetError(f"expected an object with 'axis', got {s!r:.80}", path=str(path), field=where)
            axis = _numbers(s["axis"], 3, path=path, field=f"{where}.axis")
            if np.linalg.norm(axis) < 1e-9:
                raise DatasetError("zero axis", path=str(path), field=f"{where}.axis")
            offset = _numbers(s.get("offset", [0, 0, 0]), 3, path=path, field=f"{where}.offset") / _MM
            cont.append({"axis": axis, "offset": offset})
        changes["symmetries_continuous"] = tuple(cont)
    if "posekit" in info:
        changes["annotations"] = _parse_annotations(info["posekit"], path=path, field=f"{field}.posekit")
    return dataclasses.replace(model, **changes) if changes else model


def compute_models_info(model: ObjectModel, *, relative_to: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """One ``models_info.json`` entry for ``model``, in BOP units (millimetres).

    Args:
        model: the model (metres).
        relative_to: folder that ``reference_images`` paths are written relative to (kept as
            they are when None).

    Returns:
        ``diameter``, ``min_x/y/z``, ``size_x/y/z``, ``symmetries_discrete`` (flattened 4×4,
        translation in mm) and ``symmetries_continuous`` (``axis``, ``offset`` in mm) when the
        model has any, and the ``posekit`` annotations (mm) when it has some.
    """
    lo, size = model.bbox_min * _MM, model.bbox_size * _MM
    info: dict[str, Any] = {"diameter": float(model.diameter * _MM)}
    for i, axis in enumerate("xyz"):
        info[f"min_{axis}"] = float(lo[i])
        info[f"size_{axis}"] = float(size[i])
    if model.symmetries_discrete:
        mats = []
        for sym in model.symmetries_discrete:
            mat = np.array(sym, dtype=np.float64)
            mat[:3, 3] *= _MM
            mats.append(mat.ravel().tolist())
        info["symmetries_discrete"] = mats
    if model.symmetries_continuous:
        info["symmetries_continuous"] = [
            {"axis": np.asarray(s["axis"]).tolist(), "offset": (np.asarray(s["offset"]) * _MM).tolist()}
            for s in model.symmetries_continuous
        ]
    if model.annotations:
        rel = None if relative_to is None else Path(relative_to)
        info["posekit"] = _annotations_to_info(model.annotations, rel)
    return info


def write_models(models: Mapping[int, ObjectModel], out_dir: str | os.PathLike[str]) -> Path:
    """Write a BOP models folder: ``obj_%06d.ply`` in millimetres and ``models_info.json``.

    The PLY files are binary (float32 coordinates, with normals and colours when the model has
    them); the same models always give the same bytes.

    Returns:
        The path of the written ``models_info.json``.
    """
    from trimesh.exchange.ply import export_ply

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    info: dict[str, Any] = {}
    for obj_id in sorted(models):
        model = models[obj_id]
        if int(obj_id) != model.obj_id:
            raise InputError(f"write_models: key {obj_id} holds model {model.obj_id}")
        mesh = trimesh.Trimesh(
            vertices=model.vertices * _MM,
            faces=model.faces,
            vertex_normals=model.vertex_normals,
            vertex_colors=model.vertex_colors,
            process=False,
        )
        data = export_ply(mesh, encoding="binary", vertex_normal=model.vertex_normals is not None)
        (out / f"obj_{model.obj_id:06d}.ply").write_bytes(data)
        info[str(model.obj_id)] = compute_models_info(model, relative_to=out)
    info_path = out / MODELS_INFO
    info_path.write_text(format_bop_json(info), encoding="utf-8")
    return info_path
