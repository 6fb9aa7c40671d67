"""BOP datasets (scenewise layout): a lazy reader, a deterministic writer and the results CSV.

Layout (``{split}`` is for example ``test``, ``val``, ``train_pbr`` or ``test_primesense``)::

    ROOT/models/obj_%06d.ply + models_info.json       (also models_eval/)
    ROOT/{split}/%06d/rgb/%06d.png|.jpg               (or gray/%06d.tif|.png)
    ROOT/{split}/%06d/depth/%06d.png                  uint16, × depth_scale → mm
    ROOT/{split}/%06d/mask_visib/%06d_%06d.png        im_id, gt index
    ROOT/{split}/%06d/scene_camera.json               cam_K, depth_scale, cam_R_w2c, cam_t_w2c (mm)
    ROOT/{split}/%06d/scene_gt.json                   cam_R_m2c, cam_t_m2c (mm), obj_id
    ROOT/{split}/%06d/scene_gt_info.json              bbox_visib (x, y, w, h), visib_fract, ...
    ROOT/test_targets_bop19.json                      im_id, inst_count, obj_id, scene_id

BOP's millimetres and depth_scale units are converted to metres here and nowhere else.
"""

from __future__ import annotations

import csv
import math
import os
from collections import deque
from collections.abc import Iterable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from posekit.datasets.models import _numbers, _read_json, format_bop_json, load_models
from posekit.errors import DatasetError, InputError
from posekit.types import (
    CameraIntrinsics,
    Frame,
    FrameId,
    GroundTruthInstance,
    ObjectModel,
    check_rigid,
)

__all__ = [
    "RESULTS_HEADER",
    "TARGETS_FILE",
    "BopDataset",
    "BopWriter",
    "depth_from_uint16",
    "depth_to_uint16",
    "read_results_csv",
    "results_csv_name",
    "write_extrinsics",
    "write_results_csv",
]

RESULTS_HEADER = "scene_id,im_id,obj_id,score,R,t,time"
TARGETS_FILE = "test_targets_bop19.json"
_MM = 1000.0
_RGB_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
# PNG settings, fixed so that the same image gives the same bytes. zlib level 1 with one fixed row
# filter instead of libpng's per-row adaptive choice: 3–5× faster to write than level 3 with
# adaptive filters, and no larger (measured on synthetic 640×480 frames): noisy colour compresses
# best with the "up" filter and run-length matching, depth with no filter, masks with run lengths.
_PNG_RGB = [
    cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP,
    cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
]  # fmt: skip
_PNG_DEPTH = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
_PNG_MASK = [
    cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE,
    cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
]  # fmt: skip
_JPG_QUALITY = 95


# --------------------------------------------------------------------------------------------
# Depth conversion (the one place where depth_scale is applied)
# --------------------------------------------------------------------------------------------


def depth_from_uint16(depth_raw: np.ndarray, depth_scale: float) -> np.ndarray:
    """BOP depth image → metres.

    Args:
        depth_raw: (H, W) uint16 in units of ``depth_scale`` millimetres.
        depth_scale: millimetres per unit (BOP ``depth_scale``).

    Returns:
        (H, W) float32 metres, 0 = missing.
    """
    return (np.asarray(depth_raw, dtype=np.float64) * (float(depth_scale) / _MM)).astype(np.float32)


