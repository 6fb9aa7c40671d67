"""Planar calibration boards (chessboard, ChArUco): their geometry, detection and PnP pose.

The board frame has its origin at the outer top-left corner, x along the columns, y along the
rows, z into the board (OpenCV's ChArUco convention); sizes count squares. Detection is
``cv2.findChessboardCorners`` + ``cv2.cornerSubPix`` or ``cv2.aruco.CharucoDetector``; the pose
is ``cv2.solvePnP`` (IPPE) refined by Levenberg–Marquardt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from posekit.errors import InputError
from posekit.geometry import se3
from posekit.types import CameraIntrinsics

__all__ = ["BoardKind", "BoardObservation", "BoardSpec", "board_pose", "detect_board"]

BoardKind = Literal["chessboard", "charuco"]
_MM = 1000.0


@dataclass(frozen=True)
class BoardSpec:
    """A planar calibration board.

    Attributes:
        kind: ``"chessboard"`` or ``"charuco"``.
        cols, rows: squares along the board's x and y (the paper's plate: 7 × 5).
        square_m: side of a square in metres (the paper's: 0.025).
        marker_m: ArUco marker side in metres (ChArUco only; < ``square_m``).
        dictionary: ArUco dictionary name, e.g. ``DICT_5X5_100`` (ChArUco only).
    """

    kind: BoardKind
    cols: int
    rows: int
    square_m: float
    marker_m: float | None = None
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        if self.kind not in ("chessboard", "charuco"):
            raise InputError(f"board.kind: expected 'chessboard' or 'charuco', got {self.kind!r}")
        for name in ("cols", "rows"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 3:
                raise InputError(f"board.{name}: expected an integer ≥ 3 squares, got {value!r}")
        if self.kind == "chessboard" and self.cols == self.rows:
            # OpenCV's corner order then turns by 90° between views, which no robot motion can resolve
            raise InputError(
                f"board.cols, board.rows: a square {self.cols}×{self.rows} chessboard's corner order is ambiguous "
                "by 90°; use a board with cols ≠ rows (the paper's plate is 7×5) or a ChArUco board"
            )
        if not (isinstance(self.square_m, (int, float)) and math.isfinite(self.square_m) and self.square_m > 0):
            raise InputError(f"board.square_m: expected a length > 0 m, got {self.square_m!r}")
        if self.kind == "charuco":
            self._check_charuco()

    def _check_charuco(self) -> None:
        marker = self.marker_m
        if marker is None or not (math.isfinite(marker) and 0 < marker < self.square_m):
            raise InputError(
                f"board.marker_m: a ChArUco board needs a marker side in (0, square = {self.square_m:g}) m, "
                f"got {marker!r}"
            )
        dict_id = getattr(cv2.aruco, self.dictionary, None) if self.dictionary.startswith("DICT_") else None
        if not isinstance(dict_id, int):
            raise InputError(f"board.dictionary: unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_5X5_100)")
        n_markers = (self.cols * self.rows) // 2
        size = cv2.aruco.getPredefinedDictionary(dict_id).bytesList.shape[0]
        if n_markers > size:
            raise InputError(
                f"board.dictionary: {self.dictionary} has {size} markers but a {self.cols}×{self.rows} "
                f"ChArUco board needs {n_markers}"
            )

    @classmethod
    def parse(
        cls,
        kind: str,
        size: str,
        square_mm: float,
        marker_mm: float | None = None,
        dictionary: str = "DICT_5X5_100",
    ) -> BoardSpec:
        """From command-line style values: ``size`` is ``"COLSxROWS"`` in squares, lengths in mm."""
        parts = size.lower().replace("×", "x").split("x")
        if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
            raise InputError(f"--board-size: expected COLSxROWS in squares, e.g. 7x5, got {size!r}")
        cols, rows = (int(p) for p in parts)
        marker_m = None if marker_mm is None else float(marker_mm) / _MM
        return cls(kind, cols, rows, float(square_mm) / _MM, marker_m, dictionary)  # type: ignore[arg-type]

    @property
    def inner_corners(self) -> tuple[int, int]:
        """(cols - 1, rows - 1): the chessboard corners OpenCV finds."""
        return self.cols - 1, self.rows - 1

    @property
    def symmetric(self) -> bool:
        """True when a chessboard looks the same turned by 180° (cols + rows even)."""
        return self.kind == "chessboard" and (self.cols + self.rows) % 2 == 0

    def corner_points(self) -> np.ndarray:
        """(M, 3) the inner corners in the board frame, metres, x fastest (OpenCV's order)."""
        nx, ny = self.inner_corners
        i, j = np.meshgrid(np.arange(1, nx + 1), np.arange(1, ny + 1))
        return np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], axis=-1) * self.square_m

    def charuco_board(self) -> Any:
        """The ``cv2.aruco.CharucoBoard`` (ChArUco only)."""
        if self.kind != "charuco":
            raise InputError(f"board.kind: {self.kind!r} has no ChArUco board")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, float(self.marker_m or 0.0), dictionary)

    def flip_transform(self) -> np.ndarray:
        """(4, 4) ``board_from_board_turned``: 180° about the board's z through its centre."""
        out = np.diag([-1.0, -1.0, 1.0, 1.0])
        out[:2, 3] = [self.cols * self.square_m, self.rows * self.square_m]
        return out

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "kind": self.kind,
            "cols": self.cols,
            "rows": self.rows,
            "square_mm": self.square_m * _MM,
        }
        if self.kind == "charuco":
            out.update(marker_mm=float(self.marker_m or 0.0) * _MM, dictionary=self.dictionary)
        return out


