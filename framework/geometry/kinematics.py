"""Denavit–Hartenberg forward kinematics of serial arms, with the paper-002 Stäubli TX2-60L.

Paper 002 §2 (Table 1, eqs. 1–4). Two conventions: ``"standard"`` (Spong:
``T_i = Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i)``) and ``"modified"`` (Craig:
``T_i = Rx(α_{i-1}) Tx(a_{i-1}) Rz(θ_i) Tz(d_i)``); the paper's table reads in the modified one
(why: ``docs/methods/calibration.md``). Joint angles in radians, lengths in metres; one joint
vector (n,) or a batch (B, n), looping only over the n links.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from posekit.errors import InputError

__all__ = ["TX2_60L", "DHConvention", "DHRow", "DHTable", "forward_kinematics", "link_transforms"]

DHConvention = Literal["standard", "modified"]


@dataclass(frozen=True)
class DHRow:
    """One link of a DH table (revolute joint).

    Attributes:
        a_m: link length in metres (``a_i`` standard; ``a_{i-1}`` modified).
        alpha_rad: link twist in radians (``α_i`` standard; ``α_{i-1}`` modified).
        d_m: link offset along the joint axis in metres (``d_i``).
        theta_offset_rad: added to the joint angle: ``θ_i = q_i + theta_offset_rad``.
    """

    a_m: float
    alpha_rad: float
    d_m: float
    theta_offset_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("a_m", "alpha_rad", "d_m", "theta_offset_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise InputError(f"DHRow.{name}: expected a number, got {value!r}")
            if not math.isfinite(value):
                raise InputError(f"DHRow.{name}: expected a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))


@dataclass(frozen=True)
class DHTable:
    """A serial arm of revolute joints: DH rows, their convention and an optional flange-to-tool offset.

    Attributes:
        rows: the links from the base outwards.
        convention: ``"standard"`` or ``"modified"`` (see the module docstring).
        name: for messages.
        flange_from_tool: (4, 4) tool frame in the last link's frame (identity when None).
    """

    rows: tuple[DHRow, ...]
    convention: DHConvention = "standard"
    name: str = "arm"
    flange_from_tool: np.ndarray | None = None

    def __post_init__(self) -> None:
        rows = tuple(self.rows)
        if not rows or not all(isinstance(r, DHRow) for r in rows):
            raise InputError(f"{self.name}: rows: expected a non-empty sequence of DHRow, got {self.rows!r:.80}")
        object.__setattr__(self, "rows", rows)
        if self.convention not in ("standard", "modified"):
            raise InputError(f"{self.name}: convention: expected 'standard' or 'modified', got {self.convention!r}")
        if self.flange_from_tool is not None:
            from posekit.types import check_rigid

            object.__setattr__(
                self, "flange_from_tool", check_rigid(f"{self.name}.flange_from_tool", self.flange_from_tool)
            )

    @property
    def n_joints(self) -> int:
        return len(self.rows)

    @classmethod
    def from_arrays(
        cls,
        a_m: Sequence[float],
        alpha_rad: Sequence[float],
        d_m: Sequence[float],
        theta_offset_rad: Sequence[float] | None = None,
        *,
        convention: DHConvention = "standard",
        name: str = "arm",
    ) -> DHTable:
        """A table from per-link columns (all of length n)."""
        offsets = [0.0] * len(a_m) if theta_offset_rad is None else list(theta_offset_rad)
        lengths = {len(a_m), len(alpha_rad), len(d_m), len(offsets)}
        if len(lengths) != 1:
            raise InputError(f"{name}: a_m, alpha_rad, d_m, theta_offset_rad: expected equal lengths, got {lengths}")
        rows = tuple(DHRow(a, al, d, o) for a, al, d, o in zip(a_m, alpha_rad, d_m, offsets, strict=True))
        return cls(rows, convention=convention, name=name)

    def columns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(n,) arrays a_m, alpha_rad, d_m, theta_offset_rad."""
        arr = np.array([[r.a_m, r.alpha_rad, r.d_m, r.theta_offset_rad] for r in self.rows])
        return arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3]