def depth_to_uint16(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """Metres → BOP depth image, rounded to the nearest ``depth_scale`` step.

    Args:
        depth_m: (H, W) float metres, 0 = missing.
        depth_scale: millimetres per unit.

    Returns:
        (H, W) uint16. ``depth_from_uint16`` of it reproduces any depth already on the grid.

    Raises:
        InputError: a depth beyond 65535 units (use a larger depth_scale).
    """
    if not (math.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"depth_scale: expected a number > 0 mm, got {depth_scale!r}")
    units = np.rint(np.asarray(depth_m, dtype=np.float64) * (_MM / float(depth_scale)))
    units[~np.isfinite(units)] = 0
    if units.size and units.max() > np.iinfo(np.uint16).max:
        raise InputError(
            f"depth: {float(np.nanmax(depth_m)):.3f} m exceeds the uint16 range at depth_scale={depth_scale} mm "
            f"(max {65535 * depth_scale / _MM:.3f} m); pass a larger depth_scale"
        )
    return units.clip(0).astype(np.uint16)


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------


def _int_key(key: str, *, path: Path) -> int:
    if not key.isdigit():
        raise DatasetError(f"expected an integer image id key, got {key!r}", path=str(path), field=key)
    return int(key)


def _pose(rot: Any, trans_mm: Any, *, path: Path, field: str, rot_name: str, t_name: str) -> np.ndarray:
    """(4, 4) from BOP's row-major R (9 numbers) and t (3 numbers, mm), in metres."""
    mat = np.eye(4)
    mat[:3, :3] = _numbers(rot, 9, path=path, field=f"{field}.{rot_name}").reshape(3, 3)
    mat[:3, 3] = _numbers(trans_mm, 3, path=path, field=f"{field}.{t_name}") / _MM
    try:
        return check_rigid(f"{field}.{rot_name}", mat)
    except InputError as err:
        raise DatasetError(str(err).split(": ", 1)[-1], path=str(path), field=f"{field}.{rot_name}") from err


def _invert_rigid(dst_from_src: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    rot = dst_from_src[:3, :3]
    out[:3, :3] = rot.T
    out[:3, 3] = -rot.T @ dst_from_src[:3, 3]
    return out


def _first_existing(folder: Path, stem: str, suffixes: Iterable[str]) -> Path | None:
    for suffix in suffixes:
        candidate = folder / f"{stem}{suffix}"
        if candidate.is_file():
            return candidate
    return None


def _imread(path: Path, *, field: str) -> np.ndarray:
    """Read an image unchanged (cv2), raising DatasetError for a missing or undecodable file."""
    if not path.is_file():
        raise DatasetError("image file not found", path=str(path), field=field)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DatasetError("cannot decode image", path=str(path), field=field)
    return image


class BopDataset:
    """A BOP dataset split, read lazily.

    Construction lists the scene folders and reads each scene's ``scene_camera.json`` (which gives
    the frame keys). ``scene_gt.json`` and ``scene_gt_info.json`` are read on a scene's first
    access and cached; images are read only by :meth:`frame`.

    Args:
        root: dataset root (holds ``models/`` and the split folders).
        split: ``test``, ``val``, ``train_pbr``, ...
        split_type: e.g. ``primesense`` for T-LESS: the folder is ``{split}_{split_type}``.
        models_subdir: ``models`` or ``models_eval``.
        scene_ids: read only these scenes (all when None).
        base_from_cam: (4, 4) extrinsics (metres) given to every frame, e.g. a fixed camera's
            ``posekit calibrate`` result; it takes precedence over ``cam_R_w2c``/``cam_t_w2c``.

    Raises:
        DatasetError: missing split folder or scene_camera.json, malformed JSON or field.
        InputError: ``base_from_cam`` is not a rigid 4×4.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        split: str = "test",
        *,
        split_type: str | None = None,
        models_subdir: str = "models",
        scene_ids: Iterable[int] | None = None,
        base_from_cam: np.ndarray | None = None,
    ) -> None:
        self.root = Path(root)
        self.base_from_cam = None if base_from_cam is None else check_rigid("base_from_cam", base_from_cam)
        self.split = split
        self.split_type = split_type
        self.split_dir = self.root / (f"{split}_{split_type}" if split_type else split)
        self.models_dir = self.root / models_subdir
        if not self.split_dir.is_dir():
            found = sorted(p.name for p in self.root.iterdir() if p.is_dir()) if self.root.is_dir() else []
            raise DatasetError(f"split folder not found (folders here: {found})", path=str(self.split_dir))
        wanted = None if scene_ids is None else {int(s) for s in scene_ids}
        scenes = sorted(
            int(p.name)
            for p in self.split_dir.iterdir()
            if p.is_dir() and p.name.isdigit() and (wanted is None or int(p.name) in wanted)
        )
        if wanted is not None and set(scenes) != wanted:
            missing = sorted(wanted - set(scenes))
            raise DatasetError(f"scene folders not found: {missing}", path=str(self.split_dir))
        self._camera: dict[int, dict[int, dict[str, Any]]] = {}
        for scene_id in scenes:
            self._camera[scene_id] = self._read_scene_camera(scene_id)
        self._keys = [FrameId(s, i) for s in scenes for i in sorted(self._camera[s])]
        self._gt: dict[int, dict[int, list[dict[str, Any]]] | None] = {}
        self._models: dict[int, ObjectModel] | None = None

    # ---- json files ------------------------------------------------------------------------

    def scene_dir(self, scene_id: int) -> Path:
        return self.split_dir / f"{scene_id:06d}"

    def _read_scene_camera(self, scene_id: int) -> dict[int, dict[str, Any]]:
        path = self.scene_dir(scene_id) / "scene_camera.json"
        raw = _read_json(path)
        if not isinstance(raw, dict):
            raise DatasetError(f"expected an object keyed by im_id, got {type(raw).__name__}", path=str(path))
        out = {}
        for key, entry in raw.items():
            im_id = _int_key(key, path=path)
            if not isinstance(entry, dict):
                raise DatasetError(f"expected an object, got {entry!r:.80}", path=str(path), field=key)
            if "cam_K" not in entry:
                raise DatasetError("missing", path=str(path), field=f"{key}.cam_K")
            _numbers(entry["cam_K"], 9, path=path, field=f"{key}.cam_K")
            scale = entry.get("depth_scale", 1.0)
            if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not scale > 0:
                raise DatasetError(
                    f"expected a number > 0, got {scale!r:.80}", path=str(path), field=f"{key}.depth_scale"
                )
            if ("cam_R_w2c" in entry) != ("cam_t_w2c" in entry):
                have, need = ("cam_R_w2c", "cam_t_w2c") if "cam_R_w2c" in entry else ("cam_t_w2c", "cam_R_w2c")
                raise DatasetError(f"missing (given {have})", path=str(path), field=f"{key}.{need}")
            if "cam_R_w2c" in entry:
                _pose(
                    entry["cam_R_w2c"],
                    entry["cam_t_w2c"],
                    path=path,
                    field=key,
                    rot_name="cam_R_w2c",
                    t_name="cam_t_w2c",
                )
            out[im_id] = entry
        return out

    def _scene_gt(self, scene_id: int) -> dict[int, list[dict[str, Any]]] | None:
        """im_id → list of scene_gt entries merged with their scene_gt_info entries (raw units)."""
        if scene_id in self._gt:
            return self._gt[scene_id]
        folder = self.scene_dir(scene_id)
        gt_path, info_path = folder / "scene_gt.json", folder / "scene_gt_info.json"
        if not gt_path.is_file():
            self._gt[scene_id] = None
            return None
        gt_raw = _read_json(gt_path)
        info_raw = _read_json(info_path) if info_path.is_file() else {}
        for path, raw in ((gt_path, gt_raw), (info_path, info_raw)):
            if not isinstance(raw, dict):
                raise DatasetError(f"expected an object keyed by im_id, got {type(raw).__name__}", path=str(path))
        merged: dict[int, list[dict[str, Any]]] = {}
        for key, entries in gt_raw.items():
            im_id = _int_key(key, path=gt_path)
            infos = info_raw.get(key, [])
            if not isinstance(entries, list):
                raise DatasetError(f"expected a list, got {entries!r:.80}", path=str(gt_path), field=key)
            if not isinstance(infos, list) or (infos and len(infos) != len(entries)):
                raise DatasetError(
                    f"expected a list of {len(entries)} entries (as in scene_gt.json), got {infos!r:.80}",
                    path=str(info_path),
                    field=key,
                )
            rows = []
            for idx, entry in enumerate(entries):
                info = infos[idx] if infos else {}
                for path, item in ((gt_path, entry), (info_path, info)):
                    if not isinstance(item, dict):
                        raise DatasetError(
                            f"expected an object, got {item!r:.80}", path=str(path), field=f"{key}.{idx}"
                        )
                for name in ("cam_R_m2c", "cam_t_m2c", "obj_id"):
                    if name not in entry:
                        raise DatasetError("missing", path=str(gt_path), field=f"{key}.{idx}.{name}")
                rows.append({**info, **entry})
            merged[im_id] = rows
        self._gt[scene_id] = merged
        return merged

    # ---- public API ------------------------------------------------------------------------

    def keys(self) -> list[FrameId]:
        """All frame ids, sorted by (scene_id, im_id)."""
        return list(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def __iter__(self) -> Iterator[Frame]:
        for key in self._keys:
            yield self.frame(key)

    def __contains__(self, key: object) -> bool:
        return isinstance(key, FrameId) and key.im_id in self._camera.get(key.scene_id, {})

    def camera(self, key: FrameId) -> dict[str, Any]:
        """The raw ``scene_camera.json`` entry of a frame (BOP units: px, mm, depth_scale)."""
        if key not in self:
            raise DatasetError(f"no frame {key} in this split", path=str(self.split_dir))
        return dict(self._camera[key.scene_id][key.im_id])

    def gt_raw(self, key: FrameId) -> list[dict[str, Any]] | None:
        """The raw scene_gt entries of a frame, each merged with its scene_gt_info entry.

        None when the scene has no ``scene_gt.json`` (hidden test GT).
        """
        if key not in self:
            raise DatasetError(f"no frame {key} in this split", path=str(self.split_dir))
        scene = self._scene_gt(key.scene_id)
        if scene is None:
            return None
        return [dict(row) for row in scene.get(key.im_id, [])]

    def frame(self, key: FrameId, *, load_masks: bool = True) -> Frame:
        """Load one frame: images, intrinsics, extrinsics and ground truth, in SI units.

        Raises:
            DatasetError: a missing image (when its folder exists), a bad image or field.
        """
        cam = self.camera(key)
        folder = self.scene_dir(key.scene_id)
        cam_path = folder / "scene_camera.json"
        stem = f"{key.im_id:06d}"
        rgb = self._read_rgb(folder, stem)
        depth = None
        if (folder / "depth").is_dir():
            raw = _imread(folder / "depth" / f"{stem}.png", field="depth")
            if raw.ndim != 2 or raw.dtype not in (np.uint16, np.uint8):
                raise DatasetError(
                    f"expected a single-channel 16-bit depth image, got {raw.dtype} of shape {raw.shape}",
                    path=str(folder / "depth" / f"{stem}.png"),
                    field="depth",
                )
            depth = depth_from_uint16(raw, float(cam.get("depth_scale", 1.0)))
        if rgb is None and depth is None:
            raise DatasetError(f"no rgb/, gray/ or depth/ image for im_id {key.im_id}", path=str(folder))
        height, width = rgb.shape[:2] if rgb is not None else depth.shape  # type: ignore[union-attr]
        if rgb is not None and depth is not None and rgb.shape[:2] != depth.shape:
            raise DatasetError(
                f"rgb is {rgb.shape[1]}×{rgb.shape[0]} but depth is {depth.shape[1]}×{depth.shape[0]}",
                path=str(folder),
                field=stem,
            )
        K = _numbers(cam["cam_K"], 9, path=cam_path, field=f"{key.im_id}.cam_K").reshape(3, 3)
        try:
            intrinsics = CameraIntrinsics.from_K(K, width, height)
        except InputError as err:
            raise DatasetError(str(err), path=str(cam_path), field=f"{key.im_id}.cam_K") from err
        base_from_cam = None
        if "cam_R_w2c" in cam:
            cam_from_world = _pose(
                cam["cam_R_w2c"],
                cam["cam_t_w2c"],
                path=cam_path,
                field=str(key.im_id),
                rot_name="cam_R_w2c",
                t_name="cam_t_w2c",
            )
            base_from_cam = _invert_rigid(cam_from_world)
        if self.base_from_cam is not None:
            base_from_cam = self.base_from_cam
        gt = self._frame_gt(key, (height, width), load_masks=load_masks)
        try:
            return Frame(rgb=rgb, depth=depth, intrinsics=intrinsics, base_from_cam=base_from_cam, frame_id=key, gt=gt)
        except InputError as err:
            raise DatasetError(str(err), path=str(folder), field=stem) from err

    def _read_rgb(self, folder: Path, stem: str) -> np.ndarray | None:
        for sub in ("rgb", "gray"):
            if not (folder / sub).is_dir():
                continue
            path = _first_existing(folder / sub, stem, _RGB_SUFFIXES)
            if path is None:
                raise DatasetError("image file not found", path=str(folder / sub / f"{stem}.png"), field=sub)
            image = _imread(path, field=sub)
            if image.dtype == np.uint16:
                image = (image >> 8).astype(np.uint8)
            if image.dtype != np.uint8:
                raise DatasetError(f"expected an 8-bit image, got {image.dtype}", path=str(path), field=sub)
            if image.ndim == 2:
                return np.repeat(image[:, :, None], 3, axis=2)
            if image.ndim == 3 and image.shape[2] == 4:
                return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
            if image.ndim == 3 and image.shape[2] == 3:
                return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
            raise DatasetError(f"unexpected image shape {image.shape}", path=str(path), field=sub)
        return None

    def _frame_gt(
        self, key: FrameId, size: tuple[int, int], *, load_masks: bool
    ) -> tuple[GroundTruthInstance, ...] | None:
        rows = self.gt_raw(key)
        if rows is None:
            return None
        folder = self.scene_dir(key.scene_id)
        gt_path, info_path = folder / "scene_gt.json", folder / "scene_gt_info.json"
        mask_dir = folder / "mask_visib"
        out = []
        for idx, row in enumerate(rows):
            where = f"{key.im_id}.{idx}"
            cam_from_obj = _pose(
                row["cam_R_m2c"], row["cam_t_m2c"], path=gt_path, field=where, rot_name="cam_R_m2c", t_name="cam_t_m2c"
            )
            obj_id = row["obj_id"]
            if isinstance(obj_id, bool) or not isinstance(obj_id, int) or obj_id < 0:
                raise DatasetError(
                    f"expected a non-negative integer, got {obj_id!r}", path=str(gt_path), field=f"{where}.obj_id"
                )
            bbox = None
            if "bbox_visib" in row:
                x, y, w, h = _numbers(row["bbox_visib"], 4, path=info_path, field=f"{where}.bbox_visib")
                bbox = None if w < 0 or h < 0 else np.array([x, y, x + w + 1, y + h + 1])  # BOP w = xmax - xmin
            visib = None
            if "visib_fract" in row:
                visib = _numbers([row["visib_fract"]], 1, path=info_path, field=f"{where}.visib_fract")[0]
            mask = None
            mask_path = mask_dir / f"{key.im_id:06d}_{idx:06d}.png"
            if load_masks and mask_path.is_file():  # a mask is optional per instance
                image = _imread(mask_path, field="mask_visib")
                if image.ndim == 3:
                    image = image[:, :, 0]
                if image.shape != size:
                    raise DatasetError(
                        f"mask is {image.shape[1]}×{image.shape[0]}, image is {size[1]}×{size[0]}",
                        path=str(mask_path),
                        field="mask_visib",
                    )
                mask = image > 0
            out.append(
                GroundTruthInstance(
                    obj_id=obj_id, cam_from_obj=cam_from_obj, bbox_visib_xyxy=bbox, mask_visib=mask, visib_fract=visib
                )
            )
        return tuple(out)

    def models(self) -> dict[int, ObjectModel]:
        """The object models from ``ROOT/{models_subdir}`` (cached), metres."""
        if self._models is None:
            self._models = load_models(self.models_dir)
        return self._models

    def targets(self) -> list[dict[str, int]] | None:
        """``test_targets_bop19.json`` as a list of {im_id, inst_count, obj_id, scene_id}, or None."""
        path = self.root / TARGETS_FILE
        if not path.is_file():
            return None
        raw = _read_json(path)
        if not isinstance(raw, list):
            raise DatasetError(f"expected a list, got {type(raw).__name__}", path=str(path))
        out = []
        for i, entry in enumerate(raw):
            if not isinstance(entry, dict):
                raise DatasetError(f"expected an object, got {entry!r:.80}", path=str(path), field=str(i))
            row = {}
            for name in ("im_id", "inst_count", "obj_id", "scene_id"):
                value = entry.get(name)
                if isinstance(value, bool) or not isinstance(value, int):
                    raise DatasetError(f"expected an integer, got {value!r}", path=str(path), field=f"{i}.{name}")
                row[name] = value
            out.append(row)
        return out


def write_extrinsics(
    root: str | os.PathLike[str],
    base_from_cam: np.ndarray,
    *,
    split: str = "test",
    split_type: str | None = None,
) -> list[Path]:
    """Give every frame of a split the same camera extrinsics (a fixed, calibrated camera).

    Sets ``cam_R_w2c`` / ``cam_t_w2c`` (mm) of each entry of each scene's ``scene_camera.json``
    to the inverse of ``base_from_cam``, keeping the other fields; :class:`BopDataset` then reads
    them back as :attr:`Frame.base_from_cam`, so runs report grasps in the robot base frame.

    Args:
        root: dataset root.
        base_from_cam: (4, 4) metres, e.g. from ``posekit calibrate``.
        split, split_type: as in :class:`BopDataset`.

    Returns:
        The rewritten ``scene_camera.json`` files.

    Raises:
        InputError: ``base_from_cam`` is not a rigid 4×4.
        DatasetError: a missing split folder or a malformed ``scene_camera.json``.
    """
    cam_from_world = _invert_rigid(check_rigid("base_from_cam", base_from_cam))
    split_dir = Path(root) / (f"{split}_{split_type}" if split_type else split)
    if not split_dir.is_dir():
        raise DatasetError("split folder not found", path=str(split_dir))
    written = []
    for path in sorted(split_dir.glob("[0-9]*/scene_camera.json")):
        raw = _read_json(path)
        if not isinstance(raw, dict) or not all(isinstance(e, dict) for e in raw.values()):
            raise DatasetError("expected an object of objects keyed by im_id", path=str(path))
        for entry in raw.values():
            entry["cam_R_w2c"] = _floats(cam_from_world[:3, :3])
            entry["cam_t_w2c"] = _floats(cam_from_world[:3, 3] * _MM)
        path.write_text(format_bop_json(raw), encoding="utf-8")
        written.append(path)
    if not written:
        raise DatasetError("no scene folders with a scene_camera.json", path=str(split_dir))
    return written


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------


def _floats(values: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def _write_images(jobs: list[tuple[Path, np.ndarray, list[int]]]) -> None:
    """Encode and write one frame's images (a writer thread's task; cv2 releases the GIL)."""
    for path, image, params in jobs:
        ok, buf = cv2.imencode(path.suffix, image, params)
        if not ok:
            raise InputError(f"cannot encode image {path}")
        path.write_bytes(buf.tobytes())


class BopWriter:
    """Writes frames in the BOP scenewise layout, deterministically.

    Images are written by :meth:`write_frame`; the per-scene ``scene_camera.json``,
    ``scene_gt.json`` and ``scene_gt_info.json`` are accumulated and written by :meth:`close`
    (or on leaving the ``with`` block), replacing those files of the scenes written.

    PNG encoding and file writing run on ``threads`` background threads (the caller renders the
    next frame meanwhile); :meth:`close` waits for them, and an encoding or I/O error is raised
    by the next :meth:`write_frame` or by :meth:`close`. The bytes do not depend on the threads.

    Args:
        root: dataset root.
        split: split folder name (``test``, ``train_pbr``, ``test_primesense``, ...).
        threads: background writer threads; 0 writes each image before :meth:`write_frame`
            returns.
    """

    def __init__(self, root: str | os.PathLike[str], split: str = "test", *, threads: int = 1) -> None:
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 0:
            raise InputError(f"threads: expected an integer ≥ 0, got {threads!r}")
        self.root = Path(root)
        self.split = split
        self.split_dir = self.root / split
        self._threads = threads
        self._pool: ThreadPoolExecutor | None = None
        self._pending: deque[Future[None]] = deque()
        self._dirs: set[Path] = set()
        self._camera: dict[int, dict[int, dict[str, Any]]] = {}
        self._gt: dict[int, dict[int, list[dict[str, Any]]]] = {}
        self._gt_info: dict[int, dict[int, list[dict[str, Any]]]] = {}
        self._has_gt: dict[int, bool] = {}
        self._instances: dict[tuple[int, int], list[int]] = {}
        self._channels: dict[int, tuple[bool, bool]] = {}
        self._closed = False

    def __enter__(self) -> BopWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def write_frame(self, frame: Frame, *, depth_scale: float = 0.1, rgb_format: str = "png") -> None:
        """Write one frame's images and record its camera and ground truth.

        Args:
            frame: the frame; ``frame.frame_id`` gives the scene and image ids.
            depth_scale: millimetres per depth unit (0.1 → 0.1 mm steps, up to 6.5535 m).
            rgb_format: "png" (lossless) or "jpg".

        Raises:
            InputError: a frame written twice, a bad format, or depth out of the uint16 range.
        """
        if self._closed:
            raise InputError("BopWriter: already closed")
        if rgb_format not in ("png", "jpg"):
            raise InputError(f"rgb_format: expected 'png' or 'jpg', got {rgb_format!r}")
        scene_id, im_id = frame.frame_id.scene_id, frame.frame_id.im_id
        scene_cam = self._camera.setdefault(scene_id, {})
        if im_id in scene_cam:
            raise InputError(f"BopWriter: frame {frame.frame_id} written twice")
        # the reader expects every image of a scene folder that has rgb/ (or depth/) to be there
        channels = (frame.rgb is not None, frame.depth is not None)
        if self._channels.setdefault(scene_id, channels) != channels:
            have = [n for n, on in zip(("rgb", "depth"), self._channels[scene_id], strict=True) if on]
            raise InputError(
                f"BopWriter: frame {frame.frame_id} has rgb={channels[0]}, depth={channels[1]} but the "
                f"scene's other frames have {' and '.join(have) or 'neither'}; write it to another scene"
            )
        for idx, inst in enumerate(frame.gt or ()):
            if inst.mask_visib is not None and inst.mask_visib.shape != frame.shape:
                raise InputError(
                    f"frame {frame.frame_id}: gt[{idx}].mask_visib: shape {inst.mask_visib.shape} differs from "
                    f"the image {frame.shape}"
                )
        folder = self.split_dir / f"{scene_id:06d}"
        stem = f"{im_id:06d}"
        depth_raw = None if frame.depth is None else depth_to_uint16(frame.depth, depth_scale)
        jobs: list[tuple[Path, np.ndarray, list[int]]] = []
        if frame.rgb is not None:
            bgr = cv2.cvtColor(np.ascontiguousarray(frame.rgb), cv2.COLOR_RGB2BGR)
            params = _PNG_RGB if rgb_format == "png" else [cv2.IMWRITE_JPEG_QUALITY, _JPG_QUALITY]
            jobs.append((folder / "rgb" / f"{stem}.{rgb_format}", bgr, params))
        if depth_raw is not None:
            jobs.append((folder / "depth" / f"{stem}.png", depth_raw, _PNG_DEPTH))

        entry: dict[str, Any] = {"cam_K": _floats(frame.intrinsics.K), "depth_scale": float(depth_scale)}
        if frame.base_from_cam is not None:
            cam_from_world = _invert_rigid(frame.base_from_cam)
            entry["cam_R_w2c"] = _floats(cam_from_world[:3, :3])
            entry["cam_t_w2c"] = _floats(cam_from_world[:3, 3] * _MM)
        scene_cam[im_id] = entry

        gts, infos = [], []
        measured = None if depth_raw is None else depth_raw > 0
        for idx, inst in enumerate(frame.gt or ()):
            gts.append(
                {
                    "cam_R_m2c": _floats(inst.cam_from_obj[:3, :3]),
                    "cam_t_m2c": _floats(inst.cam_from_obj[:3, 3] * _MM),
                    "obj_id": int(inst.obj_id),
                }
            )
            infos.append(self._gt_info_entry(inst, measured))
            if inst.mask_visib is not None:
                mask = np.multiply(inst.mask_visib, np.uint8(255), dtype=np.uint8)
                jobs.append((folder / "mask_visib" / f"{stem}_{idx:06d}.png", mask, _PNG_MASK))
        self._submit(jobs)
        self._gt.setdefault(scene_id, {})[im_id] = gts
        self._gt_info.setdefault(scene_id, {})[im_id] = infos
        self._has_gt[scene_id] = self._has_gt.get(scene_id, False) or frame.gt is not None
        self._instances[(scene_id, im_id)] = [int(inst.obj_id) for inst in frame.gt or ()]

    def _submit(self, jobs: list[tuple[Path, np.ndarray, list[int]]]) -> None:
        """Write the images now (``threads=0``) or queue them for the writer threads."""
        for folder in {path.parent for path, _, _ in jobs} - self._dirs:
            folder.mkdir(parents=True, exist_ok=True)
            self._dirs.add(folder)
        if self._threads == 0:
            _write_images(jobs)
            return
        while self._pending and (self._pending[0].done() or len(self._pending) >= 2 * self._threads):
            self._pending.popleft().result()  # re-raises a writer thread's error; bounds the queue
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self._threads, thread_name_prefix="bop-writer")
        self._pending.append(self._pool.submit(_write_images, jobs))

    def _drain(self) -> None:
        """Wait for the writer threads; re-raise the first error."""
        try:
            while self._pending:
                self._pending.popleft().result()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True, cancel_futures=True)
                self._pool = None

    @staticmethod
    def _gt_info_entry(inst: GroundTruthInstance, measured: np.ndarray | None) -> dict[str, Any]:
        info: dict[str, Any] = {}
        if inst.bbox_visib_xyxy is not None:
            x0, y0, x1, y1 = (round(float(v)) for v in inst.bbox_visib_xyxy)
            info["bbox_visib"] = [x0, y0, x1 - x0 - 1, y1 - y0 - 1]  # exclusive ends -> BOP w = xmax - xmin
        elif inst.mask_visib is not None:
            ys, xs = np.nonzero(inst.mask_visib)
            info["bbox_visib"] = (
                [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]
                if len(xs)
                else [-1, -1, -1, -1]
            )
        if inst.mask_visib is not None:
            info["px_count_visib"] = int(np.count_nonzero(inst.mask_visib))
            if measured is not None:
                info["px_count_valid"] = int(np.count_nonzero(inst.mask_visib & measured))
        if inst.visib_fract is not None:
            info["visib_fract"] = float(inst.visib_fract)
        return info

    def write_targets(self, targets: Iterable[Mapping[str, int]] | None = None) -> Path:
        """Write ``ROOT/test_targets_bop19.json``.

        Args:
            targets: rows {im_id, inst_count, obj_id, scene_id}; by default one row per object
                id of every frame written, counting its GT instances.

        Returns:
            The written path.
        """
        if targets is None:
            rows = []
            for (scene_id, im_id), obj_ids in self._instances.items():
                for obj_id in sorted(set(obj_ids)):
                    rows.append(
                        {"im_id": im_id, "inst_count": obj_ids.count(obj_id), "obj_id": obj_id, "scene_id": scene_id}
                    )
        else:
            rows = []
            for i, t in enumerate(targets):
                try:
                    rows.append({k: int(t[k]) for k in ("im_id", "inst_count", "obj_id", "scene_id")})
                except (KeyError, TypeError, ValueError) as err:
                    raise InputError(
                        f"targets[{i}]: expected integer im_id, inst_count, obj_id, scene_id: {err}"
                    ) from err
        rows.sort(key=lambda r: (r["scene_id"], r["im_id"], r["obj_id"]))
        path = self.root / TARGETS_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(format_bop_json(rows), encoding="utf-8")
        return path

    def close(self) -> None:
        """Wait for the image writer threads, then write the per-scene JSON files. Idempotent.

        Raises:
            InputError: an image could not be encoded or written (the JSON files are not written).
        """
        if self._closed:
            return
        self._closed = True
        self._drain()
        for scene_id in sorted(self._camera):
            folder = self.split_dir / f"{scene_id:06d}"
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "scene_camera.json").write_text(format_bop_json(self._camera[scene_id]), encoding="utf-8")
            if self._has_gt.get(scene_id):
                (folder / "scene_gt.json").write_text(format_bop_json(self._gt[scene_id]), encoding="utf-8")
                (folder / "scene_gt_info.json").write_text(format_bop_json(self._gt_info[scene_id]), encoding="utf-8")


# --------------------------------------------------------------------------------------------
# Results CSV
# --------------------------------------------------------------------------------------------


def results_csv_name(method: str, dataset: str, split: str = "test") -> str:
    """BOP results file name ``METHOD_DATASET-SPLIT.csv``; METHOD may not contain ``_``."""
    if not method:
        raise InputError("results_csv_name: method name is empty")
    if "_" in method:
        raise InputError(
            f"results_csv_name: method {method!r} contains '_', which BOP uses to split METHOD_DATASET; "
            f"use '-' instead (e.g. {method.replace('_', '-')!r})"
        )
    for label, value in (("method", method), ("dataset", dataset), ("split", split)):
        if not value or any(c in value for c in "/\\,"):
            raise InputError(f"results_csv_name: bad {label} {value!r}")
    return f"{method}_{dataset}-{split}.csv"


def write_results_csv(path: str | os.PathLike[str], rows: Iterable[Mapping[str, Any]]) -> Path:
    """Write pose estimates as a BOP19 results CSV.

    Args:
        path: output file.
        rows: dicts with scene_id, im_id, obj_id, score, cam_from_obj ((4, 4) metres) and
            optionally time (seconds, the same for every row of one image; -1 when unknown).

    Raises:
        InputError: a missing field, a non-rigid pose, or different times within one image.
    """
    lines = [RESULTS_HEADER]
    times: dict[tuple[int, int], float] = {}
    for i, row in enumerate(rows):
        try:
            scene_id, im_id, obj_id = int(row["scene_id"]), int(row["im_id"]), int(row["obj_id"])
            score = float(row["score"])
            seconds = float(row.get("time", -1.0))
            cam_from_obj = row["cam_from_obj"]
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(
                f"results row {i}: expected scene_id, im_id, obj_id, score, cam_from_obj: {err!r}"
            ) from err
        if not (math.isfinite(score) and math.isfinite(seconds)):
            raise InputError(f"results row {i}: score and time must be finite, got {score}, {seconds}")
        mat = check_rigid(f"results row {i}.cam_from_obj", cam_from_obj)
        prev = times.setdefault((scene_id, im_id), seconds)
        if abs(prev - seconds) > 1e-3:
            raise InputError(
                f"results row {i}: time {seconds} s differs from {prev} s of another row of scene {scene_id} "
                f"image {im_id}; BOP needs one time per image"
            )
        rot = " ".join(repr(v) for v in _floats(mat[:3, :3]))
        trans = " ".join(repr(v) for v in _floats(mat[:3, 3] * _MM))
        lines.append(f"{scene_id},{im_id},{obj_id},{score!r},{rot},{trans},{seconds!r}")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return out


def read_results_csv(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read a BOP19 results CSV.

    Returns:
        dicts with scene_id, im_id, obj_id, score, cam_from_obj ((4, 4) metres, the rotation as
        written — not re-orthonormalised) and time (seconds, as written: BOP's -1 means unknown,
        and a nan or inf is kept, so callers treat a negative or non-finite time as unknown).

    Raises:
        DatasetError: missing file, a malformed line or a non-finite score (the line named).
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError("results file not found", path=str(path))
    out = []
    with open(path, newline="", encoding="utf-8") as f:
        for line_no, fields in enumerate(csv.reader(f), start=1):
            if not fields or (len(fields) == 1 and not fields[0].strip()):
                continue
            if line_no == 1 and ",".join(fields).strip() == RESULTS_HEADER:
                continue
            where = f"line {line_no}"
            if len(fields) != 7:
                raise DatasetError(f"expected 7 comma-separated fields, got {len(fields)}", path=str(path), field=where)
            try:
                scene_id, im_id, obj_id = int(fields[0]), int(fields[1]), int(fields[2])
                score, seconds = float(fields[3]), float(fields[6])
                rot = [float(v) for v in fields[4].split()]
                trans = [float(v) for v in fields[5].split()]
            except ValueError as err:
                raise DatasetError(f"bad number: {err}", path=str(path), field=where) from err
            if not math.isfinite(score):
                raise DatasetError(
                    f"expected a finite score, got {fields[3]!r}", path=str(path), field=f"{where}.score"
                )
            mat = np.eye(4)
            mat[:3, :3] = _numbers(rot, 9, path=path, field=f"{where}.R").reshape(3, 3)
            mat[:3, 3] = _numbers(trans, 3, path=path, field=f"{where}.t") / _MM
            out.append(
                {
                    "scene_id": scene_id,
                    "im_id": im_id,
                    "obj_id": obj_id,
                    "score": score,
                    "cam_from_obj": mat,
                    "time": seconds,
                }
            )
    return out
