"""Synthetic calibration sessions with a known answer: board images and robot/board poses.

:func:`render_board_image` warps a planar board texture by its homography (supersampled, area
reduced, Gaussian noise); :func:`simulate_views` draws board poses that fit in the image and the
robot poses the known transforms imply. Used by tests and for dry runs (how many views, which tilts).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from posekit.errors import InputError
from posekit.geometry import se3
from posekit.geometry.calibration.board import BoardSpec
from posekit.geometry.calibration.hand_eye import HandEyeMode
from posekit.types import CameraIntrinsics, check_rigid

__all__ = ["render_board_image", "simulate_views"]


def _board_texture(board: BoardSpec, sq: int, margin: int) -> np.ndarray:
    """(rows·sq + 2 margin, cols·sq + 2 margin) uint8 board picture, ``sq`` texture pixels per square."""
    width_px, height_px = board.cols * sq, board.rows * sq
    if board.kind == "charuco":
        return board.charuco_board().generateImage((width_px + 2 * margin, height_px + 2 * margin), marginSize=margin)
    cells = (np.add.outer(np.arange(board.rows), np.arange(board.cols)) % 2 == 0).astype(np.uint8)
    ys = np.arange(height_px) // sq
    xs = np.arange(width_px) // sq
    texture = np.full((height_px + 2 * margin, width_px + 2 * margin), 255, np.uint8)
    texture[margin : margin + height_px, margin : margin + width_px] = np.where(cells[ys][:, xs], 0, 255)
    return texture


def render_board_image(
    board: BoardSpec,
    intrinsics: CameraIntrinsics,
    cam_from_board: Any,
    *,
    rng: int | np.random.Generator = 0,
    noise_std: float = 2.0,
    background: int = 96,
    margin_squares: float = 0.6,
    supersample: int = 2,
) -> np.ndarray:
    """A synthetic camera image of the board at a known pose (a planar texture warped by its homography).

    The board is drawn (ChArUco by ``CharucoBoard.generateImage``) with a white margin of
    ``margin_squares`` squares, warped into a ``supersample``× larger image and reduced with
    area averaging (anti-aliased edges), then Gaussian noise is added. Lens distortion is not
    rendered.

    Args:
        board: the board.
        intrinsics: the camera.
        cam_from_board: (4, 4) pose of the board frame in the camera, metres.
        rng: seed or Generator for the noise.
        noise_std: noise standard deviation in grey levels.
        background: grey level around the board.
        margin_squares: white border around the pattern, in squares.
        supersample: rendering factor before the area reduction.

    Returns:
        (H, W, 3) uint8 RGB (grey).
    """
    pose = check_rigid("cam_from_board", cam_from_board)
    gen = se3.as_generator(rng)
    sq = max(8, round(board.square_m * 4000.0))  # texture pixels per square (about 0.25 mm each)
    px_per_m = sq / board.square_m
    margin = round(margin_squares * sq)
    texture = _board_texture(board, sq, margin)
    # texture pixel centre u ↔ board x = (u - margin + 0.5) / px_per_m
    tex_from_board = np.array([[px_per_m, 0.0, margin - 0.5], [0.0, px_per_m, margin - 0.5], [0.0, 0.0, 1.0]])
    s = int(supersample)
    K_big = intrinsics.K.copy()
    K_big[:2, :2] *= s
    K_big[:2, 2] = (K_big[:2, 2] + 0.5) * s - 0.5
    img_from_board = K_big @ np.column_stack([pose[:3, 0], pose[:3, 1], pose[:3, 3]])
    homography = img_from_board @ np.linalg.inv(tex_from_board)
    size = (intrinsics.width * s, intrinsics.height * s)
    big = cv2.warpPerspective(
        texture, homography, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=int(background)
    )
    small = cv2.resize(big, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_AREA).astype(np.float64)
    small += gen.normal(0.0, float(noise_std), small.shape)
    gray = np.clip(np.rint(small), 0, 255).astype(np.uint8)
    return np.repeat(gray[:, :, None], 3, axis=2)


def _sample_board_poses(
    gen: np.random.Generator,
    m: int,
    size: np.ndarray,
    intrinsics: CameraIntrinsics,
    distance_m: tuple[float, float],
    tilt_deg: tuple[float, float],
) -> np.ndarray:
    """(m, 4, 4) candidate ``cam_from_board``: centre at a depth in ``distance_m`` behind a pixel in the
    image's middle 40 %, tilted by ``tilt_deg`` about an axis parallel to the image, any in-plane angle."""
    depth = gen.uniform(*distance_m, m)
    centre_px = gen.uniform(
        [0.3 * intrinsics.width, 0.3 * intrinsics.height], [0.7 * intrinsics.width, 0.7 * intrinsics.height], (m, 2)
    )
    centre = (
        np.column_stack(
            [
                (centre_px[:, 0] - intrinsics.cx) / intrinsics.fx,
                (centre_px[:, 1] - intrinsics.cy) / intrinsics.fy,
                np.ones(m),
            ]
        )
        * depth[:, None]
    )
    axis_angle = gen.uniform(-np.pi, np.pi, m)
    tilt = np.radians(gen.uniform(*tilt_deg, m))
    tilt_vec = np.column_stack([np.cos(axis_angle), np.sin(axis_angle), np.zeros(m)]) * tilt[:, None]
    spin = np.column_stack([np.zeros((m, 2)), gen.uniform(-np.pi, np.pi, m)])
    rot = se3.axis_angle_to_matrix(tilt_vec) @ se3.axis_angle_to_matrix(spin)
    trans = centre - np.einsum("nij,j->ni", rot, np.r_[size / 2, 0.0])
    return se3.make_transform(rot, trans)


