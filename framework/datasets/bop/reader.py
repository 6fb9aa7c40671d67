"""A lazy reader of BOP dataset splits (scenewise layout), in SI units."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from posekit.datasets.bop.layout import _MM, TARGETS_FILE, _invert_rigid, depth_from_uint16
from posekit.datasets.models import _numbers, _read_json, load_models
from posekit.errors import DatasetError, InputError
from posekit.lazy import lazy_module
from posekit.types import CameraIntrinsics, Frame, FrameId, GroundTruthInstance, ObjectModel, check_rigid

cv2 = lazy_module("cv2")

_RGB_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


def _is_ascii_int(name: str) -> bool:
    """True for ASCII digits only: str.isdigit() and int() also take '٠' or '１' (Unicode digits)."""
    return name.isascii() and name.isdigit()


def _int_key(key: str, *, path: Path) -> int:
    if not _is_ascii_int(key):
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


def _first_existing(folder: Path, stem: str, suffixes: Iterable[str]) -> Path | None:
    for suffix in suffixes:
        candidate = folder / f"{stem}{suffix}"
        if candidate.is_file():
            return candidate
    return None


def _imread(path: Path, *, field: str) -> np.ndarray:
    """Read an image unchanged (cv2), raising DatasetError for a missing or undecodable file."""
    if not path.is_file():
        what = "not a file" if path.exists() else "image file not found"
        raise DatasetError(what, path=str(path), field=field)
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
            {
                int(p.name)
                for p in self.split_dir.iterdir()
                if p.is_dir() and _is_ascii_int(p.name) and (wanted is None or int(p.name) in wanted)
            }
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
        # read and checked now, so that a broken targets file stops a run before its first frame
        self._targets = self._read_targets()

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
            if load_masks and mask_path.exists():  # a mask is optional per instance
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
        """``test_targets_bop19.json`` as a list of {im_id, inst_count, obj_id, scene_id}, or None.

        The file is read and checked when the dataset is opened; this returns a copy.
        """
        return None if self._targets is None else [dict(row) for row in self._targets]

    def _read_targets(self) -> list[dict[str, int]] | None:
        path = self.root / TARGETS_FILE
        if not path.is_file():
            return None
        raw = _read_json(path)
        if not isinstance(raw, list):
            raise DatasetError(f"expected a list, got {type(raw).__name__}", path=str(path))
        out = []
        seen: dict[tuple[int, int, int], int] = {}
        for i, entry in enumerate(raw):
            if not isinstance(entry, dict):
                raise DatasetError(f"expected an object, got {entry!r:.80}", path=str(path), field=str(i))
            row = {}
            for name in ("im_id", "inst_count", "obj_id", "scene_id"):
                value = entry.get(name)
                if isinstance(value, bool) or not isinstance(value, int):
                    raise DatasetError(f"expected an integer, got {value!r:.80}", path=str(path), field=f"{i}.{name}")
                least = 1 if name == "inst_count" else 0
                if value < least:
                    raise DatasetError(
                        f"expected an integer >= {least}, got {value}", path=str(path), field=f"{i}.{name}"
                    )
                row[name] = value
            # a repeated target would count its instances twice in the AR denominator
            first = seen.setdefault((row["scene_id"], row["im_id"], row["obj_id"]), i)
            if first != i:
                raise DatasetError(f"same scene_id, im_id and obj_id as entry {first}", path=str(path), field=str(i))
            out.append(row)
        return out
