"""posekit.geometry.columns: the column mean equals numpy's axis-0 one."""

from __future__ import annotations

import numpy as np
import pytest

from posekit.geometry.columns import column_mean


@pytest.mark.parametrize("shape", [(1, 3), (7, 2), (20_000, 3)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_columns_match_numpy(shape: tuple[int, int], dtype: type) -> None:
    a = (np.random.default_rng(0).normal(size=shape) * 3 + 1).astype(dtype)
    np.testing.assert_allclose(column_mean(a), a.mean(axis=0), rtol=1e-5 if dtype == np.float32 else 1e-12)
    assert column_mean(a).dtype == dtype


def test_columns_of_a_strided_view() -> None:
    a = np.arange(60.0).reshape(20, 3)[::3, 1:]
    np.testing.assert_allclose(column_mean(a), a.mean(axis=0))
