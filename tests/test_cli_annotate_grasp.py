"""``posekit annotate grasp``: picked vertices → grasp points in models_info or a side file, read back."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from posekit.cli import main
from posekit.datasets.models import load_models, write_models
from posekit.datasets.models.info import read_grasp_file
from posekit.plugins.graspers.model_points import ModelPointsGrasper
from posekit.types import CameraIntrinsics, Frame, ObjectModel, PoseHypothesis


def _models_dir(tmp_path):
    mesh = trimesh.creation.box(extents=(0.2, 0.03, 0.02))  # metres in memory, mm on disk
    folder = tmp_path / "models"
    write_models({4: ObjectModel.from_arrays(4, mesh.vertices, mesh.faces)}, folder)
    return folder, mesh


def _top_vertex(mesh) -> int:
    return int(np.argmax(mesh.vertices @ [0.001, 0.002, 1.0]))  # the +x +y +z corner


def test_models_info_round_trip(tmp_path, capsys) -> None:
    folder, mesh = _models_dir(tmp_path)
    i = _top_vertex(mesh)
    args = ["annotate", "grasp", "--models", str(folder), "--obj-id", "4", "--vertex", str(i), "--width-mm", "30"]
    assert main(args) == 0
    assert "wrote 1 grasp point(s) of obj_id 4" in capsys.readouterr().out
    raw = json.loads((folder / "models_info.json").read_text())["4"]
    assert raw["diameter"] > 0  # the rest of the entry stays
    (point,) = load_models(folder)[4].annotations["grasp_points"]
    np.testing.assert_allclose(point["position"], [0.1, 0.015, 0.01], atol=1e-7)
    np.testing.assert_allclose(point["normal"], np.asarray(mesh.vertex_normals[i]), atol=1e-6)
    assert point["width"] == pytest.approx(0.03) and point["kind"] == "parallel"
    assert point["name"] == f"vertex_{i}" and point["vertex"] == i
    # --append adds; without it the points are replaced
    assert main([*args[:-4], "--vertex", "0", "--append"]) == 0
    assert len(load_models(folder)[4].annotations["grasp_points"]) == 2
    assert main([*args[:-4], "--vertex", "0"]) == 0
    assert [g["vertex"] for g in load_models(folder)[4].annotations["grasp_points"]] == [0]


def test_side_file_round_trip_feeds_the_grasper(tmp_path) -> None:
    folder, mesh = _models_dir(tmp_path)
    i = _top_vertex(mesh)
    out = tmp_path / "grasps.json"
    ply = folder / "obj_000004.ply"
    assert main(["annotate", "grasp", str(ply), "--vertex", str(i), "--kind", "suction", "--out", str(out)]) == 0
    content = json.loads(out.read_text())
    assert content["format"] == "posekit.grasp_points" and content["units"] == "mm"
    assert content["objects"]["4"]["grasp_points"][0]["position"] == pytest.approx([100, 15, 10], abs=1e-4)
    (point,) = read_grasp_file(out)[4]
    np.testing.assert_allclose(point["position"], [0.1, 0.015, 0.01], atol=1e-7)
    # the grasper reads the side file: the TCP is the vertex, moved by the pose
    intr = CameraIntrinsics(fx=300.0, fy=300.0, cx=79.5, cy=59.5, width=160, height=120)
    frame = Frame(rgb=None, depth=np.full((120, 160), 1.0, np.float32), intrinsics=intr)
    cam_from_obj = np.eye(4)
    cam_from_obj[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
    cam_from_obj[:3, 3] = [0.0, 0.0, 0.6]
    model = load_models(folder)[4]
    grasper = ModelPointsGrasper({"grasp_file": str(out)})
    (grasp,) = grasper.plan(frame=frame, poses=[PoseHypothesis(obj_id=4, cam_from_obj=cam_from_obj)], models={4: model})
    np.testing.assert_allclose(grasp.cam_from_gripper[:3, 3], [0.1, -0.01, 0.615], atol=1e-6)
    assert grasp.kind == "suction"


def test_bad_vertex_index_names_the_value(tmp_path, capsys) -> None:
    folder, _ = _models_dir(tmp_path)
    rc = main(["annotate", "grasp", "--models", str(folder), "--obj-id", "4", "--vertex", "1", "--vertex", "8"])
    err = capsys.readouterr().err
    assert rc == 2 and "--vertex: vertex index 8 out of range: obj_000004.ply has 8 vertices (0..7)" in err
    before = json.loads((folder / "models_info.json").read_text())
    assert "posekit" not in before["4"]  # nothing written


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ([], "give exactly one of --out FILE and --models DIR"),
        (["--out", "x.json", "--width-mm", "0.03"], "--width-mm: expected a width of at least 1 mm"),
        (["--out", "x.json", "--kind", "magnet"], "--kind: unknown kind 'magnet'"),
        (["--out", "x.json", "--pick"], "--pick: no display"),
    ],
)
def test_bad_options_exit_2(tmp_path, capsys, monkeypatch, extra, message) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.chdir(tmp_path)
    folder, _ = _models_dir(tmp_path)
    rc = main(["annotate", "grasp", str(folder / "obj_000004.ply"), "--vertex", "0", *extra])
    assert rc == 2 and message in capsys.readouterr().err
