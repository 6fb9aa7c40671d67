"""``posekit annotate grasp``: grasp points and normals on a model, for graspers.model_points (paper 001 §VII)."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from posekit.cli.annotate import annotate_app
from posekit.cli.app import out_console
from posekit.errors import ConfigError, InputError

if TYPE_CHECKING:
    import numpy as np

GRASP_HELP = (
    "Grasp points from picked mesh vertices: the vertex position and its outward vertex normal (trimesh: the "
    "file's normals, else the area-weighted face normals), for graspers.model_points (paper 001 §VII: the "
    "gripper approaches against the normal, the pre-grasp 10 cm out along it).\n\n"
    "Vertex indices are those of the mesh file (PLY order). With --models DIR --obj-id N the points go into "
    "DIR/models_info.json under the object's posekit.grasp_points (the mesh is DIR/obj_%06d.ply, in mm); with "
    "--out FILE into a side file that the grasper reads through its grasp_file param. --pick opens open3d's "
    "editing viewer (shift + left click picks vertices, q closes) and needs a display.\n\n"
    "Side file (JSON, millimetres as in models_info): {'format': 'posekit.grasp_points', 'units': 'mm', "
    "'objects': {'<obj_id>': {'mesh': '<file>', 'grasp_points': [{'name', 'position': (x, y, z) mm, 'normal': "
    "(nx, ny, nz) outward unit, 'width': mm (optional, the object's width across the fingers), 'kind': "
    "'parallel' or 'suction', 'vertex': index}, ...]}}}. The command replaces that object's points (--append "
    "adds to them) and keeps the other objects."
)


@annotate_app.command("grasp", help=GRASP_HELP)
def grasp_cmd(
    mesh: Annotated[
        Path | None, typer.Argument(metavar="MESH", help="mesh file (PLY, OBJ, STL); omit with --models")
    ] = None,
    vertex: Annotated[list[int] | None, typer.Option(help="index of a grasp vertex (repeatable)")] = None,
    width_mm: Annotated[float | None, typer.Option(help="object width across the fingers at the points, mm")] = None,
    kind: Annotated[str, typer.Option(help="parallel or suction")] = "parallel",
    name: Annotated[str, typer.Option(help="name prefix of the points (NAME_<vertex>)")] = "vertex",
    out: Annotated[Path | None, typer.Option(help="side file to write (JSON, format above)")] = None,
    models: Annotated[Path | None, typer.Option(help="BOP models folder whose models_info.json to write")] = None,
    obj_id: Annotated[int | None, typer.Option(help="object id (default: from an obj_%06d name, else 1)")] = None,
    units: Annotated[str, typer.Option(help="MESH units: auto, m, mm or cm (--models: mm)")] = "auto",
    append: Annotated[bool, typer.Option(help="add to the object's grasp points instead of replacing them")] = False,
    pick: Annotated[bool, typer.Option(help="pick the vertices in open3d's viewer (needs a display)")] = False,
) -> None:
    from posekit.datasets.models import info

    mesh_path, oid = _resolve_target(mesh, out, models, obj_id)
    if kind not in ("parallel", "suction"):
        raise ConfigError(f"unknown kind {kind!r} (expected parallel or suction)", field="--kind")
    if width_mm is not None and not (math.isfinite(width_mm) and width_mm >= 1.0):
        raise ConfigError(f"expected a width of at least 1 mm, got {width_mm!r}", field="--width-mm")
    model = _load(mesh_path, oid, "mm" if models is not None else units)
    indices = list(vertex or [])
    if pick:
        indices += pick_vertices(model.vertices)
    if not indices:
        raise ConfigError("no vertices: give --vertex I (repeatable) or --pick", field="--vertex")
    points = grasp_points_at_vertices(model.vertices, model.faces, indices, model.vertex_normals, mesh=mesh_path.name)
    for point in points:
        point.update(name=f"{name}_{point['vertex']}", kind=kind)
        if width_mm is not None:
            point["width"] = width_mm / 1000.0
    if models is not None:
        written = info.write_models_info_grasp_points(models, oid, points, append=append)
    else:
        assert out is not None
        written = info.write_grasp_file(out, oid, points, mesh=str(mesh_path), append=append)
    out_console.print(f"wrote {len(points)} grasp point(s) of obj_id {oid} into {written}", highlight=False)


def _resolve_target(mesh: Path | None, out: Path | None, models: Path | None, obj_id: int | None) -> tuple[Path, int]:
    """(mesh file, obj_id) from the options; ConfigError naming the option when they do not fit together."""
    from posekit.datasets.models.loading import _obj_id_from_name

    if (out is None) == (models is None):
        raise ConfigError("give exactly one of --out FILE and --models DIR", field="--out")
    if models is not None:
        if obj_id is None:
            raise ConfigError("--models needs --obj-id N", field="--obj-id")
        mesh = mesh or models / f"obj_{obj_id:06d}.ply"
    if mesh is None:
        raise ConfigError("no mesh: give MESH or --models DIR --obj-id N", field="MESH")
    if not mesh.is_file():
        raise ConfigError(f"mesh file not found: {mesh}", field="MESH")
    oid = obj_id if obj_id is not None else (_obj_id_from_name(mesh) or 1)
    if oid < 0:
        raise ConfigError(f"expected an obj_id >= 0, got {oid}", field="--obj-id")
    return mesh, oid


def _load(path: Path, obj_id: int, units: str) -> Any:
    from posekit.datasets.models import load_mesh

    if units not in ("auto", "m", "mm", "cm"):
        raise ConfigError(f"unknown units {units!r} (expected auto, m, mm or cm)", field="--units")
    return load_mesh(path, obj_id=obj_id, units=units)  # type: ignore[arg-type]


def grasp_points_at_vertices(
    vertices: np.ndarray,
    faces: np.ndarray,
    indices: list[int],
    vertex_normals: np.ndarray | None = None,
    *,
    mesh: str = "mesh",
) -> list[dict[str, Any]]:
    """Grasp points at mesh vertices: position (metres) and unit outward normal, model frame.

    Args:
        vertices: (N, 3) metres; faces: (M, 3); vertex_normals: (N, 3) from the file, or None
            (trimesh's area-weighted face normals then).
        indices: vertex indices.
        mesh: the mesh's name, for messages.

    Returns:
        One dict per index: ``position`` (3,), ``normal`` (3,), ``vertex``.

    Raises:
        ConfigError: an index outside ``0..N-1`` (named with the value) or a vertex without a normal.
    """
    import numpy as np
    import trimesh

    n = len(vertices)
    bad = [i for i in indices if not 0 <= i < n]
    if bad:
        raise ConfigError(f"vertex index {bad[0]} out of range: {mesh} has {n} vertices (0..{n - 1})", field="--vertex")
    tri = trimesh.Trimesh(vertices, faces, vertex_normals=vertex_normals, process=False)
    normals = np.asarray(tri.vertex_normals, dtype=np.float64)[indices]
    length = np.linalg.norm(normals, axis=1)
    if np.any(length < 1e-9):
        i = indices[int(np.argmin(length))]
        raise ConfigError(f"vertex {i} of {mesh} has no normal (it is on no face)", field="--vertex")
    normals /= length[:, None]
    return [
        {"position": vertices[i].astype(np.float64), "normal": normals[k], "vertex": int(i)}
        for k, i in enumerate(indices)
    ]


def _has_display() -> bool:
    if sys.platform in ("win32", "darwin"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def pick_vertices(vertices: np.ndarray) -> list[int]:
    """Vertex indices picked in open3d's ``VisualizerWithEditing`` (shift + left click; q closes).

    Raises:
        InputError: no display (DISPLAY / WAYLAND_DISPLAY unset) or the viewer cannot open.
    """
    if not _has_display():
        raise InputError("--pick: no display (DISPLAY and WAYLAND_DISPLAY are unset); give --vertex I instead")
    import numpy as np

    from posekit.lazy import open3d

    o3d = open3d()

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(vertices, dtype=np.float64)))
    viewer = o3d.visualization.VisualizerWithEditing()
    if not viewer.create_window(window_name="posekit annotate grasp: shift + click vertices, q to finish"):
        raise InputError("--pick: open3d could not open a window on this display; give --vertex I instead")
    viewer.add_geometry(cloud)  # a cloud of the mesh's vertices: picked indices are vertex indices
    viewer.run()
    viewer.destroy_window()
    return [int(i) for i in viewer.get_picked_points()]
