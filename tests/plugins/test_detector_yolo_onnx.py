"""detectors.yolo_onnx and posekit.learn.runtime: decoding, NMS, letterbox, Ultralytics-layout graphs, bad models."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from posekit.errors import ConfigError, InputError
from posekit.learn.runtime import decode_output, expected_anchors, letterbox, load_yolo, read_model_json, unletterbox
from posekit.learn.toy import write_yolo_graph
from posekit.plugins.detectors.yolo_onnx import YoloOnnxDetector
from posekit.testing import check_contract
from posekit.types import CameraIntrinsics, Frame, FrameId


def _output(boxes_cxcywh, classes, scores, nc, n=50, kpts=None) -> np.ndarray:
    """A (4 + nc [+ 3K], n) output holding the given detections in the first anchors."""
    k = 0 if kpts is None else kpts.shape[1]
    out = np.zeros((4 + nc + 3 * k, n), np.float32)
    m = len(boxes_cxcywh)
    out[:4, :m] = np.asarray(boxes_cxcywh, np.float32).T
    out[4 + np.asarray(classes), np.arange(m)] = scores
    if k:
        out[4 + nc :, :m] = kpts.reshape(m, 3 * k).T
    return out


def _frame(width: int = 640, height: int = 480, value: int = 0) -> Frame:
    intr = CameraIntrinsics(fx=500.0, fy=500.0, cx=width / 2, cy=height / 2, width=width, height=height)
    rgb = np.full((height, width, 3), value, np.uint8)
    return Frame(rgb=rgb, depth=None, intrinsics=intr, frame_id=FrameId(0, 0))


# -- decoding and NMS on hand-built outputs -------------------------------------------------------


def test_decode_keeps_known_boxes_and_suppresses_same_class_overlaps() -> None:
    boxes = [[100, 100, 40, 40], [102, 101, 40, 40], [102, 101, 40, 40], [300, 200, 60, 20], [50, 50, 10, 10]]
    out = _output(boxes, classes=[0, 0, 1, 2, 1], scores=[0.9, 0.8, 0.85, 0.6, 0.1], nc=3)
    dec = decode_output(out, num_classes=3, conf_threshold=0.25, iou_threshold=0.5)
    # anchor 1 overlaps anchor 0 (same class): suppressed; anchor 2 is another class: kept (class-aware);
    # anchor 4 is under the threshold; sorted by score
    np.testing.assert_allclose(dec.scores, [0.9, 0.85, 0.6])
    np.testing.assert_array_equal(dec.classes, [0, 1, 2])
    np.testing.assert_allclose(dec.boxes_xyxy[0], [80, 80, 120, 120])
    np.testing.assert_allclose(dec.boxes_xyxy[2], [270, 190, 330, 210])
    assert dec.keypoints is None
    assert len(decode_output(out, num_classes=3, conf_threshold=0.25, iou_threshold=0.5, max_detections=1)) == 1
    empty = decode_output(out, num_classes=3, conf_threshold=0.95)
    assert len(empty) == 0 and empty.boxes_xyxy.shape == (0, 4)


def test_decode_pose_rows_and_batch_axis() -> None:
    kpts = np.array([[[90, 95, 0.9], [110, 105, 0.2]]], np.float32)
    out = _output([[100, 100, 40, 40]], [0], [0.7], nc=1, kpts=kpts)
    dec = decode_output(out[None], num_classes=1, num_keypoints=2)
    np.testing.assert_allclose(dec.keypoints, kpts)
    with pytest.raises(InputError, match=r"expected \(5, N\) for nc = 1, K = 0, got \(11, 50\)"):
        decode_output(out, num_classes=1, num_keypoints=0)


def test_letterbox_and_back() -> None:
    rgb = np.zeros((480, 640, 3), np.uint8)
    image, r, (left, top) = letterbox(rgb, 320)
    assert image.shape == (320, 320, 3) and r == 0.5 and (left, top) == (0, 40)
    assert image[0, 0].tolist() == [114, 114, 114] and image[40, 0].tolist() == [0, 0, 0]
    dec = decode_output(_output([[160, 160, 100, 50]], [0], [0.9], nc=1), num_classes=1)
    back = unletterbox(dec, r, (left, top), (640, 480))
    np.testing.assert_allclose(back.boxes_xyxy[0], [220, 190, 420, 290])
    assert letterbox(rgb, (640, 480))[0].shape == (480, 640, 3)
    assert expected_anchors(640, 640) == 8400 and expected_anchors(640, 480) == 6300


def test_keypoints_map_through_the_letterbox_as_pixel_centres() -> None:
    """A blob centred at (u, v) (centres at integers) is found where unletterbox says, at 1280×720 → 640."""
    u, v = 400.0, 300.0
    ys, xs = np.mgrid[0:720, 0:1280]
    rgb = np.repeat((255 * np.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * 6.0**2)))[..., None], 3, axis=2)
    image, r, (left, top) = letterbox(rgb.astype(np.uint8), 640)
    g = image[..., 0].astype(float) * (image[..., 0] != 114)
    ly, lx = np.mgrid[0:640, 0:640]
    found = np.array([(g * lx).sum(), (g * ly).sum()]) / g.sum()  # centroid in letterboxed pixel centres
    kpts = np.array([[[found[0], found[1], 1.0]]], np.float32)
    dec = decode_output(_output([[320, 320, 10, 10]], [0], [0.9], nc=1, kpts=kpts), num_classes=1, num_keypoints=1)
    back = unletterbox(dec, r, (left, top), (1280, 720)).keypoints[0, 0, :2]
    np.testing.assert_allclose(back, [u, v], atol=0.05)


# -- hand-built Ultralytics-layout graphs through the plugin ---------------------------------------


@pytest.fixture
def ultralytics_model(tmp_path: Path) -> Path:
    """A YOLOv8 export stand-in, 640×640, nc = 3: two known boxes (in letterboxed px of a 640×480 frame)."""
    boxes = np.array([[200.0, 230.0, 80.0, 60.0], [420.0, 360.0, 40.0, 100.0]])  # letterbox: top pad 80
    return write_yolo_graph(tmp_path / "yolov8n.onnx", input_size=(640, 640), boxes_cxcywh=boxes,
                            class_ids=np.array([2, 0]), scores=np.array([0.9, 0.6]), num_classes=3)  # fmt: skip


def test_an_ultralytics_export_runs_unchanged_and_gives_the_known_boxes(ultralytics_model: Path) -> None:
    det = YoloOnnxDetector({"model_path": str(ultralytics_model), "class_obj_ids": [11, 12, 13]})
    found = det.detect(frame=_frame(value=0), models={})  # black image: the brightness anchor stays off
    assert [d.obj_id for d in found] == [13, 11]
    np.testing.assert_allclose(found[0].bbox_xyxy, [160, 120, 240, 180], atol=1e-4)
    np.testing.assert_allclose(found[1].bbox_xyxy, [400, 230, 440, 330], atol=1e-4)
    assert found[0].score == pytest.approx(0.9) and found[0].extra["class_name"] == "c2"
    assert found[0].keypoints is None
    bright = det.detect(frame=_frame(value=255), models={})
    assert len(bright) == 3  # the output depends on the image


def test_a_pose_export_passes_its_keypoints_on(tmp_path: Path) -> None:
    kpts = np.array([[[150, 140, 0.9], [170, 140, 0.1]]])
    path = write_yolo_graph(tmp_path / "pose.onnx", input_size=(320, 320), boxes_cxcywh=np.array([[160, 150, 60, 40]]),
                            class_ids=np.array([0]), scores=np.array([0.8]), num_classes=1, keypoints=kpts,
                            brightness_anchor=False)  # fmt: skip
    det = YoloOnnxDetector({"model_path": str(path), "class_obj_ids": [5], "min_keypoint_visibility": 0.5})
    (found,) = det.detect(frame=_frame(value=0), models={})  # 640×480 into 320×320: r = 0.5, top pad 40
    np.testing.assert_allclose(found.bbox_xyxy, [260, 180, 380, 260], atol=1e-3)
    np.testing.assert_allclose(found.keypoints[0], [300.5, 200.5], atol=1e-3)  # pixel centres: (x + 0.5) / r − 0.5
    assert np.isnan(found.keypoints[1]).all() and found.extra["keypoint_visibility"] == [0.9, 0.1]


def test_model_json_gives_the_class_map(tmp_path: Path) -> None:
    folder = tmp_path / "model"
    folder.mkdir()
    box = np.array([[160, 160, 40, 40]])
    write_yolo_graph(folder / "model.onnx", input_size=(320, 320), boxes_cxcywh=box, class_ids=np.array([1]),
                     scores=np.array([0.9]), num_classes=2, brightness_anchor=False)  # fmt: skip
    doc = {"kind": "detector", "input": {"width": 320, "height": 320},
           "classes": [{"index": 0, "name": "mug", "obj_id": 7}, {"index": 1, "name": "cup", "obj_id": 9}]}  # fmt: skip
    (folder / "model.json").write_text(json.dumps(doc))
    (found,) = YoloOnnxDetector({"model_path": str(folder)}).detect(frame=_frame(320, 320), models={})
    assert found.obj_id == 9 and found.extra["class_name"] == "cup"
    assert read_model_json(folder / "model.json").class_obj_ids == (7, 9)
    doc["input"]["width"] = 416
    (folder / "model.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"model.json gives input 416×320, the ONNX input is \(1, 3, 320, 320\)"):
        YoloOnnxDetector({"model_path": str(folder)})
    doc["input"]["width"], doc["classes"] = 320, [{"index": 0, "name": "mug"}]
    (folder / "model.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"classes\[0\]: expected"):
        YoloOnnxDetector({"model_path": str(folder)})


# -- bad models ------------------------------------------------------------------------------------


def test_bad_models_raise_config_errors_naming_expected_and_actual_shapes(tmp_path: Path, ultralytics_model) -> None:
    with pytest.raises(ConfigError, match=r"params.model_path: a YOLOv8-layout model is required"):
        YoloOnnxDetector({})
    with pytest.raises(ConfigError, match=r"model file not found"):
        YoloOnnxDetector({"model_path": str(tmp_path / "nope.onnx"), "class_obj_ids": [1]})
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ConfigError, match=r"cannot load ONNX model"):
        YoloOnnxDetector({"model_path": str(junk), "class_obj_ids": [1]})
    with pytest.raises(ConfigError, match=r"params.class_obj_ids: .*no class map.*expected 3 obj_ids"):
        YoloOnnxDetector({"model_path": str(ultralytics_model)})
    with pytest.raises(ConfigError, match=r"params.class_obj_ids: .*2 entries, the model has 3 classes"):
        YoloOnnxDetector({"model_path": str(ultralytics_model), "class_obj_ids": [1, 2]})
    with pytest.raises(ConfigError, match=r"params.input_size: .*expected input \(1, 3, 416, 416\), the model takes "
                                          r"\(1, 3, 640, 640\)"):  # fmt: skip
        YoloOnnxDetector({"model_path": str(ultralytics_model), "class_obj_ids": [1, 2, 3], "input_size": 416})
    transposed = write_yolo_graph(
        tmp_path / "v5.onnx",
        input_size=(320, 320),
        boxes_cxcywh=np.zeros((1, 4)),
        class_ids=np.array([0]),
        scores=np.array([0.5]),
        num_classes=2,
        transpose=True,
    )
    with pytest.raises(ConfigError, match=r"expected the YOLOv8 detection output \(1, 4 \+ nc, N\) = \(1, 6, N\) "
                                          r"with nc = 2, got \(1, 2100, 6\) \(it looks transposed"):  # fmt: skip
        YoloOnnxDetector({"model_path": str(transposed), "class_obj_ids": [1, 2]})
    no_names = write_yolo_graph(
        tmp_path / "nc4.onnx",
        input_size=(320, 320),
        boxes_cxcywh=np.zeros((1, 4)),
        class_ids=np.array([0]),
        scores=np.array([0.5]),
        num_classes=4,
        names=False,
    )
    with pytest.raises(ConfigError, match=r"expected the YOLOv8 detection output .* = \(1, 6, N\) with nc = 2, "
                                          r"got \(1, 8, 2100\)"):  # fmt: skip
        YoloOnnxDetector({"model_path": str(no_names), "class_obj_ids": [1, 2]})


def test_a_bad_model_fails_at_validate(tmp_path: Path, capsys, ultralytics_model) -> None:
    from posekit.cli import main
    from posekit.config import check_pipeline, parse_yaml
    from posekit.registry import get_registry
    from posekit.runner import Pipeline

    pipe = tmp_path / "yolo_center.yaml"
    body = "name: yolo_center\ndescription: x\nnodes:\n  detect: {uses: detectors.yolo_onnx, params: {%s}}\n"
    pipe.write_text(body % f"model_path: {ultralytics_model}")
    assert main(["validate", str(pipe)]) == 2
    err = capsys.readouterr().err
    assert "detect: YoloOnnxDetector: params.class_obj_ids:" in err and "no class map" in err
    spec, problems = check_pipeline(parse_yaml(pipe.read_text()), get_registry(), file=str(pipe))
    assert spec is not None and not problems  # the schema is fine: the model itself is checked at build time
    with pytest.raises(ConfigError, match="no class map"):
        Pipeline(spec, get_registry())
    pipe.write_text(body % f"model_path: {ultralytics_model}, class_obj_ids: [1, 2, 3]")
    assert main(["validate", str(pipe)]) == 0


def test_contract() -> None:
    report = check_contract(YoloOnnxDetector)
    assert report.outputs == 2 and report.checks[-1] == "determinism"


def test_inference_needs_no_torch(ultralytics_model: Path) -> None:
    code = textwrap.dedent(f"""
        import sys
        sys.modules["torch"] = None  # any import of torch now fails
        import numpy as np
        from posekit.learn.runtime import load_yolo
        from posekit.plugins.detectors.yolo_onnx import YoloOnnxDetector
        model = load_yolo({str(ultralytics_model)!r}, class_obj_ids=[1, 2, 3])
        print(len(model.predict(np.zeros((480, 640, 3), np.uint8))))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "2"


def test_load_yolo_reads_the_json_beside_an_onnx_file(tmp_path: Path) -> None:
    path = write_yolo_graph(tmp_path / "det.onnx", input_size=(320, 320), boxes_cxcywh=np.zeros((1, 4)),
                            class_ids=np.array([0]), scores=np.array([0.5]), num_classes=1)  # fmt: skip
    (tmp_path / "det.json").write_text(json.dumps({"kind": "detector", "input": {"width": 320, "height": 320},
                                                   "classes": [{"index": 0, "name": "a", "obj_id": 4}]}))  # fmt: skip
    model = load_yolo(path)
    assert model.class_obj_ids == (4,) and model.input_size == (320, 320) and model.info is not None
