"""Calibration files: robot poses per image, camera intrinsics, image folders and the result JSON.

Robot poses are read as ``base_from_tool`` in metres from JSON/YAML (4×4 matrices, position +
Euler angles, or joint angles through a DH model) or CSV; the format is in ``posekit calibrate
--help``. Intrinsics come from a BOP ``camera.json``.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from posekit.datasets.models import _read_json
from posekit.errors import DatasetError, InputError
from posekit.geometry import se3
from posekit.geometry.calibration.board import _MM
from posekit.geometry.calibration.hand_eye import HandEyeResult
from posekit.geometry.kinematics import TX2_60L, DHTable, forward_kinematics
from posekit.types import CameraIntrinsics, check_rigid

__all__ = [
    "IMAGE_SUFFIXES",
    "JOINT_COLUMNS",
    "POSE_COLUMNS",
    "list_images",
    "read_extrinsics_json",
    "read_intrinsics",
    "read_robot_poses",
    "write_calibration_json",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
POSE_COLUMNS = ("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")
JOINT_COLUMNS = tuple(f"j{i}_deg" for i in range(1, 7))


def _pose_entry(entry: Any, *, path: Path, name: str, euler: str, robot: DHTable) -> np.ndarray:
    """(4, 4) ``base_from_tool`` from one entry of a robot-pose file (see :func:`read_robot_poses`)."""
    where = name
    try:
        if isinstance(entry, Mapping) and "base_from_tool" in entry:
            entry = entry["base_from_tool"]
        if isinstance(entry, (list, tuple)):
            mat = np.asarray(entry, dtype=np.float64)
            if mat.shape != (4, 4):
                raise DatasetError(f"expected a 4×4 matrix, got shape {mat.shape}", path=str(path), field=where)
            return check_rigid(f"{where}.base_from_tool", mat)
        if isinstance(entry, Mapping) and "joints_deg" in entry:
            joints = np.asarray(entry["joints_deg"], dtype=np.float64)
            if joints.shape != (robot.n_joints,):
                raise DatasetError(
                    f"expected {robot.n_joints} joint angles, got {joints.tolist()!r:.80}",
                    path=str(path), field=f"{where}.joints_deg",
                )  # fmt: skip
            return forward_kinematics(robot, np.radians(joints))
        if isinstance(entry, Mapping) and all(k in entry for k in POSE_COLUMNS):
            vals = np.array([float(entry[k]) for k in POSE_COLUMNS])
            if not np.all(np.isfinite(vals)):
                raise DatasetError(f"expected finite numbers, got {vals.tolist()}", path=str(path), field=where)
            return se3.make_transform(se3.from_euler_deg(vals[3:], euler), vals[:3] / _MM)
    except (TypeError, ValueError) as err:  # ragged lists, non-numbers, a non-rigid matrix (InputError)
        raise DatasetError(f"malformed robot pose: {err}", path=str(path), field=where) from err
    keys = list(entry) if isinstance(entry, Mapping) else type(entry).__name__
    raise DatasetError(
        f"expected a 4×4 matrix, base_from_tool, {', '.join(POSE_COLUMNS)} or joints_deg; got {keys!r:.120}",
        path=str(path), field=where,
    )  # fmt: skip


def _read_pose_csv(src: Path) -> dict[str, Any]:
    """Image name -> pose entry from a CSV with ``image`` and pose or joint columns."""
    entries: dict[str, Any] = {}
    with open(src, newline="", encoding="utf-8-sig") as f:  # -sig: CSVs saved by Excel start with a BOM
        reader = csv.DictReader(f)
        header = [h.strip() for h in reader.fieldnames or []]
        cols = POSE_COLUMNS if all(c in header for c in POSE_COLUMNS) else JOINT_COLUMNS
        if "image" not in header or not all(c in header for c in cols):
            raise DatasetError(
                f"expected a header with image and {','.join(POSE_COLUMNS)} (or {','.join(JOINT_COLUMNS)}), "
                f"got {header}",
                path=str(src),
            )
        for line, row in enumerate(reader, start=2):
            row = {k.strip(): (v or "").strip() for k, v in row.items() if k is not None}
            try:
                values = [float(row[c]) for c in cols]
            except ValueError:
                raise DatasetError(
                    f"line {line}: expected numbers in {', '.join(cols)}, got {[row[c] for c in cols]}",
                    path=str(src), field=row.get("image") or f"line {line}",
                ) from None  # fmt: skip
            entries[row["image"]] = (
                dict(zip(cols, values, strict=True)) if cols == POSE_COLUMNS else {"joints_deg": values}
            )
    return entries


def _read_pose_mapping(src: Path, suffix: str) -> dict[str, Any]:
    """Image name -> pose entry from a JSON or YAML mapping (optionally under ``poses``)."""
    text = src.read_text(encoding="utf-8")
    if suffix == ".json":
        data = json.loads(text)
    else:
        import yaml

        data = yaml.safe_load(text)
    if isinstance(data, Mapping) and isinstance(data.get("poses"), Mapping):
        data = data["poses"]
    if not isinstance(data, Mapping):
        raise DatasetError(f"expected a mapping image -> pose, got {type(data).__name__}", path=str(src))
    return {str(k): v for k, v in data.items()}


def _read_pose_entries(src: Path) -> dict[str, Any]:
    """Image name -> pose entry, by the file's suffix; DatasetError on an unreadable or malformed file."""
    suffix = src.suffix.lower()
    try:
        if suffix == ".csv":
            return _read_pose_csv(src)
        if suffix in (".json", ".yaml", ".yml"):
            return _read_pose_mapping(src, suffix)
        raise DatasetError(
            f"unknown robot poses format {suffix!r} (expected .json, .yaml, .yml or .csv)", path=str(src)
        )
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"cannot read: {err}", path=str(src)) from err
    except json.JSONDecodeError as err:
        raise DatasetError(f"malformed JSON: {err.msg} at line {err.lineno}", path=str(src)) from err
    except Exception as err:  # yaml.YAMLError without importing yaml at module level
        if type(err).__module__.startswith("yaml"):
            raise DatasetError(f"malformed YAML: {err}", path=str(src)) from err
        raise


