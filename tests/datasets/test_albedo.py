"""Surface colours: texture lookups at uv, interpolated vertex colours, albedo renders and shaded renders."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from textured import COLOR_A, COLOR_B, TEXELS, checker_texture, textured_box

from posekit.datasets.albedo import barycentric_weights, render_albedo, surface_rgb, texture_rgb
from posekit.datasets.shaded import shade_render, shot_lights
from posekit.datasets.textures import vertex_rgb
from posekit.errors import InputError
from posekit.geometry.render import default_renderer
from posekit.types import CameraIntrinsics, ObjectModel

INTR = CameraIntrinsics(fx=300.0, fy=300.0, cx=79.5, cy=59.5, width=160, height=120)


def _texel_centres(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """uv (h·w, 2) of every texel's centre and the (row, column) of each."""
    rows, cols = np.divmod(np.arange(h * w), w)
    return np.stack([(cols + 0.5) / w, 1.0 - (rows + 0.5) / h], axis=1), np.stack([rows, cols], axis=1)


def _face_on(distance_m: float = 0.5) -> np.ndarray:
    """(4, 4) cam_from_obj showing the box's +z face: object +x to the right and +y up in the image."""
    pose = np.diag([1.0, -1.0, -1.0, 1.0])
    pose[2, 3] = distance_m
    return pose


def test_texture_rgb_is_the_texel_at_its_centre_and_wraps_around():
    texture = np.random.default_rng(0).integers(0, 256, (5, 7, 3)).astype(np.uint8)
    uv, rc = _texel_centres(5, 7)
    expected = texture[rc[:, 0], rc[:, 1]].astype(np.float32) / 255.0
    got = texture_rgb(texture, uv)
    assert got.dtype == np.float32 and got.shape == (35, 3)
    np.testing.assert_array_equal(np.rint(got * 255), texture[rc[:, 0], rc[:, 1]])
    np.testing.assert_allclose(got, expected, atol=1e-6)
    np.testing.assert_allclose(texture_rgb(texture, uv + np.array([3.0, -2.0])), got, atol=1e-6)  # whole periods
    # v is up: uv (first column's centre, v near 1) is the top-left texel, image row 0
    np.testing.assert_array_equal(np.rint(texture_rgb(texture, [[0.5 / 7, 0.9]]) * 255)[0], texture[0, 0])


def test_texture_rgb_is_bilinear_and_blends_across_the_seam():
    texture = np.zeros((2, 4, 3), np.uint8)
    texture[:, 0] = 200  # first column white-ish, last column black
    halfway = texture_rgb(texture, [[1.0 / 4, 0.75]])  # between the first and second texel centres
    np.testing.assert_allclose(halfway[0], 100 / 255, atol=1 / 255)
    seam = texture_rgb(texture, [[0.0, 0.75], [1.0, 0.75], [-1.0, 0.75]])  # u = 0 = 1: first and last column
    np.testing.assert_allclose(seam, 100 / 255, atol=1 / 255)
    assert texture_rgb(texture, np.zeros((0, 2))).shape == (0, 3)


def test_surface_rgb_samples_the_texture_at_the_interpolated_uv():
    model = textured_box()
    # face 0 is the +x face: corners 0, 1, 2 at uv (lo, lo), (hi, lo), (hi, hi)
    lo, hi = 0.5 / TEXELS, 1.0 - 0.5 / TEXELS
    bary = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.5, 0.5, 0.0]])
    got = np.rint(surface_rgb(model, np.zeros(3, np.int64), bary) * 255)
    texture = checker_texture()
    # uv (lo, lo): bottom-left texel (row 7, column 0); (hi, hi): top-right (row 0, column 7)
    np.testing.assert_array_equal(got[0], texture[TEXELS - 1, 0])
    np.testing.assert_array_equal(got[1], texture[0, TEXELS - 1])
    np.testing.assert_array_equal(got[0], COLOR_B)
    np.testing.assert_array_equal(got[1], COLOR_B)
    # halfway along the bottom edge: u = 0.5 lies between the two cells, v = lo on the bottom row
    np.testing.assert_allclose(got[2], (np.array(COLOR_A) + COLOR_B) / 2, atol=1)
    assert (lo, hi) == (model.uv[0, 0], model.uv[2, 1])


