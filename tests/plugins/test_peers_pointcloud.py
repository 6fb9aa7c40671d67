"""Paper-004 point-cloud peers: PPF (OpenCV) and FPFH + RANSAC (Open3D) estimators, the whole-scene detector.

The object is an L-shaped prism (10 × 7 × 4 cm, arms 3 cm thick, no proper symmetry) 0.5 m in front
of a 320×240 camera with a wall behind it, rendered without noise, so the pose is known exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posekit.errors import InputError
from posekit.geometry.render import render_scene
from posekit.geometry.se3 import from_euler_xyz_deg, make_transform, rotation_angle_deg
from posekit.modelcache import TrainedModelCache
from posekit.plugins.detectors.whole_scene import WholeSceneDetector
from posekit.plugins.estimators.fpfh_ransac import FpfhRansacEstimator
from posekit.plugins.estimators.ppf import PpfEstimator
from posekit.types import CameraIntrinsics, Detection, Frame, FrameId, ObjectModel

INTR = CameraIntrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5, width=320, height=240)
WALL = (np.array([[-1, -1, 0.65], [1, -1, 0.65], [1, 1, 0.65], [-1, 1, 0.65]], float), np.array([[0, 1, 2], [0, 2, 3]]))
ESTIMATORS = [PpfEstimator, FpfhRansacEstimator]


def _l_model(obj_id: int = 1, arm_m: float = 0.10) -> ObjectModel:
    b, t, d = 0.07, 0.03, 0.04
    outline = np.array([[0, 0], [arm_m, 0], [arm_m, t], [t, t], [t, b], [0, b]], float)
    tris = np.array([[3, 4, 5], [3, 5, 0], [3, 0, 1], [3, 1, 2]])
    mesh = trimesh.creation.extrude_triangulation(outline, tris, d)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.fix_normals()
    return ObjectModel.from_arrays(obj_id, mesh.vertices, mesh.faces, vertex_normals=mesh.vertex_normals)


MODEL = _l_model()
GT = make_transform(from_euler_xyz_deg([20.0, -30.0, 15.0]), [0.01, -0.005, 0.5])


def _frame(cam_from_obj: np.ndarray = GT) -> tuple[Frame, np.ndarray]:
    """The rendered frame and the object's visible mask."""
    out = render_scene(INTR, [(MODEL, cam_from_obj)], background=[WALL])
    return Frame(rgb=None, depth=out.depth, intrinsics=INTR, frame_id=FrameId(0, 0)), out.instance == 0


FRAME, VISIBLE = _frame()


def _gt_detection(mask: np.ndarray = VISIBLE) -> Detection:
    ys, xs = np.nonzero(mask)
    return Detection(obj_id=1, score=1.0, bbox_xyxy=np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1.0]),
                     mask=mask)  # fmt: skip


def _errors(cam_from_obj: np.ndarray, gt: np.ndarray = GT) -> tuple[float, float]:
    """(rotation error deg, translation error mm)."""
    return float(rotation_angle_deg(cam_from_obj[:3, :3], gt[:3, :3])), 1000 * float(
        np.linalg.norm(cam_from_obj[:3, 3] - gt[:3, 3])
    )


@pytest.mark.parametrize("cls", ESTIMATORS, ids=lambda c: c.__name__)
def test_recovers_the_rendered_pose_from_a_gt_detection(cls: type) -> None:
    (hyp,) = cls().estimate(frame=FRAME, detections=[_gt_detection()], models={1: MODEL})
    rot_deg, trans_mm = _errors(hyp.cam_from_obj)
    assert rot_deg < 2.0 and trans_mm < 3.0, (rot_deg, trans_mm)
    assert 0.9 < hyp.score <= 1.0  # nearly every visible model sample has its depth pixel
    assert hyp.diagnostics.extra["region"] == "mask"


def test_ppf_returns_top_k_hypotheses_best_first() -> None:
    hyps = PpfEstimator({"top_k": 3}).estimate(frame=FRAME, detections=[_gt_detection()], models={1: MODEL})
    assert len(hyps) == 3
    scores = [h.score for h in hyps]
    assert scores == sorted(scores, reverse=True) and all(0.0 <= s <= 1.0 for s in scores)
    assert _errors(hyps[0].cam_from_obj)[0] < 2.0
    assert all(h.diagnostics.extra["votes"] > 0 for h in hyps)


