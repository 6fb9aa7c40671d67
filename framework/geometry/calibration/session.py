"""A whole calibration session from files: detect the board per image, PnP, hand-eye, refine."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from posekit.errors import DatasetError, InputError
from posekit.geometry.calibration.board import BoardObservation, BoardSpec, board_pose, detect_board
from posekit.geometry.calibration.hand_eye import (
    DEFAULT_METHOD,
    MIN_VIEWS,
    HandEyeMode,
    HandEyeResult,
    calibrate_hand_eye,
)
from posekit.geometry.calibration.refine import refine_hand_eye
from posekit.types import CameraIntrinsics

__all__ = ["calibrate_from_images", "read_gray"]


def _match_poses(images: Sequence[Path], robot_poses: Mapping[str, np.ndarray], poses_path: str) -> list[np.ndarray]:
    by_stem = {Path(k).stem: k for k in robot_poses}
    used, out = set(), []
    for img in images:
        key = img.name if img.name in robot_poses else by_stem.get(img.stem)
        if key is None:
            raise DatasetError(
                f"no robot pose for image {img.name} (the file has poses for {sorted(robot_poses)[:5]}...)",
                path=poses_path, field=img.name,
            )  # fmt: skip
        used.add(key)
        out.append(robot_poses[key])
    extra = sorted(set(robot_poses) - used)
    if extra:
        raise DatasetError(
            f"{len(robot_poses)} robot poses but {len(images)} images: no image for {extra[:8]}", path=poses_path
        )
    return out


def _observe(path: Path, board: BoardSpec, intrinsics: CameraIntrinsics) -> BoardObservation | None:
    """The board's corners in one image file, or None when it is not found."""
    return detect_board(read_gray(path, intrinsics), board, name=path.name)


def read_gray(path: Path, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(H, W) uint8 grey image of ``path``, checked against the camera's size.

    Raises:
        DatasetError: unreadable, or another size than ``intrinsics`` (the file named).
    """
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise DatasetError("cannot read the image", path=str(path))
    if image.shape != (intrinsics.height, intrinsics.width):
        raise DatasetError(
            f"image is {image.shape[1]}×{image.shape[0]} but the intrinsics are for "
            f"{intrinsics.width}×{intrinsics.height}",
            path=str(path),
        )
    return image


def calibrate_from_images(
    images: Sequence[str | os.PathLike[str]],
    robot_poses: Mapping[str, np.ndarray],
    board: BoardSpec,
    intrinsics: CameraIntrinsics,
    *,
    mode: HandEyeMode = "eye-to-hand",
    method: str = DEFAULT_METHOD,
    refine: bool = True,
    skip_undetected: bool = False,
    poses_path: str = "robot poses",
) -> tuple[HandEyeResult, list[str]]:
    """The whole calibration: detect the board in each image, PnP, hand-eye, then (optionally) refine.

    Args:
        images: (N,) image files, one per robot pose (matched by file name or stem).
        robot_poses: image name -> (4, 4) ``base_from_tool`` (``read_robot_poses``).
        board: the board.
        intrinsics: the camera (its size must match the images).
        mode, method: see ``calibrate_hand_eye``.
        refine: also run ``refine_hand_eye`` (joint reprojection error; recommended).
        skip_undetected: drop images where the board is not found instead of failing.
        poses_path: the robot poses file, for messages.

    Returns:
        The result, and the names of the images skipped.

    Raises:
        DatasetError: an unreadable image, a wrong image size, the board not found (without
            ``skip_undetected``), or images and poses that do not match (each names the file).
        InputError: fewer than 3 usable views, or degenerate robot motion.
    """
    paths = [Path(p) for p in images]
    poses = _match_poses(paths, robot_poses, poses_path)
    kept_poses, cam_from_board, observations, reproj, names, skipped = [], [], [], [], [], []
    for path, pose in zip(paths, poses, strict=True):
        obs = _observe(path, board, intrinsics)
        if obs is None:
            if skip_undetected:
                skipped.append(path.name)
                continue
            what = f"{board.cols}×{board.rows} {board.kind}"
            raise DatasetError(
                f"{what} not found in the image (check --board, --board-size, which counts squares, and --dictionary; "
                f"or pass --skip-undetected)",
                path=str(path),
            )
        pose_cb, rms = board_pose(obs, intrinsics)
        kept_poses.append(pose)
        cam_from_board.append(pose_cb)
        observations.append(obs)
        reproj.append(rms)
        names.append(path.name)
    if len(names) < MIN_VIEWS:
        raise InputError(
            f"hand-eye calibration needs at least {MIN_VIEWS} views with the board found, got {len(names)}"
            + (f" (skipped: {skipped})" if skipped else "")
        )
    robot, boards = np.array(kept_poses), np.array(cam_from_board)
    result = calibrate_hand_eye(
        robot, boards, mode=mode, method=method, names=names, reprojection_px=reproj, board=board
    )
    if refine:
        result = refine_hand_eye(result, robot, boards, observations, intrinsics, board)
    return result, skipped