def test_surface_rgb_without_texture_interpolates_the_vertex_colours():
    verts = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]])
    colours = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
    model = ObjectModel.from_arrays(2, verts, [[0, 1, 2]], vertex_colors=colours)
    bary = np.array([[0.2, 0.3, 0.5], [1.0, 0.0, 0.0]], np.float32)
    got = surface_rgb(model, np.zeros(2, np.int64), bary)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, bary, atol=1e-6)  # red, green, blue weighted by the corners
    bare = ObjectModel.from_arrays(3, verts, [[0, 1, 2]])
    np.testing.assert_allclose(surface_rgb(bare, np.zeros(1, np.int64), bary[:1])[0], vertex_rgb(bare)[0], atol=1e-6)


def test_barycentric_weights_follow_embree():
    np.testing.assert_allclose(barycentric_weights(np.array([[0.25, 0.5]])), [[0.25, 0.25, 0.5]])


def _cell_pixels(pose: np.ndarray) -> dict[str, list[tuple[int, int]]]:
    """Pixels (row, column) at the centres of the +z face's four cells, by expected colour."""
    out: dict[str, list[tuple[int, int]]] = {"A": [], "B": []}
    half = 0.05
    for fu, fv, cell in ((0.25, 0.75, "A"), (0.75, 0.75, "B"), (0.25, 0.25, "B"), (0.75, 0.25, "A")):
        # on the +z face u runs along +x and v along +y (tangents x, then z × x = y)
        p = pose[:3, :3] @ np.array([-half + 2 * half * fu, -half + 2 * half * fv, half]) + pose[:3, 3]
        col, row = INTR.fx * p[0] / p[2] + INTR.cx, INTR.fy * p[1] / p[2] + INTR.cy
        out[cell].append((round(row), round(col)))
    return out


def test_render_albedo_shows_the_label_at_the_pose():
    model = textured_box()
    pose = _face_on()
    rgb, mask = render_albedo(model, pose, INTR)
    assert rgb.shape == (120, 160, 3) and rgb.dtype == np.float32 and mask.dtype == bool
    np.testing.assert_array_equal(mask, default_renderer().render_instance_masks(INTR, [(model, pose)])[0])
    assert not rgb[~mask].any()
    cells = _cell_pixels(pose)
    for name, colour in (("A", COLOR_A), ("B", COLOR_B)):
        for row, col in cells[name]:
            np.testing.assert_array_equal(np.rint(rgb[row, col] * 255), colour)
    values = {tuple(c) for c in np.rint(rgb[mask] * 255).astype(int)}
    assert {COLOR_A, COLOR_B} <= values
    with pytest.raises(InputError, match="cam_from_obj"):
        render_albedo(model, np.full((4, 4), np.nan), INTR)


def test_shade_render_shades_the_texture():
    model = dataclasses.replace(textured_box(), annotations={"material": {"specular": 0.0}})  # diffuse only
    pose = _face_on()
    out = default_renderer().render_scene(INTR, [(model, pose)], uvs=True)
    lights, ambient = shot_lights(None, False)
    shaded = shade_render(model, out, INTR, pose[:3, :3], lights, ambient)
    cells = _cell_pixels(pose)
    # one flat face lit by directional lights: the same irradiance on every pixel, so the cells'
    # shaded colours are in the ratio of their albedos
    a, b = shaded[cells["A"][0]], shaded[cells["B"][0]]
    np.testing.assert_allclose(a / b, np.divide(COLOR_A, COLOR_B), rtol=1e-4)
