"""Loading object models: mesh files (PLY, OBJ, STL, OFF via trimesh, units guessed) and model folders."""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from posekit.datasets.albedo import texture_rgb
from posekit.datasets.models.bop_json import _read_json, _sort_key
from posekit.datasets.models.info import MODELS_INFO, _apply_info
from posekit.errors import DatasetError, InputError
from posekit.lazy import lazy_module
from posekit.types import ObjectModel, mesh_diameter

trimesh = lazy_module("trimesh")

Units = Literal["auto", "m", "mm", "cm"]

#: Object diameters posekit considers plausible, metres (5 mm to 3 m).
PLAUSIBLE_DIAMETER_M = (0.005, 3.0)
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off")
_SCALE_TO_M = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_UNIT_WORD = {"m": "metres", "cm": "centimetres", "mm": "millimetres"}
_OBJ_NAME = re.compile(r"^obj_(\d+)$")


class UnitsWarning(UserWarning):
    """A mesh's size is implausible for the units it was declared (or guessed) in."""


def _resolve_units(label: str, diameter_raw: float, units: Units) -> str:
    """Pick the file units (guessing for "auto") and warn when the size is implausible."""
    lo, hi = PLAUSIBLE_DIAMETER_M
    plausible = [u for u in ("m", "mm", "cm") if lo <= diameter_raw * _SCALE_TO_M[u] <= hi]
    if units == "auto":
        if plausible:
            return plausible[0]
        warnings.warn(
            f"{label}: diameter {diameter_raw:.4g} is implausible in metres, millimetres and "
            f"centimetres (objects are 5 mm to 3 m); reading it as metres — pass units=m, mm or cm",
            UnitsWarning,
            stacklevel=3,
        )
        return "m"
    if units not in _SCALE_TO_M:
        raise InputError(f"{label}: units must be 'auto', 'm', 'mm' or 'cm', got {units!r}")
    if units not in plausible:
        got_m = diameter_raw * _SCALE_TO_M[units]
        if plausible:
            alt = plausible[0]
            hint = (
                f"{_UNIT_WORD[alt]}? pass units={alt} "
                f"(as {units}: {got_m:.4g} m; as {alt}: {diameter_raw * _SCALE_TO_M[alt]:.4g} m)"
            )
        else:
            hint = f"{got_m:.4g} m is outside the plausible 5 mm to 3 m in every unit"
        warnings.warn(
            f"{label}: diameter {diameter_raw:.4g} in {_UNIT_WORD[units]} — {hint}", UnitsWarning, stacklevel=3
        )
    return units


class TextureWarning(UserWarning):
    """A mesh's texture could not be kept: its image is missing, or its parts have several images."""


@dataclass(frozen=True, eq=False)
class _Part:
    """One triangle mesh of a file, moved into the file's frame (file units).

    Attributes:
        vertices: (n, 3); faces: (m, 3) indices into them.
        normals: (n, 3) unit normals the file gives, or None.
        colors: (n, 3) uint8 vertex colours (a textured part's: its texture at the vertices), or None.
        uv: (n, 2) texture coordinates and texture (h, w, 3) uint8, or both None.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None
    colors: np.ndarray | None
    uv: np.ndarray | None
    texture: np.ndarray | None


def _ply_texture_file(path: Path) -> str | None:
    """The image named by a PLY header's ``comment TextureFile NAME`` line (as BOP's textured models have), or None."""
    with path.open("rb") as fh:
        for raw in fh:
            line = raw.decode("utf-8", "replace").strip()
            if line == "end_header":
                return None
            if line.lower().startswith("comment texturefile"):
                return line[len("comment texturefile") :].strip() or None
    return None


def _asset_resolver(path: Path) -> Any:
    """A trimesh file resolver for ``path``'s folder that lists the assets it could not find in ``.missing``."""

    class _Resolver(trimesh.resolvers.FilePathResolver):
        def get(self, name: str) -> bytes:
            try:
                return super().get(name)
            except (OSError, ValueError):  # not found, or outside the mesh's folder
                missing.append(name.strip())
                raise

    missing: list[str] = []
    resolver = _Resolver(str(path))
    resolver.missing = missing
    return resolver


def _mesh_parts(path: Path) -> tuple[list[tuple[np.ndarray, trimesh.Trimesh]], list[str]]:
    """Every triangle mesh of a file with its (4, 4) scene transform, and the texture or material
    files it names that are missing; trimesh parses the file."""
    suffix = path.suffix.lower()
    resolver = _asset_resolver(path)
    kwargs: dict[str, Any] = {}
    if suffix == ".ply":
        image = _ply_texture_file(path)
        if image is not None and not (path.parent / image).is_file():
            resolver.missing.append(image)
            kwargs["skip_materials"] = True  # else trimesh logs the failed read with a traceback
    try:
        # STL stores three vertices per triangle: merge them; elsewhere keep the file's order
        # (process=False), which also keeps per-vertex normals and colours aligned.
        scene = trimesh.load_scene(str(path), process=suffix == ".stl", resolver=resolver, **kwargs)
    except Exception as err:  # trimesh raises many types for a broken file
        raise InputError(f"{path.name}: cannot read mesh ({type(err).__name__}: {err})") from err
    parts = []
    for node in scene.graph.nodes_geometry:
        world_from_geom, geom_name = scene.graph[node]
        geom = scene.geometry.get(geom_name)
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
            parts.append((np.asarray(world_from_geom, dtype=np.float64), geom))
    if not parts:
        raise InputError(f"{path.name}: empty mesh (no triangles) in {path}")
    return parts, list(dict.fromkeys(resolver.missing))


