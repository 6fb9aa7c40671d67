"""Procedural textures and shading for the synthetic RGB-D generator.

Textures are functions of surface coordinates ``uv`` in metres (a point's position within its
surface), so a desk's wood grain stays put when the camera moves. Each texture is rasterised
once into a small *periodic* tile (for example 1 m × 1 m at 2 mm per texel) and sampled with
wrap-around bilinear interpolation, which keeps the per-frame cost to one ``cv2.remap``.

Noise is a hashed value-noise lattice (periodic, integer hashing: no global random state), so the
same ``seed`` gives the same texture on every machine.

Shading is Lambertian plus Blinn–Phong specular with a few directional lights:

    rgb = albedo · (ambient + Σ I_l max(0, n·l) s_l) + Σ I_l k_s max(0, n·h_l)^p s_l

where ``s_l`` is the light's shadow factor, ``k_s`` the specular strength, ``p`` the shininess
and ``h_l`` the half vector between the light and the viewing direction. Colours are 0..1 RGB.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from posekit.datasets.sensors import table_standard_normal
from posekit.errors import InputError
from posekit.lazy import lazy_module
from posekit.types import ObjectModel

cv2 = lazy_module("cv2")

__all__ = [
    "TEXTURES",
    "Light",
    "Texture",
    "apply_residue",
    "barycentric",
    "blinn_phong",
    "corner_normals",
    "fbm",
    "make_texture",
    "remap_points",
    "remap_wrapped",
    "sensor_rgb",
    "value_noise",
    "vertex_rgb",
]


# --------------------------------------------------------------------------------------------
# Noise
# --------------------------------------------------------------------------------------------

_MASK32 = np.int64(0xFFFFFFFF)


def _hash01(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """Uniform [0, 1) values hashed from integer lattice coordinates (int64 arrays)."""
    h = (
        ix * np.int64(374761393) + iy * np.int64(668265263) + np.int64(seed % 2_147_483_647) * np.int64(2654435761)
    ) & _MASK32
    h = ((h ^ (h >> 13)) * np.int64(1274126177)) & _MASK32
    h = h ^ (h >> 16)
    return h.astype(np.float64) / 4294967296.0


def value_noise(u: np.ndarray, v: np.ndarray, seed: int, period: tuple[int, int] | None = None) -> np.ndarray:
    """Smooth value noise in [0, 1] on an integer lattice (one cell = 1 unit of u and v).

    Args:
        u, v: arrays of the same shape, lattice units.
        seed: integer seed.
        period: lattice cells after which the noise repeats in u and v (for tileable textures).

    Returns:
        Array of the shape of ``u``, float64 in [0, 1].
    """
    iu, iv = np.floor(u), np.floor(v)
    fu, fv = u - iu, v - iv
    su, sv = fu * fu * (3.0 - 2.0 * fu), fv * fv * (3.0 - 2.0 * fv)
    i0, j0 = iu.astype(np.int64), iv.astype(np.int64)
    i1, j1 = i0 + 1, j0 + 1
    if period is not None:
        i0, i1, j0, j1 = i0 % period[0], i1 % period[0], j0 % period[1], j1 % period[1]
    a, b = _hash01(i0, j0, seed), _hash01(i1, j0, seed)
    c, d = _hash01(i0, j1, seed), _hash01(i1, j1, seed)
    return (a + (b - a) * su) + ((c + (d - c) * su) - (a + (b - a) * su)) * sv


def fbm(
    u: np.ndarray, v: np.ndarray, seed: int, *, octaves: int = 4, period: tuple[int, int] | None = None
) -> np.ndarray:
    """Fractal sum of value noise (each octave doubles the frequency and halves the amplitude), in [0, 1]."""
    total = np.zeros(np.shape(u))
    amp, norm = 1.0, 0.0
    for k in range(octaves):
        f = 2**k
        per = None if period is None else (period[0] * f, period[1] * f)
        total += amp * value_noise(u * f, v * f, seed + 101 * k, per)
        norm += amp
        amp *= 0.5
    return total / norm


# --------------------------------------------------------------------------------------------
# Textures
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Texture:
    """A periodic texture tile.

    Attributes:
        image: (h, w, 3) float32 RGB in 0..1; texel (i, j) covers u in [j, j+1) · texel_m.
        texel_m: texel size in metres.
        specular: specular strength k_s of the surface (0..1).
        shininess: Blinn–Phong exponent.
    """

    image: np.ndarray
    texel_m: float
    specular: float = 0.05
    shininess: float = 10.0

    def sample(self, u_m: np.ndarray, v_m: np.ndarray) -> np.ndarray:
        """Bilinear, wrap-around lookup.

        Args:
            u_m, v_m: (N,) surface coordinates in metres.

        Returns:
            (N, 3) float32 RGB.
        """
        scale = np.float32(1.0 / self.texel_m)
        x = np.multiply(u_m, scale, dtype=np.float32)
        y = np.multiply(v_m, scale, dtype=np.float32)
        x -= np.float32(0.5)
        y -= np.float32(0.5)
        return self.sample_texels(x, y)

    def sample_texels(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`sample` at texel coordinates (texel (i, j) has its centre at x = j, y = i).

        Args:
            x, y: (N,) float32 texel coordinates.

        Returns:
            (N, 3) float32 RGB.
        """
        return remap_points(self.image, x, y)

    def remap(self, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
        """Bilinear, wrap-around lookup of a whole image of texel coordinates.

        Args:
            map_x, map_y: (R, C) float32 texel coordinates, R and C below 32767.

        Returns:
            (R, C, 3) float32 RGB.
        """
        return remap_wrapped(self.image, map_x, map_y)


def remap_points(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear, wrap-around lookup of an image at N points (texel (i, j) has its centre at x = j, y = i).

    Args:
        image: (h, w, k) float32 or uint8, k ≤ 4 channels.
        x, y: (N,) texel coordinates.

    Returns:
        (N, k) values of ``image``'s dtype (uint8 lookups are rounded).
    """
    n = len(x)
    if n == 0:
        return np.zeros((0, image.shape[2]), dtype=image.dtype)
    cols = min(n, 4096)  # remap maps are images: fold the list into rows (< 32767 each way)
    rows = -(-n // cols)
    if rows * cols != n:
        mx = np.zeros(rows * cols, dtype=np.float32)
        my = np.zeros(rows * cols, dtype=np.float32)
        mx[:n], my[:n] = x, y
    else:
        mx, my = np.ascontiguousarray(x, np.float32), np.ascontiguousarray(y, np.float32)
    return remap_wrapped(image, mx.reshape(rows, cols), my.reshape(rows, cols)).reshape(rows * cols, -1)[:n]


def remap_wrapped(image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """Bilinear, wrap-around lookup of an image at an image of texel coordinates.

    Args:
        image: (h, w, k) float32 or uint8, k ≤ 4 channels.
        map_x, map_y: (R, C) texel coordinates, R and C below 32767.

    Returns:
        (R, C, k) values of ``image``'s dtype.
    """
    h, w = image.shape[:2]
    # remap wraps (BORDER_WRAP) but holds coordinates in 16-bit fixed point: fold far ones first
    if max(-float(map_x.min()), float(map_x.max()), -float(map_y.min()), float(map_y.max())) > 30000:
        map_x, map_y = np.mod(map_x, np.float32(w)), np.mod(map_y, np.float32(h))
    return cv2.remap(
        image,
        np.ascontiguousarray(map_x, np.float32),
        np.ascontiguousarray(map_y, np.float32),
        interpolation=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_WRAP,
    )


def _grid(size_m: float, texel_m: float) -> tuple[np.ndarray, np.ndarray, int]:
    n = max(4, round(size_m / texel_m))
    c = (np.arange(n) + 0.5) * texel_m
    u, v = np.meshgrid(c, c)
    return u, v, n


def _lerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    return a + (b - a) * t[..., None]


def _wood(u: np.ndarray, v: np.ndarray, n: int, size: float, seed: int, color: np.ndarray) -> np.ndarray:
    """Desk planks along u, 0.125 m wide, each with its own tone, stretched grain and rings."""
    plank_w = size / 8
    plank = np.floor(v / plank_w)
    tone = _hash01(plank.astype(np.int64), np.zeros_like(plank, dtype=np.int64), seed) - 0.5
    per = (round(size / 0.25), round(size / 0.01))
    grain = fbm(u / 0.25, v / 0.01 + 13 * plank, seed + 7, octaves=3, period=per)
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * (v / 0.004 + 6.0 * grain))
    dark = color * 0.70
    out = _lerp(dark, color, 0.55 * rings + 0.45 * grain)
    out *= (1.0 + 0.18 * tone)[..., None]
    seam = np.abs(((v + 0.5 * plank_w) % plank_w) - 0.5 * plank_w) > 0.5 * plank_w - 0.0012
    out[seam] *= 0.6
    return out


def _tiles(u: np.ndarray, v: np.ndarray, n: int, size: float, seed: int, color: np.ndarray) -> np.ndarray:
    """Square floor tiles (size/4 wide) with grout lines and a per-tile tone."""
    tile = size / 4
    tu, tv = np.floor(u / tile), np.floor(v / tile)
    tone = _hash01(tu.astype(np.int64), tv.astype(np.int64), seed) - 0.5
    per = (round(size / 0.05),) * 2
    speck = fbm(u / 0.05, v / 0.05, seed + 3, octaves=3, period=per)  # type: ignore[arg-type]
    out = color * (1.0 + 0.12 * tone + 0.12 * (speck - 0.5))[..., None]
    fu, fv = u - tu * tile, v - tv * tile
    grout = (np.minimum(fu, tile - fu) < 0.002) | (np.minimum(fv, tile - fv) < 0.002)
    out[grout] = color * 0.45
    return out


def _carpet(u: np.ndarray, v: np.ndarray, n: int, size: float, seed: int, color: np.ndarray) -> np.ndarray:
    """Looped-pile carpet: fine fibre noise on a mottled base."""
    mottle = fbm(u / 0.08, v / 0.08, seed, octaves=3, period=(round(size / 0.08),) * 2)  # type: ignore[arg-type]
    fibre = value_noise(u / 0.0025, v / 0.0025, seed + 5, period=(round(size / 0.0025),) * 2)
    return color * (0.75 + 0.25 * mottle + 0.35 * (fibre - 0.5))[..., None]


def _cloth(u: np.ndarray, v: np.ndarray, n: int, size: float, seed: int, color: np.ndarray) -> np.ndarray:
    """Gingham tablecloth: 25 mm checks of ``color`` on white, with a faint weave."""
    check = size / 40
    bu = (np.floor(u / check) % 2).astype(np.float64)
    bv = (np.floor(v / check) % 2).astype(np.float64)
    white = np.array([0.93, 0.92, 0.88])
    mix = 0.5 * (bu + bv)  # 0: white, 0.5: half, 1: full colour
    out = _lerp(white, color, mix)
    weave = 0.04 * np.sin(2 * np.pi * u / 0.001) * np.sin(2 * np.pi * v / 0.001)
    return out * (1.0 + weave)[..., None]


def _belt(u: np.ndarray, v: np.ndarray, n: int, size: float, seed: int, color: np.ndarray) -> np.ndarray:
    """Conveyor belt: dark rubber with transverse ribs every 20 mm."""
    rib = (np.mod(u, 0.02) < 0.003).astype(np.float64)
    grit = fbm(u / 0.01, v / 0.01, seed, octaves=2, period=(round(size / 0.01),) * 2)  # type: ignore[arg-type]
    return color * (0.9 + 0.2 * (grit - 0.5) - 0.25 * rib)[..., None]


def _concrete(u: np.ndarray, v: np.ndarray, n: int, size: float, seed: int, color: np.ndarray) -> np.ndarray:
    stain = fbm(u / 0.2, v / 0.2, seed, octaves=4, period=(round(size / 0.2),) * 2)  # type: ignore[arg-type]
    grain = value_noise(u / 0.003, v / 0.003, seed + 9, period=(round(size / 0.003),) * 2)
    return color * (0.8 + 0.3 * (stain - 0.5) + 0.12 * (grain - 0.5) + 0.2)[..., None]


def _plain(u: np.ndarray, v: np.ndarray, n: int, size: float, seed: int, color: np.ndarray) -> np.ndarray:
    grain = fbm(u / 0.05, v / 0.05, seed, octaves=2, period=(round(size / 0.05),) * 2)  # type: ignore[arg-type]
    return color * (1.0 + 0.06 * (grain - 0.5))[..., None]


def _brushed(u: np.ndarray, v: np.ndarray, n: int, size: float, seed: int, color: np.ndarray) -> np.ndarray:
    streak = value_noise(u / 0.05, v / 0.0008, seed, period=(round(size / 0.05), round(size / 0.0008)))
    return color * (0.92 + 0.16 * (streak - 0.5))[..., None]


_Generator = Callable[[np.ndarray, np.ndarray, int, float, int, np.ndarray], np.ndarray]

#: kind → (generator, default colour, specular strength, shininess, tile size m, texel m)
TEXTURES: dict[str, tuple[_Generator, tuple[float, float, float], float, float, float, float]] = {
    "wood": (_wood, (0.62, 0.42, 0.24), 0.15, 20.0, 1.0, 0.002),
    "tiles": (_tiles, (0.78, 0.77, 0.74), 0.25, 40.0, 1.2, 0.003),
    "carpet": (_carpet, (0.42, 0.30, 0.28), 0.0, 1.0, 1.0, 0.002),
    "cloth": (_cloth, (0.70, 0.12, 0.12), 0.02, 5.0, 1.0, 0.002),
    "belt": (_belt, (0.16, 0.17, 0.18), 0.10, 15.0, 1.0, 0.002),
    "concrete": (_concrete, (0.55, 0.55, 0.53), 0.05, 8.0, 2.0, 0.004),
    "plain": (_plain, (0.80, 0.80, 0.78), 0.10, 15.0, 1.0, 0.005),
    "brushed": (_brushed, (0.70, 0.71, 0.73), 0.50, 40.0, 0.5, 0.001),
}

_TEXTURE_CACHE: dict[tuple[str, int, tuple[float, float, float]], Texture] = {}


def make_texture(kind: str, seed: int, color: tuple[float, float, float] | None = None) -> Texture:
    """Rasterise a periodic texture tile (cached per kind, seed and colour).

    Args:
        kind: one of :data:`TEXTURES` (wood, tiles, carpet, cloth, belt, concrete, plain, brushed).
        seed: integer seed of its noise and tones.
        color: base RGB in 0..1; the kind's default when None.

    Raises:
        InputError: unknown kind (the message lists the known ones).
    """
    if kind not in TEXTURES:
        raise InputError(f"texture {kind!r} is unknown; known: {', '.join(sorted(TEXTURES))}")
    gen, default, spec, shin, size, texel = TEXTURES[kind]
    col = tuple(float(c) for c in (default if color is None else color))
    key = (kind, int(seed), col)  # type: ignore[arg-type]
    if key not in _TEXTURE_CACHE:
        u, v, n = _grid(size, texel)
        img = gen(u, v, n, size, int(seed), np.asarray(col, dtype=np.float64))
        _TEXTURE_CACHE[key] = Texture(
            image=np.clip(img, 0.0, 1.0).astype(np.float32), texel_m=size / n, specular=spec, shininess=shin
        )
    return _TEXTURE_CACHE[key]


# --------------------------------------------------------------------------------------------
# Shading
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Light:
    """A directional light.

    Attributes:
        direction: (3,) unit vector from the scene *towards* the light (any frame; the shading
            call states which).
        intensity: scale of its diffuse and specular contributions.
        color: (3,) RGB tint.
        shadows: whether shadow rays are cast for it.
    """

    direction: tuple[float, float, float]
    intensity: float
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    shadows: bool = False


def blinn_phong(
    albedo: np.ndarray,
    normals: np.ndarray,
    view: np.ndarray,
    lights: list[tuple[np.ndarray, float, np.ndarray, np.ndarray | None]],
    *,
    ambient: float,
    specular: np.ndarray,
    shininess: np.ndarray,
    metallic: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Lambertian + Blinn–Phong shading of N surface points.

    Geometry is channels first (one contiguous row per component, for the per-point dot
    products), colours channels last (an image's layout): the colour sums are a product of the
    (N, lights) geometric terms with the (lights, 3) light colours, one matrix product each.
    With unit v and l, ``n · h = (n · v + n · l) / √(2 + 2 v · l)``, and ``(n · h)^p`` is
    ``exp(p ln(n · h))`` (numpy's vectorised float32 exp and log).

    Args:
        albedo: (N, 3) reflectance 0..1.
        normals: (3, N) unit normals (facing the viewer).
        view: (3, N) unit vectors towards the viewer.
        lights: ``(direction (3,) unit, intensity, colour (3,), shadow (N,) in 0..1 or None)``,
            directions in the frame of ``normals``.
        ambient: ambient light level.
        specular: (N,) specular strength k_s.
        shininess: (N,) Blinn–Phong exponent (≥ 1).
        metallic: (N,) bool; a metal's highlight takes its albedo's colour.

    Returns:
        rgb (N, 3) float32 (not clipped) and the specular highlight (N,) float32: the largest
        ``k_s (n·h)^p`` over the lights (shadowed ones count as dark), 0..1 — the input of a
        depth sensor's specular dropout.
    """
    alb = np.asarray(albedo, dtype=np.float32)
    nrm = np.asarray(normals, dtype=np.float32)
    vw = np.asarray(view, dtype=np.float32)
    n = alb.shape[0]
    ks = np.broadcast_to(np.asarray(specular, dtype=np.float32), (n,))
    p = np.broadcast_to(np.asarray(shininess, dtype=np.float32), (n,))
    highlight = np.zeros(n, dtype=np.float32)
    if n == 0:
        return np.zeros((0, 3), dtype=np.float32), highlight
    lit, term = _light_terms(nrm, vw, ks, p, lights, highlight)
    # colour sums: (N, lights) terms times the (lights, 3) colours, plus the ambient, in one
    # cv2.transform each (light terms interleaved, padded to 3 or 4 channels)
    colours = np.array([c for _, _, c, _ in lights], dtype=np.float64).reshape(-1, 3)
    met = np.flatnonzero(metallic) if metallic is not None else np.zeros(0, dtype=np.int64)
    irradiance = _mix(lit, colours, ambient, n)
    rgb = irradiance
    rgb *= alb
    specular_rgb = _mix(term, colours, 0.0, n)
    if len(met):
        specular_rgb[met] *= alb[met] * np.float32(1.2) + np.float32(0.1)
    rgb += specular_rgb
    return rgb, np.clip(highlight, 0.0, 1.0, out=highlight)


def _light_terms(
    nrm: np.ndarray,
    vw: np.ndarray,
    ks: np.ndarray,
    p: np.ndarray,
    lights: list[tuple[np.ndarray, float, np.ndarray, np.ndarray | None]],
    highlight: np.ndarray,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per-light diffuse ``I max(0, n·l) s`` and specular ``I k_s (n·h)^p s`` terms (N,) float32.

    ``highlight`` (N,) is raised in place to each light's ``k_s (n·h)^p s`` (before the intensity).
    """
    nv = nrm[0] * vw[0]
    nv += nrm[1] * vw[1]
    nv += nrm[2] * vw[2]
    lit, term = [], []
    with np.errstate(divide="ignore"):
        for direction, intensity, _, shadow in lights:
            lx, ly, lz = (np.float32(c) for c in direction)
            ndl = nrm[0] * lx
            ndl += nrm[1] * ly
            ndl += nrm[2] * lz
            half = vw[0] * lx
            half += vw[1] * ly
            half += vw[2] * lz
            half *= np.float32(2.0)
            half += np.float32(2.0 + 1e-12)
            np.sqrt(half, out=half)  # |v + l|
            ndh = nv + ndl
            ndh /= half
            np.clip(ndh, 0.0, 1.0, out=ndh)
            np.log(ndh, out=ndh)
            ndh *= p
            spec = np.exp(ndh, out=ndh)  # (n·h)^p
            spec *= ks
            np.copyto(spec, np.float32(0.0), where=ndl <= 0)
            np.maximum(ndl, 0.0, out=ndl)
            ndl *= np.float32(intensity)
            if shadow is not None:
                ndl *= shadow
                spec *= shadow
            np.maximum(highlight, spec, out=highlight)
            spec *= np.float32(intensity)
            lit.append(ndl)
            term.append(spec)
    return lit, term


def _mix(terms: list[np.ndarray], colours: np.ndarray, offset: float, n: int) -> np.ndarray:
    """(N, 3) float32 ``offset + Σ_l terms[l] · colours[l]`` for (N,) terms and (L, 3) colours."""
    if not terms:
        return np.full((n, 3), offset, dtype=np.float32)
    if len(terms) > 4:
        out = np.full((n, 3), offset, dtype=np.float32)
        for t, c in zip(terms, colours, strict=True):
            out += t[:, None] * c.astype(np.float32)
        return out
    k = max(3, len(terms))
    stack = terms + [np.zeros(n, dtype=np.float32)] * (k - len(terms))
    m = np.zeros((3, k + 1))
    m[:, : len(terms)] = colours.T
    m[:, k] = offset
    return cv2.transform(cv2.merge(stack).reshape(n, 1, k), m).reshape(n, 3)


def sensor_rgb(linear: np.ndarray, rng: np.random.Generator, *, noise: float, blur_sigma_px: float = 0.0) -> np.ndarray:
    """Camera image from a shaded image: optional Gaussian blur, shot + read noise, 8 bits.

    Args:
        linear: (H, W, 3) float shaded colours 0..1 (values above 1 saturate).
        rng: generator for the noise.
        noise: scale of the noise (0 = none, 1 = a typical RGB-D colour camera: read noise σ ≈
            1.5/255 and shot noise σ ≈ 0.02·√value).
        blur_sigma_px: Gaussian blur σ in px (0 = none), before the noise as in a real lens.

    Returns:
        (H, W, 3) uint8 RGB. The Gaussian samples come from
        :func:`posekit.datasets.sensors.table_standard_normal` (a 2¹⁶-entry quantile table).
    """
    img = np.asarray(linear, dtype=np.float32)
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=float(blur_sigma_px))
    img = np.clip(img, 0.0, 1.0)
    if noise > 0:
        # σ in 8-bit units: 255 (0.02 noise √v + 1.5 noise / 255); the image is scaled to 8 bits first
        sigma = np.sqrt(img)
        sigma *= np.float32(255.0 * noise * 0.02)
        sigma += np.float32(noise * 1.5)
        sigma *= table_standard_normal(rng, img.shape)
        img *= np.float32(255.0)
        img += sigma
    else:
        img *= np.float32(255.0)
    img += np.float32(0.5)
    np.clip(img, 0.0, 255.0, out=img)
    return img.astype(np.uint8)


# --------------------------------------------------------------------------------------------
# Surface attributes of meshes (smooth normals, vertex colours, food residue)
# --------------------------------------------------------------------------------------------


_CORNER_NORMALS: weakref.WeakKeyDictionary[ObjectModel, np.ndarray] = weakref.WeakKeyDictionary()
_VERTEX_RGB: weakref.WeakKeyDictionary[ObjectModel, np.ndarray] = weakref.WeakKeyDictionary()


def corner_normals(model: ObjectModel, crease_deg: float = 35.0) -> np.ndarray:
    """Smooth shading normals per face corner that stay sharp across creases (cached per model).

    The normal at corner (f, k) averages (area-weighted) the normals of the faces around vertex
    ``faces[f, k]`` that differ from face f's normal by less than ``crease_deg``.

    Returns:
        (M, 3, 3) unit normals, object frame.
    """
    cached = _CORNER_NORMALS.get(model)
    if cached is not None:
        return cached
    tri = model.vertices[model.faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    unit = cross / np.maximum(np.linalg.norm(cross, axis=1, keepdims=True), 1e-300)
    n_faces = len(model.faces)
    corner_vertex = model.faces.ravel()
    corner_face = np.repeat(np.arange(n_faces), 3)
    order = np.argsort(corner_vertex, kind="stable")
    sorted_vertex = corner_vertex[order]
    starts = np.flatnonzero(np.r_[True, sorted_vertex[1:] != sorted_vertex[:-1]])
    counts = np.diff(np.r_[starts, len(sorted_vertex)])
    group = np.repeat(np.arange(len(starts)), counts)  # group of each sorted corner
    reps = counts[group]  # pairs per sorted corner
    a = np.repeat(np.arange(len(sorted_vertex)), reps)
    offs = np.arange(len(a)) - np.repeat(np.cumsum(reps) - reps, reps)
    b = starts[group[a]] + offs
    fa, fb = corner_face[order[a]], corner_face[order[b]]
    keep = np.einsum("ij,ij->i", unit[fa], unit[fb]) > math.cos(math.radians(crease_deg))
    acc = np.zeros((len(sorted_vertex), 3))
    for c in range(3):
        acc[:, c] = np.bincount(a[keep], weights=cross[fb[keep], c], minlength=len(sorted_vertex))
    normals = np.empty_like(acc)
    normals[order] = acc
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(norm > 1e-300, normals / np.maximum(norm, 1e-300), np.repeat(unit, 3, axis=0))
    result = normals.reshape(n_faces, 3, 3)
    _CORNER_NORMALS[model] = result
    return result


def vertex_rgb(model: ObjectModel) -> np.ndarray:
    """(N, 3) float32 vertex colours 0..1 of a model (cached); a muted colour from its id when it has none."""
    cached = _VERTEX_RGB.get(model)
    if cached is not None:
        return cached
    if model.vertex_colors is not None:
        rgb = model.vertex_colors.astype(np.float32) / 255.0
    else:  # a user mesh without colours: a muted colour from its id
        tone = np.random.default_rng(model.obj_id).uniform(0.35, 0.8, 3)
        rgb = np.broadcast_to(tone.astype(np.float32), model.vertices.shape).copy()
    _VERTEX_RGB[model] = rgb
    return rgb


def barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(k, 3) barycentric weights of points (k, 3) in triangles (k, 3, 3), clipped to the triangle."""
    v0, v1, v2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], p - tri[:, 0]
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 1e-30, den, 1.0)
    w1 = (d11 * d20 - d01 * d21) / den
    w2 = (d00 * d21 - d01 * d20) / den
    w = np.clip(np.stack([1.0 - w1 - w2, w1, w2], axis=1), 0.0, 1.0)
    return w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)


def apply_residue(
    col: np.ndarray, p_obj: np.ndarray, residue: Sequence[tuple[np.ndarray, float, np.ndarray]]
) -> np.ndarray:
    out = col.copy()
    for centre, radius, colour in residue:
        d = np.linalg.norm(p_obj - centre, axis=1)
        wobble = value_noise(p_obj[:, 0] / (0.3 * radius) + 17.0, p_obj[:, 1] / (0.3 * radius), 11)
        inside = d < radius * (0.7 + 0.5 * wobble)
        if np.any(inside):
            grain = 0.85 + 0.3 * value_noise(p_obj[inside, 0] / 0.003, p_obj[inside, 1] / 0.003, 5)
            out[inside] = np.clip(colour[None, :] * grain[:, None], 0.0, 1.0)
    return out
