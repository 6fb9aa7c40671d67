"""Overlays: estimated and GT contours, the estimated models' colours and the chosen grasps drawn on a
frame, and panel grids of them.

Silhouettes come from posekit's renderer (:mod:`posekit.geometry.render`); drawing uses OpenCV.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posekit.harness.report.common import _is_number, _new_figure, _plain
from posekit.types import CameraIntrinsics, Frame, ObjectModel

#: Overlay colours (RGB, Okabe–Ito: distinguishable with every common colour-vision deficiency).
GT_COLOR = (86, 180, 233)  # sky blue
EST_COLOR = (240, 228, 66)  # yellow
GRASP_COLOR = (204, 121, 167)  # reddish purple
#: Opacity of an estimated model's own colours over the image (:func:`draw_overlay`).
MODEL_COLOR_ALPHA = 0.6


def depth_visualisation(depth: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 grey image of a depth map (near = bright, missing = black)."""
    depth = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    out = np.zeros(depth.shape, dtype=np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth[valid], [1, 99])
        if hi - lo < 1e-3:  # a flat background fills the percentiles: use the full range
            lo, hi = float(depth[valid].min()), float(depth[valid].max())
        span = max(hi - lo, 1e-3)
        grey = 255 - np.clip((depth - lo) / span, 0, 1) * 195
        out[valid] = grey[valid].astype(np.uint8)
    return np.repeat(out[:, :, None], 3, axis=2)


def _silhouettes(
    intr: CameraIntrinsics, instances: Sequence[tuple[ObjectModel, np.ndarray]]
) -> list[np.ndarray | None]:
    """Unoccluded silhouettes (H, W) bool of each (model, cam_from_obj), rendered by posekit.

    None for an instance that cannot be rendered (a pose that is not rigid, a broken mesh).
    """
    from posekit.geometry.render import render_instance_masks

    out: list[np.ndarray | None] = []
    for model, pose in instances:
        try:
            out.append(render_instance_masks(intr, [(model, pose)])[0])
        except Exception:
            out.append(None)
    return out


def _draw_contour(image: np.ndarray, mask: np.ndarray, color: tuple[int, int, int], thickness: int) -> None:
    import cv2

    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if contours:
        cv2.drawContours(image, contours, -1, (0, 0, 0), thickness + 2, lineType=cv2.LINE_AA)
        cv2.drawContours(image, contours, -1, color, thickness, lineType=cv2.LINE_AA)


def grasp_points_cam(grasp: Mapping[str, Any]) -> dict[str, np.ndarray] | None:
    """Camera-frame points to draw a grasp: ``tip`` (the grasp point), ``from`` (arrow start),
    ``fingers`` ((2, 2, 3): each finger as a segment) and ``palm`` ((2, 3)).

    The gripper frame has +z along the approach and +x along the closing direction. The arrow
    starts at the pre-grasp position when it differs from the grasp, else 6 cm back.
    """
    try:
        cam_from_gripper = np.asarray(grasp["cam_from_gripper"], dtype=float).reshape(4, 4)
    except (KeyError, TypeError, ValueError):
        return None
    if not np.all(np.isfinite(cam_from_gripper)):
        return None
    rot, tip = cam_from_gripper[:3, :3], cam_from_gripper[:3, 3]
    x_axis, z_axis = rot[:, 0], rot[:, 2]
    approach = np.asarray(grasp.get("approach", z_axis), dtype=float).reshape(-1)
    if approach.shape != (3,) or not np.all(np.isfinite(approach)) or np.linalg.norm(approach) < 1e-9:
        approach = z_axis
    approach = approach / np.linalg.norm(approach)
    start = tip - 0.06 * approach
    pre = grasp.get("pre_grasp_cam_from_gripper")
    if pre is not None:
        pre_arr = np.asarray(pre, dtype=float).reshape(4, 4)
        if np.all(np.isfinite(pre_arr)) and np.linalg.norm(pre_arr[:3, 3] - tip) > 1e-3:
            start = pre_arr[:3, 3]
    width = float(grasp.get("width") or 0.0)
    half = 0.5 * width * x_axis
    finger_len = max(0.015, 0.3 * width)
    fingers = np.stack(
        [np.stack([tip + s * half, tip + s * half - finger_len * z_axis]) for s in (-1.0, 1.0)]
    )  # (2, 2, 3)
    palm = np.stack([tip - half - finger_len * z_axis, tip + half - finger_len * z_axis])
    return {"tip": tip, "from": start, "fingers": fingers, "palm": palm, "width": np.array(width)}


