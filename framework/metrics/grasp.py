"""Grasp outcome: would the planned grasp work on the *real* object (GT pose and mesh)?

Geometric checks on points sampled from the GT-posed mesh, no physics: a parallel gripper's
contact and its approach and support collisions, a suction cup's flat patch facing the approach,
and placement in a slot (paper 002). The gripper model: ``docs/methods/metrics.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posekit.types import Grasp, ObjectModel

__all__ = [
    "SLOT_LEAD_IN_M",
    "GraspOutcome",
    "ParallelGripper",
    "SuctionCup",
    "check_grasp",
    "check_parallel",
    "check_placement",
    "check_suction",
]


@dataclass(frozen=True)
class ParallelGripper:
    """A two-finger gripper (metres)."""

    max_width_m: float = 0.085
    finger_depth_m: float = 0.04
    finger_breadth_m: float = 0.02
    finger_thickness_m: float = 0.01
    palm_depth_m: float = 0.03
    min_closing_m: float = 0.002
    support_tolerance_m: float = 0.002
    min_contact_points: int = 5


@dataclass(frozen=True)
class SuctionCup:
    """A suction (or magnetic) cup (metres, degrees)."""

    radius_m: float = 0.01
    flatness_m: float = 0.002
    max_normal_angle_deg: float = 20.0
    max_offset_m: float = 0.02
    min_patch_points: int = 8


@dataclass
class GraspOutcome:
    """Whether a grasp works, and why not."""

    success: bool
    reason: str
    closing_width_m: float | None = None
    details: dict[str, Any] = field(default_factory=dict)


def _to_gripper(points_obj: np.ndarray, cam_from_obj_gt: np.ndarray, cam_from_gripper: np.ndarray) -> np.ndarray:
    gripper_from_obj = np.linalg.inv(cam_from_gripper) @ cam_from_obj_gt
    return points_obj @ gripper_from_obj[:3, :3].T + gripper_from_obj[:3, 3]


def _in_box(pts: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.all((pts >= lo) & (pts <= hi), axis=1)


def check_parallel(
    grasp: Grasp,
    points_obj: np.ndarray,
    cam_from_obj_gt: np.ndarray,
    gravity_cam: np.ndarray,
    gripper: ParallelGripper = ParallelGripper(),
) -> GraspOutcome:
    """Parallel-gripper outcome of ``grasp`` on the object (``points_obj: (N, 3)`` surface samples)."""
    g = gripper
    pts = _to_gripper(points_obj, cam_from_obj_gt, grasp.cam_from_gripper)
    half_open = 0.5 * min(grasp.width, g.max_width_m)
    half_b, half_d = 0.5 * g.finger_breadth_m, 0.5 * g.finger_depth_m
    between = (np.abs(pts[:, 1]) <= half_b) & (np.abs(pts[:, 2]) <= half_d) & (np.abs(pts[:, 0]) <= half_open)
    if between.sum() < g.min_contact_points:
        return GraspOutcome(False, "no contact: the fingers close on nothing")
    xs = pts[between, 0]
    closing = float(xs.max() - xs.min())
    details: dict[str, Any] = {"contact_points": int(between.sum())}
    approach_len = float(np.linalg.norm(grasp.cam_from_gripper[:3, 3] - grasp.pre_grasp_cam_from_gripper[:3, 3]))
    # the open fingers' swept volume from the pre-grasp to the grasp, and the palm behind them
    finger_lo_z, finger_hi_z = -half_d - approach_len, half_d
    for side in (1.0, -1.0):
        x_in, x_out = side * half_open, side * (half_open + g.finger_thickness_m)
        lo = np.array([min(x_in, x_out), -half_b, finger_lo_z])
        hi = np.array([max(x_in, x_out), half_b, finger_hi_z])
        hit = _in_box(pts, lo, hi)
        if hit.any():
            return GraspOutcome(False, "approach collision: a finger sweeps through the object", closing, details)
    palm_lo = np.array([-half_open - g.finger_thickness_m, -half_b, -half_d - g.palm_depth_m])
    palm_hi = np.array([half_open + g.finger_thickness_m, half_b, -half_d])
    if _in_box(pts, palm_lo, palm_hi).any():
        return GraspOutcome(False, "approach collision: the palm hits the object", closing, details)
    if closing < g.min_closing_m:
        return GraspOutcome(False, f"closing width {closing * 1e3:.1f} mm below the minimum", closing, details)
    if closing > min(grasp.width, g.max_width_m):
        return GraspOutcome(False, f"object {closing * 1e3:.1f} mm wide does not fit the opening", closing, details)
    # support plane: through the object's lowest point along gravity
    up = -np.asarray(gravity_cam, dtype=float) / np.linalg.norm(gravity_cam)
    pts_cam = points_obj @ cam_from_obj_gt[:3, :3].T + cam_from_obj_gt[:3, 3]
    floor = float((pts_cam @ up).min()) - g.support_tolerance_m
    # every corner of the fingers and the palm must stay above the support
    tips = np.array(
        [
            [sx * (half_open + t), y, z]
            for sx in (1, -1)
            for y in (-half_b, half_b)
            for t in (0, g.finger_thickness_m)
            for z in (half_d, -half_d - g.palm_depth_m)
        ]
    )
    tips_cam = tips @ grasp.cam_from_gripper[:3, :3].T + grasp.cam_from_gripper[:3, 3]
    lowest = float((tips_cam @ up).min())
    details["fingertip_above_support_m"] = lowest - floor - g.support_tolerance_m
    if lowest < floor:
        return GraspOutcome(False, "support collision: the gripper goes below the support plane", closing, details)
    return GraspOutcome(True, "ok", closing, details)


def check_suction(
    grasp: Grasp,
    points_obj: np.ndarray,
    normals_obj: np.ndarray,
    cam_from_obj_gt: np.ndarray,
    cup: SuctionCup = SuctionCup(),
) -> GraspOutcome:
    """Suction outcome: a flat patch of the real surface, facing the cup, within reach of the TCP."""
    pts = _to_gripper(points_obj, cam_from_obj_gt, grasp.cam_from_gripper)
    gripper_from_obj = np.linalg.inv(grasp.cam_from_gripper) @ cam_from_obj_gt
    normals = normals_obj @ gripper_from_obj[:3, :3].T
    near_axis = np.hypot(pts[:, 0], pts[:, 1]) <= cup.radius_m
    facing = normals[:, 2] < 0  # surface facing the incoming cup (+z approach)
    candidates = near_axis & facing
    if candidates.sum() < cup.min_patch_points:
        return GraspOutcome(False, "no surface under the cup")
    first_z = float(pts[candidates, 2].min())  # the first surface met along the approach
    patch = pts[candidates & (pts[:, 2] <= first_z + 3 * cup.flatness_m + cup.radius_m)]
    centred = patch - patch.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    normal = vt[-1] * (-1.0 if vt[-1][2] > 0 else 1.0)
    deviation = float(np.abs(centred @ normal).max())
    angle = float(np.degrees(np.arccos(np.clip(-normal[2], -1.0, 1.0))))
    details = {"patch_points": len(patch), "flatness_m": deviation, "normal_angle_deg": angle, "offset_m": abs(first_z)}
    if deviation > cup.flatness_m:
        return GraspOutcome(False, f"patch not flat ({deviation * 1e3:.1f} mm)", details=details)
    if angle > cup.max_normal_angle_deg:
        return GraspOutcome(False, f"surface tilted {angle:.1f}° from the approach", details=details)
    if abs(first_z) > cup.max_offset_m:
        return GraspOutcome(False, f"surface {abs(first_z) * 1e3:.1f} mm from the cup", details=details)
    return GraspOutcome(True, "ok", details=details)


#: Lateral capture of paper 002's slot beyond its clearance, m: a corner landing this far over the
#: slot's edge still slides in. Paper 002 places every plate with its Table 4 errors (corners
#: ≤ 1.8 mm off) and none with its Table 6 ones (≥ 2.6 mm); 1 mm on top of the 1 mm per side of
#: clearance splits them (tests/metrics/test_metrics_grasp.py feeds both tables through).
SLOT_LEAD_IN_M = 0.001


def check_placement(
    cam_from_obj_est: np.ndarray,
    cam_from_obj_gt: np.ndarray,
    model: ObjectModel,
    clearance_m: float = 0.002,
    lead_in_m: float = SLOT_LEAD_IN_M,
) -> GraspOutcome:
    """Paper 002's slot, ``clearance_m`` wider than the part: placed with the estimated pose, does it go in?

    The part is carried by the gripper as estimated, so in the slot it is off by the pose error:
    it goes in when each corner of its box moves at most ``clearance_m / 2 + lead_in_m`` along each
    slot axis (x, y across the slot, z the seat: a tilted part jams). A symmetric part may go in
    any of its symmetric poses (the best is kept).
    """
    from posekit.metrics.symmetry import symmetry_transforms

    deltas = np.linalg.inv(cam_from_obj_est) @ cam_from_obj_gt @ symmetry_transforms(model)  # (S, 4, 4)
    lo, hi = model.bbox_min, model.bbox_min + model.bbox_size
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    moved = corners @ np.swapaxes(deltas[:, :3, :3], 1, 2) + deltas[:, None, :3, 3]  # (S, 8, 3)
    shifts = np.abs(moved - corners).max(axis=1)  # (S, 3) largest corner move along x, y, z
    shift = shifts[np.argmin(shifts.max(axis=1))]
    details = {"corner_shift_x_m": float(shift[0]), "corner_shift_y_m": float(shift[1]),
               "corner_shift_z_m": float(shift[2])}  # fmt: skip
    capture = 0.5 * clearance_m + lead_in_m
    if np.any(shift > capture):
        axis = "xyz"[int(np.argmax(shift))]
        why = f"a corner moves {shift.max() * 1e3:.2f} mm along {axis}, more than the slot takes"
        why += f" ({capture * 1e3:.1f} mm)"
        return GraspOutcome(False, why, details=details)
    return GraspOutcome(True, "ok", details=details)


def check_grasp(
    grasp: Grasp,
    model: ObjectModel,
    cam_from_obj_gt: np.ndarray,
    gravity_cam: np.ndarray,
    *,
    points_obj: np.ndarray,
    normals_obj: np.ndarray,
    gripper: ParallelGripper = ParallelGripper(),
    cup: SuctionCup = SuctionCup(),
) -> GraspOutcome:
    """Dispatch on ``grasp.kind``."""
    if grasp.kind == "suction":
        return check_suction(grasp, points_obj, normals_obj, cam_from_obj_gt, cup)
    return check_parallel(grasp, points_obj, cam_from_obj_gt, gravity_cam, gripper)
