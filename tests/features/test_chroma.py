"""features.chroma: chromaticity histograms of regions and models, and their overlap."""

from __future__ import annotations

import numpy as np
import trimesh

from posekit.features.chroma import (
    BINS,
    N_BINS,
    histogram_overlap,
    model_chroma_histogram,
    region_chroma_histogram,
)
from posekit.types import ObjectModel


def _box(colors_of_faces: np.ndarray, subdivide: int = 0) -> ObjectModel:
    mesh = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    mesh.unmerge_vertices()  # one vertex per face corner: each face carries its own colour
    for _ in range(subdivide):
        mesh = mesh.subdivide()
    centres = mesh.vertices[mesh.faces].mean(axis=1)
    up = centres[:, 2] > 0.049  # the top face
    colors = np.where(up[:, None], colors_of_faces[0], colors_of_faces[1]).astype(np.uint8)
    vertex_colors = np.zeros((len(mesh.vertices), 3), dtype=np.uint8)
    vertex_colors[mesh.faces.ravel()] = np.repeat(colors, 3, axis=0)
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces, vertex_colors=vertex_colors)


def test_shading_does_not_change_the_histogram() -> None:
    red = np.array([[200, 30, 30]] * 50 + [[100, 15, 15]] * 50)  # lit and in shade
    counts = region_chroma_histogram(red)[0]
    assert counts.shape == (N_BINS,)
    assert histogram_overlap(counts, counts / counts.sum()) > 0.999
    lit = region_chroma_histogram(red[:50])[0]
    assert histogram_overlap(lit, counts / counts.sum()) > 0.99


def test_dark_pixels_go_to_the_dark_bin() -> None:
    counts = region_chroma_histogram(np.array([[5, 5, 5]] * 10 + [[200, 30, 30]] * 10))[0]
    assert counts[BINS * BINS] == 10
    assert abs(counts[: BINS * BINS].sum() - 10) < 1e-9


def test_overlap_of_a_model_and_its_views() -> None:
    model = _box(np.array([[220, 200, 40], [200, 30, 30]]))  # a yellow top on a red box
    hist = model_chroma_histogram(model)
    assert abs(hist.sum() - 1) < 1e-9 and hist[BINS * BINS] == 0
    red_view = region_chroma_histogram(np.array([[200, 30, 30]] * 100))[0]
    blue_view = region_chroma_histogram(np.array([[30, 40, 200]] * 100))[0]
    # five of the six faces are red: a red side view shares 5/6 of the model's colour
    assert abs(histogram_overlap(red_view, hist) - 5 / 6) < 0.02
    assert histogram_overlap(blue_view, hist) < 0.01
    dark_view = region_chroma_histogram(np.array([[4, 4, 4]] * 100))[0]
    assert histogram_overlap(dark_view, hist) == 0.0


def test_model_histogram_is_area_weighted_not_per_vertex() -> None:
    colors = np.array([[220, 200, 40], [200, 30, 30]])
    coarse = model_chroma_histogram(_box(colors))
    fine = model_chroma_histogram(_box(colors, subdivide=2))  # 16 × the triangles per face
    np.testing.assert_allclose(coarse, fine, atol=1e-9)


def test_a_black_model_matches_a_dark_region() -> None:
    black = _box(np.array([[15, 15, 15], [15, 15, 15]]))
    hist = model_chroma_histogram(black)
    assert hist[BINS * BINS] > 0.999
    assert histogram_overlap(region_chroma_histogram(np.array([[6, 6, 7]] * 20))[0], hist) > 0.99
