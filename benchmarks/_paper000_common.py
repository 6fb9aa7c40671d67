"""Shared helpers of the paper-000 experiments (Table II, Fig. 8, repeat success).

Paper 000 (Foussereau et al., §IV-B) tests its pose module on one noodle cup seen in six views
(Fig. 7, Table II) and compares the Fibonacci and Randomized multi-starts by the centroid error
against N (Fig. 8). This module renders such test frames and scores the results:

* :func:`render_case`: one object resting on a floor (``z = 0`` of a world frame with +z up),
  with a wall behind it, seen by the Carmine 1.09 of paper 000 (``CAMERA_PRESETS["carmine-1.09"]``,
  640×480, f ≈ 583 px) from a given elevation, azimuth and distance; the clean render goes
  through the preset's structured-light sensor model with a seeded generator, so the geometry
  is fixed and only the noise changes with the seed. The robot base is the world frame
  (``base_from_cam`` = ``world_from_cam``), so gravity is known, as on the Fetch robot.
* :func:`oracle_detection`: the detection a perfect detector would give (the GT visible box and
  mask), which stands in for paper 000's YOLO in Table II and Fig. 8.
* :func:`pose_errors` and :func:`fit_quality`: ADD-S, the (symmetry-aware) rotation error, the
  centroid error of Fig. 8 and the fit of eq. (3) scored on the frame.
* :func:`classify`: the ✓ / ~ / ✗ of Table II with fixed thresholds (:data:`RULE`).

Units: metres and radians inside, millimetres and degrees in the printed tables.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from posekit.datasets.objects import get_object
from posekit.datasets.sensors import CAMERA_PRESETS
from posekit.datasets.synth import resting_poses
from posekit.geometry import se3
from posekit.geometry.render import render_scene
from posekit.metrics.pose_errors import adi, centroid_error, re_deg
from posekit.registration import ModelSampleCache, ProjectiveIcpSettings, score_poses
from posekit.types import Detection, Frame, FrameId, GroundTruthInstance, ObjectModel

__all__ = [
    "PRESET",
    "RULE",
    "Case",
    "PoseErrors",
    "classify",
    "fit_quality",
    "jsonable",
    "load_object",
    "majority",
    "oracle_detection",
    "pose_errors",
    "render_case",
    "world_from_obj_resting",
]

#: The camera of paper 000 §IV (Primesense Carmine 1.09 short range on the Fetch head).
PRESET = CAMERA_PRESETS["carmine-1.09"]

#: Table II classification thresholds (see :func:`classify`).
RULE: dict[str, float] = {
    "adds_correct": 0.10,  # ADD-S / diameter below this (BOP/LINEMOD's 0.1·d) ...
    "re_correct_deg": 15.0,  # ... and symmetry-aware rotation error below this: ✓
    "inlier_local": 0.30,  # not ✓ but the refiners' inlier guard passes (min_inlier_fraction) ...
    "rms_local_mm": 10.0,  # ... with a point-to-plane RMS residual e·√|Ω| ≤ this (δd / 5): ~
}


@dataclass(frozen=True)
class Case:
    """One rendered test frame.

    Attributes:
        frame: the noisy frame (depth only, ``base_from_cam`` set, ``gt`` with the one instance).
        model: the object.
        cam_from_obj_gt: (4, 4) GT pose.
        mask: (H, W) bool visible mask of the object (clean render).
        depth_clean: (H, W) float32 noise-free depth, metres.
    """

    frame: Frame
    model: ObjectModel
    cam_from_obj_gt: np.ndarray
    mask: np.ndarray
    depth_clean: np.ndarray


def world_from_obj_resting(model: ObjectModel, attitude: str, *, axis_azimuth_deg: float = 0.0) -> np.ndarray:
    """(4, 4) ``world_from_obj`` of ``model`` resting on the floor ``z = 0``, its centre above the origin.

    Args:
        model: the object.
        attitude: "standing" (its ``up_axis`` annotation, default +z, points up), "upside_down",
            or "lying" (the most probable lying resting pose of :func:`posekit.datasets.synth.resting_poses`,
            yawed so that the up axis points along ``axis_azimuth_deg`` in the floor plane), or
            "flat" (the most probable resting pose of any kind, yawed likewise).
        axis_azimuth_deg: yaw of the up axis's horizontal projection from world +x, degrees.
    """
    up = np.asarray(model.annotations.get("up_axis", (0.0, 0.0, 1.0)), dtype=np.float64)
    up /= np.linalg.norm(up)
    if attitude in ("standing", "upside_down"):
        target = np.array([0.0, 0.0, 1.0 if attitude == "standing" else -1.0])
        axis = np.cross(up, target)
        s, c = float(np.linalg.norm(axis)), float(up @ target)
        rot = (
            np.eye(3)
            if s < 1e-12 and c > 0
            else se3.axis_angle_to_matrix((axis / s if s > 1e-12 else np.array([1.0, 0.0, 0.0])) * math.atan2(s, c))
        )
    elif attitude in ("lying", "flat"):
        poses = resting_poses(model)
        chosen = [p for p in poses if p.kind == "lying"] if attitude == "lying" else list(poses)
        if not chosen:
            raise ValueError(f"{model.name} has no {attitude} resting pose")
        rot = chosen[0].rotation
    else:
        raise ValueError(f"attitude: expected standing, upside_down, lying or flat, got {attitude!r}")
    horiz = (rot @ up)[:2]
    if attitude in ("lying", "flat") and np.linalg.norm(horiz) > 1e-6:
        yaw = math.radians(axis_azimuth_deg) - math.atan2(horiz[1], horiz[0])
    else:
        yaw = math.radians(axis_azimuth_deg)
    rot = se3.from_euler_xyz([0.0, 0.0, yaw]) @ rot
    verts = model.vertices @ rot.T
    centre = rot @ model.center
    t = np.array([-centre[0], -centre[1], -float(verts[:, 2].min())])
    return se3.make_transform(rot, t)


def _quad(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return corners, np.array([[0, 1, 2], [0, 2, 3]])


def render_case(
    model: ObjectModel,
    world_from_obj: np.ndarray,
    *,
    elevation_deg: float,
    azimuth_deg: float,
    distance_m: float,
    noise_seed: int,
    wall_behind_m: float = 0.45,
    frame_id: FrameId | None = None,
) -> Case:
    """Render ``model`` at ``world_from_obj`` on the floor, with a wall behind it, through the Carmine sensor.

    Args:
        model: the object.
        world_from_obj: (4, 4) its pose on the floor ``z = 0``.
        elevation_deg: camera elevation above the floor plane, seen from the object's centre.
        azimuth_deg: camera azimuth from world +x, degrees.
        distance_m: camera-to-object-centre distance (the Carmine 1.09 works at 0.35–1.4 m).
        noise_seed: seed of the sensor model (axial noise, quantisation, jitter, dropout).
        wall_behind_m: distance of the wall behind the object, along the horizontal view direction.
        frame_id: id of the frame (default ``(0, noise_seed)``).
    """
    intr = PRESET.intrinsics
    centre = world_from_obj[:3, :3] @ model.center + world_from_obj[:3, 3]
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    to_cam = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    eye = centre + distance_m * to_cam
    up = np.array([0.0, 0.0, 1.0]) if elevation_deg < 85 else np.array([-math.cos(az), -math.sin(az), 0.0])
    cam_from_world = se3.look_at(eye, centre, up)
    world_from_cam = se3.invert(cam_from_world)
    # floor and a wall behind the object, perpendicular to the horizontal view direction
    floor = np.array([[-3.0, -3.0, 0.0], [3.0, -3.0, 0.0], [3.0, 3.0, 0.0], [-3.0, 3.0, 0.0]])
    floor[:, :2] += centre[:2]
    back = -np.array([math.cos(az), math.sin(az)])
    side = np.array([-back[1], back[0]])
    base = centre[:2] + back * wall_behind_m
    wall = np.array(
        [[*(base - 3 * side), 0.0], [*(base + 3 * side), 0.0], [*(base + 3 * side), 2.5], [*(base - 3 * side), 2.5]]
    )
    background = [_quad(se3.transform_points(cam_from_world, q)) for q in (floor, wall)]
    cam_from_obj = cam_from_world @ world_from_obj
    out = render_scene(intr, [(model, cam_from_obj)], background=background, full_masks=True)
    depth = PRESET.sensor.apply(out.depth, out.normals, np.random.default_rng(noise_seed), intrinsics=intr)
    mask = out.instance == 0
    ys, xs = np.nonzero(mask)
    box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=np.float64)
    full = out.full_masks[0].sum() if out.full_masks is not None else mask.sum()
    gt = GroundTruthInstance(model.obj_id, cam_from_obj, box, mask, float(mask.sum() / max(full, 1)))
    frame = Frame(
        rgb=None,
        depth=depth,
        intrinsics=intr,
        base_from_cam=world_from_cam,
        frame_id=frame_id or FrameId(0, int(noise_seed)),
        gt=(gt,),
    )
    return Case(frame, model, cam_from_obj, mask, out.depth)


def oracle_detection(case: Case) -> Detection:
    """The GT visible box and mask of the case's object (a perfect detector), score 1."""
    gt = case.frame.gt[0]  # type: ignore[index]
    return Detection(obj_id=case.model.obj_id, score=1.0, bbox_xyxy=gt.bbox_visib_xyxy, mask=gt.mask_visib)