def _texture_of(visual: Any, n_vertices: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """uv (n, 2) float64 and the RGB texture (h, w, 3) uint8 of trimesh ``TextureVisuals``, or (None, None).

    Only an image decoded from a file counts: trimesh puts a blank stand-in (``format`` None) in a
    material whose image is missing or was never named.
    """
    material = getattr(visual, "material", None)
    image = getattr(material, "image", None)
    if image is None:
        image = getattr(material, "baseColorTexture", None)  # a PBR material (glTF)
    uv = getattr(visual, "uv", None)
    if image is None or getattr(image, "format", None) is None or np.shape(uv) != (n_vertices, 2):
        return None, None
    return np.asarray(uv, dtype=np.float64), np.asarray(image.convert("RGB"), dtype=np.uint8)


def _part_arrays(world_from_geom: np.ndarray, geom: trimesh.Trimesh) -> _Part:
    verts = np.asarray(geom.vertices, dtype=np.float64)
    faces = np.asarray(geom.faces, dtype=np.int64)
    normals = None
    if "vertex_normals" in geom._cache:  # only normals the file provided; never computed ones
        normals = np.asarray(geom._cache["vertex_normals"], dtype=np.float64)
    colors = uv = texture = None
    visual: Any = geom.visual
    kind = None if visual is None else visual.kind
    if kind == "texture":
        uv, texture = _texture_of(visual, len(verts))
        if texture is not None:  # for consumers of per-vertex colours
            colors = np.rint(texture_rgb(texture, uv) * 255.0).astype(np.uint8)
    elif kind == "vertex":
        colors = np.asarray(visual.vertex_colors)[:, :3]
    if not np.allclose(world_from_geom, np.eye(4)):
        rot, trans = world_from_geom[:3, :3], world_from_geom[:3, 3]
        verts = verts @ rot.T + trans
        if normals is not None:
            normals = normals @ np.linalg.inv(rot)  # (R⁻¹)ᵀ applied to row vectors
    if normals is not None:
        norm = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.divide(normals, norm, out=np.zeros_like(normals), where=norm > 0)
    if colors is not None and len(colors) != len(verts):
        colors = None
    return _Part(verts, faces, normals, None if colors is None else colors.astype(np.uint8), uv, texture)


def _merged_texture(parts: list[_Part], label: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    """uv (N, 2) and texture of the whole mesh: its parts' when they all share one image, else (None, None)."""
    textured = [p for p in parts if p.texture is not None]
    if not textured:
        return None, None
    first = textured[0].texture
    assert first is not None
    if len(textured) == len(parts) and all(np.array_equal(p.texture, first) for p in textured[1:]):
        return np.concatenate([p.uv for p in parts if p.uv is not None]), first
    warnings.warn(
        f"{label}: {len(textured)} of {len(parts)} parts are textured, not all with one image; a posekit model "
        "holds one texture, so the textures are kept as vertex colours only",
        TextureWarning,
        stacklevel=3,
    )
    return None, None


def _warn_missing(label: str, missing: list[str]) -> None:
    if missing:
        warnings.warn(
            f"{label}: {', '.join(missing)} not found in the mesh's folder; loading the mesh without it",
            TextureWarning,
            stacklevel=3,
        )


def load_mesh(
    path: str | os.PathLike[str],
    *,
    obj_id: int = 1,
    units: Units = "auto",
    name: str | None = None,
) -> ObjectModel:
    """Load a PLY, OBJ or STL mesh (via trimesh) as an :class:`ObjectModel` in metres.

    Args:
        path: mesh file.
        obj_id: id of the model.
        units: the file's length unit; "auto" guesses from the size (metres, then millimetres,
            then centimetres: the first giving a diameter of 5 mm to 3 m).
        name: model name; defaults to the file stem.

    Returns:
        The model with vertices (N, 3) in metres, faces (M, 3), and the file's per-vertex
        normals (N, 3) and colours (N, 3) uint8 when it has them. A textured mesh (PLY with
        ``texture_u``/``texture_v`` or ``s``/``t`` and ``comment TextureFile``, OBJ with an MTL
        ``map_Kd``) keeps its uv (N, 2) and texture (h, w, 3) uint8, and its vertex colours are
        the texture at the vertices.

    Raises:
        InputError: missing, unreadable, empty or degenerate mesh (the message names the file).

    Warns:
        UnitsWarning: the size is implausible for ``units``, naming both readings.
        TextureWarning: a texture image (or MTL file) is missing, naming it: the model is loaded
            untextured; or the parts have several images: only their vertex colours are kept.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path.name}: mesh file not found: {path}")
    geoms, missing = _mesh_parts(path)
    parts = [_part_arrays(*g) for g in geoms]
    _warn_missing(path.name, missing)
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    verts = np.concatenate([p.vertices for p in parts])
    faces = np.concatenate([p.faces + off for p, off in zip(parts, offsets, strict=True)])
    normals = np.concatenate([p.normals for p in parts]) if all(p.normals is not None for p in parts) else None
    colors = np.concatenate([p.colors for p in parts]) if all(p.colors is not None for p in parts) else None
    uv, texture = _merged_texture(parts, path.name)
    if not np.all(np.isfinite(verts)):
        raise InputError(f"{path.name}: the mesh has non-finite vertex coordinates")
    diameter_raw = mesh_diameter(verts)
    if diameter_raw <= 0:
        raise InputError(f"{path.name}: degenerate mesh (all {len(verts)} vertices coincide)")
    scale = _SCALE_TO_M[_resolve_units(path.name, diameter_raw, units)]
    try:
        return ObjectModel.from_arrays(
            obj_id,
            verts * scale,
            faces,
            name=name or path.stem,
            diameter=diameter_raw * scale,
            vertex_normals=normals,
            vertex_colors=colors,
            uv=uv,  # texture coordinates have no length unit: the scale leaves them alone
            texture=texture,
        )
    except InputError as err:
        raise InputError(f"{path.name}: {err}") from err


def _obj_id_from_name(p: Path) -> int | None:
    match = _OBJ_NAME.match(p.stem)
    return int(match.group(1)) if match else None


def _load_bop_folder(folder: Path, units: Units) -> dict[int, ObjectModel]:
    info_path = folder / MODELS_INFO
    info = _read_json(info_path)
    if not isinstance(info, Mapping):
        raise DatasetError(f"expected an object keyed by obj_id, got {type(info).__name__}", path=str(info_path))
    models: dict[int, ObjectModel] = {}
    for key in sorted(info, key=_sort_key):
        if not str(key).isdigit():
            raise DatasetError(f"expected an integer obj_id key, got {key!r}", path=str(info_path), field=key)
        obj_id = int(key)
        mesh_path = folder / f"obj_{obj_id:06d}.ply"
        if not mesh_path.is_file():
            raise DatasetError("model file listed in models_info.json is missing", path=str(mesh_path))
        model = load_mesh(mesh_path, obj_id=obj_id, units="mm" if units == "auto" else units)
        models[obj_id] = _apply_info(model, info[key], path=info_path, field=str(key))
    return models


def load_models(path: str | os.PathLike[str], *, units: Units = "auto") -> dict[int, ObjectModel]:
    """Load object models from a BOP models folder, a folder of meshes, or one mesh file.

    - A folder with ``models_info.json`` (BOP ``models/`` or ``models_eval/``): the objects it
      lists, from ``obj_%06d.ply`` in millimetres (``units="auto"`` means mm here), with the
      declared diameter, box, symmetries and ``posekit`` annotations, converted to metres.
    - A folder of mesh files (.ply, .obj, .stl, .off): ids from ``obj_%06d`` names when every file
      is named so, else 1, 2, ... in sorted file-name order.
    - A single mesh file: id from an ``obj_%06d`` name, else 1.

    Args:
        path: folder or mesh file.
        units: the meshes' length unit, or "auto".

    Returns:
        obj_id → model, sorted by id.

    Raises:
        DatasetError: missing folder, malformed models_info.json (path and field named), missing
            model file, no meshes, duplicate ids.
        InputError: a broken mesh.
    """
    path = Path(path)
    if path.is_file():
        obj_id = _obj_id_from_name(path)
        return {obj_id or 1: load_mesh(path, obj_id=obj_id or 1, units=units)}
    if not path.is_dir():
        raise DatasetError("models folder or mesh file not found", path=str(path))
    if (path / MODELS_INFO).is_file():
        return _load_bop_folder(path, units)
    files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise DatasetError(f"no mesh files ({', '.join(MESH_SUFFIXES)}) and no {MODELS_INFO}", path=str(path))
    named = [i for i in (_obj_id_from_name(p) for p in files) if i is not None]
    ids = named if len(named) == len(files) else list(range(1, len(files) + 1))
    models: dict[int, ObjectModel] = {}
    for obj_id, mesh_path in sorted(zip(ids, files, strict=True), key=lambda t: t[0]):
        if obj_id in models:
            raise DatasetError(f"two mesh files for obj_id {obj_id}", path=str(mesh_path))
        models[obj_id] = load_mesh(mesh_path, obj_id=obj_id, units=units)
    return models
