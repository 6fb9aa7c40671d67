"""Core types validate on construction and name the field and the bad value."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from posekit import InputError
from posekit.types import (
    CameraIntrinsics,
    Detection,
    Frame,
    Grasp,
    GroundTruthInstance,
    ObjectModel,
    PoseHypothesis,
    check_rigid,
)

INTR = CameraIntrinsics(fx=500.0, fy=500.0, cx=31.5, cy=23.5, width=64, height=48)


def test_intrinsics_reject_zero_and_negative_focal() -> None:
    with pytest.raises(InputError, match=r"intrinsics\.fx: focal length must be > 0, got 0\.0"):
        CameraIntrinsics(fx=0.0, fy=500.0, cx=1, cy=1, width=4, height=4)
    with pytest.raises(InputError, match=r"intrinsics\.fy: focal length must be > 0, got -3\.0"):
        CameraIntrinsics(fx=500.0, fy=-3.0, cx=1, cy=1, width=4, height=4)
    with pytest.raises(InputError, match=r"intrinsics\.width: expected a positive integer, got 0"):
        CameraIntrinsics(fx=1.0, fy=1.0, cx=1, cy=1, width=0, height=4)
    with pytest.raises(InputError, match=r"intrinsics\.cx: expected a finite number, got nan"):
        CameraIntrinsics(fx=1.0, fy=1.0, cx=float("nan"), cy=1, width=4, height=4)


def test_intrinsics_k_roundtrip_and_scaling() -> None:
    K = np.array([[600.0, 0, 320.0], [0, 610.0, 240.0], [0, 0, 1]])
    intr = CameraIntrinsics.from_K(K, 640, 480)
    np.testing.assert_array_equal(intr.K, K)
    half = intr.scaled(0.5)
    assert (half.width, half.height) == (320, 240)
    assert half.fx == 300.0 and half.cx == pytest.approx(159.75)


def test_frame_nan_and_inf_depth_become_missing() -> None:
    depth = np.full((48, 64), 1.5, np.float32)
    depth[0, 0], depth[1, 1], depth[2, 2] = np.nan, np.inf, -np.inf
    frame = Frame(rgb=None, depth=depth, intrinsics=INTR)
    assert frame.depth[0, 0] == 0 and frame.depth[1, 1] == 0 and frame.depth[2, 2] == 0
    assert frame.depth[3, 3] == np.float32(1.5)
    assert np.isnan(depth[0, 0]), "the caller's array must not be modified"
    assert not frame.depth.flags.writeable


def test_frame_rejects_negative_depth_with_value() -> None:
    depth = np.ones((48, 64), np.float32)
    depth[5, 5] = -0.25
    with pytest.raises(InputError, match=r"frame\.depth: negative depth -0\.25 m"):
        Frame(rgb=None, depth=depth, intrinsics=INTR)


@pytest.mark.parametrize(
    ("rgb", "depth", "pattern"),
    [
        (
            np.zeros((48, 64, 3), np.float32),
            None,
            r"frame\.rgb: expected dtype uint8, got array of shape \(48, 64, 3\)",
        ),
        (
            np.zeros((48, 64), np.uint8),
            None,
            r"frame\.rgb: expected shape \(H, W, 3\), got array of shape \(48, 64\)",
        ),
        (np.zeros((40, 64, 3), np.uint8), None, r"frame\.rgb: image is 64×40 but intrinsics say 64×48"),
        (
            None,
            np.zeros((48, 64), np.uint16),
            r"frame\.depth: expected float metres, got .*uint16.*depth_scale",
        ),
        (None, np.zeros((48, 60), np.float32), r"frame\.depth: image is 60×48 but intrinsics say 64×48"),
        (None, np.zeros((48, 64, 1), np.float32), r"frame\.depth: expected shape \(H, W\)"),
        (None, None, r"frame: needs rgb, depth or both"),
    ],
)
def test_frame_rejects_bad_arrays(rgb, depth, pattern) -> None:
    with pytest.raises(InputError, match=pattern):
        Frame(rgb=rgb, depth=depth, intrinsics=INTR)


@settings(max_examples=60, deadline=None)
@given(
    arrays(
        np.float32,
        (48, 64),
        elements=st.one_of(st.floats(-1e3, 1e3, width=32), st.sampled_from([np.nan, np.inf, -np.inf])),
    )
)
def test_frame_depth_fuzz(depth: np.ndarray) -> None:
    """Any float image either builds a frame with finite, non-negative depth or raises InputError."""
    try:
        frame = Frame(rgb=None, depth=depth, intrinsics=INTR)
    except InputError as err:
        assert "negative depth" in str(err)
        assert np.nanmin(np.where(np.isfinite(depth), depth, 0)) < 0
        return
    assert np.all(np.isfinite(frame.depth)) and np.all(frame.depth >= 0)
    finite = np.isfinite(depth)
    np.testing.assert_array_equal(frame.depth[finite], depth[finite])


def test_rigid_check_names_the_problem() -> None:
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InputError, match=r"pose\.cam_from_obj: rotation block is not a proper rotation"):
        PoseHypothesis(obj_id=1, cam_from_obj=bad)
    mirror = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(InputError, match=r"det = -1"):
        check_rigid("x", mirror)
    with pytest.raises(InputError, match=r"expected shape \(4, 4\), got array of shape \(3, 4\)"):
        check_rigid("x", np.eye(4)[:3])
    nan = np.eye(4)
    nan[0, 3] = np.nan
    with pytest.raises(InputError, match="non-finite value nan"):
        check_rigid("x", nan)


def test_detection_validation() -> None:
    with pytest.raises(
        InputError,
        match=r"detection\.bbox_xyxy: expected x0 ≤ x1 and y0 ≤ y1, got \[5\.0, 0\.0, 1\.0, 4\.0\]",
    ):
        Detection(obj_id=1, score=1.0, bbox_xyxy=[5, 0, 1, 4])
    with pytest.raises(InputError, match="needs obj_id or label"):
        Detection(obj_id=None, score=1.0, bbox_xyxy=[0, 0, 1, 1])
    det = Detection(obj_id=None, label="cup", score=0.5, bbox_xyxy=[0, 0, 1, 1], keypoints=[[1, 2], [3, 4]])
    assert det.to_dict()["keypoints"] == [[1.0, 2.0], [3.0, 4.0]]


def test_grasp_validation() -> None:
    with pytest.raises(InputError, match=r"grasp\.approach: expected a unit vector, got norm 2"):
        Grasp(obj_id=1, cam_from_gripper=np.eye(4), approach=[0, 0, 2], width=0.01, score=1,
              pre_grasp_cam_from_gripper=np.eye(4))  # fmt: skip
    with pytest.raises(InputError, match=r"grasp\.width: expected ≥ 0 metres, got -0\.01"):
        Grasp(obj_id=1, cam_from_gripper=np.eye(4), approach=[0, 0, 1], width=-0.01, score=1,
              pre_grasp_cam_from_gripper=np.eye(4))  # fmt: skip
    with pytest.raises(InputError, match=r"grasp\.kind"):
        Grasp(obj_id=1, cam_from_gripper=np.eye(4), approach=[0, 0, 1], width=0.0, score=1,
              pre_grasp_cam_from_gripper=np.eye(4), kind="magnet")  # fmt: skip


def test_object_model_from_arrays_and_errors() -> None:
    verts = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.2, 0], [0, 0, 0.3]], float)
    faces = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
    model = ObjectModel.from_arrays(3, verts, faces)
    assert model.diameter == pytest.approx(np.sqrt(0.2**2 + 0.3**2))
    np.testing.assert_allclose(model.bbox_size, [0.1, 0.2, 0.3])
    with pytest.raises(InputError, match=r"model 3\.faces: index 9 out of range for 4 vertices"):
        ObjectModel.from_arrays(3, verts, np.array([[0, 1, 9]]))
    with pytest.raises(InputError, match=r"model 4\.vertices: the mesh has no vertices"):
        ObjectModel.from_arrays(4, np.zeros((0, 3)), np.zeros((0, 3), int))
    with pytest.raises(InputError, match=r"model 5\.vertices: contains non-finite value"):
        ObjectModel.from_arrays(5, np.array([[0, 0, np.inf]]), np.zeros((0, 3), int))


def test_object_model_texture_fields_are_validated_and_read_only() -> None:
    verts = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.2, 0]], float)
    faces = np.array([[0, 1, 2]])
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], np.float32)
    texture = np.zeros((4, 8, 3), np.uint8)
    model = ObjectModel.from_arrays(7, verts, faces, uv=uv, texture=texture)
    assert model.uv.dtype == np.float32 and model.texture.shape == (4, 8, 3)
    assert not model.uv.flags.writeable and not model.texture.flags.writeable
    assert ObjectModel.from_arrays(7, verts, faces, uv=uv.astype(int), texture=texture).uv.dtype == np.float64
    bad = [
        ({"uv": uv}, r"model 7\.texture: missing; a model with uv needs both"),
        ({"texture": texture}, r"model 7\.uv: missing; a model with texture needs both"),
        ({"uv": uv[:2], "texture": texture}, r"model 7\.uv: expected shape \(3, 2\), got array of shape \(2, 2\)"),
        ({"uv": np.where(uv > 0, np.nan, uv), "texture": texture}, r"model 7\.uv: contains non-finite value nan"),
        (
            {"uv": uv, "texture": texture.astype(np.float32)},
            r"model 7\.texture: expected a non-empty \(h, w, 3\) uint8",
        ),
        ({"uv": uv, "texture": texture[..., :2]}, r"model 7\.texture: .*shape \(4, 8, 2\)"),
        ({"uv": uv, "texture": np.zeros((0, 8, 3), np.uint8)}, r"model 7\.texture: expected a non-empty"),
    ]
    for kwargs, message in bad:
        with pytest.raises(InputError, match=message):
            ObjectModel.from_arrays(7, verts, faces, **kwargs)


def test_without_gt_shares_the_validated_images_and_drops_only_the_gt() -> None:
    depth = np.full((48, 64), 0.5, dtype=np.float32)
    gt = GroundTruthInstance(obj_id=1, cam_from_obj=np.eye(4))
    frame = Frame(rgb=np.zeros((48, 64, 3), np.uint8), depth=depth, intrinsics=INTR, gt=[gt])
    blind = frame.without_gt()
    assert blind.gt is None and frame.gt == (gt,)  # the original keeps its GT
    assert blind.depth is frame.depth and blind.rgb is frame.rgb and blind.frame_id == frame.frame_id
    assert frame.without_gt().without_gt().gt is None
    assert frame.has_valid_depth and blind.has_valid_depth
    assert not Frame(rgb=None, depth=np.zeros((48, 64), np.float32), intrinsics=INTR).has_valid_depth
    assert not Frame(rgb=np.zeros((48, 64, 3), np.uint8), depth=None, intrinsics=INTR).has_valid_depth


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"fx": True}, r"intrinsics\.fx: expected a finite number, got True"),
        ({"cy": np.bool_(False)}, r"intrinsics\.cy: expected a finite number"),
        ({"width": True}, r"intrinsics\.width: expected a positive integer, got True"),
    ],
)
def test_intrinsics_reject_booleans(kwargs, pattern) -> None:
    values = {"fx": 500.0, "fy": 500.0, "cx": 31.5, "cy": 23.5, "width": 64, "height": 48, **kwargs}
    with pytest.raises(InputError, match=pattern):
        CameraIntrinsics(**values)


@pytest.mark.parametrize(
    ("gt", "pattern"),
    [
        ([1, 2], r"frame\.gt\[0\]: expected GroundTruthInstance, got int"),
        ("abc", r"frame\.gt: expected a sequence of GroundTruthInstance, got str"),
        ({"obj_id": 1}, r"frame\.gt: expected a sequence"),
        (7, r"frame\.gt: expected a sequence"),
    ],
)
def test_frame_rejects_malformed_gt(gt, pattern) -> None:
    depth = np.full((48, 64), 0.5, dtype=np.float32)
    with pytest.raises(InputError, match=pattern):
        Frame(rgb=None, depth=depth, intrinsics=INTR, gt=gt)


@pytest.mark.parametrize("obj_id", ["abc", True, -1, 1.5])
def test_gt_instance_obj_id_is_an_input_error(obj_id) -> None:
    with pytest.raises(InputError, match=r"gt\.obj_id: expected a non-negative integer"):
        GroundTruthInstance(obj_id=obj_id, cam_from_obj=np.eye(4))


def test_gt_mask_must_match_the_frame() -> None:
    depth = np.full((48, 64), 0.5, dtype=np.float32)
    gt = GroundTruthInstance(obj_id=1, cam_from_obj=np.eye(4), mask_visib=np.ones((5, 5), bool))
    with pytest.raises(InputError, match=r"frame\.gt\[0\]\.mask_visib: mask is 5×5 but the frame is 64×48"):
        Frame(rgb=None, depth=depth, intrinsics=INTR, gt=[gt])
    good = GroundTruthInstance(obj_id=1, cam_from_obj=np.eye(4), mask_visib=np.ones((48, 64), bool))
    assert Frame(rgb=None, depth=depth, intrinsics=INTR, gt=[good]).gt == (good,)
