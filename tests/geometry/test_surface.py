"""posekit.geometry.surface: exact area moments of a mesh surface."""

from __future__ import annotations

import numpy as np
import trimesh

from posekit.geometry.surface import surface_moments, surface_principal_axes


def test_box_surface_moments_are_exact_and_tessellation_free() -> None:
    box = trimesh.creation.box(extents=(0.3, 0.1, 0.05))
    area, centroid, cov = surface_moments(box.vertices, box.faces)
    assert abs(area - box.area) < 1e-15
    np.testing.assert_allclose(centroid, 0.0, atol=1e-15)
    # a face at x = ±a/2 contributes (a/2)² to var x; a face spanning x contributes a²/12
    a, b, c = 0.3, 0.1, 0.05
    faces_x, faces_y, faces_z = b * c, a * c, a * b  # the areas of the faces normal to x, y, z
    var_x = (2 * faces_x * (a / 2) ** 2 + 2 * (faces_y + faces_z) * a**2 / 12) / box.area
    np.testing.assert_allclose(np.diag(cov)[0], var_x, rtol=1e-12)
    fine = box.subdivide().subdivide()
    np.testing.assert_allclose(surface_moments(fine.vertices, fine.faces)[2], cov, atol=1e-15)
    axes, variances = surface_principal_axes(box.vertices, box.faces)
    np.testing.assert_allclose(np.abs(axes), np.eye(3), atol=1e-12)
    assert variances[0] > variances[1] > variances[2]


def test_surface_without_area_falls_back_to_the_vertices() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    area, centroid, cov = surface_moments(pts, np.zeros((0, 3), dtype=np.int64))
    assert area == 0.0
    np.testing.assert_allclose(centroid, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(cov[0, 0], 1.0)
