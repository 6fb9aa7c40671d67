"""Closed-form hand-eye calibration, AX = XB, by ``cv2.calibrateHandEye``.

Eye-to-hand (camera fixed, board on the tool) gives ``base_from_cam``; eye-in-hand (camera on the
tool, board fixed) gives ``tool_from_cam``. The residuals are the spread, over the views, of the
frame that must stay constant. Conventions and the 180° board ambiguity:
``docs/methods/calibration.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from posekit.errors import InputError
from posekit.geometry import se3
from posekit.geometry.calibration.board import _MM, BoardSpec
from posekit.types import check_rigid

__all__ = ["DEFAULT_METHOD", "HAND_EYE_METHODS", "MIN_VIEWS", "HandEyeMode", "HandEyeResult", "calibrate_hand_eye"]

HandEyeMode = Literal["eye-to-hand", "eye-in-hand"]

HAND_EYE_METHODS: dict[str, int] = {
    "TSAI": cv2.CALIB_HAND_EYE_TSAI,
    "PARK": cv2.CALIB_HAND_EYE_PARK,
    "HORAUD": cv2.CALIB_HAND_EYE_HORAUD,
    "ANDREFF": cv2.CALIB_HAND_EYE_ANDREFF,
    "DANIILIDIS": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
DEFAULT_METHOD = "PARK"
"""Park & Martin 1994: closed-form least-squares rotation on the Lie algebra of SO(3), then translation."""

MIN_VIEWS = 3  # two motions with non-parallel rotation axes (OpenCV's calibrateHandEye doc)


@dataclass(frozen=True)
class HandEyeResult:
    """The calibrated transform and how well the views agree with it.

    Attributes:
        mode: ``"eye-to-hand"`` or ``"eye-in-hand"``.
        method: the OpenCV method name (``TSAI``, ``PARK``, ...).
        transform: (4, 4) ``base_from_cam`` (eye-to-hand) or ``tool_from_cam`` (eye-in-hand), metres.
        board_transform: (4, 4) the mean of the frame that must stay constant: ``tool_from_board``
            (eye-to-hand) or ``base_from_board`` (eye-in-hand).
        residual_mm: (N,) per view, distance of that frame's origin from the mean, mm.
        residual_deg: (N,) per view, rotation of that frame from the mean, degrees.
        reprojection_px: (N,) RMS corner reprojection error per view, px: of the view's own PnP
            pose, or (after ``refine_hand_eye``) of the pose predicted from the robot pose.
        names: (N,) the views (image file names).
        flipped: (N,) views whose corner order was turned by 180° (symmetric chessboards).
    """

    mode: HandEyeMode
    method: str
    transform: np.ndarray
    board_transform: np.ndarray
    residual_mm: np.ndarray
    residual_deg: np.ndarray
    reprojection_px: np.ndarray | None = None
    names: tuple[str, ...] = ()
    flipped: tuple[str, ...] = ()

    @property
    def transform_name(self) -> str:
        return "base_from_cam" if self.mode == "eye-to-hand" else "tool_from_cam"

    @property
    def board_transform_name(self) -> str:
        return "tool_from_board" if self.mode == "eye-to-hand" else "base_from_board"

    def summary(self) -> dict[str, float]:
        """RMS and max of the residuals (mm, degrees) and the mean reprojection error (px)."""
        out = {
            "rms_mm": float(np.sqrt(np.mean(self.residual_mm**2))),
            "max_mm": float(self.residual_mm.max()),
            "rms_deg": float(np.sqrt(np.mean(self.residual_deg**2))),
            "max_deg": float(self.residual_deg.max()),
        }
        if self.reprojection_px is not None:
            out["reprojection_rms_px"] = float(np.sqrt(np.mean(self.reprojection_px**2)))
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON content (see ``write_calibration_json``)."""
        views = []
        for k, name in enumerate(self.names or [str(i) for i in range(len(self.residual_mm))]):
            view: dict[str, Any] = {
                "image": name,
                "residual_mm": round(float(self.residual_mm[k]), 6),
                "residual_deg": round(float(self.residual_deg[k]), 6),
            }
            if self.reprojection_px is not None:
                view["reprojection_px"] = round(float(self.reprojection_px[k]), 6)
            views.append(view)
        return {
            "transform": self.transform_name,
            self.transform_name: self.transform.tolist(),
            "units": "m",
            "mode": self.mode,
            "method": self.method,
            self.board_transform_name: self.board_transform.tolist(),
            "residuals": {**self.summary(), "what": f"spread of {self.board_transform_name} over the views"},
            "views": views,
            "flipped_views": list(self.flipped),
        }


