"""Fast Gaussian samples of the sensor models: Box–Muller in float32 and 2¹⁶-entry quantile tables."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

_TABLE_SIZE = 1 << 16


@lru_cache(maxsize=1)
def _normal_quantiles() -> np.ndarray:
    """(2¹⁶,) float64 ``Φ⁻¹((i + ½) / 2¹⁶)``: equiprobable quantiles of N(0, 1) (|value| ≤ 4.325)."""
    from scipy.special import ndtri

    q = ndtri((np.arange(_TABLE_SIZE, dtype=np.float64) + 0.5) / _TABLE_SIZE)
    q.flags.writeable = False
    return q


@lru_cache(maxsize=16)
def _rounded_table(sigma: float) -> np.ndarray:
    """(2¹⁶,) int16 ``rint(σ Φ⁻¹((i + ½) / 2¹⁶))``: the rounded Gaussian by inverse-CDF lookup."""
    table = np.clip(np.rint(sigma * _normal_quantiles()), -16383, 16383).astype(np.int16)
    table.flags.writeable = False
    return table


def fast_standard_normal(rng: np.random.Generator, shape: int | tuple[int, ...]) -> np.ndarray:
    """Standard-normal samples, float32 of ``shape``, by the Box–Muller transform.

    Two float32 uniforms u, v give ``√(−2 ln(1 − u)) · (cos 2πv, sin 2πv)``: exact Gaussian pairs
    up to float32 rounding (radius at most 5.8 σ, reached with probability 2⁻²⁴). numpy's
    vectorised float32 log, sin and cos make this 3–4× cheaper than
    ``Generator.standard_normal`` on this project's machines, which matters because a VGA frame
    needs ≈ 1.2 million Gaussian samples (colour and depth noise).
    """
    n = math.prod(shape) if isinstance(shape, tuple) else int(shape)
    m = (n + 1) // 2
    u = rng.random((2, m), dtype=np.float32)
    radius = np.subtract(np.float32(1.0), u[0], out=u[0])  # in (0, 1]: the log is finite
    np.log(radius, out=radius)
    radius *= np.float32(-2.0)
    np.sqrt(radius, out=radius)
    angle = u[1]
    angle *= np.float32(2.0 * math.pi)
    out = np.empty((2, m), dtype=np.float32)
    np.cos(angle, out=out[0])
    np.sin(angle, out=out[1])
    out *= radius
    return out.reshape(-1)[:n].reshape(shape)


@lru_cache(maxsize=1)
def _normal_table() -> np.ndarray:
    """(2¹⁶,) float32 copy of :func:`_normal_quantiles`."""
    table = _normal_quantiles().astype(np.float32)
    table.flags.writeable = False
    return table


def table_standard_normal(rng: np.random.Generator, shape: int | tuple[int, ...]) -> np.ndarray:
    """Approximate standard-normal samples, float32 of ``shape``, by a 2¹⁶-entry quantile table.

    Two random bytes per sample pick one of 2¹⁶ equiprobable quantiles: the distribution is the
    Gaussian's to within 2⁻¹⁶ in probability, with the tails cut at ±4.32 σ (the variance is
    0.99998 of 1). About 3× cheaper than :func:`fast_standard_normal`; meant for image noise (the
    RGB camera), not for the depth sensor models, which keep exact Box–Muller samples.
    """
    n = math.prod(shape) if isinstance(shape, tuple) else int(shape)
    return _normal_table().take(np.frombuffer(rng.bytes(2 * n), dtype=np.uint16)).reshape(shape)


def fast_rounded_normal(rng: np.random.Generator, sigma: float, shape: int | tuple[int, ...]) -> np.ndarray:
    """``rint(σ · N(0, 1))`` samples, int16 of ``shape`` (whole-pixel offsets, |value| ≤ 16383).

    One uniform 16-bit integer each, mapped through ``rint(σ Φ⁻¹((i + ½) / 2¹⁶))``: each integer's
    probability is the rounded Gaussian's to within 2⁻¹⁶ (about 6× cheaper than rounding
    Gaussian samples).
    """
    return _rounded_table(float(sigma)).take(rng.integers(0, _TABLE_SIZE, size=shape, dtype=np.uint16))
