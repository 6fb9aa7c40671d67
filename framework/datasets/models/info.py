"""BOP ``models_info.json`` entries and model folders, millimetres on disk and metres in memory.

The ``posekit`` key of an entry carries the annotations BOP lacks: ``keypoints`` (K, 3) and
``keypoint_names``, ``grasp_points`` (``position``, ``normal``, ``width``, ...), ``reference_images`` (paths
relative to the models folder on disk, absolute once loaded) and a small part's ``tip`` (3,); other keys
pass through unchanged.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from posekit.datasets.models.bop_json import _number, _numbers, _read_json, format_bop_json
from posekit.errors import DatasetError, InputError
from posekit.lazy import lazy_module
from posekit.types import ObjectModel, check_rigid

trimesh = lazy_module("trimesh")

MODELS_INFO = "models_info.json"
#: The ``format`` value of a grasp-point side file (:func:`read_grasp_file`).
GRASP_FILE_FORMAT = "posekit.grasp_points"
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
        out["grasp_points"] = _parse_grasp_points(raw["grasp_points"], path=path, field=f"{field}.grasp_points")
    if "reference_images" in raw:
        refs = raw["reference_images"]
        if not isinstance(refs, list) or not all(isinstance(r, str) for r in refs):
            raise DatasetError(
                f"expected a list of paths, got {refs!r:.80}", path=str(path), field=f"{field}.reference_images"
            )
        out["reference_images"] = [str((path.parent / r).resolve()) for r in refs]
    if "tip" in raw:  # a small part's tip point (paper 004)
        out["tip"] = _numbers(raw["tip"], 3, path=path, field=f"{field}.tip") / _MM
    return out


def _parse_grasp_points(raw: Any, *, path: Path, field: str) -> list[dict[str, Any]]:
    """``posekit.grasp_points``: ``position`` (mm → m) and a unit-normalisable ``normal`` each, optional
    ``width`` (mm → m, the object's width across the fingers), ``name`` and ``kind``; other keys pass through."""
    if not isinstance(raw, list):
        raise DatasetError(f"expected a list of objects, got {raw!r:.80}", path=str(path), field=field)
    parsed = []
    for i, g in enumerate(raw):
        where = f"{field}.{i}"
        if not isinstance(g, Mapping) or "position" not in g or "normal" not in g:
            raise DatasetError(
                f"expected an object with 'position' (mm) and 'normal', got {g!r:.80}", path=str(path), field=where
            )
        item = dict(g)
        item["position"] = _numbers(g["position"], 3, path=path, field=f"{where}.position") / _MM
        normal = _numbers(g["normal"], 3, path=path, field=f"{where}.normal")
        norm = float(np.linalg.norm(normal))
        if norm < 1e-9:
            raise DatasetError(f"zero normal {normal.tolist()}", path=str(path), field=f"{where}.normal")
        item["normal"] = normal / norm
        if "width" in g:
            width_mm = _number(g["width"], path=path, field=f"{where}.width")
            if width_mm < 0 or 0 < width_mm < 1.0:  # below 1 mm: metres written where mm belong
                raise DatasetError(
                    f"expected 0 or a width of at least 1 mm (models_info widths are millimetres), got {width_mm!r}",
                    path=str(path),
                    field=f"{where}.width",
                )
            item["width"] = width_mm / _MM
        if "name" in g and not isinstance(g["name"], str):
            raise DatasetError(f"expected a string, got {g['name']!r:.80}", path=str(path), field=f"{where}.name")
        if "kind" in g and g["kind"] not in ("parallel", "suction"):
            raise DatasetError(
                f"expected 'parallel' or 'suction', got {g['kind']!r:.80}", path=str(path), field=f"{where}.kind"
            )
        if "closing" in g:
            item["closing"] = _closing(g["closing"], item["normal"], path=path, field=f"{where}.closing")
        parsed.append(item)
    return parsed


def _closing(raw: Any, normal: np.ndarray, *, path: Path, field: str) -> np.ndarray:
    """(3,) unit finger-closing direction, model frame; it must not lie along the normal (the approach)."""
    closing = _numbers(raw, 3, path=path, field=field)
    norm = float(np.linalg.norm(closing))
    if norm < 1e-9 or abs(closing @ normal) / norm > 0.99:
        raise DatasetError(
            f"expected a direction across the normal {normal.tolist()}, got {closing.tolist()}",
            path=str(path),
            field=field,
        )
    return closing / norm


def grasp_points_to_info(points: Any) -> list[dict[str, Any]]:
    """In-memory grasp points (metres) → their ``models_info`` form (millimetres, plain JSON types)."""
    return [
        {
            **{k: _jsonable(v) for k, v in g.items()},
            "position": (np.asarray(g["position"], dtype=np.float64) * _MM).tolist(),
            **({"width": float(g["width"]) * _MM} if "width" in g else {}),
        }
        for g in points
    ]


def _annotations_to_info(annotations: Mapping[str, Any], relative_to: Path | None) -> dict[str, Any]:
    """Inverse of :func:`_parse_annotations`: metres → millimetres, arrays → lists."""
    out: dict[str, Any] = {k: _jsonable(v) for k, v in annotations.items()}
    if "keypoints" in annotations:
        out["keypoints"] = (np.asarray(annotations["keypoints"], dtype=np.float64) * _MM).tolist()
    if "grasp_points" in annotations:
        out["grasp_points"] = grasp_points_to_info(annotations["grasp_points"])
    if "tip" in annotations:
        out["tip"] = (np.asarray(annotations["tip"], dtype=np.float64) * _MM).tolist()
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
    them); the same models always give the same bytes. A textured model is written as BOP's
    textured models are: per-vertex ``texture_u`` and ``texture_v`` (float32) and a header line
    ``comment TextureFile obj_%06d.png`` naming the PNG written next to it.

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
        stem = f"obj_{model.obj_id:06d}"
        if model.uv is not None and model.texture is not None:
            mesh.vertex_attributes["texture_u"] = model.uv[:, 0].astype(np.float32)
            mesh.vertex_attributes["texture_v"] = model.uv[:, 1].astype(np.float32)
        data = export_ply(mesh, encoding="binary", vertex_normal=model.vertex_normals is not None)
        if model.texture is not None:
            data = _with_texture_file(data, f"{stem}.png")
            (out / f"{stem}.png").write_bytes(_png_bytes(model.texture))
        (out / f"{stem}.ply").write_bytes(data)
        info[str(model.obj_id)] = compute_models_info(model, relative_to=out)
    info_path = out / MODELS_INFO
    info_path.write_text(format_bop_json(info), encoding="utf-8")
    return info_path