def _fits_in_image(
    cam_from_board: np.ndarray, size: np.ndarray, intrinsics: CameraIntrinsics, margin_px: float
) -> np.ndarray:
    """(m,) bool: the board outline (``size`` (2,) metres) is in front and ``margin_px`` inside the image."""
    outline = np.array([[0, 0, 0], [size[0], 0, 0], [0, size[1], 0], [size[0], size[1], 0]], dtype=np.float64)
    corners = se3.transform_points(cam_from_board, outline)
    uv = corners[..., :2] / corners[..., 2:] * [intrinsics.fx, intrinsics.fy] + [intrinsics.cx, intrinsics.cy]
    return (
        (corners[..., 2] > 0).all(-1)
        & (uv >= margin_px).all((-1, -2))
        & (uv[..., 0] <= intrinsics.width - 1 - margin_px).all(-1)
        & (uv[..., 1] <= intrinsics.height - 1 - margin_px).all(-1)
    )


def simulate_views(
    board: BoardSpec,
    intrinsics: CameraIntrinsics,
    transform: Any,
    board_transform: Any,
    *,
    mode: HandEyeMode = "eye-to-hand",
    n_views: int = 15,
    rng: int | np.random.Generator = 0,
    distance_m: tuple[float, float] = (0.45, 0.65),
    tilt_deg: tuple[float, float] = (10.0, 35.0),
    margin_px: float = 15.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Robot and board poses of a simulated calibration session with a known answer.

    Board poses are drawn in front of the camera and kept when the whole board projects at least
    ``margin_px`` inside the image; the robot pose of each follows from the known transforms:
    ``base_from_tool = X C inv(Y)`` (eye-to-hand, X = ``base_from_cam``, Y = ``tool_from_board``)
    or ``Y inv(C) inv(X)`` (eye-in-hand, X = ``tool_from_cam``, Y = ``base_from_board``).

    Args:
        board, intrinsics: the board and the camera.
        transform: (4, 4) the X to recover.
        board_transform: (4, 4) the constant Y.
        mode: ``"eye-to-hand"`` or ``"eye-in-hand"``.
        n_views: how many views.
        rng: seed or Generator.
        distance_m: range of the board centre's depth.
        tilt_deg: range of the board's tilt away from facing the camera.
        margin_px: the board's outline must stay this far inside the image.

    Returns:
        base_from_tool (n_views, 4, 4) and cam_from_board (n_views, 4, 4).
    """
    x = check_rigid("transform", transform)
    y = check_rigid("board_transform", board_transform)
    gen = se3.as_generator(rng)
    size = np.array([board.cols, board.rows]) * board.square_m
    m = 20 * int(n_views)
    cam_from_board = _sample_board_poses(gen, m, size, intrinsics, distance_m, tilt_deg)
    keep = np.flatnonzero(_fits_in_image(cam_from_board, size, intrinsics, margin_px))[: int(n_views)]
    if keep.size < n_views:
        raise InputError(
            f"simulate_views: only {keep.size} of {m} sampled board poses fit in the image; "
            "use a smaller board or a larger distance_m"
        )
    cam_from_board = cam_from_board[keep]
    if mode == "eye-to-hand":
        base_from_tool = x[None] @ cam_from_board @ se3.invert(y)[None]
    elif mode == "eye-in-hand":
        base_from_tool = y[None] @ se3.invert(cam_from_board) @ se3.invert(x)[None]
    else:
        raise InputError(f"mode: expected 'eye-to-hand' or 'eye-in-hand', got {mode!r}")
    return base_from_tool, cam_from_board
