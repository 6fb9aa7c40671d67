"""PAPE's stage-facing machinery: params, the per-object view sets (trained or cached) and the frame search.

Shared by ``detectors.pape`` (the whole frame, every object) and ``estimators.pape`` (inside a
given box, one object). A view set comes from, in order:

1. ``model_path``: a folder that ``posekit train pape`` wrote (``obj_XXXXXX.npz`` per object and
   ``model.json``); each file records the content hash of the mesh it was trained on, and a
   different mesh is an error rather than a silent mismatch;
2. otherwise the mesh itself: :func:`posekit.features.pape_views.render_views`, once per distinct
   mesh and grid, kept in memory and on disk under :func:`posekit.modelcache.default_cache_dir`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, Field

from posekit.errors import ConfigError, InputError
from posekit.features.pape_search import (
    Hypothesis,
    SceneData,
    SearchSettings,
    hypothesis_pose,
    hypothesis_region,
    prepare_scene,
    search_object,
)
from posekit.features.pape_views import ViewGrid, ViewSet, render_views
from posekit.modelcache import model_content_hash, persistent_cache
from posekit.types import Frame, ObjectModel

__all__ = [
    "CONTRACT_PARAMS",
    "PapeMatch",
    "PapeParams",
    "find_objects",
    "frame_scene",
    "load_view_sets",
    "match_extra",
    "view_set_file",
    "write_view_sets",
]


#: Coarse views and few hypotheses: what the contract test runs the PAPE stages with (seconds, not minutes).
CONTRACT_PARAMS = {"azimuth_step_deg": 45.0, "elevation_step_deg": 45.0, "candidates": 4, "particles_scene": 300}


class PapeParams(BaseModel):
    """The parameters both PAPE stages share (paper 004 PAPE; the paper's values where it gives them).

    A stage's ``Params`` derives from :class:`posekit.stages.StageParams` and this (in that order).
    """

    model_path: str | None = Field(
        None, description="folder written by `posekit train pape` (None: render views from the meshes, cached)"
    )
    kappa: float = Field(4.0, gt=0.0, le=100.0, description="von Mises κ of the edge-orientation kernel (§II-D a)")
    hue_kappa: float = Field(2.0, ge=0.0, le=100.0, description="von Mises κ of the hue kernel (§II-D c)")
    depth_missing: float = Field(0.3, ge=0.0, le=1.0, description="C₃: the depth kernel where the sensor gave none")
    hue_missing: float = Field(0.5, ge=0.0, le=1.0, description="C₅: the hue kernel where the colour is grey")
    weight_c: float = Field(0.125, ge=0.0, le=2.0, description="c of the feature weight 1/n^c (§II-A; 0.125 in §IV-B)")
    sigma_pos_px: float = Field(3.0, gt=0.0, le=50.0, description="σ of the position kernel, px (eq. 3 and 6)")
    particles_scene: int = Field(1500, ge=10, le=100_000, description="L: Monte-Carlo particles of the scene (§II-B)")
    particles_view: int = Field(64, ge=4, le=400, description="L': Monte-Carlo particles per training view (§II-B)")
    alpha_deg: tuple[float, float] = Field(
        (-180.0, 180.0), description="in-plane rotation range without gravity, deg (the paper's fixed camera: 0-90)"
    )
    alpha_step_deg: float = Field(15.0, gt=0.0, le=90.0, description="coarse in-plane rotation step, deg")
    gravity: bool = Field(
        True, description="with extrinsics (base +z up), search α and elevation near what the image position implies"
    )
    scale: tuple[float, float] = Field((0.5, 1.1), description="scale range sc of the training views (§IV: 0.5-1.1)")
    scale_step: float = Field(0.1, gt=0.0, le=1.0, description="coarse scale step")
    candidates: int = Field(24, ge=1, le=500, description="coarse hypotheses refined per object (§II-C)")
    preempt_points: int = Field(
        64,
        ge=0,
        le=400,
        description="K: the precision search first ranks its cells on K points of their view, cheaply (0: off)",
    )
    preempt_cells: int = Field(
        96,
        ge=0,
        le=10_000,
        description="M: best-ranked cells scored on all points (0: off; 96 kept the exact best in 99.6 % of grids)",
    )
    cue_offset: tuple[float, float, float, float] = Field(
        (0.45, 0.55, 0.45, 0.35), description="c_i of eq. 7 for the edge, intensity, depth and normal cues"
    )
    cue_slope: tuple[float, float, float, float] = Field(
        (-12.0, -10.0, -12.0, -12.0), description="γ_i of eq. 7 (negative: a larger distance lowers the confidence)"
    )
    canny: tuple[float, float] = Field((50.0, 100.0), description="Canny's low and high thresholds (§II-D a)")
    train_distance_m: float = Field(1.2, gt=0.1, le=10.0, description="camera distance of rendered training views, m")
    azimuth_step_deg: float = Field(10.0, gt=0.5, le=90.0, description="azimuth spacing of rendered training views")
    elevation_deg: tuple[float, float] = Field(
        (0.0, 90.0), description="elevation range of rendered training views, deg (§IV: 0 to π/2)"
    )
    elevation_step_deg: float = Field(10.0, gt=0.5, le=90.0, description="elevation spacing of rendered views")

    def settings(self) -> SearchSettings:
        """The search settings these params give."""
        return SearchSettings(
            particles_scene=self.particles_scene,
            particles_view=self.particles_view,
            kappa=self.kappa,
            sigma_pos_px=self.sigma_pos_px,
            depth_missing=self.depth_missing,
            hue_kappa=self.hue_kappa,
            hue_missing=self.hue_missing,
            weight_c=self.weight_c,
            alpha_deg=self.alpha_deg,
            alpha_step_deg=self.alpha_step_deg,
            scale=self.scale,
            scale_step=self.scale_step,
            candidates=self.candidates,
            preempt_points=self.preempt_points,
            preempt_cells=self.preempt_cells,
            canny=self.canny,
            cue_offset=self.cue_offset,
            cue_slope=self.cue_slope,
        )

    def grid(self) -> ViewGrid:
        """The training-view grid these params give."""
        return ViewGrid(
            azimuth_step_deg=self.azimuth_step_deg,
            elevation_deg=self.elevation_deg,
            elevation_step_deg=self.elevation_step_deg,
            distance_m=self.train_distance_m,
            canny=self.canny,
        )


@dataclass(frozen=True, eq=False)
class PapeMatch:
    """One accepted hypothesis: the object, its pose, silhouette and box.

    Attributes:
        obj_id: the model.
        hypothesis: the search's hypothesis (view, α, sc, t, confidence, cues).
        cam_from_obj: (4, 4) pose, metres.
        mask: (H, W) bool silhouette of the view under the hypothesis.
        box: (4,) xyxy px of the mask.
    """

    obj_id: int
    hypothesis: Hypothesis
    cam_from_obj: np.ndarray
    mask: np.ndarray
    box: np.ndarray


def _grid_key(grid: ViewGrid) -> dict[str, object]:
    return {k: getattr(grid, k) for k in grid.__dataclass_fields__}


def view_set_file(folder: Path, obj_id: int) -> Path:
    """Where ``posekit train pape`` writes the view set of ``obj_id``."""
    return Path(folder) / f"obj_{obj_id:06d}.npz"


def _read_view_set(path: Path, model: ObjectModel) -> ViewSet:
    if not path.is_file():
        raise ConfigError(f"{path}: no PAPE view set for model {model.obj_id} ({model.name}); run posekit train pape")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        views = ViewSet.from_arrays(arrays)
    except (OSError, ValueError, KeyError) as err:
        raise ConfigError(f"{path}: not a PAPE view set ({err})") from err
    trained_on = str(arrays.get("mesh_hash", ""))
    if trained_on != model_content_hash(model):
        raise ConfigError(
            f"{path}: trained on another mesh (hash {trained_on or 'none'}) than model {model.obj_id} "
            f"({model.name}, hash {model_content_hash(model)}); re-run posekit train pape"
        )
    return views


def load_view_sets(
    models: Mapping[int, ObjectModel], params: PapeParams, *, on_view: Callable[[], None] | None = None
) -> dict[int, ViewSet]:
    """Every model's view set (see the module docstring for where each comes from)."""
    if params.model_path is not None:
        folder = Path(params.model_path)
        return {oid: _read_view_set(view_set_file(folder, oid), m) for oid, m in models.items()}
    cache = persistent_cache("pape")
    grid = params.grid()
    out = {}
    for oid, model in models.items():
        out[oid] = cache.get(
            model,
            _grid_key(grid),
            lambda model=model: render_views(model, grid, on_view=on_view),
            to_arrays=ViewSet.to_arrays,
            from_arrays=ViewSet.from_arrays,
        )
    return out


def write_view_sets(
    models: Mapping[int, ObjectModel], out: Path, grid: ViewGrid, *, on_view: Callable[[], None] | None = None
) -> dict[str, object]:
    """Render every model's view set into ``out`` (``obj_XXXXXX.npz`` + ``model.json``); returns model.json."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    entries = []
    for oid, model in sorted(models.items()):
        views = render_views(model, grid, on_view=on_view)
        arrays = views.to_arrays() | {"mesh_hash": np.asarray(model_content_hash(model))}
        np.savez_compressed(view_set_file(out, oid), **arrays)
        entries.append({"obj_id": oid, "name": model.name, "views": len(views), "mesh_hash": model_content_hash(model)})
    info: dict[str, object] = {
        "kind": "pape-views",
        "paper": "004",
        "description": "PAPE training views rendered from the meshes: edge features and cue crops per view",
        "grid": _grid_key(grid),
        "objects": entries,
    }
    (out / "model.json").write_text(json.dumps(info, indent=2) + "\n")
    return info


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over the smaller box's area (a part inside a larger one overlaps it fully)."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    smaller = min((a[2] - a[0]) * (a[3] - a[1]), (b[2] - b[0]) * (b[3] - b[1]))
    return float(max(w, 0) * max(h, 0) / smaller) if smaller > 0 else 0.0


def frame_scene(frame: Frame, params: PapeParams, rng: np.random.Generator) -> SceneData:
    """The frame's PAPE features and maps (:func:`~posekit.features.pape_search.prepare_scene`).

    Gravity comes from the frame's extrinsics when ``params.gravity`` (base +z up).
    """
    if frame.rgb is None:
        raise InputError("PAPE: the frame has no RGB image")
    up = None
    if params.gravity and frame.base_from_cam is not None:
        up = np.asarray(frame.base_from_cam, dtype=np.float64)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    return prepare_scene(frame.rgb, frame.depth, frame.intrinsics, params.settings(), rng, up_cam=up)


def find_objects(
    scene: SceneData,
    models: Mapping[int, ObjectModel],
    views: Mapping[int, ViewSet],
    params: PapeParams,
    *,
    threshold: float,
    max_overlap: float = 0.5,
) -> list[PapeMatch]:
    """The accepted hypotheses of every object in ``views`` (confidence ≥ ``threshold``), best first.

    Hypotheses of all objects compete: one whose box overlaps a more confident one's by more than
    ``max_overlap`` (of the smaller box) is dropped, so a region goes to the object that explains it best.
    The search uses ``scene``'s particles (:func:`~posekit.features.pape_search.with_particles`).
    """
    settings = params.settings()
    found: list[tuple[int, Hypothesis]] = []
    for oid, vs in views.items():
        found.extend((oid, h) for h in search_object(scene, vs, settings, min_confidence=threshold))
    found.sort(key=lambda item: -item[1].confidence)
    h, w = scene.depth.shape
    kept: list[PapeMatch] = []
    for oid, hyp in found:
        region_mask, box = hypothesis_region(scene, views[oid], hyp)
        if region_mask.size == 0 or any(_overlap(box, k.box) > max_overlap for k in kept):
            continue
        mask = np.zeros((h, w), bool)
        mask[box[1] : box[3], box[0] : box[2]] = region_mask
        pose = hypothesis_pose(scene, views[oid], hyp, models[oid].center)
        kept.append(PapeMatch(oid, hyp, pose, mask, box))
    return kept


def match_extra(match: PapeMatch, views: ViewSet) -> dict[str, object]:
    """The JSON-serialisable record of a match for ``Detection.extra["pape"]``."""
    hyp = match.hypothesis
    return {
        "view": int(hyp.view),
        "azimuth_deg": float(views.azimuth_deg[hyp.view]),
        "elevation_deg": float(views.elevation_deg[hyp.view]),
        "alpha_deg": math.degrees(hyp.alpha),
        "scale": float(hyp.scale),
        "center_px": [float(v) for v in hyp.center_px],
        "confidence": float(hyp.confidence),
        "cues": [None if not np.isfinite(c) else float(c) for c in hyp.cues],
        "distance_m": float(hyp.distance_m) if np.isfinite(hyp.distance_m) else None,
    }