def test_whole_scene_detector_gives_one_full_image_detection_per_model() -> None:
    other = _l_model(7, arm_m=0.12)
    dets = WholeSceneDetector({"score": 0.5}).detect(frame=FRAME, models={7: other, 1: MODEL})
    assert [d.obj_id for d in dets] == [1, 7]
    for det in dets:
        assert det.mask is None and det.score == 0.5
        np.testing.assert_array_equal(det.bbox_xyxy, [0, 0, INTR.width, INTR.height])
    assert WholeSceneDetector().detect(frame=FRAME, models={}) == []


@pytest.mark.parametrize("cls", ESTIMATORS, ids=lambda c: c.__name__)
def test_whole_scene_search_finds_the_object_without_a_detector(cls: type) -> None:
    """The wall is most of the frame: it is dropped as the dominant plane, and the prism is found."""
    pose = make_transform(from_euler_xyz_deg([-25.0, 35.0, 60.0]), [0.05, 0.03, 0.48])
    frame, _ = _frame(pose)
    dets = WholeSceneDetector().detect(frame=frame, models={1: MODEL})
    (hyp,) = cls().estimate(frame=frame, detections=dets, models={1: MODEL})
    rot_deg, trans_mm = _errors(hyp.cam_from_obj, pose)
    assert rot_deg < 3.0 and trans_mm < 5.0, (rot_deg, trans_mm)
    assert hyp.diagnostics.extra["region"] == "scene"


@pytest.mark.parametrize("cls", ESTIMATORS, ids=lambda c: c.__name__)
def test_a_mesh_without_faces_is_an_input_error(cls: type) -> None:
    flat = ObjectModel.from_arrays(1, MODEL.vertices, np.zeros((0, 3), np.int64))
    with pytest.raises(InputError, match="no faces"):
        cls().estimate(frame=FRAME, detections=[_gt_detection()], models={1: flat})


@pytest.mark.parametrize("cls", ESTIMATORS, ids=lambda c: c.__name__)
def test_a_detection_region_without_depth_is_an_input_error(cls: type) -> None:
    depth = FRAME.depth.copy()
    depth[:, :60] = 0.0  # a dropout band, and a box inside it
    frame = Frame(rgb=None, depth=depth, intrinsics=INTR, frame_id=FrameId(0, 0))
    det = Detection(obj_id=1, score=1.0, bbox_xyxy=np.array([5.0, 20.0, 50.0, 90.0]))
    with pytest.raises(InputError, match=r"detection 0 \(obj 1\) box: 0 valid depth pixel"):
        cls().estimate(frame=frame, detections=[det], models={1: MODEL})


def test_ppf_training_is_cached_by_mesh_content(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(PpfEstimator, "cache", TrainedModelCache("ppf"))
    est = PpfEstimator()
    first = est.trained(MODEL)
    reloaded = ObjectModel.from_arrays(
        1, MODEL.vertices.copy(), MODEL.faces.copy(), vertex_normals=MODEL.vertex_normals
    )
    assert est.trained(reloaded) is first  # another load of the same mesh: a hit
    assert PpfEstimator().trained(MODEL) is first  # shared by the instances
    other = est.trained(_l_model(arm_m=0.12))
    assert other is not first and other.diameter > first.diameter  # another mesh: a miss
    assert PpfEstimator({"relative_sampling_step": 0.08}).trained(MODEL) is not first  # other training params


def test_fpfh_features_are_cached_on_disk_by_mesh_content(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(FpfhRansacEstimator, "memory_cache", TrainedModelCache("fpfh_ransac"))
    memory = FpfhRansacEstimator()
    assert memory.trained(MODEL) is memory.trained(_l_model())  # memory only by default: a hit
    assert not list(tmp_path.rglob("*.npz"))
    first = FpfhRansacEstimator({"cache_dir": str(tmp_path)}).trained(MODEL)
    assert len(list(tmp_path.rglob("*.npz"))) == 1

    def no_training(self, model):
        raise AssertionError("trained again instead of reading the cache file")

    monkeypatch.setattr(FpfhRansacEstimator, "_train", no_training)
    loaded = FpfhRansacEstimator({"cache_dir": str(tmp_path)}).trained(_l_model())  # a new process's view
    np.testing.assert_array_equal(loaded.features, first.features)
    np.testing.assert_array_equal(loaded.samples, first.samples)
    assert loaded.voxel_m == first.voxel_m
    with pytest.raises(AssertionError, match="trained again"):  # another mesh: a miss
        FpfhRansacEstimator({"cache_dir": str(tmp_path)}).trained(_l_model(arm_m=0.12))
