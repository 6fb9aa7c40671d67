"""A deterministic writer of BOP dataset splits (images on background threads), and fixed-camera extrinsics."""

from __future__ import annotations

import functools
import os
from collections import deque
from collections.abc import Iterable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from posekit.datasets.bop.layout import _MM, TARGETS_FILE, _floats, _invert_rigid, depth_to_uint16
from posekit.datasets.models import _read_json, format_bop_json
from posekit.errors import DatasetError, InputError
from posekit.lazy import lazy_module
from posekit.types import Frame, GroundTruthInstance, check_rigid

cv2 = lazy_module("cv2")


@functools.cache
def _png_params(kind: str) -> list[int]:
    """cv2.imwrite flags fixed so that the same image gives the same bytes: zlib level 1 and one row
    filter per kind ("up" + run lengths for ``rgb``, none for ``depth``, run lengths for ``mask``)."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER]
    params.append(cv2.IMWRITE_PNG_FILTER_UP if kind == "rgb" else cv2.IMWRITE_PNG_FILTER_NONE)
    if kind != "depth":
        params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    return params


_JPG_QUALITY = 95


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
        self._check_frame(frame, rgb_format)
        scene_id, im_id = frame.frame_id.scene_id, frame.frame_id.im_id
        scene_cam = self._camera.setdefault(scene_id, {})
        folder = self.split_dir / f"{scene_id:06d}"
        stem = f"{im_id:06d}"
        depth_raw = None if frame.depth is None else depth_to_uint16(frame.depth, depth_scale)
        jobs: list[tuple[Path, np.ndarray, list[int]]] = []
        if frame.rgb is not None:
            bgr = cv2.cvtColor(np.ascontiguousarray(frame.rgb), cv2.COLOR_RGB2BGR)
            params = _png_params("rgb") if rgb_format == "png" else [cv2.IMWRITE_JPEG_QUALITY, _JPG_QUALITY]
            jobs.append((folder / "rgb" / f"{stem}.{rgb_format}", bgr, params))
        if depth_raw is not None:
            jobs.append((folder / "depth" / f"{stem}.png", depth_raw, _png_params("depth")))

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
                jobs.append((folder / "mask_visib" / f"{stem}_{idx:06d}.png", mask, _png_params("mask")))
        self._submit(jobs)
        self._gt.setdefault(scene_id, {})[im_id] = gts
        self._gt_info.setdefault(scene_id, {})[im_id] = infos
        self._has_gt[scene_id] = self._has_gt.get(scene_id, False) or frame.gt is not None
        self._instances[(scene_id, im_id)] = [int(inst.obj_id) for inst in frame.gt or ()]

    def _check_frame(self, frame: Frame, rgb_format: str) -> None:
        """Refuse a closed writer, a bad format, a frame written twice, a scene's mixed channels
        and masks of the wrong size."""
        if self._closed:
            raise InputError("BopWriter: already closed")
        if rgb_format not in ("png", "jpg"):
            raise InputError(f"rgb_format: expected 'png' or 'jpg', got {rgb_format!r}")
        scene_id, im_id = frame.frame_id.scene_id, frame.frame_id.im_id
        if im_id in self._camera.setdefault(scene_id, {}):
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
