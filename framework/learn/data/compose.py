"""Steps 2–4 and the final blur of the cut-and-paste generator, and the domain randomisation.

One image is composed from independent random streams (background, targets, transforms,
distractors, occluders, domain, final blur), so switching one step off leaves the others'
draws unchanged. Pastes are planned before they are drawn: a paste that would hide more than
``1 − min_visible`` of an earlier target is moved (a few tries) or dropped, so every label
stays a visible object. Colours are float32 0..1 premultiplied by alpha until the sensor model
(:func:`~posekit.datasets.textures.sensor_rgb`) turns the image into 8 bits.

Coordinates follow posekit: a box is the pixel-edge bounds ``[x0, y0, x1, y1]`` of its pixels
(as the BOP ground truth), a keypoint is in :func:`posekit.geometry.camera.project`'s image
frame (pixel centres at integers).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from posekit.datasets.textures import sensor_rgb
from posekit.learn.data.backgrounds import BackgroundBank
from posekit.learn.data.config import CutPasteConfig, TransformConfig
from posekit.learn.data.shots import Shot

__all__ = ["STREAMS", "Composite", "compose", "streams"]

#: The random streams of one image, spawned in this order from ``SeedSequence(seed, spawn_key=(index,))``.
STREAMS = ("background", "targets", "transforms", "distractors", "occluders", "domain", "blur")
_TRIES = 6  # placements tried before a paste is dropped
_SHRINK_BELOW = 0.6  # scales below this are pre-shrunk with area averaging (no aliasing)
_MIN_SIDE_PX = 12  # smallest pasted object, longest side
_MAX_SIDE = 0.85  # largest pasted object, share of the image's shorter side


def streams(seed: int, index: int) -> dict[str, np.random.Generator]:
    """The independent generators of image ``index`` (:data:`STREAMS`)."""
    children = np.random.SeedSequence(seed, spawn_key=(index,)).spawn(len(STREAMS))
    return {name: np.random.default_rng(ss) for name, ss in zip(STREAMS, children, strict=True)}


@dataclass(frozen=True, eq=False)
class Composite:
    """A composed image and its labels (see :class:`~posekit.learn.data.sampler.DetectionSample`)."""

    image: np.ndarray
    boxes_xyxy: np.ndarray
    classes: np.ndarray
    keypoints: np.ndarray | None
    areas: np.ndarray


@dataclass(eq=False)
class _Layer:
    """A warped paste: premultiplied colours, alpha and its top-left pixel in the image."""

    rgb: np.ndarray  # (h, w, 3) float32
    alpha: np.ndarray  # (h, w) float32
    x0: int = 0
    y0: int = 0
    cls: int = -1
    keypoints: np.ndarray | None = None  # (K, 3) local px (x, y, seen)
    mask: np.ndarray | None = None  # (h, w) bool object pixels; alpha > 0.5 when None
    covered: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        if self.mask is None:
            self.mask = self.alpha > 0.5
        self.covered = np.zeros_like(self.mask)

    @property
    def shape(self) -> tuple[int, int]:
        return self.alpha.shape  # type: ignore[return-value]

    def window(self, size: tuple[int, int]) -> tuple[tuple[slice, slice], tuple[slice, slice]] | None:
        """(image slices, local slices) of the part inside a ``(W, H)`` image, or None."""
        h, w = self.shape
        x0, y0, x1, y1 = max(self.x0, 0), max(self.y0, 0), min(self.x0 + w, size[0]), min(self.y0 + h, size[1])
        if x1 <= x0 or y1 <= y0:
            return None
        return (slice(y0, y1), slice(x0, x1)), (slice(y0 - self.y0, y1 - self.y0), slice(x0 - self.x0, x1 - self.x0))

    def overlap(self, other: _Layer) -> tuple[tuple[slice, slice], tuple[slice, slice]] | None:
        """(slices in self, slices in other) of the two layers' common rectangle, or None."""
        h, w = self.shape
        oh, ow = other.shape
        x0, y0 = max(self.x0, other.x0), max(self.y0, other.y0)
        x1, y1 = min(self.x0 + w, other.x0 + ow), min(self.y0 + h, other.y0 + oh)
        if x1 <= x0 or y1 <= y0:
            return None
        mine = (slice(y0 - self.y0, y1 - self.y0), slice(x0 - self.x0, x1 - self.x0))
        theirs = (slice(y0 - other.y0, y1 - other.y0), slice(x0 - other.x0, x1 - other.x0))
        return mine, theirs

    def inside(self, size: tuple[int, int]) -> np.ndarray:
        """(h, w) bool pixels of the object that are in the image."""
        out = np.zeros_like(self.mask)
        win = self.window(size)
        if win is not None:
            out[win[1]] = self.mask[win[1]]
        return out

    def visible(self, size: tuple[int, int]) -> np.ndarray:
        """(h, w) bool pixels of the object that are in the image and not covered."""
        return self.inside(size) & ~self.covered


