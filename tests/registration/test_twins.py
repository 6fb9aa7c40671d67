"""registration.twins: the rigid maps that take a model's shape onto itself."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posekit.datasets.objects.grocery import GROCERY
from posekit.geometry.se3 import rotation_angle_deg
from posekit.registration.twins import shape_twins, twin_poses
from posekit.types import ObjectModel


def test_a_carton_has_its_three_half_turns_and_no_quarter_turn() -> None:
    twins = shape_twins(GROCERY["cereal_box"](1))
    assert twins.axis is None and len(twins) == 3
    angles = [rotation_angle_deg(t[:3, :3], np.eye(3)) for t in twins.transforms]
    np.testing.assert_allclose(angles, 180.0, atol=1.0)
    # each maps the box's corners onto its corners
    box = GROCERY["cereal_box"](1)
    corners = (
        np.array(np.meshgrid(*[[lo, lo + s] for lo, s in zip(box.bbox_min, box.bbox_size, strict=True)]))
        .reshape(3, -1)
        .T
    )
    for t in twins.transforms:
        moved = corners @ t[:3, :3].T + t[:3, 3]
        assert np.abs(moved[:, None] - corners[None]).sum(axis=2).min(axis=1).max() < 0.003


def test_a_can_turns_about_its_axis_and_flips_end_for_end() -> None:
    twins = shape_twins(GROCERY["soup_can"](5), roll_steps=12)
    assert twins.axis is not None and abs(abs(twins.axis[2]) - 1.0) < 1e-6  # the can's z
    assert twins.roll_step_deg == 30.0 and len(twins) == 11 + 12  # turns, and every turn flipped
    flipped = np.abs((twins.transforms[:, :3, :3] @ twins.axis) @ twins.axis + 1.0) < 1e-3
    assert flipped.sum() == 12


def test_a_key_leaves_a_twin_a_handle_does_not() -> None:
    meat = shape_twins(GROCERY["meat_can"](4))
    assert len(meat) == 3  # its three half turns: the key is ~1.4 % of the surface
    assert np.all((meat.outliers > 0.005) & (meat.outliers <= 0.03))
    assert len(shape_twins(GROCERY["pitcher"](6))) == 0
    # a box with a tab centred on its +y face (about a tenth of the surface): only the half turn
    # about y keeps the tab where it was
    body = trimesh.creation.box(extents=(0.10, 0.06, 0.04))
    tab = trimesh.creation.box(extents=(0.05, 0.005, 0.03))
    tab.apply_translation((0.0, 0.0325, 0.0))
    mesh = trimesh.util.concatenate([body, tab])
    tabbed = shape_twins(ObjectModel.from_arrays(7, mesh.vertices, mesh.faces))
    assert len(tabbed) == 1
    np.testing.assert_allclose(np.abs(tabbed.transforms[0, :3, :3]), np.diag([1.0, 1.0, 1.0]), atol=0.02)
    assert tabbed.transforms[0, 1, 1] > 0.99  # y stays, x and z turn over
    assert len(shape_twins(ObjectModel.from_arrays(8, body.vertices, body.faces))) == 3


def test_twin_poses_compose_the_maps_after_the_pose() -> None:
    model = GROCERY["sugar_box"](2)
    twins = shape_twins(model)
    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.05, 0.8]
    poses = twin_poses(pose, twins)
    assert poses.shape == (4, 4, 4)
    np.testing.assert_allclose(poses[0], pose)
    np.testing.assert_allclose(poses[1:], pose @ twins.transforms)
    # the model's surface lands where the estimate's does (its centre stays put)
    centre = pose[:3, :3] @ twins.centre + pose[:3, 3]
    for p in poses[1:]:
        np.testing.assert_allclose(p[:3, :3] @ twins.centre + p[:3, 3], centre, atol=1e-3)


def test_twins_are_kept_on_disk_for_the_next_process(tmp_path, monkeypatch) -> None:
    import posekit.registration.twins as twins_module
    from posekit import modelcache

    monkeypatch.setenv("POSEKIT_CACHE", str(tmp_path))
    found = shape_twins(GROCERY["soup_can"](5), roll_steps=8)
    assert list((tmp_path / "twins").glob("*.npz"))

    def no_search(*args: object) -> None:
        raise AssertionError("searched again instead of reading the cache")

    monkeypatch.setattr(modelcache, "_PERSISTENT", {})  # a fresh process: nothing in memory
    monkeypatch.setattr(twins_module, "_find_twins", no_search)
    again = shape_twins(GROCERY["soup_can"](5), roll_steps=8)  # the same mesh, a new object: read from disk
    np.testing.assert_array_equal(again.transforms, found.transforms)
    np.testing.assert_array_equal(again.centre, found.centre)
    np.testing.assert_array_equal(again.axis, found.axis)
    assert again.roll_step_deg == found.roll_step_deg
    with pytest.raises(AssertionError, match="searched again"):  # other settings are another entry
        shape_twins(GROCERY["soup_can"](5), roll_steps=12)


def test_twins_without_an_axis_round_trip_through_the_disk_cache(tmp_path, monkeypatch) -> None:
    import posekit.registration.twins as twins_module
    from posekit import modelcache

    monkeypatch.setenv("POSEKIT_CACHE", str(tmp_path))
    found = shape_twins(GROCERY["cereal_box"](1))
    monkeypatch.setattr(twins_module, "_CACHE", type(twins_module._CACHE)())  # a fresh process: nothing in memory
    monkeypatch.setattr(modelcache, "_PERSISTENT", {})
    monkeypatch.setattr(twins_module, "_find_twins", lambda *args: pytest.fail("searched again"))
    again = shape_twins(GROCERY["cereal_box"](1))
    assert again.axis is None and again.roll_step_deg is None
    np.testing.assert_array_equal(again.transforms, found.transforms)
