"""Area moments of a triangle-mesh surface: its centroid and covariance, exact per triangle.

A vertex PCA weighs each vertex alike, so a finely tessellated end of a part pulls the axes
towards it; the surface moments are the same for any tessellation of the same surface. For a
triangle with vertices a, b, c and area A, ``∫ x dA = A (a + b + c) / 3`` and
``∫ x xᵀ dA = A / 12 (Σ v vᵀ + (Σ v)(Σ v)ᵀ)`` (the second moments of a linear simplex).
"""

from __future__ import annotations

import numpy as np

__all__ = ["surface_moments", "surface_principal_axes"]


def surface_moments(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Area (m²), area centroid (3,) and area covariance (3, 3) of the surface ``vertices[faces]``.

    Args:
        vertices: (V, 3) metres; faces: (F, 3) vertex indices. Without any area (no faces, or
            only degenerate ones) the vertices' plain mean and covariance are returned, area 0.
    """
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)  # (F,)
    total = float(area.sum()) if len(tri) else 0.0
    if total <= 0.0:
        pts = np.asarray(vertices, dtype=np.float64)
        centred = pts - pts.mean(axis=0)
        return 0.0, pts.mean(axis=0), centred.T @ centred / max(len(pts), 1)
    s = tri.sum(axis=1)  # (F, 3)
    centroid = (area @ s) / (3.0 * total)
    second = (np.einsum("f,fki,fkj->ij", area, tri, tri) + np.einsum("f,fi,fj->ij", area, s, s)) / (12.0 * total)
    return total, centroid, second - np.outer(centroid, centroid)


def surface_principal_axes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal axes (3, 3), rows by decreasing variance, and the variances (3,) m² of a mesh surface."""
    _, _, cov = surface_moments(vertices, faces)
    values, vecs = np.linalg.eigh(cov)
    return vecs[:, ::-1].T, values[::-1]