def read_robot_poses(
    path: str | os.PathLike[str], *, euler: str = "xyz", robot: DHTable = TX2_60L
) -> dict[str, np.ndarray]:
    """Read a robot-pose file: one ``base_from_tool`` per image (the format is in ``posekit calibrate --help``).

    JSON/YAML: a mapping image name → entry (optionally under ``poses``); an entry is a 4×4 list
    (metres), ``{"base_from_tool": 4×4}``, ``{x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg}`` (Euler
    angles in the ``euler`` sequence) or ``{"joints_deg": [6]}`` (through ``robot``'s DH model).
    CSV: columns ``image`` and either ``x_mm, …, rz_deg`` or ``j1_deg, …, j6_deg``.

    Args:
        path: .json, .yaml, .yml or .csv.
        euler: scipy Euler sequence of the rx, ry, rz angles (default ``"xyz"``, paper 002 eq. 4).
        robot: the DH model used for ``joints_deg`` entries.

    Returns:
        image name -> (4, 4) ``base_from_tool`` in metres, in file order.

    Raises:
        DatasetError: a missing, unreadable or malformed file or entry (names the file and image).
    """
    src = Path(path)
    if not src.is_file():
        raise DatasetError("robot poses file not found", path=str(src))
    try:
        se3.from_euler_deg(np.zeros(3), euler)
    except InputError:
        raise InputError(f"euler: expected a scipy Euler sequence such as 'xyz' or 'XYZ', got {euler!r}") from None
    entries = _read_pose_entries(src)
    if not entries:
        raise DatasetError("no robot poses in the file", path=str(src))
    return {name: _pose_entry(e, path=src, name=name, euler=euler, robot=robot) for name, e in entries.items()}


