"""Object models: mesh loading and units, models_info round trip, symmetries, sampling."""

from __future__ import annotations

import dataclasses
import json
import math
import warnings

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from textured import COLOR_A, COLOR_B, box_arrays, checker_texture, textured_box, write_obj, write_ply, write_texture
from trimesh.exchange.ply import export_ply

from posekit.datasets.models import (
    MeshWarning,
    TextureWarning,
    UnitsWarning,
    compute_models_info,
    detect_symmetries,
    load_mesh,
    load_models,
    sample_points,
    surface_centroid,
    volume_centroid,
    write_models,
)
from posekit.errors import DatasetError, InputError
from posekit.types import ObjectModel

BOX_M = (0.1, 0.2, 0.3)
BOX_DIAMETER_M = math.sqrt(sum(s * s for s in BOX_M))  # 0.3742


def box_model(size=BOX_M, *, obj_id: int = 1, cam_from_obj: np.ndarray | None = None) -> ObjectModel:
    mesh = trimesh.creation.box(size)
    verts = np.asarray(mesh.vertices)
    if cam_from_obj is not None:
        verts = verts @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
    return ObjectModel.from_arrays(obj_id, verts, mesh.faces)


def rigid(euler_deg, t) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_euler("xyz", euler_deg, degrees=True).as_matrix()
    out[:3, 3] = t
    return out


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", ["ply", "obj", "stl"])
def test_load_mesh_formats_in_mm(tmp_path, suffix):
    mesh = trimesh.creation.box(np.array(BOX_M) * 1000.0)  # millimetres on disk
    path = tmp_path / f"obj_000001.{suffix}"
    mesh.export(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = load_mesh(path, units="mm", obj_id=4)
    assert model.obj_id == 4 and model.name == "obj_000001"
    assert len(model.vertices) == 8 and len(model.faces) == 12  # STL vertices are merged
    np.testing.assert_allclose(model.bbox_size, BOX_M, atol=1e-6)
    np.testing.assert_allclose(model.bbox_min, -0.5 * np.array(BOX_M), atol=1e-6)
    assert model.diameter == pytest.approx(BOX_DIAMETER_M, abs=1e-6)


@pytest.mark.parametrize(("scale", "units"), [(1.0, "m"), (1000.0, "mm"), (100.0, "cm")])
def test_auto_units_guess(tmp_path, scale, units):
    path = tmp_path / f"part_{units}.ply"
    trimesh.creation.box(np.array(BOX_M) * scale).export(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = load_mesh(path)  # units="auto"
    if units == "cm":  # 37.4 is read as mm first: a plausible 3.7 cm object
        assert model.diameter == pytest.approx(BOX_DIAMETER_M / 10, rel=1e-6)
    else:
        assert model.diameter == pytest.approx(BOX_DIAMETER_M, rel=1e-6)


def test_units_warning_names_both_readings(tmp_path):
    path = tmp_path / "obj_000001.ply"
    trimesh.creation.box(np.array(BOX_M) * 1000.0).export(path)
    with pytest.warns(UnitsWarning, match=r"^obj_000001\.ply: diameter 374\.2 in metres — millimetres\? pass units=mm"):
        model = load_mesh(path, units="m")
    assert model.diameter == pytest.approx(BOX_DIAMETER_M * 1000.0, rel=1e-6)  # taken as declared
    assert issubclass(UnitsWarning, UserWarning)


def test_units_warning_m_mesh_declared_mm(tmp_path):
    path = tmp_path / "small.stl"
    trimesh.creation.box(BOX_M).export(path)
    with pytest.warns(UnitsWarning, match=r"small\.stl: diameter 0\.3742 in millimetres — metres\? pass units=m"):
        load_mesh(path, units="mm")


def test_ply_normals_and_colours_are_kept(tmp_path):
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=50.0)
    normals = np.tile([0.0, 0.0, 1.0], (len(mesh.vertices), 1))  # not what trimesh would compute
    colours = np.arange(len(mesh.vertices) * 3).reshape(-1, 3) % 256
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_normals=normals, vertex_colors=colours, process=False)
    path = tmp_path / "sphere.ply"
    path.write_bytes(export_ply(mesh, encoding="binary", vertex_normal=True))
    model = load_mesh(path, units="mm")
    np.testing.assert_allclose(model.vertex_normals, normals, atol=1e-6)
    np.testing.assert_array_equal(model.vertex_colors, colours.astype(np.uint8))
    np.testing.assert_allclose(np.linalg.norm(model.vertices, axis=1), 0.05, rtol=1e-5)


