"""Square crops around a detection's box, for the second keypoint pass at full resolution.

A first-pass model sees the whole frame letterboxed to its input (a 1280×720 frame shrinks to
480 px), which limits how finely it places corners. The second pass cuts, from the full frame, a
square centred on each detected box whose side is the box's longest side divided by ``fill``,
resizes it to the crop model's input, and maps that model's keypoints back to frame pixels.

Coordinates follow posekit: boxes are pixel-edge bounds, keypoints pixel centres at integers. A
crop is the affine ``x_crop = k · x + t`` (the same k on both axes) of those pixel centres.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from posekit.errors import InputError
from posekit.geometry.keypoints import relabel_by_winding
from posekit.lazy import lazy_module
from posekit.metrics.detection import box_iou

cv2 = lazy_module("cv2")

__all__ = [
    "box_to_crop", "crop_affine", "crop_fill_mid", "crop_image", "crop_side_px", "from_crop", "refine_keypoints",
    "to_crop", "unrotate",
]  # fmt: skip

PAD_VALUE = 114  # grey outside the frame, the letterbox grey of the YOLOv8 layout


def crop_fill_mid(fill_range: tuple[float, float]) -> float:
    """The fill to cut crops with at inference for a model trained on ``fill_range`` (low, high): its middle."""
    return 0.5 * (float(fill_range[0]) + float(fill_range[1]))


def crop_side_px(box_xyxy: np.ndarray, fill: float) -> float:
    """Side (frame px) of the square crop of ``box_xyxy`` (4,) whose longest side is ``fill`` of it."""
    box = np.asarray(box_xyxy, dtype=np.float64)
    longest = max(float(box[2] - box[0]), float(box[3] - box[1]), 1.0)
    return longest / fill


def crop_affine(box_xyxy: np.ndarray, size: int, fill: float) -> np.ndarray:
    """(2, 3) float64 affine from frame to crop pixel centres: a ``size`` px square centred on the
    box, in which the box's longest side is ``fill`` of the side."""
    if not 0.0 < fill <= 1.0 or size < 1:
        raise InputError(f"crop: expected 0 < fill ≤ 1 and size ≥ 1, got fill = {fill}, size = {size}")
    box = np.asarray(box_xyxy, dtype=np.float64).reshape(4)
    side = crop_side_px(box, fill)
    k = size / side
    centre = 0.5 * (box[:2] + box[2:])  # pixel edges
    t = k * (0.5 - centre + 0.5 * side) - 0.5  # edge e = x + 0.5 maps to (e − (c − side/2)) · k
    return np.array([[k, 0.0, t[0]], [0.0, k, t[1]]])


