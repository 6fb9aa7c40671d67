"""detectors.ssd_onnx and posekit.learn.ssd_runtime: hand-built SSD graphs (decoded, with priors), NMS, bad models."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnx")

from posekit.errors import ConfigError, InputError
from posekit.learn.ssd_runtime import SsdLayout, decode_ssd, encode_offsets, make_priors
from posekit.learn.toy import write_ssd_graph
from posekit.plugins.detectors.ssd_onnx import SsdOnnxDetector
from posekit.testing import check_contract
from posekit.types import CameraIntrinsics, Frame, FrameId

# two boxes in image px of a 640×480 frame, classes 2 and 0 (obj_ids 13 and 11)
IMAGE_BOXES = np.array([[160.0, 120.0, 240.0, 180.0], [400.0, 230.0, 440.0, 330.0]])


def _frame(value: int = 0) -> Frame:
    intr = CameraIntrinsics(fx=500.0, fy=500.0, cx=320, cy=240, width=640, height=480)
    return Frame(rgb=np.full((480, 640, 3), value, np.uint8), depth=None, intrinsics=intr, frame_id=FrameId(0, 0))


def _letterboxed(boxes: np.ndarray) -> np.ndarray:
    """Image px of 640×480 → normalised xyxy of a 320×320 letterboxed input (scale 0.5, 40 px top band)."""
    return (boxes * 0.5 + np.array([0, 40, 0, 40])) / 320.0


def _stretched(boxes: np.ndarray) -> np.ndarray:
    """Image px of 640×480 → normalised xyxy of the input stretched to it (the same fractions)."""
    return boxes / np.array([640, 480, 640, 480])


def _check_found(found, atol: float = 1e-3) -> None:
    assert [d.obj_id for d in found] == [13, 11]
    np.testing.assert_allclose(found[0].bbox_xyxy, IMAGE_BOXES[0], atol=atol)
    np.testing.assert_allclose(found[1].bbox_xyxy, IMAGE_BOXES[1], atol=atol)
    assert found[0].score == pytest.approx(0.9) and found[0].extra["class_index"] == 2


def test_a_decoded_export_gives_the_known_boxes_letterboxed_and_stretched(tmp_path: Path) -> None:
    kw = dict(input_size=(320, 320), class_ids=np.array([2, 0]), scores=np.array([0.9, 0.6]), num_classes=3)
    lb = write_ssd_graph(tmp_path / "lb.onnx", boxes=_letterboxed(IMAGE_BOXES), **kw)
    det = SsdOnnxDetector({"model_path": str(lb), "class_obj_ids": [11, 12, 13], "resize": "letterbox"})
    _check_found(det.detect(frame=_frame(0), models={}))  # black image: the brightness prior stays off
    assert len(det.detect(frame=_frame(255), models={})) == 3  # the output depends on the image
    st = write_ssd_graph(tmp_path / "st.onnx", boxes=_stretched(IMAGE_BOXES), **kw)
    stretched = SsdOnnxDetector({"model_path": str(st), "class_obj_ids": [11, 12, 13]})  # resize auto: stretch
    _check_found(stretched.detect(frame=_frame(0), models={}))


def test_cxcywh_pixel_boxes_and_another_background_column(tmp_path: Path) -> None:
    xyxy = _stretched(IMAGE_BOXES) * 320
    cxcywh = np.concatenate([(xyxy[:, :2] + xyxy[:, 2:]) / 2, xyxy[:, 2:] - xyxy[:, :2]], axis=1)
    path = write_ssd_graph(tmp_path / "px.onnx", input_size=(320, 320), boxes=cxcywh, class_ids=np.array([2, 0]),
                           scores=np.array([0.9, 0.6]), num_classes=3, background_index=3)  # fmt: skip
    params = {"model_path": str(path), "class_obj_ids": [11, 12, 13], "box_format": "cxcywh", "box_normalized": False,
              "background_index": 3}  # fmt: skip
    _check_found(SsdOnnxDetector(params).detect(frame=_frame(0), models={}))
    none = write_ssd_graph(tmp_path / "nobg.onnx", input_size=(320, 320), boxes=cxcywh, class_ids=np.array([2, 0]),
                           scores=np.array([0.9, 0.6]), num_classes=3, background_index=None)  # fmt: skip
    _check_found(SsdOnnxDetector({**params, "model_path": str(none), "background_index": None}).detect(
        frame=_frame(0), models={}))  # fmt: skip


def test_a_with_priors_export_decodes_its_offsets_against_the_npy_priors(tmp_path: Path) -> None:
    priors = make_priors([(10, 10), (5, 5)], (320, 320), (0.1, 0.3, 0.6), ((2.0,), (2.0,)))
    n = len(priors)
    offsets = encode_offsets(_stretched(IMAGE_BOXES), priors[[37, 420]])  # two priors carry the boxes
    raw = np.zeros((n, 4), np.float32)
    raw[[37, 420]] = offsets
    scores = np.zeros(n)
    classes = np.zeros(n, np.int64)
    scores[[37, 420]], classes[[37, 420]] = [0.9, 0.6], [2, 0]
    path = write_ssd_graph(tmp_path / "priors.onnx", input_size=(320, 320), boxes=raw, class_ids=classes,
                           scores=scores, num_classes=3, num_priors=n, brightness_prior=False)  # fmt: skip
    np.save(tmp_path / "priors.npy", priors)
    params = {"model_path": str(path), "class_obj_ids": [11, 12, 13], "layout": "priors",
              "priors_path": str(tmp_path / "priors.npy")}  # fmt: skip
    _check_found(SsdOnnxDetector(params).detect(frame=_frame(0), models={}))
    np.save(tmp_path / "short.npy", priors[:-1])
    with pytest.raises(ConfigError, match=rf"needs priors of shape \({n}, 4\), got \({n - 1}, 4\)") as info:
        SsdOnnxDetector({**params, "priors_path": str(tmp_path / "short.npy")})
    assert info.value.field == "params.priors_path"
    with pytest.raises(ConfigError, match="needs priors_path"):
        SsdOnnxDetector({**params, "priors_path": None})


def test_model_json_gives_the_layout_and_the_class_map(tmp_path: Path) -> None:
    folder = tmp_path / "ssd"
    folder.mkdir()
    write_ssd_graph(folder / "model.onnx", input_size=(320, 320), boxes=_letterboxed(IMAGE_BOXES),
                    class_ids=np.array([2, 0]), scores=np.array([0.9, 0.6]), num_classes=3)  # fmt: skip
    doc = {"kind": "detector", "input": {"width": 320, "height": 320, "pad_value": 114},
           "classes": [{"index": i, "name": n, "obj_id": o} for i, (n, o) in enumerate([("a", 11), ("b", 12),
                                                                                      ("c", 13)])],
           "output": {"layout": "ssd", "decoded": True,
                      "boxes": {"name": "boxes", "format": "xyxy", "normalized": True},
                      "scores": {"name": "scores", "background_index": 0}}}  # fmt: skip
    (folder / "model.json").write_text(json.dumps(doc))
    found = SsdOnnxDetector({"model_path": str(folder)}).detect(frame=_frame(0), models={})
    _check_found(found)  # letterboxed: model.json's input (posekit's exports letterbox)
    assert found[0].extra["class_name"] == "c"
    forced = SsdOnnxDetector({"model_path": str(folder), "layout": "decoded"})  # the params' layout, json's resize
    _check_found(forced.detect(frame=_frame(0), models={}))
    doc["output"]["layout"] = "yolov8-detect"
    (folder / "model.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"output.layout: expected 'ssd' \(an SSD export\), got 'yolov8-detect'"):
        SsdOnnxDetector({"model_path": str(folder)})


def test_class_wise_nms_threshold_and_max_detections() -> None:
    boxes = np.array([[0.1, 0.1, 0.3, 0.3], [0.11, 0.1, 0.31, 0.3], [0.11, 0.1, 0.31, 0.3], [0.6, 0.6, 0.9, 0.7]])
    scores = np.array([[0.1, 0.9, 0.0], [0.2, 0.8, 0.0], [0.15, 0.0, 0.85], [0.9, 0.05, 0.05]], np.float32)
    dec = decode_ssd(boxes, scores, SsdLayout(), input_size=(100, 100), conf_threshold=0.3, iou_threshold=0.45)
    # box 1 overlaps box 0 in the same class: suppressed; box 2 is another class: kept; box 3 is background
    np.testing.assert_allclose(dec.scores, [0.9, 0.85])
    np.testing.assert_array_equal(dec.classes, [0, 1])
    np.testing.assert_allclose(dec.boxes_xyxy[0], [10, 10, 30, 30], atol=1e-4)
    assert len(decode_ssd(boxes, scores, SsdLayout(), input_size=(100, 100), max_detections=1)) == 1
    assert len(decode_ssd(boxes, scores, SsdLayout(), input_size=(100, 100), conf_threshold=0.95)) == 0
    with pytest.raises(InputError, match="boxes give N = 4, scores N = 3"):
        decode_ssd(boxes, scores[:3], SsdLayout(), input_size=(100, 100))


def test_bad_models_fail_at_build_time_with_the_shapes(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"model file not found: .*nope\.onnx") as info:
        SsdOnnxDetector({"model_path": str(tmp_path / "nope.onnx"), "class_obj_ids": [1]})
    assert info.value.field == "params.model_path"
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ConfigError, match="cannot load ONNX model"):
        SsdOnnxDetector({"model_path": str(tmp_path / "junk.onnx"), "class_obj_ids": [1]})
    path = write_ssd_graph(tmp_path / "nc3.onnx", input_size=(320, 320), boxes=np.zeros((0, 4)),
                           class_ids=np.zeros(0, np.int64), scores=np.zeros(0), num_classes=3)  # fmt: skip
    with pytest.raises(ConfigError, match=r"expected the SSD outputs boxes \(1, N, 4\) and scores \(1, N, 3\) "
                                          r"\(nc = 2, with a background column\); got boxes \(1, 100, 4\), scores "
                                          r"\(1, 100, 4\)"):  # fmt: skip
        SsdOnnxDetector({"model_path": str(path), "class_obj_ids": [1, 2]})
    with pytest.raises(ConfigError, match="no class map") as info:
        SsdOnnxDetector({"model_path": str(path)})
    assert info.value.field == "params.class_obj_ids"
    (tmp_path / "bad.npy").write_bytes(b"xx")
    with pytest.raises(ConfigError, match="cannot read the priors"):
        SsdOnnxDetector({"model_path": str(path), "class_obj_ids": [1, 2, 3], "layout": "priors",
                         "priors_path": str(tmp_path / "bad.npy")})  # fmt: skip


def test_the_contract_and_its_toy_model_finds_the_scene_box() -> None:
    report = check_contract("detectors.ssd_onnx")
    assert report.checks[-1] == "determinism"
    from posekit.testing.scenes import default_scene

    scene = default_scene()
    det = SsdOnnxDetector(SsdOnnxDetector.contract_params)
    found = [d for d in det.detect(frame=scene.frame, models=scene.models) if d.score > 0.5]
    assert len(found) == 1 and found[0].obj_id == 1
    np.testing.assert_allclose(found[0].bbox_xyxy, scene.detections[0].bbox_xyxy, atol=1e-3)


def test_the_flip_test_merges_the_mirrored_images_boxes_back() -> None:
    from posekit.learn.ssd_runtime import Decoded, merge_decoded, mirror_boxes

    found = Decoded(np.array([[10.0, 5.0, 30.0, 25.0]], np.float32), np.array([0.6], np.float32), np.array([1]))
    mirrored = mirror_boxes(Decoded(np.array([[70.0, 6.0, 91.0, 25.0], [0.0, 0.0, 5.0, 5.0]], np.float32),
                                    np.array([0.8, 0.3], np.float32), np.array([1, 0])), width=100)  # fmt: skip
    np.testing.assert_allclose(mirrored.boxes_xyxy, [[9.0, 6.0, 30.0, 25.0], [95.0, 0.0, 100.0, 5.0]])
    merged = merge_decoded(found, mirrored, iou_threshold=0.45, max_detections=10)
    np.testing.assert_allclose(merged.scores, [0.8, 0.3])  # the overlapping pair keeps its better box
    np.testing.assert_allclose(merged.boxes_xyxy[0], [9.0, 6.0, 30.0, 25.0])