# -- transforms --------------------------------------------------------------------------------


def _jitter_colour(
    rgb: np.ndarray, alpha: np.ndarray, rng: np.random.Generator, t: TransformConfig, on: bool
) -> np.ndarray:
    """Random hue, saturation, value, contrast and brightness of premultiplied (h, w, 3) float32 colours.

    Each operation commutes with the premultiplication (hue and saturation do not depend on the
    scale of a colour; gains scale it), so edges keep their coverage.
    """
    draws = rng.uniform(-1.0, 1.0, 5)  # always drawn: the stream stays aligned
    if not on:
        return rgb
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)  # float input: H in degrees, S and V in 0..1
    hsv[..., 0] = np.mod(hsv[..., 0] + np.float32(draws[0] * t.hue_deg), np.float32(360.0))
    hsv[..., 1] = np.clip(hsv[..., 1] * np.float32(1.0 + draws[1] * t.saturation), 0.0, 1.0)
    out = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    a = alpha[..., None]
    mean = np.float32(out.sum() / max(3.0 * float(alpha.sum()), 1e-6))
    value, contrast = 1.0 + draws[2] * t.lightness, 1.0 + draws[3] * t.contrast
    gain = np.float32(value * contrast)  # x → ((x·value − m·value)·contrast + m·value) + brightness
    offset = np.float32(mean * value * (1.0 - contrast) + draws[4] * t.brightness)
    out *= gain
    out += offset * a
    return np.clip(out, 0.0, a, out=out)


