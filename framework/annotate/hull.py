"""Visual-hull box annotation of an image set (paper 001 §V-A), from files.

Camera poses come from a ChArUco (or chessboard) board seen in every image
(:func:`board_cameras`, the detection and PnP of ``posekit calibrate``); about 10 views are picked by
farthest-point sampling of the camera centres (:func:`pick_views`), the user boxes the object in
those (:func:`write_boxes_template`, :func:`read_boxes`), and the boxes' visual hull gives a box
in every other view (:func:`annotate_views`). :func:`write_hull_dataset` writes the result as the
YOLO + COCO layout of :mod:`posekit.learn.data.writer`.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posekit.errors import ConfigError, DatasetError, InputError
from posekit.geometry import visual_hull as vh
from posekit.geometry.calibration import BoardSpec, board_pose, detect_board, read_gray
from posekit.types import CameraIntrinsics

__all__ = [
    "BOXES_FORMAT",
    "MIN_BOXED",
    "BoardCameras",
    "HullAnnotation",
    "annotate_views",
    "board_cameras",
    "pick_views",
    "read_boxes",
    "write_boxes_template",
    "write_hull_dataset",
]

#: The ``format`` field of a boxes file.
BOXES_FORMAT = "posekit-visual-hull-boxes/1"
#: Boxed views the hull needs at least (two frusta leave the depth along their baseline open).
MIN_BOXED = 3
_BOX_HELP = "x0, y0, x1, y1 in pixels: the top-left and bottom-right corners of the object's box (pixel edges)"
_OWNED_DIRS = ("images", "labels", "annotations")
_OWNED_FILES = ("dataset.yaml", "classes.json", "cameras.json", "boxes.json", "hull.ply", "summary.json")
_MM = 1000.0


@dataclass(frozen=True)
class BoardCameras:
    """The images in which the board was found, with their camera poses in the board frame.

    Attributes:
        paths: (V,) image files.
        cams_from_board: (V, 4, 4) metres.
        reprojection_px: (V,) RMS corner reprojection error of each pose.
        skipped: names of the images without the board.
        intrinsics: the camera.
    """

    paths: list[Path]
    cams_from_board: np.ndarray
    reprojection_px: np.ndarray
    skipped: list[str]
    intrinsics: CameraIntrinsics

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.paths]

    def centres_m(self) -> np.ndarray:
        """(V, 3) camera centres in the board frame, metres."""
        rot, trans = self.cams_from_board[:, :3, :3], self.cams_from_board[:, :3, 3]
        return -np.einsum("vji,vj->vi", rot, trans)


def board_cameras(
    images: Sequence[str | Path],
    board: BoardSpec,
    intrinsics: CameraIntrinsics,
    *,
    min_views: int,
    progress: Callable[[int, int], None] | None = None,
) -> BoardCameras:
    """Detect the board in every image and solve ``cam_from_board`` (as ``posekit calibrate`` does).

    Args:
        images: (N,) image files.
        board, intrinsics: the board and the camera (its size must match the images).
        min_views: fewer images with the board found than this is an error.
        progress: called as ``progress(done, total)`` after each image.

    Raises:
        DatasetError: an unreadable image or a wrong image size (names the file).
        InputError: fewer than ``min_views`` images with the board found (lists the skipped ones).
    """
    paths = [Path(p) for p in images]
    kept, poses, rms, skipped = [], [], [], []
    for k, path in enumerate(paths):
        obs = detect_board(read_gray(path, intrinsics), board, name=path.name)
        if obs is None:
            skipped.append(path.name)
        else:
            pose, err = board_pose(obs, intrinsics)
            kept.append(path)
            poses.append(pose)
            rms.append(err)
        if progress is not None:
            progress(k + 1, len(paths))
    if len(kept) < min_views:
        what = f"{board.cols}×{board.rows} {board.kind}"
        raise InputError(
            f"the {what} board was found in {len(kept)} of {len(paths)} images, fewer than the {min_views} needed "
            f"(check --board, --board-size, which counts squares, --square-mm and --dictionary); "
            f"not found in: {', '.join(skipped[:10])}{' ...' if len(skipped) > 10 else ''}"
        )
    return BoardCameras(kept, np.array(poses).reshape(-1, 4, 4), np.array(rms), skipped, intrinsics)


def pick_views(cameras: BoardCameras, k: int) -> list[str]:
    """The names of ``k`` views spread over the camera positions (farthest-point sampling, paper 001 §V-A).

    Starts from the camera farthest from the mean camera position, so the pick does not depend
    on the file order's first image.
    """
    centres = cameras.centres_m()
    start = int(np.argmax(np.linalg.norm(centres - centres.mean(axis=0), axis=1)))
    return [cameras.names[i] for i in vh.farthest_views(centres, int(k), start=start)]


def write_boxes_template(path: str | Path, names: Sequence[str], image_size: tuple[int, int]) -> Path:
    """A boxes file listing ``names`` with empty (null) boxes, for the user to fill."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    content = {
        "format": BOXES_FORMAT,
        "image_size": [int(image_size[0]), int(image_size[1])],
        "box": _BOX_HELP,
        "boxes": {name: None for name in names},
    }
    out.write_text(json.dumps(content, indent=2) + "\n", encoding="utf-8")
    return out


