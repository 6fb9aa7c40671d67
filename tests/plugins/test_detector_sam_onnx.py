"""detectors.sam_onnx: a prompted detector on a hand-built SAM pair; in a pipeline after any detector."""

from __future__ import annotations

import numpy as np
import pytest

from posekit.errors import ConfigError
from posekit.plugins.detectors.sam_onnx import PIXEL_MEAN, PIXEL_STD, SamOnnxDetector, sam_box_prompt, sam_preprocess
from posekit.runner import load_pipeline
from posekit.testing.scenes import default_scene
from posekit.testing.toy_models import write_grid_folder, write_sam_pair


@pytest.fixture(scope="module")
def pair(tmp_path_factory) -> dict:
    encoder, decoder = write_sam_pair(tmp_path_factory.mktemp("sam"), image_size=64)
    return {"encoder_path": str(encoder), "decoder_path": str(decoder), "image_size": 64}


def test_preprocessing_resizes_the_long_side_normalises_and_pads() -> None:
    rgb = np.zeros((30, 60, 3), np.uint8)
    rgb[..., 0] = 200
    blob, scale = sam_preprocess(rgb, 64)
    assert blob.shape == (1, 3, 64, 64) and scale == pytest.approx(64 / 60)
    np.testing.assert_allclose(blob[0, 0, :32, :], (200 - PIXEL_MEAN[0]) / PIXEL_STD[0], rtol=1e-5)
    np.testing.assert_allclose(blob[0, 1, :32, :], -PIXEL_MEAN[1] / PIXEL_STD[1], rtol=1e-5)
    assert np.all(blob[0, :, 32:, :] == 0)  # padded below the resized 32 rows
    coords, labels = sam_box_prompt(np.array([10.0, 5.0, 21.0, 16.0]), 2.0)
    np.testing.assert_allclose(coords, [[[20.0, 10.0], [40.0, 30.0]]])  # corner pixel centres, scaled
    np.testing.assert_array_equal(labels, [[2.0, 3.0]])


def test_each_box_gets_the_decoders_mask_and_keeps_its_class(pair: dict) -> None:
    scene = default_scene()
    det = scene.detections[0]
    (out,) = SamOnnxDetector(pair).detect(frame=scene.frame, models=scene.models, detections=[det])
    np.testing.assert_array_equal(out.bbox_xyxy, det.bbox_xyxy)  # the toy decoder fills the prompt box
    x0, y0, x1, y1 = (int(v) for v in det.bbox_xyxy)
    assert out.mask[y0:y1, x0:x1].all() and out.mask.sum() == (x1 - x0) * (y1 - y0)
    assert out.obj_id == det.obj_id and out.score == det.score and out.extra["sam_iou"] == pytest.approx(0.9)
    assert SamOnnxDetector(pair).detect(frame=scene.frame, models=scene.models, detections=[]) == []


def test_in_a_pipeline_it_takes_any_detectors_boxes(pair: dict, tmp_path) -> None:
    grid = write_grid_folder(tmp_path / "grid", rotations=np.eye(3)[None], classes=[("box", 1)])
    spec = {
        "name": "sam_then_grid",
        "nodes": {
            "boxes": {"uses": "detectors.ground_truth"},
            "sam": {"uses": "detectors.sam_onnx", "inputs": ["boxes"], "params": pair},
            "pose": {"uses": "estimators.grid_transformer", "inputs": ["sam"], "params": {"model_path": str(grid)}},
        },
    }
    scene = default_scene()
    result = load_pipeline(spec)(scene.frame, scene.models)
    assert not result.errors, result.errors
    assert len(result.node_outputs["sam"]) == 1 and result.node_outputs["sam"][0].mask is not None
    assert len(result.node_outputs["pose"]) == 1 and len(result.poses) == 1
    without = {**spec, "nodes": {**spec["nodes"], "sam": {"uses": "detectors.sam_onnx", "params": pair}}}
    with pytest.raises(ConfigError, match="consumes detections; give it inputs"):
        load_pipeline(without)


def test_a_decoder_of_another_layout_is_a_clear_error(pair: dict, tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"params\.decoder_path: .*lack \['image_embeddings'"):
        SamOnnxDetector({**pair, "decoder_path": pair["encoder_path"]})
    with pytest.raises(ConfigError, match=r"SamOnnxDetector: params\.encoder_path"):
        SamOnnxDetector({**pair, "encoder_path": str(tmp_path / "none.onnx")})