def read_intrinsics(path: str | os.PathLike[str]) -> CameraIntrinsics:
    """Camera intrinsics from a JSON file.

    Accepts a BOP ``camera.json`` (``fx, fy, cx, cy, width, height``; ``depth_scale`` ignored),
    the same with ``cam_K`` (9 numbers, row-major) instead of the four numbers, and an optional
    ``distortion`` (or ``dist_coeffs``) list of OpenCV coefficients.

    Raises:
        DatasetError: missing file, malformed JSON or field (named).
    """
    src = Path(path)
    if not src.is_file():
        raise DatasetError("intrinsics file not found", path=str(src))
    data = _read_json(src)
    if not isinstance(data, Mapping):
        raise DatasetError(f"expected an object, got {type(data).__name__}", path=str(src))
    for key in ("width", "height"):
        if key not in data:
            raise DatasetError("missing (the image size in pixels)", path=str(src), field=key)
    dist = data.get("distortion", data.get("dist_coeffs"))
    try:
        if "cam_K" in data:
            K = np.asarray(data["cam_K"], dtype=np.float64).reshape(3, 3)
            return CameraIntrinsics.from_K(K, int(data["width"]), int(data["height"]), distortion=dist)
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
        if missing:
            raise DatasetError(
                f"missing (give fx, fy, cx, cy or cam_K), have {sorted(data)}", path=str(src), field=missing[0]
            )
        return CameraIntrinsics(
            fx=float(data["fx"]), fy=float(data["fy"]), cx=float(data["cx"]), cy=float(data["cy"]),
            width=int(data["width"]), height=int(data["height"]), distortion=dist,
        )  # fmt: skip
    except (InputError, TypeError, ValueError) as err:
        raise DatasetError(f"bad intrinsics: {err}", path=str(src)) from err


def list_images(images_dir: str | os.PathLike[str]) -> list[Path]:
    """The image files of a folder (:data:`IMAGE_SUFFIXES`), sorted by name.

    Raises:
        DatasetError: the folder does not exist.
    """
    folder = Path(images_dir)
    if not folder.is_dir():
        raise DatasetError("images folder not found", path=str(folder))
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def write_calibration_json(
    path: str | os.PathLike[str], result: HandEyeResult, extra: Mapping[str, Any] | None = None
) -> Path:
    """Write the result: the 4×4 transform in metres (key ``base_from_cam`` or ``tool_from_cam``),
    the constant board transform, the residuals (mm, degrees, px), the method and ``extra``."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    content = {**result.to_dict(), **(dict(extra) if extra else {})}
    out.write_text(json.dumps(content, indent=2) + "\n", encoding="utf-8")
    return out


def read_extrinsics_json(path: str | os.PathLike[str]) -> np.ndarray:
    """``base_from_cam`` (4, 4) metres from a :func:`write_calibration_json` file (or a bare 4×4 list).

    Raises:
        DatasetError: missing file, malformed JSON, an eye-in-hand result, or not a rigid 4×4.
    """
    src = Path(path)
    if not src.is_file():
        raise DatasetError("extrinsics file not found", path=str(src))
    data = _read_json(src)
    if isinstance(data, Mapping):
        if "base_from_cam" not in data:
            hint = (
                " (an eye-in-hand result gives tool_from_cam; base_from_cam = base_from_tool @ tool_from_cam per frame)"
                if "tool_from_cam" in data
                else ""
            )
            raise DatasetError(f"missing{hint}", path=str(src), field="base_from_cam")
        data = data["base_from_cam"]
    try:
        return check_rigid("base_from_cam", np.asarray(data, dtype=np.float64))
    except (InputError, TypeError, ValueError) as err:
        raise DatasetError(str(err), path=str(src), field="base_from_cam") from err
