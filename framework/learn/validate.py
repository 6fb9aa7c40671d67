"""Validation of a model in training: mAP@0.5 (and the keypoint error) on a fixed set of images.

The set is rendered full scenes of the scenario (:func:`scenario_valset`: ``posekit.datasets.synth``
frames, read back through :class:`~posekit.datasets.bop.BopDataset`), never cut-and-paste images:
so the number says how the model does on the kind of frame it will see. A held-out slice of the
sampler (:func:`sampler_valset`) serves where no scenario is given. The AP is
:func:`posekit.metrics.detection.evaluate_detections` (all-point interpolation, IoU ≥ 0.5).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from posekit.geometry.keypoints import relabel_by_winding
from posekit.learn.runtime import decode_output, letterbox, to_blob, unletterbox
from posekit.metrics.detection import DetectionImage, evaluate_detections, match_detections
from posekit.types import ObjectModel

__all__ = ["ValSet", "crop_valset", "evaluate", "plot_curve", "sampler_valset", "scenario_valset"]

_MIN_VISIB = 0.1  # GT instances less visible than this are not counted (BOP19 targets' rule)


@dataclass
class ValSet:
    """Images and their ground truth.

    Attributes:
        images: (H, W, 3) uint8 RGB each; boxes: (M, 4) xyxy px; labels: (M,) obj_ids;
        keypoints: (M, K, 2) px each (None without keypoints); source: what the images are.
    """

    images: list[np.ndarray]
    boxes: list[np.ndarray]
    labels: list[np.ndarray]
    keypoints: list[np.ndarray | None] = field(default_factory=list)
    source: str = ""

    def __len__(self) -> int:
        return len(self.images)


def sampler_valset(sampler: Any, indices: Sequence[int], class_obj_ids: Sequence[int]) -> ValSet:
    """Held-out samples of a sampler (indices the training never reaches) as a validation set."""
    ids = np.asarray(class_obj_ids, dtype=np.int64)
    val = ValSet([], [], [], [], source=f"{len(indices)} held-out samples of the training generator")
    for i in indices:
        s = sampler.sample(int(i))
        val.images.append(np.asarray(s.image))
        val.boxes.append(np.asarray(s.boxes_xyxy, np.float64).reshape(-1, 4))
        val.labels.append(ids[np.asarray(s.classes, dtype=np.int64)])
        kp = getattr(s, "keypoints", None)
        val.keypoints.append(None if kp is None else np.asarray(kp, np.float64)[..., :2])
    return val


def scenario_valset(
    scenario: str,
    root: str | os.PathLike[str],
    *,
    class_obj_ids: Sequence[int],
    models: Mapping[int, ObjectModel],
    scenes: int = 2,
    frames: int = 4,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> ValSet:
    """Rendered frames of ``scenario`` (written to ``root`` once, then reused while its
    ``synth_info.json`` records the same scenario, seed, scenes and frames) with their GT boxes.

    Only instances of the trained classes at least 10 % visible count; keypoints are the models'
    annotated keypoints projected with the GT pose (keypoint models).
    """
    from posekit.datasets.bop import BopDataset
    from posekit.datasets.synth import generate
    from posekit.geometry.keypoints import project_model_keypoints

    root = Path(root)
    if not _rendered_as(root, scenario=scenario, scenes=scenes, frames=frames, seed=seed):
        if (root / "synth_info.json").is_file():
            shutil.rmtree(root)  # a rendered set of other settings: render afresh rather than validate on it
        generate(scenario, root, scenes=scenes, frames=frames, seed=seed, progress=progress)
    data = BopDataset(root, "test")
    wanted = set(int(o) for o in class_obj_ids)
    val = ValSet([], [], [], [], source=f"{len(data)} rendered frames of {scenario} (seed {seed})")
    for key in data.keys():
        frame = data.frame(key, load_masks=False)
        gts = [
            g for g in frame.gt or ()
            if g.obj_id in wanted and g.bbox_visib_xyxy is not None and (g.visib_fract or 0.0) >= _MIN_VISIB
        ]  # fmt: skip
        assert frame.rgb is not None
        val.images.append(frame.rgb)
        val.boxes.append(np.array([g.bbox_visib_xyxy for g in gts], np.float64).reshape(-1, 4))
        val.labels.append(np.array([g.obj_id for g in gts], np.int64))
        kps = [project_model_keypoints(models[g.obj_id], g.cam_from_obj, frame.intrinsics) for g in gts]
        has_kps = bool(gts) and all(k is not None for k in kps)
        val.keypoints.append(np.stack(kps) if has_kps else None)  # type: ignore[arg-type]
    return val


def crop_valset(val: ValSet, size: int, fill: float) -> ValSet:
    """The second-pass view of ``val``: per GT box, the ``size`` px square crop around it
    (:func:`posekit.learn.crops.crop_affine` with ``fill``), with the GT boxes whose centres fall in
    it (clipped) and their keypoints, in crop px."""
    from posekit.learn.crops import box_to_crop, crop_affine, crop_image, to_crop

    out = ValSet([], [], [], [], source=f"{size} px crops (fill {fill:g}) around the GT boxes of {val.source}")
    for k, rgb in enumerate(val.images):
        gt_kp = val.keypoints[k] if k < len(val.keypoints) else None
        for box in val.boxes[k]:
            affine = crop_affine(box, size, fill)
            boxes = box_to_crop(val.boxes[k], affine)
            centre = 0.5 * (boxes[:, :2] + boxes[:, 2:])
            inside = np.all((centre >= 0) & (centre <= size), axis=1)
            out.images.append(crop_image(rgb, affine, size))
            out.boxes.append(np.clip(boxes[inside], 0.0, float(size)))
            out.labels.append(val.labels[k][inside])
            out.keypoints.append(None if gt_kp is None else to_crop(gt_kp[inside], affine))
    return out


def _rendered_as(root: Path, **settings: Any) -> bool:
    """Whether ``root`` holds a rendered set whose synth_info.json records these settings."""
    try:
        info = json.loads((root / "synth_info.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and all(info.get(k) == v for k, v in settings.items())


@torch.no_grad()
def predict_torch(model: Any, rgb: np.ndarray, imgsz: int, conf: float, iou: float) -> Any:
    """Detections of one image by a torch :class:`YoloNet` through the ONNX decoding path (image px)."""
    if hasattr(model, "predict_image"):  # another export layout (the SSD head) decodes its own
        return model.predict_image(rgb, imgsz, conf, iou)
    image, r, offset = letterbox(rgb, imgsz)
    out = model.inference(torch.from_numpy(to_blob(image)))[0].numpy()
    nk = getattr(model, "nk", 0)
    decoded = decode_output(out, num_classes=model.nc, num_keypoints=nk, conf_threshold=conf, iou_threshold=iou)
    return unletterbox(decoded, r, offset, (rgb.shape[1], rgb.shape[0]))


def evaluate(
    model: torch.nn.Module,
    val: ValSet,
    class_obj_ids: Sequence[int],
    imgsz: int,
    *,
    conf: float = 0.001,
    iou: float = 0.7,
    kpt_conf: float = 0.25,
) -> dict[str, Any]:
    """mAP@0.5 and per-class AP (keys: obj_ids) on ``val``; for keypoint models also the median
    keypoint error (px) of the detections above ``kpt_conf`` that match a GT box."""
    was_training = model.training
    model.eval()
    ids = np.asarray(class_obj_ids, dtype=np.int64)
    images, errors = [], []
    for k, rgb in enumerate(val.images):
        det = predict_torch(model, rgb, imgsz, conf, iou)
        labels = ids[det.classes].tolist()
        images.append(DetectionImage(det.boxes_xyxy, det.scores, labels, val.boxes[k], val.labels[k].tolist()))
        gt_kp = val.keypoints[k] if k < len(val.keypoints) else None
        if det.keypoints is not None and gt_kp is not None and len(val.boxes[k]):
            sure = det.scores >= kpt_conf
            match = match_detections(det.boxes_xyxy[sure], det.scores[sure], np.asarray(labels)[sure].tolist(),
                                     val.boxes[k], val.labels[k].tolist(), 0.5)  # fmt: skip
            ok = match >= 0
            if ok.any():
                pred = det.keypoints[sure][ok]
                if getattr(model, "keypoint_mirror", None) is not None:  # labelled modulo a mirror
                    pred = relabel_by_winding(pred, model.keypoint_mirror)
                diff = pred[..., :2] - gt_kp[match[ok]]
                errors.append(np.linalg.norm(diff, axis=-1).ravel())
    model.train(was_training)
    res = evaluate_detections(images, iou_thresholds=(0.5,))
    out: dict[str, Any] = {
        "val_map50": res.mean_ap[0.5],
        "val_ap50": {int(o): res.ap_per_class[0.5].get(int(o)) for o in ids},
        "val_images": len(val),
    }
    if getattr(model, "nk", 0):
        flat = np.concatenate(errors) if errors else np.zeros(0)
        flat = flat[np.isfinite(flat)]
        out["val_kpt_median_px"] = float(np.median(flat)) if len(flat) else None
    return out


def plot_curve(history: Sequence[Mapping[str, Any]], path: str | os.PathLike[str], title: str = "") -> Path:
    """Training curve: the loss parts per epoch (left) and the validation mAP@0.5 (right), as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, (ax_loss, ax_map) = plt.subplots(1, 2, figsize=(10, 4))
    for key in sorted({k for h in history for k in h if k.startswith("loss_")}):
        ax_loss.plot(epochs, [h.get(key) for h in history], marker="o", label=key[5:])
    ax_loss.set(xlabel="epoch", ylabel="training loss (per image)", yscale="log")
    ax_loss.legend(fontsize=8)
    maps = [h.get("val_map50") for h in history]
    ax_map.plot(epochs, [np.nan if m is None else m for m in maps], marker="o", color="tab:green")
    ax_map.set(xlabel="epoch", ylabel="validation mAP@0.5", ylim=(0, 1))
    ax_map.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