def _with_texture_file(ply: bytes, image_name: str) -> bytes:
    """A PLY file's bytes with ``comment TextureFile image_name`` after its ``format`` line."""
    lines = ply.split(b"\n", 2)  # "ply", "format ...", the rest of the header and the data
    return b"\n".join([lines[0], lines[1], f"comment TextureFile {image_name}".encode(), lines[2]])


def _png_bytes(rgb: np.ndarray) -> bytes:
    """(h, w, 3) uint8 RGB encoded as PNG, the same bytes for the same image."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise InputError(f"cannot encode a texture of shape {rgb.shape} as PNG")
    return buf.tobytes()


def read_grasp_file(path: str | os.PathLike[str]) -> dict[int, list[dict[str, Any]]]:
    """Grasp points per obj_id from a side file (``posekit annotate grasp --out``), millimetres → metres.

    The file is JSON: ``{"format": "posekit.grasp_points", "units": "mm", "objects": {"<obj_id>":
    {"mesh": "<file>", "grasp_points": [entry, ...]}}}``, each entry as in models_info
    ``posekit.grasp_points``: ``position`` (mm) and ``normal`` (outward), optional ``width`` (mm),
    ``closing`` (direction), ``name``, ``kind`` and pass-through keys such as ``vertex``.

    Raises:
        DatasetError: missing or malformed file (path and field named).
    """
    path = Path(path)
    raw = _read_json(path)
    if not isinstance(raw, Mapping) or raw.get("format") != GRASP_FILE_FORMAT:
        got = raw.get("format") if isinstance(raw, Mapping) else type(raw).__name__
        raise DatasetError(f"expected {GRASP_FILE_FORMAT!r}, got {got!r:.80}", path=str(path), field="format")
    if raw.get("units", "mm") != "mm":
        raise DatasetError(f"expected 'mm', got {raw['units']!r:.80}", path=str(path), field="units")
    objects = raw.get("objects")
    if not isinstance(objects, Mapping):
        raise DatasetError(f"expected an object keyed by obj_id, got {objects!r:.80}", path=str(path), field="objects")
    out: dict[int, list[dict[str, Any]]] = {}
    for key, entry in objects.items():
        where = f"objects.{key}"
        if not str(key).isdigit():
            raise DatasetError(f"expected an integer obj_id key, got {key!r}", path=str(path), field=where)
        if not isinstance(entry, Mapping) or "grasp_points" not in entry:
            raise DatasetError(
                f"expected an object with 'grasp_points', got {entry!r:.80}", path=str(path), field=where
            )
        out[int(key)] = _parse_grasp_points(entry["grasp_points"], path=path, field=f"{where}.grasp_points")
    return out


def write_grasp_file(
    path: str | os.PathLike[str],
    obj_id: int,
    points: list[dict[str, Any]],
    *,
    mesh: str | None = None,
    append: bool = False,
) -> Path:
    """Set (or with ``append`` extend) ``obj_id``'s grasp points (metres) in a side file; other objects stay.

    See :func:`read_grasp_file` for the format. Returns the path written.
    """
    path = Path(path)
    content: dict[str, Any] = {"format": GRASP_FILE_FORMAT, "units": "mm", "objects": {}}
    if path.is_file():
        read_grasp_file(path)  # refuse to extend a file that does not parse
        content = dict(_read_json(path))
    objects = dict(content["objects"])
    entry = dict(objects.get(str(obj_id), {}))
    kept = list(entry.get("grasp_points", [])) if append else []
    entry["grasp_points"] = kept + grasp_points_to_info(points)
    if mesh is not None:
        entry["mesh"] = mesh
    objects[str(obj_id)] = entry
    content["objects"] = objects
    path.write_text(json.dumps(content, indent=2, sort_keys=True, allow_nan=False) + "\n", encoding="utf-8")
    return path


def write_models_info_grasp_points(
    models_dir: str | os.PathLike[str], obj_id: int, points: list[dict[str, Any]], *, append: bool = False
) -> Path:
    """Set (or with ``append`` extend) ``posekit.grasp_points`` of ``obj_id`` in a models folder's models_info.json.

    Everything else in the file stays as it was. Returns the path written.

    Raises:
        DatasetError: no models_info.json, malformed, or no entry for ``obj_id``.
    """
    info_path = Path(models_dir) / MODELS_INFO
    info = _read_json(info_path)
    if not isinstance(info, Mapping) or not isinstance(info.get(str(obj_id)), Mapping):
        known = sorted(info, key=str) if isinstance(info, Mapping) else []
        raise DatasetError(f"no entry for obj_id {obj_id} (entries: {known})", path=str(info_path), field=str(obj_id))
    entry = dict(info[str(obj_id)])
    annotations = dict(entry.get("posekit") or {})
    kept = list(annotations.get("grasp_points", [])) if append else []
    annotations["grasp_points"] = kept + grasp_points_to_info(points)
    field = f"{obj_id}.posekit.grasp_points"
    _parse_grasp_points(annotations["grasp_points"], path=info_path, field=field)  # what is written reads back
    entry["posekit"] = annotations
    info_path.write_text(format_bop_json({**info, str(obj_id): entry}), encoding="utf-8")
    return info_path