def to_crop(points_xy: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """Points ``(..., 2)`` from frame to crop pixels."""
    pts = np.asarray(points_xy, dtype=np.float64)
    return pts * affine[[0, 1], [0, 1]] + affine[:, 2]


def from_crop(points_xy: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """Points ``(..., 2)`` from crop back to frame pixels (the inverse of :func:`to_crop`)."""
    pts = np.asarray(points_xy, dtype=np.float64)
    return (pts - affine[:, 2]) / affine[[0, 1], [0, 1]]


def box_to_crop(boxes_xyxy: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """Boxes ``(..., 4)`` (pixel edges) from frame to crop: an edge ``e = x + 0.5`` maps as its pixel centre."""
    b = np.asarray(boxes_xyxy, dtype=np.float64)
    k = np.tile(affine[[0, 1], [0, 1]], 2)
    t = np.tile(affine[:, 2], 2)
    return b * k + t + 0.5 * (1.0 - k)


def crop_image(rgb: np.ndarray, affine: np.ndarray, size: int, pad_value: int = PAD_VALUE) -> np.ndarray:
    """The ``size``×``size`` crop of ``rgb: (H, W, 3)`` uint8 under ``affine`` (bilinear; grey outside
    the frame). Only the frame region under the crop is touched; when the crop shrinks the frame,
    that region is low-passed first (σ = 0.5 √(1/k² − 1) px) so that it does not alias."""
    h, w = rgb.shape[:2]
    k = float(affine[0, 0])
    lo = np.floor(from_crop(np.array([-0.5, -0.5]), affine)).astype(int) - 2
    hi = np.ceil(from_crop(np.array([size - 0.5, size - 0.5]), affine)).astype(int) + 3
    x0, y0 = max(0, int(lo[0])), max(0, int(lo[1]))
    x1, y1 = min(w, int(hi[0])), min(h, int(hi[1]))
    if x1 <= x0 or y1 <= y0:  # the crop lies outside the frame
        return np.full((size, size, 3), pad_value, dtype=np.uint8)
    region = rgb[y0:y1, x0:x1]
    if k < 1.0:
        region = cv2.GaussianBlur(region, (0, 0), 0.5 * math.sqrt(1.0 / k**2 - 1.0))
    m = affine.copy()
    m[:, 2] += k * np.array([x0, y0])  # region pixel (x − x0) ↦ the same crop pixel
    return cv2.warpAffine(
        np.ascontiguousarray(region), m, (size, size), flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT, borderValue=(pad_value,) * 3,
    )  # fmt: skip


def unrotate(points_xy: np.ndarray, quarter_turns: int, size: int) -> np.ndarray:
    """Points ``(..., 2)`` of ``np.rot90(crop, quarter_turns)`` (a ``size`` px square) back in the crop's pixels."""
    p = np.asarray(points_xy, dtype=np.float64)
    for _ in range(quarter_turns % 4):  # rot90 shows crop pixel (S − 1 − y', x') at (x', y')
        p = np.stack([size - 1 - p[..., 1], p[..., 0]], axis=-1)
    return p


def refine_keypoints(
    session: Any,
    rgb: np.ndarray,
    boxes_xyxy: np.ndarray,
    *,
    conf_threshold: float = 0.1,
    min_iou: float = 0.3,
    rotations: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """The second keypoint pass: a crop model's keypoints for each first-pass box, in frame px.

    Args:
        session: a crop-mode :class:`~posekit.learn.runtime.YoloSession` (its model.json has ``crop.fill``).
        rgb: (H, W, 3) uint8 frame; boxes_xyxy: (M, 4) first-pass boxes, frame px (pixel edges).
        conf_threshold: least score of the crop model's detection; min_iou: its least IoU with
            the first-pass box (in the crop), so that a neighbour's detection is not taken.
        rotations: 1, 2 or 4 quarter-turn rotations of each crop (test-time augmentation): the
            keypoints are the per-coordinate median of the rotations' (each relabelled first).

    Returns:
        keypoints (M, K, 3) x, y (frame px, pixel centres) and visibility, NaN where no crop
        detection qualifies, relabelled by their winding when the model was trained modulo a
        mirror (``keypoints.mirror`` in its model.json); found (M,) bool.
    """
    fill = session.info.crop_fill if session.info is not None else None
    if fill is None:
        raise InputError(f"{session.path}: not a crop keypoint model (its model.json has no crop.fill)")
    if rotations not in (1, 2, 4):
        raise InputError(f"refine_keypoints: rotations must be 1, 2 or 4, got {rotations}")
    size = int(session.input_size[0])
    mirror = session.info.keypoint_mirror
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    out = np.full((len(boxes), session.num_keypoints, 3), np.nan)
    found = np.zeros(len(boxes), dtype=bool)
    for i, box in enumerate(boxes):  # a few detections per frame, one network run per view
        affine = crop_affine(box, size, fill)
        crop = crop_image(rgb, affine, size, session.pad_value)
        box_crop = box_to_crop(box, affine)
        views = []
        for turns in range(0, 4, 4 // rotations):
            kp = _crop_keypoints(session, crop, box_crop, turns, size, conf_threshold, min_iou)
            if kp is not None:
                views.append(kp if mirror is None else relabel_by_winding(kp, mirror))
        if views:
            kp = np.median(np.stack(views), axis=0)
            out[i, :, :2] = from_crop(kp[:, :2], affine)
            out[i, :, 2] = kp[:, 2]
            found[i] = True
    return out, found


def _crop_keypoints(
    session: Any, crop: np.ndarray, box_crop: np.ndarray, turns: int, size: int, conf: float, min_iou: float
) -> np.ndarray | None:
    """(K, 3) keypoints (crop px) of the detection on ``np.rot90(crop, turns)`` that overlaps the
    box (in the crop) most, or None when none scores ``conf`` with IoU ≥ ``min_iou``."""
    det = session.predict(np.ascontiguousarray(np.rot90(crop, turns)), conf_threshold=conf)
    if not len(det) or det.keypoints is None:
        return None
    corners = unrotate(det.boxes_xyxy.reshape(-1, 2, 2) - 0.5, turns, size) + 0.5  # pixel edges as centres
    boxes = np.concatenate([corners.min(axis=1), corners.max(axis=1)], axis=1)
    iou = box_iou(box_crop[None], boxes)[0]
    best = int(np.argmax(iou))
    if iou[best] < min_iou:
        return None
    return np.concatenate([unrotate(det.keypoints[best, :, :2], turns, size), det.keypoints[best, :, 2:3]], axis=1)
