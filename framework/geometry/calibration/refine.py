"""Joint refinement of a hand-eye result on the corner reprojection error of all views.

The calibrated transform and the constant board transform are adjusted together so that the
``cam_from_board`` each robot pose predicts reprojects that view's corners
(``scipy.optimize.least_squares``, Huber loss with a 1 px scale).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import cv2
import numpy as np

from posekit.errors import InputError
from posekit.geometry import se3
from posekit.geometry.calibration.board import BoardObservation, BoardSpec, _dist
from posekit.geometry.calibration.hand_eye import HandEyeResult, _constant_frame, _stack_poses
from posekit.types import CameraIntrinsics

__all__ = ["refine_hand_eye"]


def _pose_from_vec(vec: np.ndarray) -> np.ndarray:
    return se3.make_transform(se3.axis_angle_to_matrix(vec[:3]), vec[3:])


def _vec_from_pose(pose: np.ndarray) -> np.ndarray:
    return np.concatenate([se3.matrix_to_axis_angle(pose[:3, :3]), pose[:3, 3]])


def _unflip(
    result: HandEyeResult,
    boards: np.ndarray,
    observations: Sequence[BoardObservation],
    board: BoardSpec | None,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Board poses (N, 4, 4) and corners [(M_j, 3)] in the board frame the result was solved in."""
    if result.flipped and board is None:
        raise InputError("refine_hand_eye: board: needed to undo the flipped views " + ", ".join(result.flipped))
    flipped = np.array([name in set(result.flipped) for name in result.names])
    flip = np.eye(4) if board is None else board.flip_transform()
    boards = np.where(flipped[:, None, None], boards @ flip[None], boards)
    # a flipped view's corners in the turned board frame (the flip is its own inverse)
    board_pts = [
        se3.transform_points(flip, o.board_points) if f else o.board_points
        for o, f in zip(observations, flipped, strict=True)
    ]
    return boards, board_pts


def _per_view_rms(residuals: np.ndarray, board_pts: Sequence[np.ndarray]) -> np.ndarray:
    """(N,) RMS reprojection error per view from the stacked (2 M,) residual vector."""
    err2 = np.sum(residuals.reshape(-1, 2) ** 2, axis=-1)
    starts = np.cumsum([0] + [len(p) for p in board_pts])[:-1]
    return np.sqrt(np.add.reduceat(err2, starts) / np.array([len(p) for p in board_pts]))


def refine_hand_eye(
    result: HandEyeResult,
    base_from_tool: Any,
    cam_from_board: Any,
    observations: Sequence[BoardObservation],
    intrinsics: CameraIntrinsics,
    board: BoardSpec | None = None,
) -> HandEyeResult:
    """Refine a hand-eye result by minimising the corner reprojection error of all views jointly.

    Args:
        result: a ``calibrate_hand_eye`` result.
        base_from_tool: (N, 4, 4) the robot poses it was computed from.
        cam_from_board: (N, 4, 4) the per-view PnP poses it was computed from (before any flip).
        observations: (N,) the corners of each view.
        intrinsics: the camera.
        board: the board (needed when ``result.flipped`` is not empty).

    Returns:
        A new result: ``method`` suffixed ``+LM``, the refined transforms, the residuals of the
        constant frame recomputed with the refined transform, and the per-view reprojection errors.
    """
    from scipy.optimize import least_squares

    robot = _stack_poses("base_from_tool", base_from_tool)
    boards = _stack_poses("cam_from_board", cam_from_board)
    n = robot.shape[0]
    if not (boards.shape[0] == len(observations) == len(result.names) == n):
        raise InputError(
            f"refine_hand_eye: {n} robot poses, {boards.shape[0]} board poses, {len(observations)} observations "
            f"and {len(result.names)} views"
        )
    boards, board_pts = _unflip(result, boards, observations, board)
    image_pts = np.concatenate([o.image_points for o in observations])
    K, dist = intrinsics.K, _dist(intrinsics)
    # eye-to-hand: cam_from_board_j = inv(base_from_cam) A_j tool_from_board
    # eye-in-hand: cam_from_board_j = inv(tool_from_cam) inv(A_j) base_from_board
    middle = robot if result.mode == "eye-to-hand" else se3.invert(robot)

    def residuals(x: np.ndarray) -> np.ndarray:
        poses = se3.invert(_pose_from_vec(x[:6]))[None] @ middle @ _pose_from_vec(x[6:])[None]
        proj = [
            cv2.projectPoints(pts, cv2.Rodrigues(p[:3, :3])[0], p[:3, 3], K, dist)[0].reshape(-1, 2)
            for p, pts in zip(poses, board_pts, strict=True)
        ]
        return (np.concatenate(proj) - image_pts).ravel()

    x0 = np.concatenate([_vec_from_pose(result.transform), _vec_from_pose(result.board_transform)])
    sol = least_squares(residuals, x0, loss="huber", f_scale=1.0, x_scale="jac")
    transform = _pose_from_vec(sol.x[:6])
    reproj = _per_view_rms(residuals(sol.x), board_pts)
    _, residual_mm, residual_deg = _constant_frame(result.mode, transform, robot, boards)
    return replace(
        result,
        method=f"{result.method}+LM",
        transform=transform,
        board_transform=_pose_from_vec(sol.x[6:]),
        residual_mm=residual_mm,
        residual_deg=residual_deg,
        reprojection_px=reproj,
    )