def _warp(shot: Shot, scale: float, angle: float, flip: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Scale, rotate and mirror a shot: premultiplied float32 colours, alpha and keypoints in the warped frame."""
    rgb, alpha = shot.rgb, shot.alpha
    h, w = alpha.shape
    pre = np.eye(3)
    if scale < _SHRINK_BELOW:  # area-average first, then warp at scale ≈ 1
        nw, nh = max(1, round(w * scale)), max(1, round(h * scale))
        rgb = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(alpha, (nw, nh), interpolation=cv2.INTER_AREA)
        pre = np.array([[nw / w, 0.0, 0.5 * nw / w - 0.5], [0.0, nh / h, 0.5 * nh / h - 0.5], [0.0, 0.0, 1.0]])
        scale *= w / nw
        h, w = nh, nw
    c, s = math.cos(angle) * scale, math.sin(angle) * scale
    lin = np.array([[c, -s], [s, c]]) @ np.diag([-1.0 if flip else 1.0, 1.0])
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]]) @ lin.T
    lo = np.floor(corners.min(axis=0))
    size = np.ceil(corners.max(axis=0) - lo).astype(int)
    m = np.concatenate([lin, (-lo - 0.5)[:, None]], axis=1)  # pixel centres: edge −0.5 → local edge −0.5
    dsize = (max(1, int(size[0])), max(1, int(size[1])))
    rgb_w = cv2.warpAffine(rgb, m, dsize, flags=cv2.INTER_LINEAR, borderValue=0)  # premultiplied already
    alpha_w = cv2.warpAffine(alpha, m, dsize, flags=cv2.INTER_LINEAR, borderValue=0)
    kps = None
    if shot.keypoints is not None:
        full = np.concatenate([m, [[0.0, 0.0, 1.0]]]) @ pre
        xy = shot.keypoints[:, :2].astype(np.float64) @ full[:2, :2].T + full[:2, 2]
        kps = np.concatenate([xy, shot.keypoints[:, 2:3]], axis=1)
    inv = np.float32(1.0 / 255.0)
    return rgb_w.astype(np.float32) * inv, alpha_w.astype(np.float32) * inv, kps


def _layer(shot: Shot, side_px: float, rng: np.random.Generator, config: CutPasteConfig, *, cls: int = -1) -> _Layer:
    """A shot transformed for pasting with its longest side ``side_px`` (before the random scale)."""
    t = config.transform
    on = config.transforms
    scale_draw, angle_draw, flip_draw, blur_draw, sigma_draw = rng.random(5)
    factor = t.scale[0] + scale_draw * (t.scale[1] - t.scale[0]) if on else 1.0
    angle = math.radians((2.0 * angle_draw - 1.0) * t.rotation_deg) if on else 0.0
    flip = on and shot.keypoints is None and flip_draw < t.flip
    scale = side_px * factor / max(shot.alpha.shape)
    rgb_w, alpha_w, kps = _warp(shot, scale, angle, flip)
    rgb_w = _jitter_colour(rgb_w, alpha_w, rng, t, on)
    mask = alpha_w > 0.5  # the object's pixels: a blur changes its look, not its extent
    if on and blur_draw < t.blur:
        sigma = float(t.blur_sigma_px[0] + sigma_draw * (t.blur_sigma_px[1] - t.blur_sigma_px[0]))
        rgb_w = cv2.GaussianBlur(rgb_w, (0, 0), sigma)
        alpha_w = cv2.GaussianBlur(alpha_w, (0, 0), sigma)
    return _Layer(rgb_w, alpha_w, cls=cls, keypoints=kps, mask=mask)


def _natural_side(shot: Shot, size: tuple[int, int], config: CutPasteConfig) -> float:
    """The longest side, px, of a shot pasted at its natural size (distance or photo_size), clamped."""
    if shot.scale is not None:
        side = shot.scale * max(shot.alpha.shape)
    else:
        side = config.shots.photo_size * min(size)
    return float(np.clip(side, _MIN_SIDE_PX, _MAX_SIDE * min(size) / max(1.0, config.transform.scale[1])))


# -- planning ----------------------------------------------------------------------------------


def _place(layer: _Layer, rng: np.random.Generator, size: tuple[int, int], truncation: float) -> None:
    """A random top-left corner with at most ``truncation`` of the layer's extent outside the image."""
    h, w = layer.shape
    lo_x, hi_x = -truncation * w, size[0] - w + truncation * w
    lo_y, hi_y = -truncation * h, size[1] - h + truncation * h
    layer.x0 = round(rng.uniform(lo_x, max(lo_x, hi_x)))
    layer.y0 = round(rng.uniform(lo_y, max(lo_y, hi_y)))


def _fits(layer: _Layer, below: Sequence[_Layer], needed: Sequence[int], size: tuple[int, int]) -> bool:
    """Whether pasting ``layer`` over the targets ``below`` keeps each at least ``needed`` visible pixels."""
    for target, need in zip(below, needed, strict=True):
        ov = target.overlap(layer)
        if ov is None:
            continue
        visible = target.visible(size)
        hidden = visible[ov[0]] & layer.mask[ov[1]]
        if int(visible.sum()) - int(hidden.sum()) < need:
            return False
    return True


def _cover(layer: _Layer, below: Sequence[_Layer]) -> None:
    for target in below:
        ov = target.overlap(layer)
        if ov is not None:
            target.covered[ov[0]] |= layer.mask[ov[1]]


def _needed(targets: Sequence[_Layer], config: CutPasteConfig, size: tuple[int, int]) -> list[int]:
    """Least visible pixels of each target: ``min_visible`` of its pixels inside the image."""
    return [max(4, math.ceil(config.min_visible * int(t.inside(size).sum()))) for t in targets]


def _add(
    layer: _Layer,
    rng: np.random.Generator,
    targets: list[_Layer],
    config: CutPasteConfig,
    size: tuple[int, int],
    *,
    near: _Layer | None = None,
) -> bool:
    """Place ``layer`` over the ``targets`` (near one of them when ``near``) without hiding too much of any."""
    needed = _needed(targets, config, size)
    for _ in range(_TRIES):
        if near is None:
            _place(layer, rng, size, config.max_truncation if layer.cls >= 0 else 0.5)
        else:
            h, w = layer.shape
            nh, nw = near.shape
            layer.x0 = round(near.x0 + rng.uniform(0.0, 1.0) * nw - 0.5 * w)
            layer.y0 = round(near.y0 + rng.uniform(0.0, 1.0) * nh - 0.5 * h)
        if layer.window(size) is not None and _fits(layer, targets, needed, size):
            _cover(layer, targets)
            return True
    return False


# -- the pastes of one image -------------------------------------------------------------------


def _plan_targets(
    rng: np.random.Generator, rng_t: np.random.Generator, shots: Sequence[Sequence[Shot]], config: CutPasteConfig,
    size: tuple[int, int],
) -> list[_Layer]:  # fmt: skip
    """Step 1 (+ 3): the target objects, each class equally likely, in paste order."""
    if config.crop_fill is not None:
        return _crop_target(rng, rng_t, shots, config, size)
    lo, hi = config.objects_per_image
    targets: list[_Layer] = []
    for _ in range(int(rng.integers(lo, hi + 1))):
        cls = int(rng.integers(len(shots)))
        shot = shots[cls][int(rng.integers(len(shots[cls])))]
        layer = _layer(shot, _natural_side(shot, size, config), rng_t, config, cls=cls)
        if _add(layer, rng, targets, config, size):
            targets.append(layer)
    return targets


def _crop_target(
    rng: np.random.Generator, rng_t: np.random.Generator, shots: Sequence[Sequence[Shot]], config: CutPasteConfig,
    size: tuple[int, int],
) -> list[_Layer]:  # fmt: skip
    """Crop mode: one target whose box's longest side is a random ``crop_fill`` share of the image
    side, centred up to ``crop_jitter``, as the second keypoint pass sees a detection."""
    cls = int(rng.integers(len(shots)))
    shot = shots[cls][int(rng.integers(len(shots[cls])))]
    side = float(min(size))
    trial = _layer(shot, side, copy.deepcopy(rng_t), config, cls=cls)  # the same draws as the final paste
    ys, xs = np.nonzero(trial.mask)
    if not len(xs):
        return []
    longest = max(int(xs.max() - xs.min()) + 1, int(ys.max() - ys.min()) + 1)
    want = rng.uniform(*config.crop_fill) * side
    layer = _layer(shot, side * want / longest, rng_t, config, cls=cls)
    ys, xs = np.nonzero(layer.mask)
    if not len(xs):
        return []
    centre = 0.5 * np.array([xs.min() + xs.max() + 1, ys.min() + ys.max() + 1], dtype=np.float64)
    goal = 0.5 * np.array(size, dtype=np.float64) + rng.uniform(-1.0, 1.0, 2) * config.crop_jitter * side
    layer.x0, layer.y0 = (int(v) for v in np.rint(goal - centre))
    return [layer] if layer.window(size) is not None else []


def _resample(image: np.ndarray, rng: np.random.Generator, config: CutPasteConfig) -> np.ndarray:
    """Crop mode: shrink by a random ``crop_resample`` factor and enlarge back, the softness of a
    crop enlarged from a frame."""
    factor = rng.uniform(*config.crop_resample)
    if factor <= 1.0 + 1e-3:
        return image
    h, w = image.shape[:2]
    small = cv2.resize(image, (max(1, round(w / factor)), max(1, round(h / factor))), interpolation=cv2.INTER_AREA)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _plan_distractors(
    rng: np.random.Generator, shots: Sequence[Shot], targets: list[_Layer], config: CutPasteConfig,
    size: tuple[int, int],
) -> tuple[list[_Layer], list[_Layer]]:  # fmt: skip
    """Step 4: distractors pasted before (under) and after (over) the targets."""
    if not config.distractors or not shots:
        return [], []
    d = config.distractor
    ref = float(np.mean([max(t.shape) for t in targets])) if targets else 0.25 * min(size)
    before: list[_Layer] = []
    after: list[_Layer] = []
    for _ in range(int(rng.integers(d.count[0], d.count[1] + 1))):
        shot = shots[int(rng.integers(len(shots)))]
        side = float(np.clip(ref * rng.uniform(*d.scale), _MIN_SIDE_PX, _MAX_SIDE * min(size)))
        layer = _layer(shot, side, rng, config)
        if rng.random() < d.before:
            _place(layer, rng, size, 0.5)
            before.append(layer)
        elif _add(layer, rng, targets, config, size):
            after.append(layer)
    return before, after


def _occluder(target: _Layer, bank: BackgroundBank, rng: np.random.Generator, config: CutPasteConfig) -> _Layer:
    """A random polygon of texture or flat colour, sized against ``target`` (partial occlusion at the paste)."""
    frac = rng.uniform(*config.domain.occlusion_size)
    th, tw = target.shape
    pw = max(4, round(frac * tw * rng.uniform(0.6, 1.4)))
    ph = max(4, round(frac * th * rng.uniform(0.6, 1.4)))
    pts = rng.uniform(0.0, 1.0, (int(rng.integers(3, 8)), 2)) * [pw - 1, ph - 1]
    hull = cv2.convexHull(np.round(pts * 16).astype(np.int32))
    canvas = np.zeros((ph, pw), dtype=np.uint8)
    cv2.fillPoly(canvas, [hull], 255, lineType=cv2.LINE_AA, shift=4)
    alpha = canvas.astype(np.float32) * np.float32(1.0 / 255.0)
    if rng.random() < 0.5 and bank.textures:
        tex = bank.textures[int(rng.integers(len(bank.textures)))].image
        reps = (-(-ph // tex.shape[0]), -(-pw // tex.shape[1]), 1)
        tile = np.tile(tex, reps) if reps[0] > 1 or reps[1] > 1 else tex
        y0, x0 = int(rng.integers(tile.shape[0] - ph + 1)), int(rng.integers(tile.shape[1] - pw + 1))
        rgb = tile[y0 : y0 + ph, x0 : x0 + pw] * rng.uniform(0.5, 1.5, 3).astype(np.float32)
    else:
        rgb = np.broadcast_to(rng.uniform(0.05, 0.95, 3).astype(np.float32), (ph, pw, 3))
    rgb = np.clip(rgb, 0.0, 1.0) * alpha[..., None]
    return _Layer(rgb.astype(np.float32), alpha)


def _plan_occluders(
    rng: np.random.Generator, targets: list[_Layer], bank: BackgroundBank, config: CutPasteConfig,
    size: tuple[int, int],
) -> list[_Layer]:  # fmt: skip
    """Domain randomisation: occluder patches over some targets, never hiding more than allowed."""
    if not config.domain_randomisation:
        return []
    out = []
    for target in list(targets):
        if rng.random() < config.domain.occlusion:
            layer = _occluder(target, bank, rng, config)
            if _add(layer, rng, targets, config, size, near=target):
                out.append(layer)
    return out


def _paste(image: np.ndarray, layer: _Layer, size: tuple[int, int]) -> None:
    """``image = image · (1 − α) + rgb`` over the layer's window (premultiplied colours)."""
    win = layer.window(size)
    if win is None:
        return
    img_sl, loc_sl = win
    region = image[img_sl]
    region *= 1.0 - layer.alpha[loc_sl][..., None]
    region += layer.rgb[loc_sl]


# -- labels ------------------------------------------------------------------------------------


def _keypoints(layer: _Layer, size: tuple[int, int], n_keypoints: int) -> np.ndarray:
    """(K, 3) float32 image keypoints ``(x, y, v)``: v = 2 visible, 1 occluded, 0 outside the image."""
    out = np.zeros((n_keypoints, 3), dtype=np.float32)
    if layer.keypoints is None:
        return out
    k = len(layer.keypoints)
    local = layer.keypoints[:, :2]
    xy = local + np.array([layer.x0, layer.y0])
    inside = (xy[:, 0] >= -0.5) & (xy[:, 0] < size[0] - 0.5) & (xy[:, 1] >= -0.5) & (xy[:, 1] < size[1] - 0.5)
    h, w = layer.shape
    col = np.clip(np.rint(local[:, 0]).astype(np.int64), 0, w - 1)
    row = np.clip(np.rint(local[:, 1]).astype(np.int64), 0, h - 1)
    seen = (layer.keypoints[:, 2] > 0) & ~layer.covered[row, col]
    out[:k, :2] = xy
    out[:k, 2] = np.where(inside, np.where(seen, 2.0, 1.0), 0.0)
    return out


def _labels(
    targets: Sequence[_Layer], config: CutPasteConfig, size: tuple[int, int], n_keypoints: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Boxes (M, 4), classes (M,), keypoints (M, K, 3) or None and visible areas (M,) of the targets."""
    boxes, classes, kps, areas = [], [], [], []
    for t in targets:
        vis = t.visible(size)
        area = int(vis.sum())
        if area < 4:
            continue
        box_mask = vis if config.box == "visible" else t.inside(size)
        rows, cols = np.flatnonzero(box_mask.any(axis=1)), np.flatnonzero(box_mask.any(axis=0))
        boxes.append([t.x0 + cols[0], t.y0 + rows[0], t.x0 + cols[-1] + 1, t.y0 + rows[-1] + 1])
        classes.append(t.cls)
        kps.append(_keypoints(t, size, n_keypoints))
        areas.append(area)
    m = len(boxes)
    keypoints = np.asarray(kps, dtype=np.float32).reshape(m, n_keypoints, 3) if n_keypoints else None
    return (
        np.asarray(boxes, dtype=np.float32).reshape(m, 4),
        np.asarray(classes, dtype=np.int64),
        keypoints,
        np.asarray(areas, dtype=np.float32),
    )


# -- the camera --------------------------------------------------------------------------------


def _kernel_blur(image: np.ndarray, rng: np.random.Generator, config: CutPasteConfig, w: int) -> np.ndarray:
    """Motion (a line kernel) and defocus (a disc kernel) blur, each with its probability."""
    d = config.domain
    motion, defocus, length, angle, radius = rng.random(5)
    px = w / 640.0
    if motion < d.motion_blur:
        n = max(2, round((d.motion_blur_px[0] + length * (d.motion_blur_px[1] - d.motion_blur_px[0])) * px))
        k = np.zeros((2 * n + 1, 2 * n + 1), dtype=np.float32)
        dx, dy = 0.5 * n * math.cos(math.pi * angle), 0.5 * n * math.sin(math.pi * angle)
        cv2.line(k, (round(16 * (n - dx)), round(16 * (n - dy))), (round(16 * (n + dx)), round(16 * (n + dy))), 1.0,
                 lineType=cv2.LINE_AA, shift=4)  # fmt: skip
        image = cv2.filter2D(image, -1, k / max(float(k.sum()), 1e-6))
    if defocus < d.defocus:
        r = (d.defocus_px[0] + radius * (d.defocus_px[1] - d.defocus_px[0])) * px
        n = math.ceil(r)
        k = np.zeros((2 * n + 1, 2 * n + 1), dtype=np.float32)
        cv2.circle(k, (16 * n, 16 * n), round(16 * r), 1.0, -1, lineType=cv2.LINE_AA, shift=4)
        image = cv2.filter2D(image, -1, k / max(float(k.sum()), 1e-6))
    return image


def _sensor_noise(image: np.ndarray, field: np.ndarray, offset: np.ndarray, scale: float) -> None:
    """Add shot + read noise in place: σ = scale · (0.02 √v + 1.5 / 255), the model of
    :func:`~posekit.datasets.textures.sensor_rgb`, with standard normals cut from a pre-drawn field."""
    h, w = image.shape[:2]
    z = field[offset[0] : offset[0] + h, offset[1] : offset[1] + w]
    np.clip(image, 0.0, 1.0, out=image)
    sigma = np.sqrt(image)
    sigma *= np.float32(0.02 * scale)
    sigma += np.float32(1.5 * scale / 255.0)
    sigma *= z
    image += sigma


def _finish(
    image: np.ndarray,
    rng: np.random.Generator,
    rng_blur: np.random.Generator,
    config: CutPasteConfig,
    noise_field: np.ndarray,
) -> np.ndarray:
    """Illumination gradient, final blur, camera blur, sensor noise and JPEG artefacts → (H, W, 3) uint8."""
    d = config.domain
    dr = config.domain_randomisation
    h, w = image.shape[:2]
    amp, theta, noise, jpeg, quality = rng.random(5)
    offset = rng.integers(0, np.array(noise_field.shape[:2]) - [h - 1, w - 1])
    if dr and d.lighting and d.gradient > 0:
        ramp_x = np.linspace(-0.5, 0.5, w, dtype=np.float32) * np.float32(math.cos(2 * math.pi * theta))
        ramp_y = np.linspace(-0.5, 0.5, h, dtype=np.float32) * np.float32(math.sin(2 * math.pi * theta))
        ramp = np.float32(1.0) + np.float32(amp * d.gradient) * (ramp_y[:, None] + ramp_x[None, :])
        image *= ramp[..., None]
    sigma = rng_blur.uniform(*config.final_blur_sigma_px)
    if config.final_blur:
        image = cv2.GaussianBlur(image, (0, 0), float(sigma))
    if dr:
        image = _kernel_blur(image, rng, config, w)
        scale = d.noise[0] + noise * (d.noise[1] - d.noise[0])
        if scale > 0:
            _sensor_noise(image, noise_field, offset, scale)
    out = sensor_rgb(image, rng, noise=0.0)  # clip and quantise
    if dr and jpeg < d.jpeg:
        q = round(d.jpeg_quality[0] + quality * (d.jpeg_quality[1] - d.jpeg_quality[0]))
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, q])
        if ok:
            out = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return out


def compose(
    rngs: dict[str, np.random.Generator],
    shots: Sequence[Sequence[Shot]],
    distractors: Sequence[Shot],
    bank: BackgroundBank,
    config: CutPasteConfig,
    n_keypoints: int,
    noise_field: np.ndarray,
) -> Composite:
    """One cut-and-paste image and its labels.

    Args:
        rngs: the image's random streams (:func:`streams`).
        shots: per class index, its shots (at least one each).
        distractors: distractor shots.
        bank: the backgrounds (its size is the image size).
        config: the generator's settings.
        n_keypoints: K of the keypoint labels (0: none).
        noise_field: (≥ H, ≥ W, 3) float32 standard normals; each image's sensor noise is a
            random window of it.
    """
    size = bank.size
    image = bank.draw(rngs["background"]) if config.backgrounds else bank.plain_image()
    targets = _plan_targets(rngs["targets"], rngs["transforms"], shots, config, size)
    before, after = _plan_distractors(rngs["distractors"], distractors, targets, config, size)
    occluders = _plan_occluders(rngs["occluders"], targets, bank, config, size)
    for layer in [*before, *targets, *after, *occluders]:
        _paste(image, layer, size)
    boxes, classes, keypoints, areas = _labels(targets, config, size, n_keypoints)
    if config.crop_fill is not None:
        image = _resample(image, rngs["blur"], config)
    return Composite(
        _finish(image, rngs["domain"], rngs["blur"], config, noise_field), boxes, classes, keypoints, areas
    )
