"""Object shots from the user's photos on a plain background, cut out automatically (paper 000 §III-A).

The cut-out is a colour threshold refined by GrabCut: the background colour is the median of
the photo's border; pixels far from it in CIE Lab (Otsu's threshold on the distance) seed the
object; :func:`cv2.grabCut` then refines that seed (its sure core, probable seed, probable ring
and sure far background), and the largest connected region is kept.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from posekit.errors import ConfigError, DatasetError
from posekit.learn.data.shots import Shot
from posekit.types import ObjectModel

__all__ = ["IMAGE_SUFFIXES", "cut_out", "image_files", "photo_classes", "photo_shot", "photo_shots", "read_rgb"]

#: File suffixes read as images.
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
_WORK_SIDE = 480  # GrabCut runs on a copy with this longest side (it is O(pixels · iterations))
_BORDER = 0.04  # share of each side read as the background sample
_OBJ_DIR = re.compile(r"^(?:obj_)?0*(\d+)$")


def read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file; :class:`DatasetError` naming the file when unreadable."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError("not a readable image", path=str(path))
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def image_files(folder: Path, option: str) -> list[Path]:
    """Sorted image files of ``folder``; :class:`ConfigError` naming ``option`` when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError("folder not found", file=str(folder), field=option)
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ConfigError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in the folder", file=str(folder), field=option)
    return files


def _largest_regions(mask: np.ndarray, keep: float = 0.1) -> np.ndarray:
    """``mask`` without the connected regions smaller than ``keep`` × the largest."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return mask.astype(bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    good = np.flatnonzero(areas >= keep * areas.max()) + 1
    return np.isin(labels, good)


def _seed_mask(lab: np.ndarray) -> np.ndarray:
    """Pixels far from the border's median colour (Otsu's threshold on the Lab distance)."""
    h, w = lab.shape[:2]
    b = max(2, round(_BORDER * min(h, w)))
    border = np.concatenate([lab[:b].reshape(-1, 3), lab[-b:].reshape(-1, 3), lab[:, :b].reshape(-1, 3),
                             lab[:, -b:].reshape(-1, 3)])  # fmt: skip
    dist = np.linalg.norm(lab - np.median(border, axis=0), axis=2)
    floor = float(np.percentile(np.linalg.norm(border - np.median(border, axis=0), axis=1), 99))
    scaled = np.clip(dist * (255.0 / max(float(dist.max()), 1e-6)), 0, 255).astype(np.uint8)
    otsu, _ = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    seed = dist > max(otsu * max(float(dist.max()), 1e-6) / 255.0, floor)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    seed = cv2.morphologyEx(seed.astype(np.uint8), cv2.MORPH_OPEN, kernel)
    seed = cv2.morphologyEx(seed, cv2.MORPH_CLOSE, kernel)
    return _largest_regions(seed)


def cut_out(image: np.ndarray, *, iterations: int = 5) -> np.ndarray:
    """(H, W) bool mask of the object in a photo on a plain background (threshold seed + GrabCut).

    Args:
        image: (H, W, 3) uint8 RGB.
        iterations: GrabCut iterations.

    Returns:
        The mask, empty when no object stands out from the background.
    """
    h, w = image.shape[:2]
    f = min(1.0, _WORK_SIDE / max(h, w))
    small = cv2.resize(image, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)
    lab = cv2.cvtColor(small, cv2.COLOR_RGB2LAB).astype(np.float32)
    seed = _seed_mask(lab)
    if seed.sum() < 16 or seed.mean() > 0.95:
        return np.zeros((h, w), dtype=bool)
    r = max(3, round(0.02 * max(small.shape[:2])))
    ring = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    seed8 = seed.astype(np.uint8)
    gc = np.full(seed.shape, cv2.GC_BGD, dtype=np.uint8)
    gc[cv2.dilate(seed8, ring, iterations=2) > 0] = cv2.GC_PR_BGD
    gc[seed] = cv2.GC_PR_FGD
    gc[cv2.erode(seed8, ring) > 0] = cv2.GC_FGD
    cv2.setRNGSeed(0)  # GrabCut's GMM initialisation draws from OpenCV's RNG
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    bgr = cv2.cvtColor(small, cv2.COLOR_RGB2BGR)
    cv2.grabCut(bgr, gc, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    fg = _largest_regions((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD))
    if f < 1.0:
        up = cv2.resize(fg.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        fg = up > 0.5
    return fg


def photo_shot(path: Path) -> Shot:
    """A shot cut out of one photo (:func:`cut_out`), cropped to the object; no keypoints, no scale.

    Raises:
        DatasetError: unreadable photo, or no object found against its background.
    """
    image = read_rgb(path)
    mask = cut_out(image)
    if not mask.any():
        raise DatasetError("no object found against a plain background", path=str(path))
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    crop = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    m = mask[crop]
    rgb = np.where(m[..., None], image[crop], 0).astype(np.uint8)
    return Shot(np.ascontiguousarray(rgb), m.astype(np.uint8) * np.uint8(255), None, None)


def photo_classes(folder: Path, models: Mapping[int, ObjectModel]) -> dict[int, tuple[str, list[Path]]]:
    """The photos of each class in ``folder``: obj_id → (name, image files).

    ``folder/<class>/*.jpg`` with <class> a model name, an obj_id or ``obj_%06d``; a folder of
    images alone is the only class when there is one model. Without models, the sub-folders are
    the classes (ids from their names when all are ids, else 1, 2, ... in sorted order).

    Raises:
        ConfigError: missing folder, no images, or a sub-folder that names no model.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError("folder not found", file=str(folder), field="photos")
    subdirs = sorted(p for p in folder.iterdir() if p.is_dir())
    if not subdirs:
        if len(models) != 1:
            raise ConfigError("put each class's photos in a sub-folder named after it", file=str(folder),
                              field="photos")  # fmt: skip
        (obj_id, model), = models.items()  # fmt: skip
        return {obj_id: (model.name, image_files(folder, "photos"))}
    by_name = {m.name: i for i, m in models.items()}
    ids = [_OBJ_DIR.match(p.name) for p in subdirs]
    out: dict[int, tuple[str, list[Path]]] = {}
    for k, sub in enumerate(subdirs):
        match = ids[k]
        if models:
            obj_id = by_name.get(sub.name, int(match.group(1)) if match else -1)
            if obj_id not in models:
                known = ", ".join(f"{i} ({m.name})" for i, m in models.items())
                raise ConfigError(f"sub-folder names no model; known: {known}", file=str(sub), field="photos")
            name = models[obj_id].name
        else:
            obj_id = int(match.group(1)) if match and all(ids) else k + 1
            name = sub.name
        if obj_id in out:
            raise ConfigError(f"a second sub-folder for obj_id {obj_id}", file=str(sub), field="photos")
        out[obj_id] = (name, image_files(sub, "photos"))
    return dict(sorted(out.items()))


def photo_shots(files: Sequence[Path]) -> list[Shot]:
    """One shot per photo."""
    return [photo_shot(p) for p in files]