def _box_entry(value: Any, *, src: str, name: str, size: tuple[int, int]) -> np.ndarray | None:
    """One box of a boxes file, checked: None (not boxed) or (4,) float64 inside the image."""
    where = f"boxes.{name}"
    if value is None or (isinstance(value, list) and not value):
        return None
    ok = isinstance(value, list) and len(value) == 4 and all(isinstance(v, (int, float)) for v in value)
    if not ok or isinstance(value, bool) or any(isinstance(v, bool) for v in value):
        raise DatasetError(f"expected [x0, y0, x1, y1] ({_BOX_HELP}), got {value!r:.80}", path=src, field=where)
    box = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(box)) or box[2] <= box[0] or box[3] <= box[1]:
        raise DatasetError(f"expected x0 < x1 and y0 < y1, got {value!r}", path=src, field=where)
    w, h = size
    if box[0] < 0 or box[1] < 0 or box[2] > w or box[3] > h:
        raise DatasetError(f"box {value!r} is outside the {w}×{h} image", path=src, field=where)
    return box


def read_boxes(path: str | Path, cameras: BoardCameras) -> dict[str, np.ndarray]:
    """The user's boxes: image name -> (4,) ``[x0, y0, x1, y1]`` pixel edges (null entries left out).

    Raises:
        DatasetError: a missing or malformed file, an image not among ``cameras`` (unknown or
            without the board), a malformed box or one outside the image (names file, field, value).
        InputError: fewer than :data:`MIN_BOXED` boxes.
    """
    src = Path(path)
    if not src.is_file():
        raise DatasetError("boxes file not found", path=str(src))
    try:
        data = json.loads(src.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"cannot read: {err}", path=str(src)) from err
    except json.JSONDecodeError as err:
        raise DatasetError(f"malformed JSON: {err.msg} at line {err.lineno}", path=str(src)) from err
    if not isinstance(data, Mapping) or not isinstance(data.get("boxes"), Mapping):
        raise DatasetError("expected an object with a 'boxes' mapping image -> [x0, y0, x1, y1]", path=str(src))
    size = (cameras.intrinsics.width, cameras.intrinsics.height)
    known = set(cameras.names)
    out = {}
    for name, value in data["boxes"].items():
        box = _box_entry(value, src=str(src), name=str(name), size=size)
        if box is None:
            continue
        if name not in known:
            why = "the board was not found in it" if name in cameras.skipped else "no such image in the folder"
            raise DatasetError(f"cannot use this box: {why}", path=str(src), field=f"boxes.{name}")
        out[str(name)] = box
    if len(out) < MIN_BOXED:
        raise InputError(
            f"{src}: boxes: {len(out)} boxed views, the visual hull needs at least {MIN_BOXED} "
            "(paper 001 §V-A boxes 8-10); fill in the null entries"
        )
    return out


