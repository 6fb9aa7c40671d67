"""Stable resting poses of a rigid body on a plane, and footprint circles for collision checks.

Resting facets and their probabilities follow the quasi-static drop model (solid angle of each
stable convex-hull facet seen from the centre of mass; Van Oosterom & Strackee for the angle).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from posekit.datasets.models import surface_centroid
from posekit.geometry import se3
from posekit.lazy import lazy_module
from posekit.types import ObjectModel

trimesh = lazy_module("trimesh")


@dataclass(frozen=True)
class RestingPose:
    """A stable way for a model to lie on a horizontal plane.

    Attributes:
        rotation: (3, 3) ``support_from_obj`` rotation (support +z up); translate so the lowest
            vertex touches the plane.
        probability: how likely a dropped object ends so (see :func:`stable_facets`).
        kind: "standing" (the model's ``up_axis`` points up), "upside_down" or "lying".
    """

    rotation: np.ndarray
    probability: float
    kind: str


_POSE_CACHE: weakref.WeakKeyDictionary[ObjectModel, tuple[RestingPose, ...]] = weakref.WeakKeyDictionary()


def _pose_kind(rotation: np.ndarray, up_axis: np.ndarray) -> str:
    cos = float((rotation @ up_axis)[2])
    if cos > math.cos(math.radians(25)):
        return "standing"
    if cos < -math.cos(math.radians(25)):
        return "upside_down"
    return "lying"


def _rotation_to_down(normal: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking the unit vector ``normal`` to -z (the smallest such turn)."""
    target = np.array([0.0, 0.0, -1.0])
    axis = np.cross(normal, target)
    s, c = float(np.linalg.norm(axis)), float(normal @ target)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return se3.axis_angle_to_matrix(axis / s * math.atan2(s, c))


def stable_facets(vertices: np.ndarray, centre_of_mass: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """The convex-hull facets a rigid body can rest on, with their quasi-static probabilities.

    A facet (coplanar hull triangles merged) is stable when the centre of mass projects inside
    it. Its probability is the solid angle it subtends from the centre of mass (the chance that
    a random drop direction points at it), normalised over the stable facets.

    Args:
        vertices: (N, 3) points of the body.
        centre_of_mass: (3,).

    Returns:
        ``(outward unit normal (3,), probability)`` per stable facet, most probable first.
    """
    from scipy.spatial import ConvexHull

    hull = ConvexHull(vertices)
    eq = hull.equations  # (F, 4): n · x + d = 0, n outward
    scale = float(np.ptp(vertices, axis=0).max())
    keys = np.round(np.concatenate([eq[:, :3] * 1e4, eq[:, 3:] / scale * 1e4], axis=1)).astype(np.int64)
    _, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.ravel()
    tri = vertices[hull.simplices]  # (F, 3, 3)
    # solid angle of each triangle seen from the centre of mass (Van Oosterom & Strackee)
    r = tri - centre_of_mass
    ln = np.linalg.norm(r, axis=2)
    num = np.abs(np.einsum("fi,fi->f", r[:, 0], np.cross(r[:, 1], r[:, 2])))
    den = ln[:, 0] * ln[:, 1] * ln[:, 2] + np.einsum("fi,fi->f", r[:, 0], r[:, 1]) * ln[:, 2]
    den += np.einsum("fi,fi->f", r[:, 0], r[:, 2]) * ln[:, 1] + np.einsum("fi,fi->f", r[:, 1], r[:, 2]) * ln[:, 0]
    omega = 2.0 * np.arctan2(num, den)
    omega = np.where(omega < 0, omega + 2 * math.pi, omega)
    # is the centre of mass's projection inside the triangle?
    n = eq[:, :3]
    p = centre_of_mass - (eq[:, :3] @ centre_of_mass + eq[:, 3])[:, None] * n
    v0, v1, v2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], p - tri[:, 0]
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den2 = np.where(np.abs(d00 * d11 - d01 * d01) > 1e-300, d00 * d11 - d01 * d01, 1.0)
    b1 = (d11 * d20 - d01 * d21) / den2
    b2 = (d00 * d21 - d01 * d20) / den2
    eps = 1e-9
    inside = (b1 >= -eps) & (b2 >= -eps) & (b1 + b2 <= 1 + eps)
    n_groups = int(group.max()) + 1
    stable = np.bincount(group, weights=inside.astype(np.float64), minlength=n_groups) > 0
    weight = np.bincount(group, weights=omega, minlength=n_groups)
    normal = np.zeros((n_groups, 3))
    np.add.at(normal, group, n)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    idx = np.flatnonzero(stable)
    if len(idx) == 0:
        return []
    probs = weight[idx] / weight[idx].sum()
    order = np.argsort(-probs, kind="stable")
    return [(normal[idx[i]], float(probs[i])) for i in order]


def resting_poses(model: ObjectModel) -> tuple[RestingPose, ...]:
    """The model's stable resting poses on a plane (cached per model).

    From :func:`stable_facets` with the solid's centre of mass (the surface centroid for a mesh
    that is not watertight). When there is none (a flat mesh), the six face-down poses of the
    bounding box are returned with equal probability.
    """
    cached = _POSE_CACHE.get(model)
    if cached is not None:
        return cached
    up = np.asarray(model.annotations.get("up_axis", (0.0, 0.0, 1.0)), dtype=np.float64)
    up = up / max(np.linalg.norm(up), 1e-12)
    poses: list[RestingPose] = []
    try:
        solid = trimesh.Trimesh(model.vertices, model.faces, process=True)
        com = solid.center_mass if solid.is_watertight and solid.volume > 0 else surface_centroid(model)
        for normal, prob in stable_facets(model.vertices, np.asarray(com, dtype=np.float64)):
            rot = _rotation_to_down(normal)
            poses.append(RestingPose(rot, prob, _pose_kind(rot, up)))
    except Exception:  # degenerate (flat) meshes have no hull
        poses = []
    if not poses:
        rots = [
            se3.from_euler_xyz_deg(a)
            for a in ([0, 0, 0], [180, 0, 0], [90, 0, 0], [-90, 0, 0], [0, 90, 0], [0, -90, 0])
        ]
        poses = [RestingPose(r, 1.0 / 6, _pose_kind(r, up)) for r in rots]
    result = tuple(poses)
    _POSE_CACHE[model] = result
    return result


def choose_resting_pose(model: ObjectModel, rng: np.random.Generator, weights: Mapping[str, float]) -> RestingPose:
    """A random resting pose of ``model``: first a kind, then a pose of that kind.

    ``weights`` maps "standing", "lying", "upside_down" (or "any", all poses alike) to how often
    that kind is chosen among the kinds the model has. Within the kind, poses are drawn in
    proportion to their squared probability, which favours the obvious rest (a board on its face)
    over marginal ones (on its edge). Kinds the model lacks are skipped; with none left, any pose.
    """
    poses = resting_poses(model)
    if "any" in weights:
        cands = list(poses)
    else:
        kinds = [k for k in weights if weights[k] > 0 and any(p.kind == k for p in poses)]
        if kinds:
            w = np.array([weights[k] for k in kinds])
            kind = kinds[int(rng.choice(len(kinds), p=w / w.sum()))]
            cands = [p for p in poses if p.kind == kind]
        else:
            cands = list(poses)
    probs = np.array([p.probability for p in cands]) ** 2
    return cands[int(rng.choice(len(cands), p=probs / probs.sum()))]


def footprint_circles(points_xy: np.ndarray, *, max_circles: int = 8) -> np.ndarray:
    """Circles covering the convex hull of a footprint: one or four for a compact shape, a chain
    of them along the principal axis for a long one.

    The hull's bounding box (along its principal axes) is cut into ``nx × ny`` cells of about
    square shape; each cell's circle covers the part of the hull inside the cell (its corners,
    the hull vertices and the densified hull boundary in it).

    Args:
        points_xy: (N, 2) footprint points (for example the model's vertices in a resting pose).
        max_circles: most cells along the principal axis.

    Returns:
        (k, 3) circles ``(x, y, radius)`` in the points' frame, metres; every point of the hull
        lies in one of them.
    """
    from matplotlib.path import Path as PolygonPath  # 0.15 s of import, only for the mesh builders

    pts = np.asarray(points_xy, dtype=np.float64)
    ring = _hull_xy(pts)
    mean = ring.mean(axis=0)
    _, _, vt = np.linalg.svd(ring - mean, full_matrices=False)
    axis = vt[0]
    perp = np.array([-axis[1], axis[0]])
    along, across = (ring - mean) @ axis, (ring - mean) @ perp
    length, width = float(np.ptp(along)), float(np.ptp(across))
    ny = 1 if length >= 2 * width else 2
    nx = int(np.clip(math.ceil(length / max(width / ny, 1e-4)), 1, max_circles))
    step = max(length, width, 1e-6) / (16 * max(nx, ny))
    boundary = [ring]
    for a, b in zip(ring, np.roll(ring, -1, axis=0), strict=True):
        n = int(np.ceil(np.linalg.norm(b - a) / step))
        if n > 1:
            boundary.append(a + (b - a) * (np.arange(1, n)[:, None] / n))
    bnd = np.concatenate(boundary)
    b_al, b_ac = (bnd - mean) @ axis, (bnd - mean) @ perp
    xs = np.linspace(along.min(), along.max(), nx + 1)
    ys = np.linspace(across.min(), across.max(), ny + 1)
    polygon = PolygonPath(ring) if len(ring) >= 3 else None
    circles = []
    for i in range(nx):
        for j in range(ny):
            sel = (
                (b_al >= xs[i] - step)
                & (b_al <= xs[i + 1] + step)
                & (b_ac >= ys[j] - step)
                & (b_ac <= ys[j + 1] + step)
            )
            corners = np.array([[xs[i + a], ys[j + b]] for a in (0, 1) for b in (0, 1)])
            corners_xy = mean + corners[:, :1] * axis + corners[:, 1:] * perp
            inside = polygon.contains_points(corners_xy) if polygon is not None else np.zeros(4, dtype=bool)
            cand = np.concatenate([bnd[sel], corners_xy[inside]])
            if len(cand) == 0:
                continue
            c = mean + 0.5 * (xs[i] + xs[i + 1]) * axis + 0.5 * (ys[j] + ys[j + 1]) * perp
            circles.append([c[0], c[1], float(np.linalg.norm(cand - c, axis=1).max()) + step])
    return np.asarray(circles)


def _circles_overlap(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """Whether any circle of (k, 3) ``a`` overlaps any of (m, 3) ``b`` (with a gap)."""
    if len(a) == 0 or len(b) == 0:
        return False
    d = np.linalg.norm(a[:, None, :2] - b[None, :, :2], axis=-1)
    return bool(np.any(d < a[:, None, 2] + b[None, :, 2] + gap))


def _hull_xy(points: np.ndarray) -> np.ndarray:
    """(m, 2) convex hull (counter-clockwise) of the xy coordinates of (N, 2 or 3) points."""
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    if len(xy) >= 3:
        try:
            from scipy.spatial import ConvexHull

            return xy[ConvexHull(xy).vertices]
        except Exception:  # collinear footprints
            pass
    return xy