def _draw_grasp(
    image: np.ndarray, grasp: Mapping[str, Any], intr: CameraIntrinsics, thickness: int
) -> list[tuple[int, int]]:
    """Draw a grasp (see :func:`grasp_points_cam`); returns the pixels it used (for cropping).

    An approach seen end-on (the arrow shorter than a few pixels) is drawn as a circled cross
    (pointing away from the camera) or a circled dot (towards it).
    """
    import cv2

    from posekit.geometry.camera import project

    pts = grasp_points_cam(grasp)
    if pts is None:
        return []
    used: list[tuple[int, int]] = []

    def px(p: np.ndarray) -> tuple[int, int] | None:
        uv = project(np.asarray(p, dtype=float).reshape(1, 3), intr)[0]
        if not np.all(np.isfinite(uv)) or np.abs(uv).max() > 1e5:
            return None
        used.append((round(float(uv[0])), round(float(uv[1]))))
        return used[-1]

    def line(pa: tuple[int, int] | None, pb: tuple[int, int] | None, arrow: bool = False) -> None:
        if pa is None or pb is None:
            return
        for color, extra in (((0, 0, 0), 2), (GRASP_COLOR, 0)):
            if arrow:
                cv2.arrowedLine(image, pa, pb, color, thickness + extra, cv2.LINE_AA, tipLength=0.25)
            else:
                cv2.line(image, pa, pb, color, thickness + extra, cv2.LINE_AA)

    def circle(centre: tuple[int, int], radius: int) -> None:
        for color, extra in (((0, 0, 0), 2), (GRASP_COLOR, 0)):
            cv2.circle(image, centre, radius, color, thickness + extra, cv2.LINE_AA)

    start, tip = px(pts["from"]), px(pts["tip"])
    radius = 5 * thickness + 2
    if start is not None and tip is not None and math.dist(start, tip) < 2 * radius:
        circle(tip, radius)  # end-on: ⊗ away from the camera, ⊙ towards it
        if float((pts["tip"] - pts["from"])[2]) >= 0:
            d = round(radius * 0.7)
            line((tip[0] - d, tip[1] - d), (tip[0] + d, tip[1] + d))
            line((tip[0] - d, tip[1] + d), (tip[0] + d, tip[1] - d))
        else:
            cv2.circle(image, tip, thickness + 1, GRASP_COLOR, -1, cv2.LINE_AA)
    else:
        line(start, tip, arrow=True)
    if grasp.get("kind") == "suction" or float(pts["width"]) <= 0:
        if tip is not None:
            circle(tip, 3 * thickness + 1)
        return used
    for finger in pts["fingers"]:
        line(px(finger[0]), px(finger[1]))
    line(px(pts["palm"][0]), px(pts["palm"][1]))
    return used


@dataclass
class Overlay:
    """What :func:`draw_overlay` returns.

    Attributes:
        image: (scale·H, scale·W, 3) uint8 RGB with the drawings.
        notes: what could not be drawn, or how (for example on the depth).
        box: (x0, y0, x1, y1) px around everything drawn, or None when nothing was.
    """

    image: np.ndarray
    notes: list[str]
    box: tuple[int, int, int, int] | None
    chosen_grasps: list[int] = field(default_factory=list)  # indices into ``grasps``, drawn in full


def chosen_grasps(grasps: Sequence[Mapping[str, Any]], poses: Sequence[Mapping[str, Any]] = ()) -> list[int]:
    """Indices of the grasp a robot would execute on each object: the best-scoring one (the first
    on a tie) among the grasps of each estimated instance.

    A grasp belongs to the estimated pose of its ``obj_id`` nearest its position, so that two
    instances of one object keep one grasp each; grasps of an object without a pose form one group.
    """
    centres: dict[Any, list[np.ndarray]] = {}
    for pose in poses:
        try:
            t = np.asarray(pose["cam_from_obj"], dtype=float).reshape(4, 4)[:3, 3]
        except (KeyError, TypeError, ValueError):
            continue
        centres.setdefault(pose.get("obj_id"), []).append(t)
    best: dict[tuple[Any, int], tuple[float, int]] = {}
    for i, grasp in enumerate(grasps):
        obj_id = grasp.get("obj_id")
        instance = -1
        if obj_id in centres:
            try:
                tip = np.asarray(grasp["cam_from_gripper"], dtype=float).reshape(4, 4)[:3, 3]
                instance = int(np.argmin(np.linalg.norm(np.asarray(centres[obj_id]) - tip, axis=1)))
            except (KeyError, TypeError, ValueError):
                pass
        score = grasp.get("score")
        score = float(score) if _is_number(score) else -math.inf
        key = (obj_id, instance)
        if key not in best or score > best[key][0]:
            best[key] = (score, i)
    return sorted(i for _, i in best.values())