@dataclass(frozen=True)
class HullAnnotation:
    """Boxes for every view from the visual hull of a few.

    Attributes:
        hull: the carved voxel grid (board frame).
        boxes_xyxy: (V, 4) pixel-edge boxes for ``cameras.paths`` (the user's own in boxed views; NaN
            where the hull is outside the image).
        boxed: (V,) True where the box is the user's.
        reprojected_iou: (B,) IoU of the hull's box with the user's box in each boxed view (1 = consistent).
    """

    hull: vh.VoxelHull
    boxes_xyxy: np.ndarray
    boxed: np.ndarray
    reprojected_iou: np.ndarray
    search_bounds_m: np.ndarray = field(repr=False)


def _search_bounds(cameras: BoardCameras, board: BoardSpec) -> np.ndarray:
    """Where the object may be: the box around the cameras and the board, grown by a quarter of its diagonal."""
    extent = np.array([[0.0, 0.0, 0.0], [board.cols * board.square_m, board.rows * board.square_m, 0.0]])
    pts = np.concatenate([cameras.centres_m(), extent])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.25 * float(np.linalg.norm(hi - lo))
    return np.stack([lo - pad, hi + pad])


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) IoU of (N, 4) xyxy boxes row by row (0 where a row is NaN)."""
    w = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    h = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    inter = w * h
    union = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.nan_to_num(inter / union, nan=0.0)


def annotate_views(
    cameras: BoardCameras, boxes: Mapping[str, np.ndarray], board: BoardSpec, *, voxel_m: float
) -> HullAnnotation:
    """Carve the boxes' visual hull and project it into every view (paper 001 §V-A).

    Raises:
        InputError: fewer than :data:`MIN_BOXED` boxes, boxes whose frusta do not meet (an empty
            hull), or a hull that reaches the carving region's border (the boxed views do not
            enclose the object from enough directions).
    """
    if len(boxes) < MIN_BOXED:
        raise InputError(f"boxes: {len(boxes)} boxed views, the visual hull needs at least {MIN_BOXED}")
    index = {name: i for i, name in enumerate(cameras.names)}
    unknown = sorted(set(boxes) - set(index))
    if unknown:
        raise InputError(f"boxes: no camera pose for {unknown[:5]} (not an image with the board found)")
    names = sorted(boxes, key=index.__getitem__)
    sel = np.array([index[name] for name in names], dtype=np.int64)
    poses, K = cameras.cams_from_board[sel], cameras.intrinsics.K
    box_arr = np.array([boxes[name] for name in names], dtype=np.float64)
    search = _search_bounds(cameras, board)
    bounds = vh.hull_bounds(poses, K, box_arr, search)
    hint = f"boxed views: {', '.join(names)}"
    if bounds is None:
        raise InputError(f"boxes: the boxed views' frusta do not meet, the hull is empty (check the boxes; {hint})")
    hull = vh.carve_from_boxes(poses, K, box_arr, bounds, voxel_m)
    if not hull.n_occupied:
        raise InputError(
            f"boxes: the visual hull is empty at {voxel_m * _MM:g} mm voxels (check the boxes, or use smaller "
            f"--voxel-mm; {hint})"
        )
    if np.any(np.isclose(bounds, search)) and hull.touches_bounds():
        raise InputError(
            "boxes: the visual hull reaches the border of the carving region: the boxed views do not enclose the "
            f"object; box views from more directions (all around and from above; {hint})"
        )
    size = (cameras.intrinsics.width, cameras.intrinsics.height)
    out = vh.hull_boxes(hull, cameras.cams_from_board, K, size)
    iou = _iou(out[sel], box_arr)
    out[sel] = box_arr
    boxed = np.zeros(len(cameras.paths), dtype=bool)
    boxed[sel] = True
    return HullAnnotation(hull, out, boxed, iou, search)


def _prepare_out(out: Path) -> None:
    """Create ``out``; clear this writer's previous results; refuse a folder holding other files."""
    if out.exists() and not out.is_dir():
        raise ConfigError("exists and is not a folder", file=str(out), field="--out")
    if out.is_dir():
        foreign = sorted(p.name for p in out.iterdir() if p.name not in _OWNED_DIRS + _OWNED_FILES)
        if foreign:
            raise ConfigError(
                f"the folder holds files that are not a visual-hull annotation ({', '.join(foreign[:5])}); "
                "choose an empty folder",
                file=str(out), field="--out",
            )  # fmt: skip
        for name in _OWNED_DIRS:
            if (out / name).is_dir():
                shutil.rmtree(out / name)
    for kind in ("images", "labels"):
        for split in ("train", "val"):
            (out / kind / split).mkdir(parents=True, exist_ok=True)
    (out / "annotations").mkdir(parents=True, exist_ok=True)