@dataclass(frozen=True)
class BoardObservation:
    """Board corners found in one image.

    Attributes:
        image_points: (M, 2) pixel coordinates.
        board_points: (M, 3) the same corners in the board frame, metres.
        ids: (M,) corner ids (ChArUco), or None (chessboard: all corners, in order).
    """

    image_points: np.ndarray
    board_points: np.ndarray
    ids: np.ndarray | None = None


def _gray(image: Any, name: str) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY if img.shape[2] == 3 else cv2.COLOR_RGBA2GRAY)
    if img.ndim != 2 or img.size == 0:
        raise InputError(f"{name}: expected an (H, W) or (H, W, 3) image, got shape {img.shape}")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise InputError(f"{name}: expected an 8-bit image, got {img.dtype}")
    return np.ascontiguousarray(img)


def _detect_chessboard(gray: np.ndarray, board: BoardSpec) -> BoardObservation | None:
    """Every inner corner of a chessboard, refined to sub-pixel accuracy, or None."""
    # adaptive threshold only: CALIB_CB_NORMALIZE_IMAGE (histogram equalisation) amplifies the
    # background noise and makes a miss (a wrong --board-size) cost seconds instead of ~0.1 s
    found, corners = cv2.findChessboardCorners(gray, board.inner_corners, flags=cv2.CALIB_CB_ADAPTIVE_THRESH)
    if not found or corners is None:
        return None
    pts = corners.reshape(-1, 2).astype(np.float32)
    nx, _ = board.inner_corners
    grid = pts.reshape(-1, nx, 2)
    spacing = float(np.median(np.linalg.norm(np.diff(grid, axis=1), axis=-1)))
    half = int(np.clip(0.3 * spacing, 2, 10))  # the search window must stay inside one square
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
    refined = cv2.cornerSubPix(gray, pts.reshape(-1, 1, 2), (half, half), (-1, -1), criteria)
    return BoardObservation(refined.reshape(-1, 2).astype(np.float64), board.corner_points())


def _detect_charuco(gray: np.ndarray, board: BoardSpec) -> BoardObservation | None:
    """At least 6 non-collinear ChArUco corners with their ids, or None."""
    cboard = board.charuco_board()
    detector = cv2.aruco.CharucoDetector(cboard)
    corners, ids, _, _ = detector.detectBoard(gray)
    if corners is None or ids is None or len(ids) < 6:
        return None
    ids = ids.reshape(-1).astype(np.int64)
    if cboard.checkCharucoCornersCollinear(ids.reshape(-1, 1).astype(np.int32)):
        return None
    obj = np.asarray(cboard.getChessboardCorners(), dtype=np.float64)[ids]
    return BoardObservation(corners.reshape(-1, 2).astype(np.float64), obj, ids)


def detect_board(image: Any, board: BoardSpec, *, name: str = "image") -> BoardObservation | None:
    """Find the board's corners in an image, to sub-pixel accuracy.

    Args:
        image: (H, W) grey or (H, W, 3) RGB uint8.
        board: the board.
        name: used in error messages (the file name).

    Returns:
        The observation, or None when the board (a chessboard's every corner, or at least 6
        non-collinear ChArUco corners) is not found.
    """
    gray = _gray(image, name)
    if board.kind == "chessboard":
        return _detect_chessboard(gray, board)
    return _detect_charuco(gray, board)


def _dist(intrinsics: CameraIntrinsics) -> np.ndarray:
    return np.zeros(5) if intrinsics.distortion is None else np.asarray(intrinsics.distortion, dtype=np.float64)


def board_pose(obs: BoardObservation, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, float]:
    """``cam_from_board`` from one observation: ``cv2.solvePnP`` (IPPE, planar), then LM refinement.

    Args:
        obs: corners found by :func:`detect_board`.
        intrinsics: the camera (with its distortion, if any).

    Returns:
        cam_from_board (4, 4) metres, and the RMS reprojection error in pixels.

    Raises:
        InputError: fewer than 4 corners, or PnP failed.
    """
    if obs.image_points.shape[0] < 4:
        raise InputError(f"board_pose: need ≥ 4 corners, got {obs.image_points.shape[0]}")
    K, dist = intrinsics.K, _dist(intrinsics)
    obj, img = obs.board_points.astype(np.float64), obs.image_points.astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise InputError("board_pose: solvePnP failed")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=-1))))
    return se3.make_transform(cv2.Rodrigues(rvec)[0], tvec.reshape(3)), rms