def _stack_poses(name: str, value: Any) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise InputError(f"{name}: expected shape (N, 4, 4), got {arr.shape}")
    for k in range(arr.shape[0]):
        check_rigid(f"{name}[{k}]", arr[k])
    return arr


def _mean_pose(poses: np.ndarray) -> np.ndarray:
    """(4, 4) chordal mean of (N, 4, 4) rigid transforms (mean translation, projected mean rotation)."""
    return se3.make_transform(se3.project_to_rotation(poses[:, :3, :3].mean(axis=0)), poses[:, :3, 3].mean(axis=0))


def _constant_frame(
    mode: HandEyeMode, transform: np.ndarray, robot: np.ndarray, boards: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frame that must stay constant, from each view: its mean (4, 4) and per-view spread (mm, °)."""
    if mode == "eye-to-hand":  # transform = base_from_cam: tool_from_board_j = inv(A_j) X C_j
        constant = se3.invert(robot) @ transform[None] @ boards
    else:  # transform = tool_from_cam: base_from_board_j = A_j X C_j
        constant = robot @ transform[None] @ boards
    mean = _mean_pose(constant)
    residual_mm = np.linalg.norm(constant[:, :3, 3] - mean[:3, 3], axis=-1) * _MM
    residual_deg = np.atleast_1d(se3.rotation_angle_deg(constant[:, :3, :3], mean[None, :3, :3]))
    return mean, residual_mm, residual_deg


def _screw_invariants(rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) rotation angle (rad) and (N,) pitch (translation along the axis, m) of rigid motions."""
    rotvec = se3.matrix_to_axis_angle(rel[:, :3, :3])
    angle = np.linalg.norm(rotvec, axis=-1)
    axis = rotvec / np.maximum(angle, 1e-12)[:, None]
    pitch = np.where(angle > 1e-6, np.einsum("ni,ni->n", axis, rel[:, :3, 3]), 0.0)
    return angle, pitch


def _board_motion(cam_from_board: np.ndarray, mode: HandEyeMode) -> np.ndarray:
    """Board motions relative to view 0, conjugate to the robot's ``inv(A_0) A_j``."""
    c0 = cam_from_board[0]
    if mode == "eye-to-hand":
        return se3.invert(c0)[None] @ cam_from_board
    return c0[None] @ se3.invert(cam_from_board)


def _resolve_flips(
    base_from_tool: np.ndarray, cam_from_board: np.ndarray, board: BoardSpec, mode: HandEyeMode
) -> np.ndarray:
    """(N,) bool: views whose board frame is turned by 180° against view 0 (symmetric chessboards).

    Hand-eye motions are conjugate, so the robot motion ``inv(A_0) A_j`` and the board motion
    have the same rotation angle and pitch; a turned board frame changes both.
    """
    robot = se3.invert(base_from_tool[0])[None] @ base_from_tool
    angle_r, pitch_r = _screw_invariants(robot)
    flip = board.flip_transform()
    turned = cam_from_board @ flip[None]
    costs = []
    for candidate in (cam_from_board, turned):
        with_ref = candidate.copy()
        with_ref[0] = cam_from_board[0]
        angle_b, pitch_b = _screw_invariants(_board_motion(with_ref, mode))
        costs.append(np.degrees(np.abs(angle_b - angle_r)) + np.abs(pitch_b - pitch_r) * _MM)  # 1° ~ 1 mm
    out = costs[1] < costs[0]
    out[0] = False
    return out


def _check_motion(base_from_tool: np.ndarray, names: Sequence[str]) -> None:
    rel = se3.invert(base_from_tool[0])[None] @ base_from_tool
    rotvec = se3.matrix_to_axis_angle(rel[:, :3, :3])
    angle = np.linalg.norm(rotvec, axis=-1)
    moving = angle > math.radians(2.0)
    if moving.sum() < 2:
        raise InputError(
            f"robot poses: only {int(moving.sum())} of the views {list(names)[:6]} rotate the tool by more than 2° "
            f"from the first; hand-eye calibration needs rotations about at least two different axes"
        )
    axes = rotvec[moving] / angle[moving][:, None]
    sv = np.linalg.svd(axes, compute_uv=False)
    if sv[1] < 0.05 * sv[0]:
        raise InputError(
            "robot poses: every view rotates the tool about the same axis; hand-eye calibration needs rotations "
            "about at least two different axes (tilt the board/camera in other directions too)"
        )


def _checked_views(
    base_from_tool: Any, cam_from_board: Any, mode: str, method: str, names: Sequence[str] | None
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...], str]:
    """Validated robot poses (N, 4, 4), board poses (N, 4, 4), view names (N,) and the method key."""
    if mode not in ("eye-to-hand", "eye-in-hand"):
        raise InputError(f"mode: expected 'eye-to-hand' or 'eye-in-hand', got {mode!r}")
    key = str(method).upper()
    if key not in HAND_EYE_METHODS:
        raise InputError(f"method: unknown hand-eye method {method!r} (expected one of {', '.join(HAND_EYE_METHODS)})")
    robot = _stack_poses("base_from_tool", base_from_tool)
    boards = _stack_poses("cam_from_board", cam_from_board)
    if robot.shape[0] != boards.shape[0]:
        raise InputError(
            f"base_from_tool, cam_from_board: {robot.shape[0]} robot poses but {boards.shape[0]} board poses"
        )
    n = robot.shape[0]
    view_names = tuple(names) if names is not None else tuple(str(i) for i in range(n))
    if len(view_names) != n:
        raise InputError(f"names: expected {n} names, got {len(view_names)}")
    if n < MIN_VIEWS:
        raise InputError(f"hand-eye calibration needs at least {MIN_VIEWS} views, got {n}: {list(view_names)}")
    _check_motion(robot, view_names)
    return robot, boards, view_names, key