def _write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    import trimesh

    trimesh.Trimesh(vertices=vertices, faces=faces, process=False).export(str(path))


def _class_files(out: Path, obj_id: int, name: str, size: tuple[int, int]) -> None:
    """dataset.yaml (ultralytics) and classes.json, as :mod:`posekit.learn.data.writer` writes them."""
    yaml_text = "\n".join(
        [
            "# posekit annotate visual-hull: boxes from the visual hull of a few (paper 001 §V-A)",
            f"path: {json.dumps(str(out.resolve()))}",
            "train: images/train",
            "val: images/val",
            "nc: 1",
            "names:",
            f"  0: {json.dumps(name)}",
        ]
    )
    (out / "dataset.yaml").write_text(yaml_text + "\n", encoding="utf-8")
    classes = {"classes": [{"index": 0, "obj_id": obj_id, "name": name}], "keypoint_names": None,
               "image_size": list(size)}  # fmt: skip
    (out / "classes.json").write_text(json.dumps(classes, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")


def _coco_split(
    split: str, entries: list[tuple[str, np.ndarray]], obj_id: int, name: str, size: tuple[int, int]
) -> dict[str, Any]:
    """COCO JSON of one split: entries are (file name, (4,) box or NaN)."""
    from posekit.learn.data.writer import _coco_records

    w, h = size
    images, annotations = [], []
    for k, (file_name, box) in enumerate(entries, start=1):
        images.append({"id": k, "file_name": file_name, "width": w, "height": h})
        if np.all(np.isfinite(box)):
            sample = _sample(box)
            for rec in _coco_records(sample, [obj_id]):
                annotations.append({"id": len(annotations) + 1, "image_id": k, **rec})
    categories = [{"id": obj_id, "name": name, "supercategory": "object"}]
    info = {"description": f"posekit annotate visual-hull (paper 001 §V-A), {split}"}
    return {"info": info, "images": images, "annotations": annotations, "categories": categories}


def _sample(box: np.ndarray) -> Any:
    """A one-object :class:`~posekit.learn.data.sampler.DetectionSample` for the writer's label helpers."""
    from posekit.learn.data.sampler import DetectionSample

    area = float((box[2] - box[0]) * (box[3] - box[1]))
    return DetectionSample(np.zeros((1, 1, 3), np.uint8), box[None].astype(np.float32), np.zeros(1, np.int64), None,
                           np.array([area], np.float32))  # fmt: skip


def write_hull_dataset(
    out: str | Path,
    cameras: BoardCameras,
    result: HullAnnotation,
    *,
    obj_id: int = 1,
    name: str = "object",
    val_every: int = 10,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write the images with their boxes as a detection dataset, the hull and a summary.

    Layout of ``out`` (that of :mod:`posekit.learn.data.writer`): ``images/{train,val}/`` (the
    images, copied), ``labels/{train,val}/*.txt`` (YOLO), ``annotations/{train,val}.json`` (COCO),
    ``dataset.yaml``, ``classes.json``; plus ``hull.ply`` (the voxel hull's surface, board frame,
    metres), ``cameras.json`` (``cam_from_board`` per image) and ``summary.json``. Every
    ``val_every``-th image goes to ``val`` (paper 001: a 9:1 split).

    Returns:
        The summary (also written to ``summary.json``).
    """
    from posekit.learn.data.writer import _yolo_lines

    root = Path(out)
    _prepare_out(root)
    size = (cameras.intrinsics.width, cameras.intrinsics.height)
    splits: dict[str, list[tuple[str, np.ndarray]]] = {"train": [], "val": []}
    for k, (path, box) in enumerate(zip(cameras.paths, result.boxes_xyxy, strict=True)):
        split = "val" if val_every > 0 and k % val_every == val_every - 1 else "train"
        shutil.copyfile(path, root / "images" / split / path.name)
        label = _yolo_lines(_sample(box), size) if np.all(np.isfinite(box)) else ""
        (root / "labels" / split / f"{path.stem}.txt").write_text(label, encoding="utf-8")
        splits[split].append((path.name, box))
    for split, entries in splits.items():
        coco = _coco_split(split, entries, obj_id, name, size)
        text = json.dumps(coco, ensure_ascii=False, separators=(",", ":"))
        (root / "annotations" / f"{split}.json").write_text(text + "\n", encoding="utf-8")
    _class_files(root, obj_id, name, size)
    _write_ply(root / "hull.ply", *result.hull.surface_mesh())
    write_cameras(root / "cameras.json", cameras)
    summary = _summary(cameras, result, splits, extra)
    (root / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def write_cameras(path: str | Path, cameras: BoardCameras) -> Path:
    """``cam_from_board`` (4×4, metres) and the board's reprojection RMS per image, and the skipped images."""
    views = {
        p.name: {"cam_from_board": np.round(pose, 9).tolist(), "reprojection_rms_px": round(float(rms), 4)}
        for p, pose, rms in zip(cameras.paths, cameras.cams_from_board, cameras.reprojection_px, strict=True)
    }
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    content = {"intrinsics": cameras.intrinsics.to_dict(), "views": views, "skipped": cameras.skipped}
    out.write_text(json.dumps(content, indent=1) + "\n", encoding="utf-8")
    return out


def _summary(
    cameras: BoardCameras,
    result: HullAnnotation,
    splits: Mapping[str, list[tuple[str, np.ndarray]]],
    extra: Mapping[str, Any] | None,
) -> dict[str, Any]:
    hull = result.hull
    bounds = hull.bounds_m()
    labelled = np.all(np.isfinite(result.boxes_xyxy), axis=1)
    boxed_names = [n for n, b in zip(cameras.names, result.boxed, strict=True) if b]
    return {
        "images": len(cameras.paths) + len(cameras.skipped),
        "board_found": len(cameras.paths),
        "skipped": cameras.skipped,
        "boxed_views": boxed_names,
        "labelled": int(labelled.sum()),
        "hull_outside_image": [n for n, ok in zip(cameras.names, labelled, strict=True) if not ok],
        "train": len(splits["train"]),
        "val": len(splits["val"]),
        "voxel_mm": hull.voxel_m * _MM,
        "hull_voxels": hull.n_occupied,
        "hull_volume_cm3": round(hull.n_occupied * hull.voxel_m**3 * 1e6, 3),
        "hull_bounds_mm": np.round(bounds * _MM, 2).tolist(),
        "reprojected_iou_min": round(float(result.reprojected_iou.min()), 4),
        "reprojected_iou": {n: round(float(v), 4) for n, v in zip(boxed_names, result.reprojected_iou, strict=True)},
        "board_reprojection_rms_px_max": round(float(cameras.reprojection_px.max()), 4),
        **(dict(extra) if extra else {}),
    }