def test_no_normals_when_the_file_has_none(tmp_path):
    path = tmp_path / "box.stl"
    trimesh.creation.box(BOX_M).export(path)
    model = load_mesh(path)
    assert model.vertex_normals is None and model.vertex_colors is None


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("empty.ply", b""),
        ("junk.ply", b"hello world"),
        ("junk.stl", b"hello world"),
        ("empty.obj", b""),
        ("points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"),  # vertices but no triangles
        ("flat.obj", b"v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n"),  # degenerate: all vertices coincide
    ],
)
def test_broken_or_empty_mesh_raises_input_error(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InputError, match=name.replace(".", r"\.")):
        load_mesh(path)


def test_missing_mesh_file(tmp_path):
    with pytest.raises(InputError, match=r"nothere\.ply"):
        load_mesh(tmp_path / "nothere.ply")


def test_load_models_folder_and_file(tmp_path):
    for name, size in (("b.ply", 0.05), ("a.obj", 0.1), ("c.stl", 0.2)):
        trimesh.creation.box((size, size, size)).export(tmp_path / name)
    models = load_models(tmp_path)
    assert list(models) == [1, 2, 3]
    assert [m.name for m in models.values()] == ["a", "b", "c"]  # sorted file names
    np.testing.assert_allclose([m.bbox_size[0] for m in models.values()], [0.1, 0.05, 0.2], atol=1e-9)

    named = tmp_path / "named"
    named.mkdir()
    trimesh.creation.box((0.1, 0.1, 0.1)).export(named / "obj_000007.ply")
    trimesh.creation.box((0.1, 0.1, 0.1)).export(named / "obj_000003.stl")
    assert list(load_models(named)) == [3, 7]
    assert list(load_models(named / "obj_000007.ply")) == [7]

    with pytest.raises(DatasetError, match="not found"):
        load_models(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no mesh files"):
        load_models(tmp_path / "empty")


# --------------------------------------------------------------------------------------------
# Textured meshes
# --------------------------------------------------------------------------------------------


def _label_colours(uv: np.ndarray) -> np.ndarray:
    """(N, 3) the checker's texel at each of the box's corner uv: B where u and v are on the same side of 0.5."""
    same_side = (uv[:, 0] < 0.5) == (uv[:, 1] < 0.5)
    return np.where(same_side[:, None], np.uint8(COLOR_B), np.uint8(COLOR_A)).astype(np.uint8)


def _sorted_rows(*columns: np.ndarray) -> np.ndarray:
    rows = np.round(np.hstack(columns), 6)
    return rows[np.lexsort(rows.T[::-1])]


@pytest.mark.parametrize("uv_names", [("texture_u", "texture_v"), ("s", "t")])
def test_textured_ply_keeps_uv_and_texture(tmp_path, uv_names):
    write_ply(tmp_path / "box.ply", uv_names=uv_names)
    write_texture(tmp_path / "box.png")
    model = load_mesh(tmp_path / "box.ply")  # millimetres, guessed
    verts, faces, uv = box_arrays()
    np.testing.assert_allclose(model.vertices, verts, atol=1e-9)
    np.testing.assert_array_equal(model.faces, faces)
    np.testing.assert_allclose(model.uv, uv, atol=1e-7)  # the mm → m scale leaves uv alone
    np.testing.assert_array_equal(model.texture, checker_texture())
    np.testing.assert_array_equal(model.vertex_colors, _label_colours(uv))  # the texture at each vertex
    assert np.all(model.vertex_colors[0::4] == COLOR_B) and np.all(model.vertex_colors[1::4] == COLOR_A)


def test_textured_obj_with_mtl_and_png_keeps_uv_and_texture(tmp_path):
    write_obj(tmp_path / "box.obj")
    write_texture(tmp_path / "box.png")
    model = load_mesh(tmp_path / "box.obj", units="mm")
    verts, _, uv = box_arrays()
    # trimesh orders an OBJ's vertices by their (v, vt) pairs: compare the pairs
    np.testing.assert_allclose(_sorted_rows(model.vertices, model.uv), _sorted_rows(verts, uv), atol=1e-6)
    np.testing.assert_array_equal(model.texture, checker_texture())
    np.testing.assert_array_equal(model.vertex_colors, _label_colours(model.uv))
    corners = model.vertices[model.faces]
    assert np.allclose(np.abs(corners).max(axis=(1, 2)), 0.05)  # faces still index the box's corners


@pytest.mark.parametrize(
    ("write", "message"),
    [
        (lambda d: write_ply(d / "box.ply"), r"box\.ply: box\.png not found in the mesh's folder"),
        (lambda d: write_obj(d / "box.obj"), r"box\.obj: box\.png not found in the mesh's folder"),
        (
            lambda d: (write_obj(d / "box.obj"), (d / "box.mtl").unlink()),
            r"box\.obj: box\.mtl not found in the mesh's folder",
        ),
    ],
)
def test_a_missing_texture_warns_and_loads_the_mesh_untextured(tmp_path, write, message):
    write(tmp_path)
    path = next(p for p in tmp_path.iterdir() if p.suffix in (".ply", ".obj"))
    with pytest.warns(TextureWarning, match=message):
        model = load_mesh(path, units="mm")
    assert model.uv is None and model.texture is None and model.vertex_colors is None
    assert len(model.faces) == 12


def test_ply_uv_without_a_texture_file_is_no_texture(tmp_path):
    write_ply(tmp_path / "box.ply", image=None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = load_mesh(tmp_path / "box.ply", units="mm")
    assert model.uv is None and model.texture is None and model.vertex_colors is None  # not trimesh's grey stand-in


def test_parts_with_two_images_keep_vertex_colours_and_warn(tmp_path):
    verts, faces, uv = box_arrays()
    lines = ["mtllib two.mtl"]
    lines += [f"v {x * 1000:.6f} {y * 1000:.6f} {z * 1000:.6f}" for x, y, z in verts]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in uv]
    for name, part in (("first", faces[:6]), ("second", faces[6:])):
        lines.append(f"usemtl {name}")
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in part]
    (tmp_path / "two.obj").write_text("\n".join(lines) + "\n")
    (tmp_path / "two.mtl").write_text("newmtl first\nmap_Kd a.png\nnewmtl second\nmap_Kd b.png\n")
    write_texture(tmp_path / "a.png")
    write_texture(tmp_path / "b.png", checker_texture()[:, ::-1])
    with pytest.warns(TextureWarning, match=r"two\.obj: 2 of 2 parts are textured, not all with one image"):
        model = load_mesh(tmp_path / "two.obj", units="mm")
    assert model.texture is None and model.uv is None
    assert model.vertex_colors is not None and len(model.vertex_colors) == len(model.vertices)
    assert {tuple(c) for c in model.vertex_colors} == {COLOR_A, COLOR_B}