def _mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return None
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def _union(boxes: Sequence[tuple[int, int, int, int] | None]) -> tuple[int, int, int, int] | None:
    real = [b for b in boxes if b is not None]
    if not real:
        return None
    return min(b[0] for b in real), min(b[1] for b in real), max(b[2] for b in real), max(b[3] for b in real)


Box = tuple[int, int, int, int]


def _canvas(frame: Frame, scale: int) -> tuple[np.ndarray, CameraIntrinsics, list[str]]:
    """The image to draw on, (scale·H, scale·W, 3) uint8 (the RGB, else the depth), its intrinsics and notes."""
    import cv2

    notes: list[str] = []
    if frame.rgb is not None:
        image = np.ascontiguousarray(frame.rgb, dtype=np.uint8).copy()
    elif frame.depth is not None:
        image = depth_visualisation(frame.depth)
        notes.append("no RGB: drawn on the depth")
    else:  # pragma: no cover - Frame requires one of them
        image = np.zeros((frame.intrinsics.height, frame.intrinsics.width, 3), dtype=np.uint8)
    intr = frame.intrinsics
    if scale > 1:  # draw thin lines on small images: enlarge the image, render at the enlarged size
        image = cv2.resize(image, (intr.width * scale, intr.height * scale), interpolation=cv2.INTER_NEAREST)
        intr = intr.scaled(scale)
    return image, intr, notes


def _draw_gt_contours(
    image: np.ndarray, frame: Frame, models: Mapping[int, ObjectModel], intr: CameraIntrinsics, thickness: int
) -> list[Box | None]:
    """Draw the GT contours (thick, underneath); returns the box of each silhouette."""
    boxes: list[Box | None] = []
    gt_inst = [(models[g.obj_id], g.cam_from_obj) for g in frame.gt or () if g.obj_id in models]
    for mask in _silhouettes(intr, gt_inst):
        if mask is not None:
            _draw_contour(image, mask, GT_COLOR, thickness + 2)
            boxes.append(_mask_box(mask))
    return boxes


def _estimate_instances(
    poses: Sequence[Mapping[str, Any]], models: Mapping[int, ObjectModel]
) -> tuple[list[tuple[ObjectModel, np.ndarray]], list[str]]:
    """(model, cam_from_obj (4, 4)) of each readable estimate, and what could not be read."""
    notes: list[str] = []
    est_inst = []
    for pose in poses:
        obj_id = pose.get("obj_id")
        if obj_id not in models:
            notes.append(f"no model for obj_id {obj_id}")
            continue
        try:
            est_inst.append((models[obj_id], np.asarray(pose["cam_from_obj"], dtype=float).reshape(4, 4)))
        except (KeyError, TypeError, ValueError):
            notes.append(f"unreadable pose of obj_id {obj_id}")
    return est_inst, notes


def _estimate_renders(
    intr: CameraIntrinsics, instances: Sequence[tuple[ObjectModel, np.ndarray]], model_colors: bool
) -> list[tuple[np.ndarray | None, np.ndarray | None]]:
    """Silhouette (H, W) bool of each estimate and, with ``model_colors`` for a model that has colours,
    its rendered albedo (H, W, 3) float32 (else None); the silhouette is None when it cannot be rendered."""
    from posekit.datasets.albedo import has_colors, render_albedo

    out: list[tuple[np.ndarray | None, np.ndarray | None]] = []
    for model, pose in instances:
        if not (model_colors and has_colors(model)):
            out.append((_silhouettes(intr, [(model, pose)])[0], None))
            continue
        try:
            rgb, mask = render_albedo(model, pose, intr)
        except Exception:  # a pose that is not rigid, a broken mesh
            out.append((None, None))
            continue
        out.append((mask, rgb))
    return out