@dataclass(frozen=True)
class PoseErrors:
    """Errors of one estimate against the GT.

    Attributes:
        adds: ADD-S / diameter (mean closest-point distance over 2,000 surface samples).
        re_deg: rotation error, degrees; for a model with a continuous symmetry axis, the angle
            between the estimated and GT axes (the error modulo the symmetry).
        centroid_mm: distance between the estimated and GT model centre (bounding-box centre), mm.
        axis_offset_mm: the centroid error's component along the GT principal axis (the up axis
            for the cup), mm; paper 000's failures were "a ~5 mm offset in the object principal axis".
    """

    adds: float
    re_deg: float
    centroid_mm: float
    axis_offset_mm: float

    def as_dict(self) -> dict[str, float]:
        return {k: round(float(v), 4) for k, v in self.__dict__.items()}


_POINTS: dict[int, np.ndarray] = {}


def _eval_points(model: ObjectModel) -> np.ndarray:
    from posekit.datasets.models import sample_points

    key = id(model)
    if key not in _POINTS:
        _POINTS[key] = sample_points(model, 2000, np.random.default_rng(12345))[0]
    return _POINTS[key]


def pose_errors(model: ObjectModel, cam_from_obj_est: np.ndarray, cam_from_obj_gt: np.ndarray) -> PoseErrors:
    """:class:`PoseErrors` of ``cam_from_obj_est`` (4, 4) against ``cam_from_obj_gt`` (4, 4)."""
    est, gt = np.asarray(cam_from_obj_est), np.asarray(cam_from_obj_gt)
    pts = _eval_points(model)
    adds = float(adi(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], pts)) / model.diameter
    if model.symmetries_continuous:
        axis = np.asarray(model.symmetries_continuous[0]["axis"], dtype=np.float64)
        cos = float(np.clip((est[:3, :3] @ axis) @ (gt[:3, :3] @ axis), -1.0, 1.0))
        re = math.degrees(math.acos(cos))
    else:
        re = float(re_deg(est[:3, :3], gt[:3, :3]))
    cen = float(centroid_error(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], model.center))
    up = np.asarray(model.annotations.get("up_axis", (0.0, 0.0, 1.0)), dtype=np.float64)
    d = (est[:3, :3] @ model.center + est[:3, 3]) - (gt[:3, :3] @ model.center + gt[:3, 3])
    along = float(abs(d @ (gt[:3, :3] @ up) / np.linalg.norm(up)))
    return PoseErrors(adds, re, cen * 1e3, along * 1e3)