def _solve_ax_xb(
    robot: np.ndarray, boards: np.ndarray, mode: HandEyeMode, key: str, view_names: Sequence[str]
) -> np.ndarray:
    """(4, 4) X from ``cv2.calibrateHandEye``: robot (N, 4, 4) ``base_from_tool``, boards (N, 4, 4)."""
    gripper_to_base = se3.invert(robot) if mode == "eye-to-hand" else robot
    rot, trans = cv2.calibrateHandEye(
        list(gripper_to_base[:, :3, :3]),
        list(gripper_to_base[:, :3, 3:4]),
        list(boards[:, :3, :3]),
        list(boards[:, :3, 3:4]),
        method=HAND_EYE_METHODS[key],
    )
    if rot is None or not np.all(np.isfinite(rot)) or not np.all(np.isfinite(trans)):
        raise InputError(f"hand-eye calibration ({key}) failed on views {list(view_names)}")
    return se3.make_transform(se3.project_to_rotation(np.asarray(rot)), np.asarray(trans).reshape(3))


def calibrate_hand_eye(
    base_from_tool: Any,
    cam_from_board: Any,
    *,
    mode: HandEyeMode = "eye-to-hand",
    method: str = DEFAULT_METHOD,
    names: Sequence[str] | None = None,
    reprojection_px: Any = None,
    board: BoardSpec | None = None,
) -> HandEyeResult:
    """Solve AX = XB with ``cv2.calibrateHandEye`` (conventions in ``docs/methods/calibration.md``).

    Args:
        base_from_tool: (N, 4, 4) robot poses (the tool in the base frame), metres.
        cam_from_board: (N, 4, 4) board poses in the camera, metres, one per robot pose.
        mode: ``"eye-to-hand"`` (camera fixed, board on the tool) → ``base_from_cam``;
            ``"eye-in-hand"`` (camera on the tool, board fixed) → ``tool_from_cam``.
        method: one of :data:`HAND_EYE_METHODS` (default :data:`DEFAULT_METHOD`).
        names: (N,) view names for messages and the report.
        reprojection_px: (N,) per-view PnP errors to carry into the result.
        board: the board; a symmetric chessboard's 180° corner-order flips are then resolved.

    Returns:
        The :class:`HandEyeResult`.

    Raises:
        InputError: fewer than 3 views, mismatched counts, a bad transform, an unknown mode or
            method, or robot rotations about a single axis.
    """
    robot, boards, view_names, key = _checked_views(base_from_tool, cam_from_board, mode, method, names)
    n = robot.shape[0]
    flipped = np.zeros(n, bool)
    if board is not None and board.symmetric:
        flipped = _resolve_flips(robot, boards, board, mode)
        boards = np.where(flipped[:, None, None], boards @ board.flip_transform()[None], boards)
    transform = _solve_ax_xb(robot, boards, mode, key, view_names)
    mean, residual_mm, residual_deg = _constant_frame(mode, transform, robot, boards)
    reproj = None if reprojection_px is None else np.asarray(reprojection_px, dtype=np.float64).reshape(n)
    return HandEyeResult(
        mode=mode,
        method=key,
        transform=transform,
        board_transform=mean,
        residual_mm=residual_mm,
        residual_deg=residual_deg,
        reprojection_px=reproj,
        names=view_names,
        flipped=tuple(nm for nm, f in zip(view_names, flipped, strict=True) if f),
    )
