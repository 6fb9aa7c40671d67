"""Step 2 of the cut-and-paste generator: random backgrounds.

A background is a user image (a random crop of a file in ``background_dir``, as §III-A takes
ImageNet images) or one of posekit's procedural textures (:func:`~posekit.datasets.textures.make_texture`)
seen through a random homography (scale, rotation, tilt) with a random tint, sometimes split in
two by a random line (a floor and a wall). Without step 2 it is plain.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from posekit.datasets.textures import Texture, make_texture
from posekit.learn.data.config import CutPasteConfig
from posekit.learn.data.photos import image_files, read_rgb

__all__ = ["BackgroundBank"]

_PRELOAD_MAX = 64  # folders with at most this many images are decoded once, larger ones per use
_TEXTURE_SEED = 0  # one tile per kind; variety comes from the view, tint and split


def _reduced(image: np.ndarray, short_side: int) -> np.ndarray:
    """``image`` shrunk so that its shorter side is at most ``short_side`` px."""
    h, w = image.shape[:2]
    f = short_side / min(h, w)
    if f >= 1.0:
        return image
    return cv2.resize(image, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)


class BackgroundBank:
    """Draws backgrounds of one image size.

    Args:
        config: the generator's settings (``textures``, ``background_dir``, ``background_images``,
            ``plain_colour``).
        size: ``(W, H)`` px.

    Raises:
        ConfigError: ``background_dir`` is missing or holds no images.
    """

    def __init__(self, config: CutPasteConfig, size: tuple[int, int]) -> None:
        self.size = size
        self.plain = np.asarray(config.plain_colour, dtype=np.float32) / 255.0
        # textures serve the backgrounds and the occluder patches; none are built when neither is on
        wanted = config.backgrounds or (config.domain_randomisation and config.domain.occlusion > 0)
        self.textures: list[Texture] = [make_texture(kind, _TEXTURE_SEED) for kind in config.textures] if wanted else []
        self._means = [np.maximum(t.image.reshape(-1, 3).mean(axis=0), 1e-3) for t in self.textures]
        self._mips = [cv2.resize(t.image, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA) for t in self.textures]
        self.share_images = config.background_images
        self._short = round(1.5 * min(size))
        self.files: list[Path] = []
        self._images: list[np.ndarray] | None = None
        if config.background_dir is not None:
            self.files = image_files(config.background_dir, "background_dir")
            if len(self.files) <= _PRELOAD_MAX:
                self._images = [_reduced(read_rgb(p), self._short) for p in self.files]

    def plain_image(self) -> np.ndarray:
        """(H, W, 3) float32 plain background (step 2 off)."""
        w, h = self.size
        return np.broadcast_to(self.plain, (h, w, 3)).copy()

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """(H, W, 3) float32 0..1 random background."""
        if self.files and rng.random() < self.share_images:
            k = int(rng.integers(len(self.files)))
            image = self._images[k] if self._images is not None else _reduced(read_rgb(self.files[k]), self._short)
            return self._crop(image, rng)
        w, h = self.size
        half = (max(1, w // 2), max(1, h // 2))  # textures are drawn at half resolution, then upsampled
        out = self._texture(rng, half)
        if rng.random() < 0.5:
            other = self._texture(rng, half)
            angle = rng.uniform(-0.35, 0.35)
            y0 = rng.uniform(0.15, 0.85) * half[1]
            ys = np.arange(half[1], dtype=np.float32)[:, None]
            xs = np.arange(half[0], dtype=np.float32)[None, :]
            above = (ys < y0 + math.tan(angle) * (xs - 0.5 * half[0]))[..., None]
            out = np.where(above, other * np.float32(rng.uniform(0.7, 1.1)), out)
        return cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)

    def _texture(self, rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
        """A procedural texture seen through a random homography, tinted: (h, w, 3) float32."""
        w, h = size
        k = int(rng.integers(len(self.textures)))
        s = math.exp(rng.uniform(math.log(0.8), math.log(5.0)))  # texels per px of ``size``
        tile = self._mips[k] if s >= 2.0 else self.textures[k].image  # the half-size tile above 2 texels/px
        s = s / 2.0 if s >= 2.0 else s
        theta = rng.uniform(0.0, 2.0 * math.pi)
        c, sn = math.cos(theta), math.sin(theta)
        tilt = rng.uniform(-0.8, 0.8, 2) / np.array([w, h])
        shift = rng.uniform(0.0, 1.0, 2) * tile.shape[1::-1]
        # output px → texel: rotate and scale about the image centre, then a projective tilt
        centre = np.array([[1.0, 0.0, -w / 2], [0.0, 1.0, -h / 2], [0.0, 0.0, 1.0]])
        rot = np.array([[s * c, -s * sn, shift[0]], [s * sn, s * c, shift[1]], [0.0, 0.0, 1.0]])
        proj = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [tilt[0], tilt[1], 1.0]])
        out = cv2.warpPerspective(
            tile, rot @ proj @ centre, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_WRAP
        )
        target = rng.uniform(0.08, 0.9, 3)
        gain = 1.0 + rng.uniform(0.0, 1.0) * (target / self._means[k] - 1.0)
        out *= gain.astype(np.float32)
        return np.clip(out, 0.0, 1.0, out=out)

    def _crop(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A random crop of ``image`` (30–100 % of its area, the output's aspect) resized, maybe mirrored."""
        w, h = self.size
        ih, iw = image.shape[:2]
        aspect = w / h
        area = rng.uniform(0.3, 1.0) * ih * iw
        cw = min(iw, max(2, round(math.sqrt(area * aspect))))
        ch = min(ih, max(2, round(cw / aspect)))
        x0 = int(rng.integers(iw - cw + 1))
        y0 = int(rng.integers(ih - ch + 1))
        crop = image[y0 : y0 + ch, x0 : x0 + cw]
        interp = cv2.INTER_AREA if cw > w else cv2.INTER_LINEAR
        out = cv2.resize(crop, (w, h), interpolation=interp).astype(np.float32) * np.float32(1.0 / 255.0)
        return out[:, ::-1].copy() if rng.random() < 0.5 else out