def _blend_model_colors(image: np.ndarray, renders: Sequence[tuple[np.ndarray | None, np.ndarray | None]]) -> None:
    """Blend each estimate's albedo over ``image`` (H, W, 3) uint8 inside its silhouette, in place."""
    for mask, rgb in renders:
        if mask is None or rgb is None or not mask.any():
            continue
        under = image[mask].astype(np.float32)
        over = rgb[mask] * np.float32(255.0)
        image[mask] = np.clip((1.0 - MODEL_COLOR_ALPHA) * under + MODEL_COLOR_ALPHA * over + 0.5, 0, 255).astype(
            np.uint8
        )


def _draw_estimates(
    image: np.ndarray, masks: Sequence[np.ndarray | None], thickness: int
) -> tuple[list[Box | None], list[str]]:
    """Draw the estimated contours; returns the box of each silhouette and what could not be drawn."""
    notes: list[str] = []
    boxes: list[Box | None] = []
    for mask in masks:
        if mask is None:
            notes.append("an estimated pose could not be rendered (not a rigid transform?)")
            continue
        if not mask.any():
            notes.append("an estimate projects outside the image")
        _draw_contour(image, mask, EST_COLOR, thickness)
        boxes.append(_mask_box(mask))
    return boxes, notes


def _draw_grasps(
    image: np.ndarray,
    grasps: Sequence[Mapping[str, Any]],
    chosen: Sequence[int],
    intr: CameraIntrinsics,
    thickness: int,
    *,
    faint_others: bool,
) -> list[Box]:
    """Draw the other candidates faint (at most 40), then the chosen grasps; returns the boxes of the chosen."""
    import cv2

    h, w = image.shape[:2]
    others = [g for i, g in enumerate(grasps) if i not in set(chosen)][:40]
    if others and faint_others:
        layer = image.copy()
        for grasp in others:
            _draw_grasp(layer, grasp, intr, max(1, thickness - 1))
        cv2.addWeighted(layer, 0.3, image, 0.7, 0.0, dst=image)
    boxes: list[Box] = []
    for i in chosen:
        used = [(u, v) for u, v in _draw_grasp(image, grasps[i], intr, thickness) if 0 <= u < w and 0 <= v < h]
        if used:
            us, vs = zip(*used, strict=True)
            boxes.append((min(us), min(vs), max(us) + 1, max(vs) + 1))
    return boxes


def draw_overlay(
    frame: Frame,
    models: Mapping[int, ObjectModel],
    *,
    poses: Sequence[Mapping[str, Any]] = (),
    grasps: Sequence[Mapping[str, Any]] = (),
    draw_gt: bool = True,
    scale: int = 1,
    other_grasps: str = "faint",
    model_colors: bool = True,
) -> Overlay:
    """The frame's image with GT contours, estimated contours and grasps drawn on it.

    Silhouettes are rendered with posekit's renderer at each pose and their outer contours drawn
    (GT in :data:`GT_COLOR`, thicker and underneath; estimates in :data:`EST_COLOR`), each with a
    black outline so that they stay visible on any background. Inside each estimated silhouette
    the model's own colours at that pose (its texture or vertex colours, unlit:
    :func:`~posekit.datasets.albedo.render_albedo`) are blended over the image, so that a turned
    label or a flipped colour pattern shows where the contour alone looks right.

    Args:
        frame: the frame (its ``gt`` gives the GT contours); without rgb the depth is shown.
        models: obj_id -> model.
        poses: prediction records' poses (``obj_id``, ``cam_from_obj`` nested lists, metres).
        grasps: prediction records' grasps (``cam_from_gripper``, ``approach``, ``width``, ``kind``,
            ``pre_grasp_cam_from_gripper``). The chosen grasp of each object (:func:`chosen_grasps`)
            is drawn in full; a planner's other candidates only clutter the picture.
        draw_gt: draw the GT contours.
        other_grasps: the other candidates: ``"faint"`` (blended in lightly, at most 40) or
            ``"none"``.
        scale: integer enlargement of the image before drawing (so that lines stay thin on small
            images); the result is (scale·H, scale·W, 3).
        model_colors: blend the estimated models' colours (:data:`MODEL_COLOR_ALPHA`) inside their
            silhouettes; models without colours of their own get their contour only.
    """
    if other_grasps not in ("faint", "none"):
        raise ValueError(f"other_grasps must be 'faint' or 'none', not {other_grasps!r}")
    image, intr, notes = _canvas(frame, scale)
    thickness = max(1, round(max(intr.width, intr.height) / 400))
    instances, parse_notes = _estimate_instances(poses, models)
    renders = _estimate_renders(intr, instances, model_colors)
    _blend_model_colors(image, renders)  # underneath every contour
    boxes = _draw_gt_contours(image, frame, models, intr, thickness) if draw_gt and frame.gt else []
    est_boxes, est_notes = _draw_estimates(image, [mask for mask, _ in renders], thickness)
    est_notes = parse_notes + est_notes
    grasps = list(grasps)
    chosen = chosen_grasps(grasps, poses)
    grasp_boxes = _draw_grasps(image, grasps, chosen, intr, thickness, faint_others=other_grasps == "faint")
    return Overlay(image, sorted(set(notes + est_notes)), _union([*boxes, *est_boxes, *grasp_boxes]), chosen)


