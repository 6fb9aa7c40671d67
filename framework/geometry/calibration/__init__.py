"""Camera–robot (hand-eye) calibration from images of a chessboard or ChArUco board.

Paper 002 §3.1 calibrates a fixed camera against the robot with a 7 × 5 plate of 25 mm squares
and two pixel-to-mm ratios (eqs. 5–6); posekit solves the full 6-DoF transform instead: board
detection and PnP (:mod:`.board`), AX = XB (:mod:`.hand_eye`), joint reprojection refinement
(:mod:`.refine`), file I/O (:mod:`.files`) and synthetic sessions (:mod:`.simulate`). Conventions
and rationale: ``docs/methods/calibration.md``.
"""

from __future__ import annotations

from posekit.geometry.calibration.board import (
    BoardKind,
    BoardObservation,
    BoardSpec,
    board_pose,
    detect_board,
)
from posekit.geometry.calibration.files import (
    IMAGE_SUFFIXES,
    JOINT_COLUMNS,
    POSE_COLUMNS,
    list_images,
    read_extrinsics_json,
    read_intrinsics,
    read_robot_poses,
    write_calibration_json,
)
from posekit.geometry.calibration.hand_eye import (
    DEFAULT_METHOD,
    HAND_EYE_METHODS,
    MIN_VIEWS,
    HandEyeMode,
    HandEyeResult,
    calibrate_hand_eye,
)
from posekit.geometry.calibration.refine import refine_hand_eye
from posekit.geometry.calibration.session import calibrate_from_images, read_gray
from posekit.geometry.calibration.simulate import render_board_image, simulate_views

__all__ = [
    "DEFAULT_METHOD",
    "HAND_EYE_METHODS",
    "IMAGE_SUFFIXES",
    "JOINT_COLUMNS",
    "MIN_VIEWS",
    "POSE_COLUMNS",
    "BoardKind",
    "BoardObservation",
    "BoardSpec",
    "HandEyeMode",
    "HandEyeResult",
    "board_pose",
    "calibrate_from_images",
    "calibrate_hand_eye",
    "detect_board",
    "list_images",
    "read_extrinsics_json",
    "read_gray",
    "read_intrinsics",
    "read_robot_poses",
    "refine_hand_eye",
    "render_board_image",
    "simulate_views",
    "write_calibration_json",
]