_SCORE_SAMPLES = ModelSampleCache(0, ProjectiveIcpSettings().n_model_points)


def fit_quality(frame: Frame, model: ObjectModel, cam_from_obj: np.ndarray) -> dict[str, float]:
    """The fit of a pose on the frame, by the projective association at full resolution.

    Returns ``e`` (eq. 3, √E / |Ω|), ``inlier_ratio`` (|Ω| / visible model samples), ``inliers``
    (|Ω|) and ``rms_mm`` = e·√|Ω| = √(E / |Ω|), the RMS point-to-plane residual over the inliers
    (the same yardstick for every method; δd = 5 cm, δθ = 45° of paper 000 §IV-B).
    """
    pts, nrm = _SCORE_SAMPLES.get(model)
    res = score_poses(frame, model, pts, nrm, np.asarray(cam_from_obj)[None])
    e, ratio, n = float(res.error[0]), float(res.inlier_ratio[0]), int(res.inliers[0])
    rms = e * math.sqrt(n) * 1e3 if math.isfinite(e) else math.inf
    return {"e": e, "inlier_ratio": ratio, "inliers": n, "rms_mm": rms}


def classify(errors: PoseErrors, fit: dict[str, float], rule: dict[str, float] = RULE) -> str:
    """Table II's class of one result.

    * ``"✓"`` convergence to the correct pose: ADD-S < 0.10·d and (symmetry-aware) re < 15°;
    * ``"~"`` convergence to a local optimum: not ✓, but the fit is one the refiners accept, with
      the model's surfaces on the depth: inlier ratio ≥ 0.3 (the refiners' ``min_inlier_fraction``
      guard) and RMS point-to-plane residual e·√|Ω| ≤ 10 mm (δd / 5; correct fits give ≈ 1 mm
      with the Carmine at 0.8 m) — for example a backwards or upside-down cup;
    * ``"✗"`` no convergence: anything else (the fit slid off, or stayed misaligned).

    The inlier ratio is low even for correct poses on noisy depth (0.4–0.8 here): the δθ = 45°
    test is made against normals of the full-resolution depth, which the sensor noise tilts.
    """
    if errors.adds < rule["adds_correct"] and errors.re_deg < rule["re_correct_deg"]:
        return "✓"
    if fit["inlier_ratio"] >= rule["inlier_local"] and fit["rms_mm"] <= rule["rms_local_mm"]:
        return "~"
    return "✗"


def majority(labels: Sequence[str]) -> str:
    """Most frequent label; ties go to the worse class (✗ before ~ before ✓)."""
    order = {"✗": 0, "~": 1, "✓": 2}
    counts = {lab: labels.count(lab) for lab in set(labels)}
    return max(counts, key=lambda lab: (counts[lab], -order[lab]))


def load_object(name: str, obj_id: int = 1) -> ObjectModel:
    """A library object (:mod:`posekit.datasets.objects`)."""
    return get_object(name, obj_id)


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars and arrays turned into plain Python (for json.dump)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        f = float(value)
        return round(f, 6) if math.isfinite(f) else None
    if isinstance(value, np.integer):
        return int(value)
    return value