def crop_box(
    box: tuple[int, int, int, int] | None,
    shape: tuple[int, int],
    *,
    margin: float = 0.4,
    min_frac: float = 0.4,
    min_px: int = 240,
) -> tuple[int, int, int, int]:
    """A window (x0, y0, x1, y1) around ``box`` with the image's aspect ratio, inside the image.

    Args:
        box: what must be visible (None: the whole image).
        shape: (H, W) of the image.
        margin: added on each side, as a fraction of the box size.
        min_frac: the window is at least this fraction of the image size...
        min_px: ... and at least this many pixels across (small images are not blown up).
    """
    h, w = shape
    if box is None:
        return 0, 0, w, h
    x0, y0, x1, y1 = box
    bw, bh = (x1 - x0) * (1 + 2 * margin) + 16, (y1 - y0) * (1 + 2 * margin) + 16
    scale = min(1.0, max(bw / w, bh / h, min_frac, min_px / max(w, h)))
    cw, ch = max(1, round(w * scale)), max(1, round(h * scale))
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    left = int(min(max(round(cx - cw / 2), 0), w - cw))
    top = int(min(max(round(cy - ch / 2), 0), h - ch))
    return left, top, left + cw, top + ch


@dataclass
class Panel:
    """One image of an overlay figure: the picture (or a message) and its caption."""

    title: str
    image: np.ndarray | None = None
    caption: str = ""


def overlay_figure(panels: Sequence[Panel], *, title: str, ncols: int = 3, model_colors: bool = False) -> Any:
    """A grid of overlay panels with a shared legend (GT, estimate, grasp; and the estimated models'
    colours when ``model_colors``: the panels were drawn with them)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    ncols = max(1, min(ncols, len(panels)))
    nrows = max(1, math.ceil(len(panels) / ncols))
    aspect = 0.75
    for p in panels:
        if p.image is not None:
            aspect = p.image.shape[0] / p.image.shape[1]
            break
    panel_w = 4.6
    lines = max((p.title.count("\n") + 1 + (p.caption.count("\n") + 1 if p.caption else 0)) for p in panels)
    fig = _new_figure(panel_w * ncols, nrows * (panel_w * aspect + 0.1 + 0.16 * lines) + 0.6)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, panel in zip(axes.ravel(), panels, strict=False):
        if panel.image is not None:
            ax.imshow(panel.image, interpolation="antialiased")
        else:
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1)
            ax.text(
                0.5,
                0.5,
                textwrap.fill(panel.caption or "nothing to draw", 40),
                ha="center",
                va="center",
                fontsize=9,
                transform=ax.transAxes,
            )
        text = panel.title if panel.image is None else panel.title + ("\n" + panel.caption if panel.caption else "")
        ax.set_title(_plain(text), fontsize=9)
    handles = [
        Line2D([], [], color=np.array(GT_COLOR) / 255, linewidth=2.5, label="ground truth contour"),
        Line2D([], [], color=np.array(EST_COLOR) / 255, linewidth=3, label="estimated contour"),
        Line2D([], [], color=np.array(GRASP_COLOR) / 255, linewidth=2.5, label="chosen grasp (others faint)"),
    ]
    if model_colors:
        handles.append(
            Patch(facecolor="0.6", edgecolor=np.array(EST_COLOR) / 255, label="model colours at the estimate")
        )
    for h in handles:
        h.set_path_effects([])
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=9, facecolor="0.85")
    fig.suptitle(_plain(title), fontsize=11, fontweight="bold")
    fig.get_layout_engine().set(h_pad=0.1)
    return fig