def test_write_models_writes_a_textured_model_as_bop_does(tmp_path):
    base = textured_box(obj_id=4)
    # uv outside 0..1 (they wrap) and not all float32 numbers: what is written is their float32 value
    model = dataclasses.replace(base, uv=base.uv + np.array([2.0, -1.0]) + 1e-9)
    write_models({4: model, 5: box_model(obj_id=5)}, tmp_path / "a")
    ply = (tmp_path / "a" / "obj_000004.ply").read_bytes()
    header = ply[: ply.index(b"end_header")].decode().splitlines()
    assert header[:3] == ["ply", "format binary_little_endian 1.0", "comment TextureFile obj_000004.png"]
    assert "property float texture_u" in header and "property float texture_v" in header
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [
        "models_info.json",
        "obj_000004.ply",
        "obj_000004.png",
        "obj_000005.ply",
    ]
    loaded = load_models(tmp_path / "a")
    again = loaded[4]
    np.testing.assert_array_equal(again.texture, model.texture)
    np.testing.assert_array_equal(again.uv, model.uv.astype(np.float32))
    np.testing.assert_allclose(again.vertices, model.vertices, atol=1e-7)
    np.testing.assert_array_equal(again.faces, model.faces)
    np.testing.assert_array_equal(again.vertex_colors, _label_colours(base.uv))
    assert loaded[5].texture is None and loaded[5].uv is None
    write_models({4: model, 5: box_model(obj_id=5)}, tmp_path / "b")  # the same models, the same bytes
    for name in ("obj_000004.ply", "obj_000004.png", "obj_000005.ply"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    write_models(loaded, tmp_path / "c")  # now with its vertex colours too
    third = load_models(tmp_path / "c")[4]
    for field in ("vertices", "faces", "uv", "texture", "vertex_colors"):
        np.testing.assert_array_equal(getattr(third, field), getattr(again, field), err_msg=field)


# --------------------------------------------------------------------------------------------
# models_info
# --------------------------------------------------------------------------------------------


def annotated_model(tmp_path) -> ObjectModel:
    base = box_model(obj_id=2)
    flip_z = rigid([0, 0, 180], [0.001, 0.002, 0.0])  # with a translation, to test the mm conversion
    ref = tmp_path / "refs" / "top.png"
    ref.parent.mkdir(parents=True, exist_ok=True)
    ref.write_bytes(b"png")
    return ObjectModel(
        obj_id=2,
        name="obj_000002",
        vertices=base.vertices,
        faces=base.faces,
        diameter=base.diameter,
        bbox_min=base.bbox_min,
        bbox_size=base.bbox_size,
        symmetries_discrete=(flip_z,),
        symmetries_continuous=({"axis": np.array([0.0, 0.0, 1.0]), "offset": np.array([0.0, 0.0, 0.01])},),
        annotations={
            "keypoints": np.array([[0.05, 0.1, 0.15], [-0.05, -0.1, -0.15]]),
            "keypoint_names": ["corner_a", "corner_b"],
            "grasp_points": [{"position": np.array([0.0, 0.0, 0.15]), "normal": np.array([0.0, 0.0, 1.0])}],
            "reference_images": [str(ref)],
            "material": "steel",
        },
    )


def test_compute_models_info_is_in_mm(tmp_path):
    info = compute_models_info(annotated_model(tmp_path))
    assert info["diameter"] == pytest.approx(BOX_DIAMETER_M * 1000)
    assert [info[f"size_{a}"] for a in "xyz"] == pytest.approx([100, 200, 300])
    assert [info[f"min_{a}"] for a in "xyz"] == pytest.approx([-50, -100, -150])
    sym = np.array(info["symmetries_discrete"][0]).reshape(4, 4)
    np.testing.assert_allclose(sym[:3, 3], [1.0, 2.0, 0.0], atol=1e-9)
    assert info["symmetries_continuous"][0]["offset"] == pytest.approx([0, 0, 10])
    np.testing.assert_allclose(info["posekit"]["keypoints"], [[50, 100, 150], [-50, -100, -150]])
    assert info["posekit"]["grasp_points"][0]["position"] == pytest.approx([0, 0, 150])
    json.dumps(info)  # plain JSON types only


def test_models_info_round_trip(tmp_path):
    model = annotated_model(tmp_path)
    out = tmp_path / "models"
    info_path = write_models({2: model}, out)
    assert info_path == out / "models_info.json" and (out / "obj_000002.ply").is_file()
    raw = json.loads(info_path.read_text())
    assert list(raw) == ["2"] and raw["2"]["posekit"]["reference_images"] == ["../refs/top.png"]

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a BOP folder is read as mm: no units warning
        loaded = load_models(out)[2]
    np.testing.assert_allclose(loaded.vertices, model.vertices, atol=1e-6)  # float32 PLY, in mm
    np.testing.assert_array_equal(loaded.faces, model.faces)
    assert loaded.diameter == pytest.approx(model.diameter, rel=1e-12)
    np.testing.assert_allclose(loaded.bbox_min, model.bbox_min, rtol=1e-12)
    np.testing.assert_allclose(loaded.bbox_size, model.bbox_size, rtol=1e-12)
    np.testing.assert_allclose(loaded.symmetries_discrete[0], model.symmetries_discrete[0], atol=1e-12)
    np.testing.assert_allclose(loaded.symmetries_continuous[0]["offset"], [0, 0, 0.01], atol=1e-12)
    ann = loaded.annotations
    np.testing.assert_allclose(ann["keypoints"], model.annotations["keypoints"], atol=1e-12)
    assert ann["keypoint_names"] == ["corner_a", "corner_b"]
    np.testing.assert_allclose(ann["grasp_points"][0]["position"], [0, 0, 0.15], atol=1e-12)
    np.testing.assert_allclose(ann["grasp_points"][0]["normal"], [0, 0, 1])
    assert ann["reference_images"] == [str((tmp_path / "refs" / "top.png").resolve())]
    assert ann["material"] == "steel"
    # and once more: what is read back writes back the same
    again = compute_models_info(loaded, relative_to=out)
    assert again["posekit"]["reference_images"] == raw["2"]["posekit"]["reference_images"]
    assert again["diameter"] == pytest.approx(raw["2"]["diameter"], rel=1e-12)


def test_write_models_is_deterministic(tmp_path):
    models = {1: box_model(obj_id=1), 3: box_model((0.05, 0.05, 0.1), obj_id=3)}
    a, b = tmp_path / "a", tmp_path / "b"
    write_models(models, a)
    write_models(models, b)
    names = sorted(p.name for p in a.iterdir())
    assert names == ["models_info.json", "obj_000001.ply", "obj_000003.ply"]
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes()


def write_bop_models(folder, info) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(np.array(BOX_M) * 1000).export(folder / "obj_000001.ply")
    (folder / "models_info.json").write_text(json.dumps(info))


@pytest.mark.parametrize(
    ("entry", "field", "message"),
    [
        ({"diameter": "big"}, "1.diameter", "expected a finite number"),
        ({"diameter": -3}, "1.diameter", "expected a number > 0"),
        ({"symmetries_discrete": [[1] * 15]}, "1.symmetries_discrete.0", "expected 16 numbers, got 15"),
        (
            {"symmetries_discrete": [[2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]},
            "1.symmetries_discrete.0",
            "rotation",
        ),
        ({"symmetries_continuous": [{"axis": [0, 0]}]}, "1.symmetries_continuous.0.axis", "expected 3 numbers"),
        ({"posekit": {"keypoints": [[1, 2]]}}, "1.posekit.keypoints.0", "expected 3 numbers, got 2"),
        ({"posekit": {"keypoints": [[1, 2, 3]], "keypoint_names": ["a", "b"]}}, "1.posekit.keypoint_names", "2 names"),
        ({"posekit": {"grasp_points": [{"normal": [0, 0, 1]}]}}, "1.posekit.grasp_points.0", "position"),
        ({"posekit": {"grasp_points": [{"position": [0, 0, 1]}]}}, "1.posekit.grasp_points.0", "'normal'"),
        (
            {"posekit": {"grasp_points": [{"position": [0, 0, 1], "normal": [0, 0, 0]}]}},
            "1.posekit.grasp_points.0.normal",
            "zero normal",
        ),
        (
            {"posekit": {"grasp_points": [{"position": [0, 0, 1], "normal": [0, 0, 1], "width": 0.03}]}},
            "1.posekit.grasp_points.0.width",
            "widths are millimetres",
        ),
        (
            {"posekit": {"grasp_points": [{"position": [0, 0, 1], "normal": [0, 0, 1], "kind": "magnet"}]}},
            "1.posekit.grasp_points.0.kind",
            "expected 'parallel' or 'suction', got 'magnet'",
        ),
        (
            {"posekit": {"grasp_points": [{"position": [0, 0, 1], "normal": [0, 0, 1], "closing": [0, 0, 2]}]}},
            "1.posekit.grasp_points.0.closing",
            "expected a direction across the normal",
        ),
    ],
)
def test_malformed_models_info_names_path_and_field(tmp_path, entry, field, message):
    write_bop_models(tmp_path / "models", {"1": entry})
    with pytest.raises(DatasetError, match=message) as err:
        load_models(tmp_path / "models")
    assert err.value.field == field
    assert err.value.path.endswith("models_info.json")
    assert str(err.value).startswith(err.value.path + ": " + field + ": ")


def test_models_info_missing_file_and_bad_json(tmp_path):
    folder = tmp_path / "models"
    write_bop_models(folder, {"1": {"diameter": 374.0}, "2": {"diameter": 10.0}})
    with pytest.raises(DatasetError, match=r"obj_000002\.ply"):
        load_models(folder)
    (folder / "models_info.json").write_text('{"1": {"diameter": 3')
    with pytest.raises(DatasetError, match=r"models_info\.json: malformed JSON"):
        load_models(folder)


def test_bop_models_use_declared_values(tmp_path):
    folder = tmp_path / "models_eval"
    info = {
        "1": {"diameter": 400.0, "min_x": -1.0, "min_y": -2.0, "min_z": -3.0, "size_x": 2, "size_y": 4, "size_z": 6}
    }
    write_bop_models(folder, info)
    model = load_models(folder)[1]
    assert model.diameter == pytest.approx(0.4)
    np.testing.assert_allclose(model.bbox_min, [-0.001, -0.002, -0.003])
    np.testing.assert_allclose(model.bbox_size, [0.002, 0.004, 0.006])
    np.testing.assert_allclose(model.vertices.max(axis=0), 0.5 * np.array(BOX_M), atol=1e-6)  # mm → m


# --------------------------------------------------------------------------------------------
# Centroids and sampling
# --------------------------------------------------------------------------------------------


def test_volume_centroid_of_an_offset_solid():
    # a box plus a heavy part on one side: the centre of mass is not the box centre
    mesh = trimesh.creation.box((0.2, 0.1, 0.1))
    offset = np.array([0.01, -0.02, 0.03])
    model = ObjectModel.from_arrays(1, np.asarray(mesh.vertices) + offset, mesh.faces)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_allclose(volume_centroid(model), offset, atol=1e-9)
    cone = trimesh.creation.cone(radius=0.05, height=0.2, sections=64)
    cone_model = ObjectModel.from_arrays(2, cone.vertices, cone.faces)
    assert volume_centroid(cone_model)[2] == pytest.approx(0.05, abs=1e-4)  # h/4 above the base


def test_volume_centroid_open_mesh_warns_and_uses_the_surface():
    mesh = trimesh.creation.box((0.1, 0.1, 0.1))
    model = ObjectModel.from_arrays(1, mesh.vertices, mesh.faces[2:])  # one face removed
    with pytest.warns(MeshWarning, match="not watertight"):
        centre = volume_centroid(model)
    np.testing.assert_allclose(centre, surface_centroid(model))
    assert np.linalg.norm(centre) > 1e-3  # the open side shifts the surface centroid


def on_box_surface(points: np.ndarray, half: np.ndarray, atol: float = 1e-9) -> np.ndarray:
    inside = np.all(np.abs(points) <= half + atol, axis=1)
    on_face = np.any(np.isclose(np.abs(points), half, atol=atol), axis=1)
    return inside & on_face


def test_sample_points_area_weighted_and_deterministic():
    model = box_model()
    pts, normals = sample_points(model, 20000, np.random.default_rng(3))
    pts2, normals2 = sample_points(model, 20000, 3)
    np.testing.assert_array_equal(pts, pts2)
    np.testing.assert_array_equal(normals, normals2)
    half = 0.5 * np.array(BOX_M)
    assert pts.shape == normals.shape == (20000, 3)
    assert on_box_surface(pts, half).all()
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    # normals point out of the face each point lies on
    axis = np.argmax(np.abs(normals), axis=1)
    np.testing.assert_allclose(np.abs(pts[np.arange(len(pts)), axis]), half[axis], atol=1e-9)
    # the share of samples on the ±z faces is their share of the area (0.02 / 0.22), within 5 σ
    share = np.mean(axis == 2)
    expected = 2 * 0.1 * 0.2 / (2 * (0.1 * 0.2 + 0.1 * 0.3 + 0.2 * 0.3))
    assert abs(share - expected) < 5 * math.sqrt(expected * (1 - expected) / len(pts))


@settings(max_examples=25, deadline=None)
@given(
    size=st.tuples(*[st.floats(0.01, 1.0)] * 3),
    n=st.integers(0, 300),
    seed=st.integers(0, 2**32 - 1),
)
def test_sample_points_fuzz(size, n, seed):
    model = box_model(size)
    pts, normals = sample_points(model, n, seed)
    assert pts.shape == (n, 3) and normals.shape == (n, 3)
    assert on_box_surface(pts, 0.5 * np.array(size), atol=1e-9).all()


# --------------------------------------------------------------------------------------------
# Symmetries
# --------------------------------------------------------------------------------------------


def assert_is_symmetry(model: ObjectModel, obj_from_obj: np.ndarray, tol: float) -> None:
    """The transformed vertices land on vertices (for polyhedra with symmetric vertex sets)."""
    moved = model.vertices @ obj_from_obj[:3, :3].T + obj_from_obj[:3, 3]
    dist = np.linalg.norm(moved[:, None] - model.vertices[None], axis=2).min(axis=1)
    assert dist.max() < tol


def rotation_angle(mat: np.ndarray) -> float:
    return float(np.linalg.norm(Rotation.from_matrix(mat[:3, :3]).as_rotvec()))


def test_box_has_three_flips():
    model = box_model()
    discrete, continuous = detect_symmetries(model)
    assert continuous == []
    assert len(discrete) == 3
    axes = []
    for sym in discrete:
        assert rotation_angle(sym) == pytest.approx(math.pi, abs=1e-6)
        assert_is_symmetry(model, sym, 1e-6)
        axes.append(np.abs(Rotation.from_matrix(sym[:3, :3]).as_rotvec()) / math.pi)
    np.testing.assert_allclose(sorted(axes, key=lambda a: int(np.argmax(a))), np.eye(3), atol=1e-6)


def test_posed_square_prism_has_the_dihedral_group():
    # square cross-section: its inertia is degenerate across the long axis, and the model frame
    # is rotated and shifted, so neither principal axes nor frame axes give the flips directly
    cam_from_obj = rigid([20, 35, -50], [0.01, 0.02, -0.01])
    model = box_model((0.1, 0.1, 0.3), cam_from_obj=cam_from_obj)
    discrete, continuous = detect_symmetries(model)
    assert continuous == []
    assert len(discrete) == 7  # D4 without the identity: 3 rotations about the axis, 4 flips
    for sym in discrete:
        assert_is_symmetry(model, sym, 1e-5)
    # the symmetries fix the centre
    centre = cam_from_obj[:3, 3]
    for sym in discrete:
        np.testing.assert_allclose(sym[:3, :3] @ centre + sym[:3, 3], centre, atol=1e-6)


def test_cylinder_has_a_continuous_axis_and_a_flip():
    mesh = trimesh.creation.cylinder(radius=0.04, height=0.15, sections=64)
    model = ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)
    discrete, continuous = detect_symmetries(model)
    assert len(continuous) == 1
    assert abs(continuous[0]["axis"] @ [0, 0, 1]) > 1 - 1e-9
    np.testing.assert_allclose(continuous[0]["offset"], 0.0, atol=1e-9)
    assert len(discrete) == 1
    flip = discrete[0]
    assert rotation_angle(flip) == pytest.approx(math.pi, abs=1e-6)
    assert abs(Rotation.from_matrix(flip[:3, :3]).as_rotvec()[2]) < 1e-6  # about an axis ⊥ z
    assert_is_symmetry(model, flip, 1e-6)


def test_cone_has_a_continuous_axis_and_no_flip():
    cam_from_obj = rigid([30, -10, 70], [0.0, 0.05, 0.1])
    mesh = trimesh.creation.cone(radius=0.05, height=0.1, sections=64)
    verts = np.asarray(mesh.vertices) @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
    model = ObjectModel.from_arrays(1, verts, mesh.faces)
    discrete, continuous = detect_symmetries(model)
    assert discrete == []
    assert len(continuous) == 1
    assert abs(continuous[0]["axis"] @ cam_from_obj[:3, 2]) > 1 - 1e-9
    # the offset is a point on the axis
    offset = continuous[0]["offset"]
    to_axis = np.cross(offset - cam_from_obj[:3, 3], cam_from_obj[:3, 2])
    assert np.linalg.norm(to_axis) < 1e-6


def test_asymmetric_meshes_have_no_symmetry():
    lump = trimesh.util.concatenate(
        [
            trimesh.creation.box(BOX_M),
            trimesh.creation.box((0.03, 0.04, 0.05), trimesh.transformations.translation_matrix([0.05, 0.05, 0.1])),
        ]
    )
    tetra = trimesh.Trimesh(
        [[0, 0, 0], [0.1, 0, 0], [0.02, 0.07, 0], [0.03, 0.01, 0.09]], [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]
    )
    for mesh in (lump, tetra):
        model = ObjectModel.from_arrays(1, mesh.vertices, mesh.faces)
        assert detect_symmetries(model) == ([], [])


def test_detected_symmetries_round_trip_through_models_info(tmp_path):
    mesh = trimesh.creation.cylinder(radius=0.04, height=0.15, sections=32)
    model = ObjectModel.from_arrays(5, mesh.vertices, mesh.faces)
    discrete, continuous = detect_symmetries(model)
    model = ObjectModel.from_arrays(
        5, mesh.vertices, mesh.faces, symmetries_discrete=tuple(discrete), symmetries_continuous=tuple(continuous)
    )
    write_models({5: model}, tmp_path)
    loaded = load_models(tmp_path)[5]
    assert len(loaded.symmetries_discrete) == 1 and len(loaded.symmetries_continuous) == 1
    np.testing.assert_allclose(loaded.symmetries_discrete[0], discrete[0], atol=1e-12)
    np.testing.assert_allclose(loaded.symmetries_continuous[0]["axis"], continuous[0]["axis"], atol=1e-12)


def test_grasp_point_fields_round_trip(tmp_path):
    entry = {"position": [10.0, 0.0, 15.0], "normal": [0.0, 0.0, 2.0], "width": 30.0, "name": "handle",
             "kind": "suction", "closing": [0.0, 3.0, 0.0], "vertex": 7}  # fmt: skip
    write_bop_models(tmp_path / "models", {"1": {"posekit": {"grasp_points": [entry]}}})
    (point,) = load_models(tmp_path / "models")[1].annotations["grasp_points"]
    np.testing.assert_allclose(point["position"], [0.01, 0.0, 0.015])
    np.testing.assert_allclose(point["normal"], [0, 0, 1])  # normalised
    np.testing.assert_allclose(point["closing"], [0, 1, 0])
    assert point["width"] == pytest.approx(0.03) and point["name"] == "handle" and point["kind"] == "suction"
    assert point["vertex"] == 7  # other keys pass through
    (back,) = compute_models_info(load_models(tmp_path / "models")[1])["posekit"]["grasp_points"]
    assert back["position"] == pytest.approx([10, 0, 15]) and back["width"] == pytest.approx(30.0)
    assert back["closing"] == pytest.approx([0, 1, 0]) and back["kind"] == "suction"