def _joints(table: DHTable, joints_rad: Any) -> np.ndarray:
    q = np.asarray(joints_rad, dtype=np.float64)
    if q.ndim not in (1, 2) or q.shape[-1] != table.n_joints:
        raise InputError(
            f"joints_rad: expected shape ({table.n_joints},) or (B, {table.n_joints}) for {table.name}, got {q.shape}"
        )
    if not np.all(np.isfinite(q)):
        raise InputError(f"joints_rad: expected finite joint angles, got {q.tolist()!r:.120}")
    return q


def link_transforms(table: DHTable, joints_rad: Any) -> np.ndarray:
    """The link-to-link transforms ``T_i^{i-1}`` (paper 002 eq. 1) for each joint.

    Args:
        table: the arm.
        joints_rad: (n,) or (B, n) joint angles in radians.

    Returns:
        (n, 4, 4) or (B, n, 4, 4): ``prev_from_link`` of each link.
    """
    q = _joints(table, joints_rad)
    a, alpha, d, offset = table.columns()
    theta = q + offset
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.broadcast_to(np.cos(alpha), theta.shape), np.broadcast_to(np.sin(alpha), theta.shape)
    a_, d_ = np.broadcast_to(a, theta.shape), np.broadcast_to(d, theta.shape)
    zero, one = np.zeros_like(theta), np.ones_like(theta)
    if table.convention == "standard":  # Rz(θ) Tz(d) Tx(a) Rx(α)
        rows = [
            [ct, -st * ca, st * sa, a_ * ct],
            [st, ct * ca, -ct * sa, a_ * st],
            [zero, sa, ca, d_],
            [zero, zero, zero, one],
        ]
    else:  # Rx(α) Tx(a) Rz(θ) Tz(d)
        rows = [
            [ct, -st, zero, a_],
            [st * ca, ct * ca, -sa, -sa * d_],
            [st * sa, ct * sa, ca, ca * d_],
            [zero, zero, zero, one],
        ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def forward_kinematics(table: DHTable, joints_rad: Any) -> np.ndarray:
    """``base_from_tool``: the pose of the tool in the arm's base frame (paper 002 eq. 2).

    ``T_n^0 = T_1^0 T_2^1 … T_n^{n-1}``, then the table's ``flange_from_tool`` if set.

    Args:
        table: the arm (for example :data:`TX2_60L`).
        joints_rad: (n,) or (B, n) joint angles in radians (the table's θ offsets are added).

    Returns:
        (4, 4) or (B, 4, 4) float64 ``base_from_tool`` in metres.

    Raises:
        InputError: wrong number of joints or non-finite angles.
    """
    links = link_transforms(table, joints_rad)
    base_from_tool = links[..., 0, :, :]
    for i in range(1, table.n_joints):  # over the n links only; the batch is one matmul
        base_from_tool = base_from_tool @ links[..., i, :, :]
    if table.flange_from_tool is not None:
        base_from_tool = base_from_tool @ table.flange_from_tool
    return base_from_tool


_HALF_PI = math.pi / 2

TX2_60L = DHTable.from_arrays(
    a_m=[0.0, 0.0, 0.400, 0.0, 0.0, 0.0],
    alpha_rad=[0.0, -_HALF_PI, 0.0, _HALF_PI, -_HALF_PI, _HALF_PI],
    d_m=[0.0, 0.0, 0.020, 0.450, 0.0, 0.070],
    convention="modified",
    name="TX2_60L",
)
"""Stäubli TX2-60L, paper 002 Table 1 in the modified (Craig) convention, twist signs recovered from
eq. (3); no θ offsets and no tool offset beyond the flange (see ``docs/methods/calibration.md``)."""
