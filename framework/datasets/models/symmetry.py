"""Numerical detection of a model's rotational symmetries (discrete and continuous, as in BOP models_info)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from posekit.datasets.models.surface import _face_areas, _triangles, sample_points, surface_centroid
from posekit.errors import InputError
from posekit.lazy import lazy_module, open3d
from posekit.types import ObjectModel

spatial = lazy_module("scipy.spatial")
optimize = lazy_module("scipy.optimize")


def _surface_moments(model: ObjectModel) -> tuple[np.ndarray, np.ndarray]:
    """Exact area-weighted centroid (3,) and centred second moment (3, 3) of the surface."""
    tris = _triangles(model)
    areas = _face_areas(tris)
    centroid = surface_centroid(model)
    q = tris - centroid
    s = q.sum(axis=1)  # (M, 3)
    # ∫_T x xᵀ dA = A/12 (Σ vᵢ vᵢᵀ + s sᵀ)
    second = np.einsum("m,mki,mkj->ij", areas, q, q) + np.einsum("m,mi,mj->ij", areas, s, s)
    return centroid, second / (12.0 * areas.sum())


def _canonical_axis(axis: np.ndarray) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    return axis if axis[np.argmax(np.abs(axis))] > 0 else -axis


def _rotation_about(axis: np.ndarray, angle: float, centre: np.ndarray) -> np.ndarray:
    """(4, 4) rotation by ``angle`` about the line through ``centre`` along ``axis``."""
    rot = spatial.transform.Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = centre - rot @ centre
    return out


def _dedup_axes(axes: list[np.ndarray], cos_tol: float = math.cos(math.radians(1.0))) -> list[np.ndarray]:
    kept: list[np.ndarray] = []
    for a in axes:
        a = _canonical_axis(a)
        if all(abs(float(a @ b)) < cos_tol for b in kept):
            kept.append(a)
    return kept


def _perpendicular_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    b1 = np.cross(axis, helper)
    b1 /= np.linalg.norm(b1)
    return b1, np.cross(axis, b1)


class _SymmetryTest:
    """Measures how far a transform moves the surface off itself (point-to-mesh distances)."""

    def __init__(self, model: ObjectModel, n_samples: int, seed: int) -> None:
        o3d: Any = open3d()  # its stubs lack the numpy constructors of Tensor
        points, _ = sample_points(model, n_samples, np.random.default_rng(seed))
        verts = model.vertices
        if len(verts) > n_samples:
            verts = verts[np.random.default_rng(seed + 1).choice(len(verts), n_samples, replace=False)]
        self.points = np.concatenate([points, verts])  # (P, 3): area samples plus sharp corners
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(np.asarray(model.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.asarray(model.faces, dtype=np.uint32)),
        )
        self._tensor = o3d.core.Tensor

    def distances(self, obj_from_obj: np.ndarray, points: np.ndarray | None = None) -> np.ndarray:
        """(2P,) distances (metres) to the surface of the samples moved forwards and backwards."""
        pts = self.points if points is None else points
        rot, trans = obj_from_obj[:3, :3], obj_from_obj[:3, 3]
        fwd = pts @ rot.T + trans
        back = (pts - trans) @ rot  # inverse transform
        query = self._tensor(np.concatenate([fwd, back]).astype(np.float32))
        return self.scene.compute_distance(query).numpy()

    def mean_sq(self, obj_from_obj: np.ndarray) -> float:
        """Mean squared distance (m²): smooth, for refining."""
        return float(np.mean(self.distances(obj_from_obj, self.points[:: max(1, len(self.points) // 500)]) ** 2))

    def error(self, obj_from_obj: np.ndarray) -> float:
        """Symmetric max distance (metres) of the transformed samples to the surface."""
        return float(self.distances(obj_from_obj).max())

    def refine_axis(self, axis: np.ndarray, angle: float, centre: np.ndarray) -> np.ndarray:
        """The axis near ``axis`` that minimises the mean squared distance of the rotation."""
        b1, b2 = _perpendicular_basis(axis)

        def direction(st: np.ndarray) -> np.ndarray:
            d = axis + st[0] * b1 + st[1] * b2
            return d / np.linalg.norm(d)

        def cost(st: np.ndarray) -> float:
            return self.mean_sq(_rotation_about(direction(st), angle, centre))

        res = optimize.minimize(
            cost,
            np.zeros(2),
            method="Nelder-Mead",
            options={"initial_simplex": [[0, 0], [0.02, 0], [0, 0.02]], "xatol": 1e-6, "fatol": 1e-16, "maxiter": 200},
        )
        return _canonical_axis(direction(res.x)) if res.fun <= cost(np.zeros(2)) else axis


def _group_closure(generators: list[np.ndarray], test: _SymmetryTest, tol: float, limit: int = 120) -> list[np.ndarray]:
    """All products of the generators that hold (identity excluded), in discovery order."""

    probe = test.points[:: max(1, len(test.points) // 200)]

    def same(a: np.ndarray, b: np.ndarray) -> bool:
        """Two transforms are one symmetry when they differ by less than ``tol`` on the surface."""
        return float(np.abs(probe @ (a[:3, :3] - b[:3, :3]).T + (a[:3, 3] - b[:3, 3])).max()) < tol

    def orthonormalise(mat: np.ndarray) -> np.ndarray:
        u, _, vt = np.linalg.svd(mat[:3, :3])
        out = mat.copy()
        out[:3, :3] = u @ vt
        return out

    group = [np.eye(4)]
    frontier = [np.eye(4)]
    while frontier and len(group) < limit:
        new = []
        for g in frontier:
            for h in generators:
                prod = orthonormalise(h @ g)
                if any(same(prod, e) for e in group):
                    continue
                if test.error(prod) <= tol:
                    group.append(prod)
                    new.append(prod)
                if len(group) >= limit:
                    break
        frontier = new
    return group[1:]


def detect_symmetries(
    model: ObjectModel,
    *,
    max_order: int = 12,
    tol: float | None = None,
    n_samples: int = 2000,
    seed: int = 0,
) -> tuple[list[np.ndarray], list[dict[str, np.ndarray]]]:
    """Find the model's rotational symmetries numerically.

    Candidate axes pass through the surface centroid along the principal axes of the surface's
    inertia tensor, plus the model frame's x, y and z (which rescue degenerate inertia, such as a
    cube's). About each axis, rotations by 2π/k for k = 2 … ``max_order`` are tested; an axis for
    which every k holds is a continuous symmetry. About an n-fold axis (n ≥ 3), or a continuous
    one, 180° flips about the perpendicular directions are searched as well. A transform holds
    when the surface samples it moves (forwards and backwards) lie within ``tol`` of the mesh.

    Args:
        model: the model.
        max_order: largest k tested.
        tol: distance tolerance in metres; defaults to 1 % of the diameter.
        n_samples: surface samples (plus as many vertices) used by the test.
        seed: seed of the sampling.

    Returns:
        discrete: list of (4, 4) obj_from_obj transforms, identity excluded; without a
            continuous axis this is the whole group generated by the symmetries found, and with
            one it holds only the flip (if any) that the continuous rotations do not give.
        continuous: list of ``{"axis": (3,), "offset": (3,) metres}`` as in BOP models_info.
    """
    if max_order < 2:
        raise InputError(f"detect_symmetries: max_order must be ≥ 2, got {max_order}")
    tol = 0.01 * model.diameter if tol is None else float(tol)
    centre, second = _surface_moments(model)
    _, eigvecs = np.linalg.eigh(second)
    axes = _dedup_axes([eigvecs[:, i] for i in range(3)] + [np.eye(3)[i] for i in range(3)])
    search = _AxisSearch(_SymmetryTest(model, n_samples, seed), centre, tol, range(2, max_order + 1))
    orders = [(axis, search.valid_orders(axis)) for axis in axes]
    continuous_axes = [a for a, valid in orders if len(valid) == len(search.ks)]
    if continuous_axes:
        return search.continuous(continuous_axes)
    generators = search.generators(orders)
    if not generators:
        return [], []
    return _group_closure(generators, search.test, tol), []


@dataclass(frozen=True, eq=False)
class _AxisSearch:
    """The symmetry tests about candidate axes through ``centre``: rotation orders ``ks``, flips.

    A transform holds when :meth:`_SymmetryTest.error` is at most ``tol`` metres.
    """

    test: _SymmetryTest
    centre: np.ndarray
    tol: float
    ks: range

    def holds(self, mat: np.ndarray) -> bool:
        return self.test.error(mat) <= self.tol

    def valid_orders(self, axis: np.ndarray) -> list[int]:
        """The orders k whose 2π/k rotation about ``axis`` holds."""
        return [k for k in self.ks if self.holds(_rotation_about(axis, 2 * math.pi / k, self.centre))]

    def continuous(self, axes: list[np.ndarray]) -> tuple[list[np.ndarray], list[dict[str, np.ndarray]]]:
        """The result for continuous ``axes``: no discrete part for several (sphere-like), else the
        one perpendicular flip when it holds (modulo the rotations every perpendicular flip is the same)."""
        continuous = [{"axis": axis, "offset": self.centre - (self.centre @ axis) * axis} for axis in axes]
        if len(axes) > 1:  # sphere-like: every rotation holds
            return [], continuous
        flip = _rotation_about(_perpendicular_basis(axes[0])[0], math.pi, self.centre)
        return ([flip] if self.holds(flip) else []), continuous

    def generators(self, orders: list[tuple[np.ndarray, list[int]]]) -> list[np.ndarray]:
        """Generators of the discrete group: the maximal rotations about each axis (polished when
        they hold only roughly) and, about an n-fold axis (n ≥ 3), the perpendicular flips."""
        for i, (axis, valid) in enumerate(orders):
            # compose only precise generators: polish an axis that holds only roughly
            if (
                valid
                and self.test.error(_rotation_about(axis, 2 * math.pi / max(valid), self.centre)) > 0.01 * self.tol
            ):
                axis = self.test.refine_axis(axis, 2 * math.pi / max(valid), self.centre)
                orders[i] = (axis, self.valid_orders(axis))
        generators = []
        for axis, valid in orders:
            maximal = [k for k in valid if not any(j != k and j % k == 0 for j in valid)]
            generators += [_rotation_about(axis, 2 * math.pi / k, self.centre) for k in maximal]
            if valid and max(valid) >= 3:
                flips = self.flip_candidates(axis, math.pi / max(valid))
                generators += [_rotation_about(f, math.pi, self.centre) for f in flips]
        return generators

    def flip_candidates(self, axis: np.ndarray, period: float) -> list[np.ndarray]:
        """Perpendicular directions whose 180° flip holds, one per local minimum in [0, period)."""
        test, centre, tol = self.test, self.centre, self.tol
        b1, b2 = _perpendicular_basis(axis)

        def direction(theta: float) -> np.ndarray:
            return math.cos(theta) * b1 + math.sin(theta) * b2

        def err(theta: float) -> float:
            return test.error(_rotation_about(direction(theta), math.pi, centre))

        n_steps = max(8, math.ceil(math.degrees(period)))
        step = period / n_steps
        thetas = np.arange(n_steps) * step
        errs = np.array([err(t) for t in thetas])
        minima = np.flatnonzero((errs <= np.roll(errs, 1)) & (errs <= np.roll(errs, -1)))
        found = []
        for i in minima[np.argsort(errs[minima], kind="stable")]:
            if errs[i] > 3 * tol:
                continue
            # the max distance is flat near its optimum: refine on the mean squared distance
            res = optimize.minimize_scalar(
                lambda t: test.mean_sq(_rotation_about(direction(t), math.pi, centre)),
                bounds=(thetas[i] - step, thetas[i] + step),
                method="bounded",
                options={"xatol": 1e-8},
            )
            theta = float(res.x)
            if err(theta) <= tol:
                found.append(direction(theta))
        return found
