"""features.views: a model's rendered views measured as a depth cluster is."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posekit.features.chroma import N_BINS, chroma_bins
from posekit.features.views import model_views
from posekit.types import ObjectModel


def _two_colour_carton() -> ObjectModel:
    """A 6 × 10 × 16 cm carton (x, y, z), red on its +x half and blue on its −x half."""
    mesh = trimesh.creation.box(extents=(0.06, 0.10, 0.16))
    mesh = mesh.subdivide().subdivide()
    colors = np.where(mesh.vertices[:, :1] > 0, [[200, 30, 30]], [[30, 60, 200]]).astype(np.uint8)
    return ObjectModel.from_arrays(1, mesh.vertices, mesh.faces, vertex_colors=colors)


def test_views_measure_the_faces_the_camera_sees() -> None:
    views = model_views(_two_colour_carton())
    assert views.extents.shape == (49, 3) and views.hist is not None and views.hist.shape == (49, N_BINS)
    # from straight above: the 10 × 6 cm top, no depth
    np.testing.assert_allclose(views.extents[0], [0.10, 0.06, 0.0], atol=0.004)
    # side-on at elevation 0 (azimuth 0 looks at the +x face): 16 × 10 cm
    ring0 = views.extents[1 + 12 : 1 + 24]
    np.testing.assert_allclose(ring0[0], [0.16, 0.10, 0.0], atol=0.004)
    # across a vertical edge two faces show: an L that measures the whole carton; the 16 × 6 cm side at 90°
    np.testing.assert_allclose(ring0[1], [0.16, 0.10, 0.06], atol=0.004)
    np.testing.assert_allclose(ring0[3], [0.16, 0.06, 0.0], atol=0.007)
    np.testing.assert_allclose(views.hist.sum(axis=1), 1.0)
    # the +x face is all red, the −x face all blue: their histograms share nothing
    np.testing.assert_allclose(ring0[0], ring0[6], atol=0.004)
    assert np.minimum(views.hist[1 + 12], views.hist[1 + 18]).sum() < 0.05
    idx, wts, _ = chroma_bins(np.array([[200.0, 30.0, 30.0]]))
    red_bin = int(idx[0, np.argmax(wts[0])])
    assert views.hist[1 + 12, red_bin] > 0.5


def test_views_are_cached_per_model_and_absent_colours_give_no_histograms() -> None:
    mesh = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=32)
    model = ObjectModel.from_arrays(2, mesh.vertices, mesh.faces)
    views = model_views(model)
    assert views.hist is None
    assert model_views(model) is views
    # a can seen from any side of its ring: 10 × 8 cm, and up to its radius deep (a little less of both:
    # the few pixels of its grazing limbs are trimmed, as a cluster's flying pixels are)
    ring0 = views.extents[13:25]
    np.testing.assert_allclose(ring0[:, :2], np.tile([0.10, 0.08], (12, 1)), atol=0.007)
    assert np.all((ring0[:, 2] > 0.02) & (ring0[:, 2] <= 0.04))
    assert np.ptp(ring0, axis=0).max() < 1e-3  # the same from every side


def test_views_are_kept_on_disk_per_view_set(tmp_path, monkeypatch) -> None:
    import posekit.features.views as views_module
    from posekit import modelcache

    monkeypatch.setenv("POSEKIT_CACHE", str(tmp_path))
    first = model_views(_two_colour_carton(), azimuths=4, elevations=(0.0,))
    assert first.extents.shape == (5, 3)  # one ring and the view from above
    monkeypatch.setattr(modelcache, "_PERSISTENT", {})  # a fresh process: nothing in memory
    monkeypatch.setattr(views_module, "_render_views", lambda *a: (_ for _ in ()).throw(AssertionError("rendered")))
    again = model_views(_two_colour_carton(), azimuths=4, elevations=(0.0,))  # a new model object: from disk
    np.testing.assert_array_equal(again.extents, first.extents)
    np.testing.assert_array_equal(again.hist, first.hist)
    with pytest.raises(AssertionError, match="rendered"):  # another view set is another entry
        model_views(_two_colour_carton(), azimuths=6, elevations=(0.0,))
