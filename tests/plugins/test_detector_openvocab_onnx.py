"""detectors.openvocab_onnx: a hand-built open-vocabulary graph and its prompt side file."""

from __future__ import annotations

import numpy as np
import pytest

from posekit.errors import ConfigError
from posekit.plugins.detectors.openvocab_onnx import OpenVocabOnnxDetector, read_text_embeddings
from posekit.testing.scenes import default_scene
from posekit.testing.toy_models import write_openvocab_model


def _normalised(box: np.ndarray, h: int, w: int) -> list[float]:
    x0, y0, x1, y1 = box
    return [(x0 + x1) / 2 / w, (y0 + y1) / 2 / h, (x1 - x0) / w, (y1 - y0) / h]


@pytest.fixture
def toy(tmp_path):
    scene = default_scene()
    h, w = scene.frame.shape
    box = scene.detections[0].bbox_xyxy
    model, prompts = write_openvocab_model(tmp_path, boxes=[_normalised(box, h, w), [0.2, 0.2, 0.1, 0.1]],
                                           labels=["box", "wall"], size=64)  # fmt: skip
    return scene, {"model_path": str(model), "embeddings_path": str(prompts), "input_size": 64}


def test_boxes_come_back_in_frame_pixels_named_by_their_prompt(toy) -> None:
    scene, params = toy
    dets = OpenVocabOnnxDetector({**params, "label_obj_ids": {"box": 1}}).detect(frame=scene.frame, models={})
    assert [d.label for d in dets] == ["box", "wall"] and [d.obj_id for d in dets] == [1, None]
    np.testing.assert_allclose(dets[0].bbox_xyxy, scene.detections[0].bbox_xyxy, atol=1e-3)
    assert dets[0].score == pytest.approx(1.0 / (1.0 + np.exp(-5.0)), rel=1e-5)


def test_the_prompts_come_from_the_side_file(toy, tmp_path) -> None:
    scene, params = toy
    emb, labels = read_text_embeddings(params["embeddings_path"])
    only_wall = tmp_path / "wall.npz"
    np.savez(only_wall, embeddings=emb[1:], labels=np.array(labels[1:]))
    dets = OpenVocabOnnxDetector({**params, "embeddings_path": str(only_wall)}).detect(frame=scene.frame, models={})
    assert [d.label for d in dets] == ["wall"]  # the box prompt is gone: its box no longer scores
    np.testing.assert_allclose(dets[0].bbox_xyxy, [0.15 * 320, 0.15 * 240, 0.25 * 320, 0.25 * 240], atol=1e-3)


def test_bad_side_files_and_graphs_are_clear_errors(toy, tmp_path) -> None:
    _, params = toy
    bad = tmp_path / "bad.npz"
    np.savez(bad, vectors=np.zeros((2, 8)))
    with pytest.raises(ConfigError, match=r"params\.embeddings_path: .*expected an \.npz with 'embeddings'"):
        OpenVocabOnnxDetector({**params, "embeddings_path": str(bad)})
    with pytest.raises(ConfigError, match=r"params\.embeddings_path: text embeddings file not found"):
        OpenVocabOnnxDetector({**params, "embeddings_path": str(tmp_path / "none.npz")})
    with pytest.raises(ConfigError, match=r"params\.boxes_output: .*no output named 'boxes'"):
        OpenVocabOnnxDetector({**params, "boxes_output": "boxes"})
