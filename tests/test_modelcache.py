"""posekit.modelcache.model_key: per-model cache keys by content, not by object identity."""

from __future__ import annotations

import dataclasses
import gc

import numpy as np
import trimesh

from posekit.modelcache import model_content_hash, model_key
from posekit.types import ObjectModel


def _box_model(obj_id: int, extents_m: tuple[float, float, float]) -> ObjectModel:
    mesh = trimesh.creation.box(extents=extents_m)
    return ObjectModel.from_arrays(obj_id, mesh.vertices, mesh.faces, name="box")


def test_model_key_follows_the_content_not_the_object() -> None:
    a, b = _box_model(1, (0.06, 0.04, 0.10)), _box_model(1, (0.06, 0.04, 0.10))
    other = _box_model(1, (0.06, 0.04, 0.11))
    assert a is not b and model_key(a) == model_key(b) == model_content_hash(a)
    assert model_key(other) != model_key(a)


def test_a_new_model_never_inherits_a_collected_models_key() -> None:
    keys = set()
    for height in (0.10, 0.11, 0.12, 0.13):  # objects die and ids are reused; the keys are not
        model = _box_model(1, (0.06, 0.04, height))
        keys.add(model_key(model))
        del model
        gc.collect()
    assert len(keys) == 4


def test_the_key_covers_the_texture_and_its_uv() -> None:
    plain = _box_model(1, (0.06, 0.04, 0.10))
    uv = np.zeros((len(plain.vertices), 2))
    texture = np.zeros((2, 2, 3), np.uint8)
    textured = dataclasses.replace(plain, uv=uv, texture=texture)
    other_texel = dataclasses.replace(plain, uv=uv, texture=np.where(np.arange(2)[:, None, None], 9, texture))
    other_uv = dataclasses.replace(plain, uv=uv + 0.5, texture=texture)
    keys = {model_content_hash(m) for m in (plain, textured, other_texel, other_uv)}
    assert len(keys) == 4
    assert model_content_hash(dataclasses.replace(textured)) == model_content_hash(textured)
