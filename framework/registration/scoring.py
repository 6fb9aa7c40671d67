"""Pose fit scores of paper 000: the normalised error e of eq. (3) and the inlier ratio.

``e(T) = √E / |Ω|`` with E the point-to-plane energy of eq. (1) over the inlier set Ω, and the
inlier ratio ``|Ω ∩ C| / |C|`` over the visible samples C within the grazing limit, which guards
eq. (3) against a start that keeps a few lucky pairs (``min_inlier_fraction``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from posekit.registration.association import Association
from posekit.types import PoseDiagnostics, PoseHypothesis

if TYPE_CHECKING:
    from posekit.registration.projective import ProjectiveIcpSettings

__all__ = [
    "MIN_INLIERS",
    "IcpBatchResult",
    "diagnostics_from",
    "fit_metrics",
    "unchanged_hypothesis",
    "with_iterations",
]

MIN_INLIERS = 6  # a 6-DoF step needs at least six constraints


@dataclass(frozen=True, eq=False)
class IcpBatchResult:
    """Fit of B poses; unpacks as ``(cam_from_obj, error, inlier_ratio, iterations)``.

    Attributes:
        cam_from_obj: (B, 4, 4) refined poses.
        error: (B,) normalised error e(T) = √E / |Ω| of eq. (3) at the returned pose, inf when
            there are no inliers.
        inlier_ratio: (B,) |Ω ∩ C| / |C| at the returned pose, C = the visible samples within the
            grazing limit (``max_grazing_deg``).
        iterations: (B,) int Gauss-Newton iterations run, summed over the levels.
        converged: (B,) bool, the last level stopped on the step threshold (not on its cap).
        inliers: (B,) int |Ω| at the returned pose.
        visible: (B,) int |C|, the visible samples within the grazing limit at the returned pose.
    """

    cam_from_obj: np.ndarray
    error: np.ndarray
    inlier_ratio: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    inliers: np.ndarray
    visible: np.ndarray

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter((self.cam_from_obj, self.error, self.inlier_ratio, self.iterations))

    def __len__(self) -> int:
        return len(self.error)

    def take(self, index: np.ndarray) -> IcpBatchResult:
        """The results of the hypotheses ``index`` (an integer array)."""
        return IcpBatchResult(*(getattr(self, f)[index] for f in self.__dataclass_fields__))


def fit_metrics(assoc: Association) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """e(T) (A,) of eq. (3), inlier ratio (A,), |Ω| (A,) int and |C| (A,) int of an association.

    e is inf without inliers; the ratio is 0 without counted samples.
    """
    inl = assoc.inlier
    count = inl.sum(axis=1)
    vis = assoc.counted.sum(axis=1)
    counted_inliers = (inl & assoc.counted).sum(axis=1)
    energy = np.where(inl, assoc.residual**2, 0.0).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        error = np.where(count > 0, np.sqrt(energy) / np.maximum(count, 1), np.inf)
        ratio = np.where(vis > 0, counted_inliers / np.maximum(vis, 1), 0.0)
    return error, ratio, count, vis


def diagnostics_from(
    result: IcpBatchResult, index: int, params: ProjectiveIcpSettings, **extra: Any
) -> tuple[PoseDiagnostics, bool]:
    """PoseDiagnostics of hypothesis ``index`` of a batch result, and whether it passes the inlier guard.

    ``extra`` has ``e``, ``inliers``, ``visible_points``, ``guard_passed`` and the keyword arguments.
    """
    err = float(result.error[index])
    ratio = float(result.inlier_ratio[index])
    inliers = int(result.inliers[index])
    guard = bool(inliers >= MIN_INLIERS and ratio >= params.min_inlier_fraction)
    info: dict[str, Any] = {
        "e": err if np.isfinite(err) else None,
        "inliers": inliers,
        "visible_points": int(result.visible[index]),
        "guard_passed": guard,
    }
    info.update(extra)
    diag = PoseDiagnostics(
        fit_error=err if np.isfinite(err) else None,
        inlier_ratio=ratio,
        iterations=int(result.iterations[index]),
        converged=bool(result.converged[index]) and guard,
        extra=info,
    )
    return diag, guard


def with_iterations(result: IcpBatchResult, iterations: Any, converged: Any) -> IcpBatchResult:
    """A copy of a scoring result carrying another method's (B,) iteration counts and convergence."""
    return dataclasses.replace(result, iterations=np.asarray(iterations), converged=np.asarray(converged))


def unchanged_hypothesis(hyp: PoseHypothesis, reason: str) -> PoseHypothesis:
    """``hyp`` with its pose kept and diagnostics saying why it was not refined."""
    return hyp.with_pose(
        hyp.cam_from_obj,
        diagnostics=PoseDiagnostics(inlier_ratio=0.0, iterations=0, converged=False, extra={"reason": reason}),
    )
