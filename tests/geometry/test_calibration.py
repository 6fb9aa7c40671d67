"""Hand-eye calibration (paper 002 §3.1) on synthetic board images rendered at known poses."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from posekit.errors import DatasetError, InputError
from posekit.geometry import se3
from posekit.geometry.calibration import (
    DEFAULT_METHOD,
    HAND_EYE_METHODS,
    BoardObservation,
    BoardSpec,
    board_pose,
    calibrate_from_images,
    calibrate_hand_eye,
    detect_board,
    read_extrinsics_json,
    read_intrinsics,
    read_robot_poses,
    refine_hand_eye,
    render_board_image,
    simulate_views,
    write_calibration_json,
)
from posekit.geometry.kinematics import TX2_60L, forward_kinematics
from posekit.types import CameraIntrinsics

INTR = CameraIntrinsics(fx=610.0, fy=612.0, cx=321.3, cy=238.7, width=640, height=480)
# a camera 750 mm above the table looking down (paper 002 §3), the board held by the tool
BASE_FROM_CAM = se3.make_transform(se3.from_euler_xyz_deg([184.0, 3.0, 95.0]), [0.50, 0.05, 0.75])
TOOL_FROM_BOARD = se3.make_transform(se3.from_euler_xyz_deg([3.0, -5.0, 30.0]), [0.02, -0.03, 0.04])
# a camera on the tool, the board on the table
TOOL_FROM_CAM = se3.make_transform(se3.from_euler_xyz_deg([2.0, -3.0, 89.0]), [0.05, 0.01, 0.06])
BASE_FROM_BOARD = se3.make_transform(se3.from_euler_xyz_deg([1.0, 2.0, 10.0]), [0.60, 0.10, 0.0])

PLATE = BoardSpec("chessboard", 7, 5, 0.025)  # paper 002's plate: 7 × 5 squares of 25 mm (symmetric)
CHARUCO = BoardSpec("charuco", 7, 5, 0.035, marker_m=0.026, dictionary="DICT_5X5_100")


@dataclass
class Session:
    board: BoardSpec
    mode: str
    truth: np.ndarray
    base_from_tool: np.ndarray
    cam_from_board_true: np.ndarray
    cam_from_board: np.ndarray
    observations: list[BoardObservation]
    reprojection_px: list[float]
    images: list[np.ndarray]


def _session(board: BoardSpec, mode: str, n: int, seed: int, distance: tuple[float, float]) -> Session:
    truth, fixed = (BASE_FROM_CAM, TOOL_FROM_BOARD) if mode == "eye-to-hand" else (TOOL_FROM_CAM, BASE_FROM_BOARD)
    robot, cam_true = simulate_views(board, INTR, truth, fixed, mode=mode, n_views=n, rng=seed, distance_m=distance)
    images = [render_board_image(board, INTR, c, rng=seed * 100 + k) for k, c in enumerate(cam_true)]
    observations = [detect_board(img, board) for img in images]
    assert all(o is not None for o in observations)
    poses = [board_pose(o, INTR) for o in observations]
    return Session(
        board, mode, truth, robot, cam_true, np.array([p[0] for p in poses]), observations, [p[1] for p in poses],
        images,
    )  # fmt: skip


@pytest.fixture(scope="module")
def plate_eye_to_hand() -> Session:
    return _session(PLATE, "eye-to-hand", 14, seed=1, distance=(0.35, 0.5))


@pytest.fixture(scope="module")
def charuco_eye_in_hand() -> Session:
    return _session(CHARUCO, "eye-in-hand", 14, seed=2, distance=(0.45, 0.65))


def _errors(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) * 1000), se3.rotation_angle_deg(
        estimate[:3, :3], truth[:3, :3]
    )


# ---- conventions on exact poses ---------------------------------------------------------------


@pytest.mark.parametrize("mode", ["eye-to-hand", "eye-in-hand"])
@pytest.mark.parametrize("method", sorted(HAND_EYE_METHODS))
def test_exact_poses_give_the_exact_transform(mode, method) -> None:
    truth, fixed = (BASE_FROM_CAM, TOOL_FROM_BOARD) if mode == "eye-to-hand" else (TOOL_FROM_CAM, BASE_FROM_BOARD)
    robot, cam_from_board = simulate_views(CHARUCO, INTR, truth, fixed, mode=mode, n_views=8, rng=5)
    result = calibrate_hand_eye(robot, cam_from_board, mode=mode, method=method)
    err_mm, err_deg = _errors(result.transform, truth)
    assert err_mm < 1e-6 and err_deg < 1e-6
    np.testing.assert_allclose(result.board_transform, fixed, atol=1e-8)
    assert result.residual_mm.max() < 1e-6 and result.residual_deg.max() < 1e-6
    assert result.transform_name == ("base_from_cam" if mode == "eye-to-hand" else "tool_from_cam")


def test_eye_to_hand_needs_the_inverted_robot_poses() -> None:
    """What OpenCV calls gripper→base must be tool_from_base for eye-to-hand: the plain poses fail."""
    robot, cam_from_board = simulate_views(CHARUCO, INTR, BASE_FROM_CAM, TOOL_FROM_BOARD, n_views=8, rng=5)
    wrong = calibrate_hand_eye(robot, cam_from_board, mode="eye-in-hand")  # i.e. robot poses not inverted
    assert _errors(wrong.transform, BASE_FROM_CAM)[0] > 50
    assert wrong.residual_mm.max() > 10, "the residuals reveal the wrong convention"


# ---- images: the paper's plate (eye-to-hand) and a ChArUco board (eye-in-hand) --------------


def test_renderer_puts_the_corners_where_the_camera_model_does(plate_eye_to_hand) -> None:
    s = plate_eye_to_hand
    for obs, cam_from_board in zip(s.observations[:4], s.cam_from_board_true[:4], strict=True):
        pts = se3.transform_points(cam_from_board, PLATE.corner_points())
        uv = pts[:, :2] / pts[:, 2:] * [INTR.fx, INTR.fy] + [INTR.cx, INTR.cy]
        # a symmetric board's corners may come in the turned order
        err = min(np.abs(obs.image_points - uv).max(), np.abs(obs.image_points[::-1] - uv).max())
        assert err < 0.25
    assert np.mean(s.reprojection_px) < 0.2


@pytest.mark.parametrize("method", sorted(HAND_EYE_METHODS))
def test_paper_plate_eye_to_hand_recovers_base_from_cam(plate_eye_to_hand, method) -> None:
    s = plate_eye_to_hand
    result = calibrate_hand_eye(s.base_from_tool, s.cam_from_board, mode="eye-to-hand", method=method, board=PLATE)
    err_mm, err_deg = _errors(result.transform, BASE_FROM_CAM)
    assert err_mm < 1.0 and err_deg < 0.1
    assert result.flipped, "the 7 × 5 plate is symmetric: OpenCV turns the corner order in some views"
    refined = refine_hand_eye(result, s.base_from_tool, s.cam_from_board, s.observations, INTR, PLATE)
    err_mm, err_deg = _errors(refined.transform, BASE_FROM_CAM)
    assert err_mm < 0.2 and err_deg < 0.02
    assert refined.method == f"{method}+LM"
    np.testing.assert_allclose(refined.board_transform[:3, 3], TOOL_FROM_BOARD[:3, 3], atol=5e-4)
    assert refined.summary()["rms_mm"] < 0.5 and refined.summary()["reprojection_rms_px"] < 0.3


@pytest.mark.parametrize("method", sorted(HAND_EYE_METHODS))
def test_charuco_eye_in_hand_recovers_tool_from_cam(charuco_eye_in_hand, method) -> None:
    s = charuco_eye_in_hand
    result = calibrate_hand_eye(s.base_from_tool, s.cam_from_board, mode="eye-in-hand", method=method, board=CHARUCO)
    err_mm, err_deg = _errors(result.transform, TOOL_FROM_CAM)
    assert err_mm < 1.0 and err_deg < 0.1
    assert not result.flipped
    refined = refine_hand_eye(result, s.base_from_tool, s.cam_from_board, s.observations, INTR, CHARUCO)
    err_mm, err_deg = _errors(refined.transform, TOOL_FROM_CAM)
    assert err_mm < 0.2 and err_deg < 0.02
    np.testing.assert_allclose(refined.board_transform[:3, 3], BASE_FROM_BOARD[:3, 3], atol=5e-4)


def test_an_asymmetric_chessboard_is_never_flipped() -> None:
    board = BoardSpec("chessboard", 8, 5, 0.025)
    assert not board.symmetric and PLATE.symmetric
    s = _session(board, "eye-to-hand", 6, seed=4, distance=(0.4, 0.5))
    result = calibrate_hand_eye(s.base_from_tool, s.cam_from_board, mode="eye-to-hand", board=board)
    assert result.flipped == ()
    assert _errors(result.transform, BASE_FROM_CAM)[0] < 1.0


def test_a_wrong_robot_pose_stands_out_in_the_residuals(plate_eye_to_hand) -> None:
    s = plate_eye_to_hand
    robot = s.base_from_tool.copy()
    robot[3, :3, 3] += [0.004, -0.003, 0.0]  # 5 mm off, e.g. a mistyped pose
    result = calibrate_hand_eye(robot, s.cam_from_board, mode="eye-to-hand", board=PLATE)
    assert int(np.argmax(result.residual_mm)) == 3 and result.residual_mm[3] > 3.0
    clean = calibrate_hand_eye(s.base_from_tool, s.cam_from_board, mode="eye-to-hand", board=PLATE)
    assert clean.residual_mm.max() < 1.0 and clean.residual_deg.max() < 0.2


# ---- bad input ---------------------------------------------------------------------------------


def test_bad_hand_eye_input_raises(plate_eye_to_hand) -> None:
    s = plate_eye_to_hand
    robot, boards = s.base_from_tool, s.cam_from_board
    with pytest.raises(InputError, match="at least 3 views, got 2"):
        calibrate_hand_eye(robot[:2], boards[:2])
    with pytest.raises(InputError, match="14 robot poses but 13 board poses"):
        calibrate_hand_eye(robot, boards[:13])
    with pytest.raises(InputError, match="unknown hand-eye method 'SHAH'"):
        calibrate_hand_eye(robot, boards, method="SHAH")
    with pytest.raises(InputError, match="mode"):
        calibrate_hand_eye(robot, boards, mode="eye-on-base")  # type: ignore[arg-type]
    bad = robot.copy()
    bad[2, :3, :3] *= 2.0
    with pytest.raises(InputError, match=r"base_from_tool\[2\]"):
        calibrate_hand_eye(bad, boards)
    with pytest.raises(InputError, match=r"expected shape \(N, 4, 4\)"):
        calibrate_hand_eye(robot[:, :3], boards)
    # the tool only ever turns about one axis: AX = XB is then underdetermined
    spin = np.stack(
        [se3.make_transform(se3.from_euler([0, 0, a], "xyz"), [0.4, 0.0, 0.3]) for a in np.linspace(0, 1, 6)]
    )
    cams = se3.invert(BASE_FROM_CAM)[None] @ spin @ TOOL_FROM_BOARD[None]
    with pytest.raises(InputError, match="same axis"):
        calibrate_hand_eye(spin, cams)
    with pytest.raises(InputError, match="rotate the tool by more than 2°"):
        still = np.repeat(spin[:1], 4, axis=0)
        calibrate_hand_eye(still, np.repeat(cams[:1], 4, axis=0))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [(dict(kind="chessboard", cols=2, rows=5, square_m=0.02), "board.cols"),
     (dict(kind="chessboard", cols=7, rows=5, square_m=-0.02), "board.square_m"),
     (dict(kind="dots", cols=7, rows=5, square_m=0.02), "board.kind"),
     (dict(kind="chessboard", cols=6, rows=6, square_m=0.02), "ambiguous by 90°"),
     (dict(kind="charuco", cols=7, rows=5, square_m=0.02), "board.marker_m"),
     (dict(kind="charuco", cols=7, rows=5, square_m=0.02, marker_m=0.03), "board.marker_m"),
     (dict(kind="charuco", cols=7, rows=5, square_m=0.02, marker_m=0.015, dictionary="DICT_9X9"), "board.dictionary"),
     (dict(kind="charuco", cols=11, rows=11, square_m=0.02, marker_m=0.015, dictionary="DICT_4X4_50"), "needs 60")],
)  # fmt: skip
def test_bad_boards_raise(kwargs, match) -> None:
    with pytest.raises(InputError, match=match):
        BoardSpec(**kwargs)


def test_board_parse() -> None:
    assert BoardSpec.parse("chessboard", "7x5", 25) == PLATE
    board = BoardSpec.parse("charuco", "7X5", 35, 26)
    assert (board.cols, board.rows, board.marker_m) == (7, 5, pytest.approx(0.026))
    with pytest.raises(InputError, match="--board-size"):
        BoardSpec.parse("chessboard", "7 by 5", 25)


def test_no_board_in_a_blank_image() -> None:
    blank = np.full((480, 640), 128, np.uint8)
    assert detect_board(blank, PLATE) is None and detect_board(blank, CHARUCO) is None
    with pytest.raises(InputError, match="image: expected an"):
        detect_board(np.zeros((4, 4, 2), np.uint8), PLATE)


# ---- files ----------------------------------------------------------------------------------------


def _write_images(session: Session, folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, image in enumerate(session.images):
        path = folder / f"view_{k:02d}.png"
        cv2.imwrite(str(path), image)
        paths.append(path)
    return paths


def test_calibrate_from_image_files(tmp_path, charuco_eye_in_hand) -> None:
    s = charuco_eye_in_hand
    paths = _write_images(s, tmp_path / "images")
    poses = {p.stem: pose for p, pose in zip(paths, s.base_from_tool, strict=True)}  # keyed by stem here
    result, skipped = calibrate_from_images(paths, poses, CHARUCO, INTR, mode="eye-in-hand")
    assert skipped == [] and result.method == f"{DEFAULT_METHOD}+LM"
    err_mm, err_deg = _errors(result.transform, TOOL_FROM_CAM)
    assert err_mm < 0.2 and err_deg < 0.02
    assert result.names == tuple(p.name for p in paths)

    out = write_calibration_json(tmp_path / "tool_from_cam.json", result, {"board": CHARUCO.to_dict()})
    content = json.loads(out.read_text())
    assert content["transform"] == "tool_from_cam" and content["units"] == "m" and content["mode"] == "eye-in-hand"
    np.testing.assert_allclose(content["tool_from_cam"], result.transform)
    assert len(content["views"]) == 14 and content["residuals"]["rms_mm"] < 0.5
    with pytest.raises(DatasetError, match="eye-in-hand result gives tool_from_cam"):
        read_extrinsics_json(out)


def test_image_file_errors_name_the_file(tmp_path, charuco_eye_in_hand) -> None:
    s = charuco_eye_in_hand
    paths = _write_images(s, tmp_path / "images")[:5]
    poses = {p.name: pose for p, pose in zip(paths, s.base_from_tool[:5], strict=True)}
    cv2.imwrite(str(paths[2]), np.full((480, 640), 200, np.uint8))  # no board
    with pytest.raises(DatasetError, match=r"view_02\.png: 7×5 charuco not found"):
        calibrate_from_images(paths, poses, CHARUCO, INTR, mode="eye-in-hand", refine=False)
    result, skipped = calibrate_from_images(
        paths, poses, CHARUCO, INTR, mode="eye-in-hand", skip_undetected=True, refine=False
    )
    assert skipped == ["view_02.png"] and len(result.names) == 4
    cv2.imwrite(str(paths[1]), np.full((480, 640), 200, np.uint8))
    cv2.imwrite(str(paths[0]), np.full((480, 640), 200, np.uint8))
    with pytest.raises(InputError, match="at least 3 views with the board found, got 2"):
        calibrate_from_images(paths, poses, CHARUCO, INTR, mode="eye-in-hand", skip_undetected=True, refine=False)
    with pytest.raises(DatasetError, match=r"poses\.json: view_04\.png: no robot pose for image view_04\.png"):
        calibrate_from_images(paths, {k: v for k, v in poses.items() if k != "view_04.png"}, CHARUCO, INTR,
                              poses_path="poses.json")  # fmt: skip
    with pytest.raises(DatasetError, match=r"6 robot poses but 5 images: no image for \['view_99.png'\]"):
        calibrate_from_images(paths, {**poses, "view_99.png": np.eye(4)}, CHARUCO, INTR)
    cv2.imwrite(str(paths[3]), np.zeros((240, 320), np.uint8))
    with pytest.raises(DatasetError, match=r"view_03\.png: image is 320×240 but the intrinsics are for 640×480"):
        calibrate_from_images(paths, poses, CHARUCO, INTR, skip_undetected=True)
    paths[4].write_bytes(b"not a png")
    with pytest.raises(DatasetError, match="cannot read"):
        calibrate_from_images(paths[4:], {"view_04.png": np.eye(4)}, CHARUCO, INTR)


def test_robot_pose_formats_agree(tmp_path) -> None:
    joints_deg = np.array([10.0, -30.0, 100.0, 5.0, 40.0, -20.0])
    base_from_tool = forward_kinematics(TX2_60L, np.radians(joints_deg))
    xyz_mm = base_from_tool[:3, 3] * 1000
    rxyz_deg = se3.euler_xyz_deg(base_from_tool[:3, :3])
    euler = dict(zip(["x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg"], [*xyz_mm, *rxyz_deg], strict=True))
    (tmp_path / "p.json").write_text(json.dumps({
        "a.png": base_from_tool.tolist(), "b.png": {"base_from_tool": base_from_tool.tolist()},
        "c.png": euler, "d.png": {"joints_deg": joints_deg.tolist()},
    }))  # fmt: skip
    (tmp_path / "p.yaml").write_text("poses:\n  e.png: {joints_deg: [10, -30, 100, 5, 40, -20]}\n")
    header = "image," + ",".join(euler)
    (tmp_path / "p.csv").write_text(f"{header}\nf.png," + ",".join(f"{v:.9f}" for v in euler.values()) + "\n")
    (tmp_path / "j.csv").write_text("image,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg\ng.png,10,-30,100,5,40,-20\n")
    read = {**read_robot_poses(tmp_path / "p.json"), **read_robot_poses(tmp_path / "p.yaml"),
            **read_robot_poses(tmp_path / "p.csv"), **read_robot_poses(tmp_path / "j.csv")}  # fmt: skip
    assert list(read) == ["a.png", "b.png", "c.png", "d.png", "e.png", "f.png", "g.png"]
    for pose in read.values():
        np.testing.assert_allclose(pose, base_from_tool, atol=1e-8)
    # "xyz" is R = Rz(rz) Ry(ry) Rx(rx) (paper 002 eq. 4); "XYZ" is R = Rx(rx) Ry(ry) Rz(rz)
    rx, ry, rz = np.radians(rxyz_deg)
    Rx, Ry, Rz = (se3.from_euler(v, "xyz") for v in ([rx, 0, 0], [0, ry, 0], [0, 0, rz]))
    np.testing.assert_allclose(read["c.png"][:3, :3], Rz @ Ry @ Rx, atol=1e-9)
    intrinsic = read_robot_poses(tmp_path / "p.json", euler="XYZ")["c.png"]
    np.testing.assert_allclose(intrinsic[:3, :3], Rx @ Ry @ Rz, atol=1e-9)


@pytest.mark.parametrize(
    ("name", "text", "match"),
    [("p.json", '{"a.png": [[1, 0], [0, 1]]}', r"p\.json: a\.png: expected a 4×4 matrix"),
     ("p.json", '{"a.png": {"joints_deg": [1, 2, 3]}}', r"a\.png\.joints_deg: expected 6 joint angles"),
     ("p.json", '{"a.png": {"x_mm": 1}}', r"a\.png: expected a 4×4 matrix, base_from_tool"),
     ("p.json", '{"a.png": ', "malformed JSON"),
     ("p.json", "[1, 2]", "expected a mapping image -> pose"),
     ("p.json", "{}", "no robot poses"),
     ("p.yaml", "a.png: [\n", "malformed YAML"),
     ("p.csv", "image,x,y\na.png,1,2\n", "expected a header with image and x_mm"),
     ("p.csv", "image,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg\na.png,1,2,x,4,5,6\n", r"a\.png: line 2"),
     ("p.txt", "whatever", "unknown robot poses format '.txt'")],
)  # fmt: skip
def test_bad_robot_pose_files_raise(tmp_path, name, text, match) -> None:
    (tmp_path / name).write_text(text)
    with pytest.raises(DatasetError, match=match):
        read_robot_poses(tmp_path / name)


def test_robot_pose_file_missing_or_bad_euler(tmp_path) -> None:
    with pytest.raises(DatasetError, match="robot poses file not found"):
        read_robot_poses(tmp_path / "nope.json")
    (tmp_path / "p.json").write_text('{"a.png": {"joints_deg": [0, 0, 0, 0, 0, 0]}}')
    with pytest.raises(InputError, match="euler: expected a scipy Euler sequence"):
        read_robot_poses(tmp_path / "p.json", euler="abc")


def test_read_intrinsics(tmp_path) -> None:
    bop = {"cx": 321.3, "cy": 238.7, "depth_scale": 0.1, "fx": 610.0, "fy": 612.0, "height": 480, "width": 640}
    (tmp_path / "camera.json").write_text(json.dumps(bop))
    intr = read_intrinsics(tmp_path / "camera.json")
    np.testing.assert_allclose(intr.K, INTR.K)
    assert (intr.width, intr.height) == (640, 480)
    (tmp_path / "k.json").write_text(json.dumps({"cam_K": INTR.K.ravel().tolist(), "width": 640, "height": 480,
                                                 "distortion": [0.1, -0.05, 0.0, 0.0, 0.0]}))  # fmt: skip
    with_k = read_intrinsics(tmp_path / "k.json")
    np.testing.assert_allclose(with_k.K, INTR.K)
    assert with_k.distortion is not None
    (tmp_path / "bad.json").write_text(json.dumps({"fx": 600, "width": 640, "height": 480}))
    with pytest.raises(DatasetError, match=r"bad\.json: fy: missing"):
        read_intrinsics(tmp_path / "bad.json")
    (tmp_path / "neg.json").write_text(json.dumps({**bop, "fx": -1}))
    with pytest.raises(DatasetError, match="focal length"):
        read_intrinsics(tmp_path / "neg.json")
    with pytest.raises(DatasetError, match="not found"):
        read_intrinsics(tmp_path / "nope.json")


def test_read_extrinsics_json(tmp_path) -> None:
    (tmp_path / "bare.json").write_text(json.dumps(BASE_FROM_CAM.tolist()))
    np.testing.assert_allclose(read_extrinsics_json(tmp_path / "bare.json"), BASE_FROM_CAM)
    (tmp_path / "bad.json").write_text(json.dumps({"base_from_cam": np.ones((4, 4)).tolist()}))
    with pytest.raises(DatasetError, match=r"bad\.json: base_from_cam"):
        read_extrinsics_json(tmp_path / "bad.json")


def test_robot_pose_csv_saved_with_a_byte_order_mark(tmp_path) -> None:
    path = tmp_path / "poses.csv"
    text = "image,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\nview_00.png,100,200,300,0,0,90\n"
    path.write_bytes("\ufeff".encode() + text.encode())  # as Excel writes "CSV UTF-8"
    (pose,) = read_robot_poses(path).values()
    np.testing.assert_allclose(pose[:3, 3], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(pose[:3, 0], [0.0, 1.0, 0.0], atol=1e-12)  # rz = 90°: x turns to y


def test_package_re_exports_the_names_of_its_modules() -> None:
    import importlib

    import posekit.geometry.calibration as calibration

    owners = {}
    for sub in ("board", "files", "hand_eye", "refine", "session", "simulate"):
        module = importlib.import_module(f"posekit.geometry.calibration.{sub}")
        for name in module.__all__:
            assert name not in owners, f"{name} is exported by both {owners.get(name)} and {sub}"
            owners[name] = sub
            assert getattr(calibration, name) is getattr(module, name)
    assert set(calibration.__all__) == set(owners)
