"""LINEMOD templates (Hinterstoisser et al., gradient response maps + depth normals) on OpenCV's ``cv2.linemod``.

Training renders the mesh with posekit's CPU renderer (:class:`~posekit.geometry.render.ModelRenderer`,
shaded as the cut-and-paste shots are, :mod:`posekit.datasets.shaded`) over a view sphere around
the model's up axis: azimuth in [0, 2π) × elevation in a range (0 = side view, π/2 = top view,
paper 004's training views §IV-A) × in-plane rotations, at one or more reference distances, with
the object's box centre on the optical axis. Views that a discrete symmetry of the model maps
onto an already kept view are dropped. Each kept view becomes one template of a
``cv2.linemod.Detector`` (ColorGradient and, by default, DepthNormal modalities) that keeps its
``cam_from_obj`` at the reference distance, the object-centre pixel relative to the template's
feature box, its silhouette box and a few depth samples.

A match gives a 6-DoF pose (:func:`pose_from_match`): the centre pixel ``c = (x, y) + offset``,
the distance along its viewing ray from the scene depth at the template's depth samples (the
median of scene minus template depth, both measured along that ray, plus the reference distance),
and the template's rotation turned so that its optical axis becomes that ray.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, Field, field_validator

from posekit.errors import InputError
from posekit.geometry.camera import optical_axis_to_ray
from posekit.geometry.render import ModelRenderer
from posekit.lazy import lazy_module
from posekit.metrics.detection import box_iou
from posekit.modelcache import TrainedModelCache
from posekit.types import CameraIntrinsics, ObjectModel

cv2 = lazy_module("cv2")

__all__ = [
    "LinemodMatch",
    "LinemodParams",
    "LinemodSettings",
    "LinemodTemplates",
    "MatchPose",
    "PosedMatch",
    "inplane_angles_rad",
    "inplane_rotations",
    "make_detector",
    "match_templates",
    "nms_per_object",
    "pose_from_match",
    "posed_matches",
    "prune_symmetric",
    "roll_image",
    "templates_from_arrays",
    "templates_to_arrays",
    "train_templates",
    "trained_templates",
    "view_rotations",
]

_PAD_PX = 8  # blank border around a rendered template (gradients and normals need a margin)
_N_SAMPLES = 64  # depth samples kept per template
_CLASS_ID = "obj"  # one class per detector: each mesh has its own detector


@dataclass(frozen=True)
class LinemodSettings:
    """What a template set is trained with (all of it goes into the cache key).

    Attributes:
        elevation_deg: (lo, hi) elevation range of the views around the up axis, degrees.
        view_step_deg: spacing of the views on the sphere (elevation rings and azimuths), degrees.
        inplane_step_deg: spacing of the in-plane rotations over [0, 360), degrees.
        distances_m: reference distances of the object's centre from the camera, metres.
        focal_px: focal length of the camera the templates are rendered for (square pixels), px.
        depth_modality: add the DepthNormal modality to ColorGradient.
        num_features: features per template and modality (OpenCV default 63).
        weak_threshold: ColorGradient quantisation threshold on the gradient magnitude.
        strong_threshold: ColorGradient feature-candidate threshold on the gradient magnitude.
        max_depth_mm: DepthNormal ignores pixels beyond this distance, mm.
        use_symmetries: drop views equivalent under the model's discrete symmetries.
    """

    elevation_deg: tuple[float, float] = (0.0, 90.0)
    view_step_deg: float = 15.0
    inplane_step_deg: float = 15.0
    distances_m: tuple[float, ...] = (1.0,)
    focal_px: float = 572.0
    depth_modality: bool = True
    num_features: int = 63
    weak_threshold: float = 10.0
    strong_threshold: float = 55.0
    max_depth_mm: int = 10000
    use_symmetries: bool = True

    def key(self) -> dict[str, Any]:
        """A JSON-able dict of the settings (the focal length rounded to 0.1 px) for the cache key."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["focal_px"] = round(float(self.focal_px), 1)
        out["distances_m"] = [float(d) for d in self.distances_m]
        out["elevation_deg"] = [float(e) for e in self.elevation_deg]
        return out


class LinemodParams(BaseModel):
    """The template training settings of the LINEMOD stages (a ``Params`` mixin; see :class:`LinemodSettings`)."""

    elevation_deg: tuple[float, float] = Field(
        (0.0, 90.0),
        description="elevation range of the training views around the up axis, deg (paper 004 §IV-A: [0, 90])",
    )
    view_step_deg: float = Field(15.0, gt=0, le=90, description="spacing of the training views on the sphere, deg")
    inplane_step_deg: float = Field(15.0, gt=0, le=360, description="spacing of the in-plane rotations, deg")
    distances_m: tuple[float, ...] = Field(
        (1.0,), min_length=1, description="reference distances of the object centre for the templates, m"
    )
    depth_modality: bool = Field(True, description="add LINEMOD's depth-normal modality to the colour gradients")
    num_features: int = Field(63, ge=8, le=63, description="features per template and modality (OpenCV: 63)")
    weak_threshold: float = Field(10.0, gt=0, description="gradient magnitude below which pixels are not quantised")
    strong_threshold: float = Field(55.0, gt=0, description="gradient magnitude a template feature needs")
    use_symmetries: bool = Field(True, description="skip views that a discrete symmetry of the model repeats")
    disk_cache: bool = Field(
        False, description="also keep trained templates on disk ($POSEKIT_CACHE or ~/.cache/posekit/linemod)"
    )

    @field_validator("elevation_deg")
    @classmethod
    def _elevations(cls, value: tuple[float, float]) -> tuple[float, float]:
        lo, hi = value
        if not -90.0 <= lo <= hi <= 90.0:
            raise ValueError(f"expected -90 <= lo <= hi <= 90 degrees, got {list(value)}")
        return value

    @field_validator("distances_m")
    @classmethod
    def _distances(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if any(not math.isfinite(d) or d <= 0 for d in value):
            raise ValueError(f"expected distances > 0 m, got {list(value)}")
        return value

    def linemod_settings(self, intrinsics: CameraIntrinsics) -> LinemodSettings:
        """The training settings for a frame's camera (templates at its mean focal length)."""
        return LinemodSettings(
            elevation_deg=(float(self.elevation_deg[0]), float(self.elevation_deg[1])),
            view_step_deg=float(self.view_step_deg),
            inplane_step_deg=float(self.inplane_step_deg),
            distances_m=tuple(float(d) for d in self.distances_m),
            focal_px=round(0.5 * (intrinsics.fx + intrinsics.fy), 1),
            depth_modality=bool(self.depth_modality),
            num_features=int(self.num_features),
            weak_threshold=float(self.weak_threshold),
            strong_threshold=float(self.strong_threshold),
            use_symmetries=bool(self.use_symmetries),
        )

    def templates(self, model: ObjectModel, intrinsics: CameraIntrinsics) -> LinemodTemplates:
        """``model``'s (cached) template set for a frame's camera."""
        from posekit.modelcache import default_cache_dir

        directory = default_cache_dir() if self.disk_cache else None
        return trained_templates(model, self.linemod_settings(intrinsics), directory)


def make_detector(settings: LinemodSettings) -> Any:
    """An empty ``cv2.linemod.Detector`` with the settings' modalities and OpenCV's pyramid T = (5, 8)."""
    modalities = [
        cv2.linemod.ColorGradient_create(
            float(settings.weak_threshold), int(settings.num_features), float(settings.strong_threshold)
        )
    ]
    if settings.depth_modality:
        modalities.append(cv2.linemod.DepthNormal_create(int(settings.max_depth_mm), 50, int(settings.num_features), 2))
    return cv2.linemod.Detector(modalities, [5, 8])


@dataclass(eq=False)
class LinemodTemplates:
    """One mesh's trained LINEMOD detector and what each of its templates stands for.

    Attributes:
        detector: the ``cv2.linemod.Detector`` (one class, ``"obj"``); template id = row below.
        settings: what it was trained with.
        rotations: (N, 3, 3) ``cam_from_obj`` rotation of each template (centre on the optical axis).
        distances_m: (N,) reference distance of the object's centre, metres.
        centre_px: (N, 2) object-centre pixel (x, y) relative to the template's feature box corner.
        box_px: (N, 4) silhouette box xyxy (pixel edges) relative to the feature box corner.
        samples: (N, K, 3) depth samples ``(dx px, dy px, z m)``: offsets from the centre pixel and
            the template's depth along its optical axis there; NaN rows pad templates with fewer.
        train_seconds: wall time of the training.
    """

    detector: Any
    settings: LinemodSettings
    rotations: np.ndarray
    distances_m: np.ndarray
    centre_px: np.ndarray
    box_px: np.ndarray
    samples: np.ndarray
    train_seconds: float = 0.0

    def __len__(self) -> int:
        return len(self.rotations)

    @property
    def max_size_px(self) -> tuple[int, int]:
        """(width, height) of the largest silhouette box, px."""
        if len(self) == 0:
            return (0, 0)
        size = self.box_px[:, 2:] - self.box_px[:, :2]
        return (int(np.ceil(size[:, 0].max())), int(np.ceil(size[:, 1].max())))


# --------------------------------------------------------------------------------------------
# Views
# --------------------------------------------------------------------------------------------


def _perpendicular(axis: np.ndarray) -> np.ndarray:
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    p = np.cross(axis, helper)
    return p / np.linalg.norm(p)


def view_rotations(
    elevation_deg: tuple[float, float], view_step_deg: float, inplane_step_deg: float, up_axis: Any = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """``cam_from_obj`` rotations of the view sphere: elevation rings × azimuths × in-plane rotations.

    Rings are evenly spaced over the elevation range (about ``view_step_deg`` apart, both ends
    included); a ring at elevation ψ has ``round(360 cos ψ / view_step_deg)`` azimuths (at least 1,
    so a pole is one view). Each view looks at the origin from the direction
    ``cos ψ (cos θ a + sin θ b) + sin ψ up``; its in-plane rotation α turns the camera about its
    optical axis, ``R_α = Rz(α) R_0`` with ``Rz(α) = [[cos α, sin α, 0], [−sin α, cos α, 0], [0, 0, 1]]``,
    for α in ``inplane_step_deg`` steps over [0, 360).

    Returns:
        (V, A, 3, 3) rotations of V views × A in-plane angles; rows are the camera axes in the
        object frame.
    """
    lo, hi = (math.radians(float(e)) for e in elevation_deg)
    step = math.radians(float(view_step_deg))
    if not (-math.pi / 2 - 1e-9 <= lo <= hi <= math.pi / 2 + 1e-9) or step <= 0 or inplane_step_deg <= 0:
        raise InputError(
            f"view sphere: elevation {elevation_deg} must lie in [-90, 90] with lo ≤ hi, and the steps "
            f"({view_step_deg}, {inplane_step_deg}) must be > 0"
        )
    up = np.asarray(up_axis, dtype=np.float64)
    up = up / np.linalg.norm(up)
    a = _perpendicular(up)
    b = np.cross(up, a)
    n_rings = max(1, round((hi - lo) / step) + 1) if hi > lo else 1
    dirs, tangents = [], []
    for psi in np.linspace(lo, hi, n_rings):
        n_az = max(1, round(2.0 * math.pi * math.cos(psi) / step))
        theta = 2.0 * math.pi * np.arange(n_az) / n_az
        horiz = np.cos(theta)[:, None] * a + np.sin(theta)[:, None] * b  # (n_az, 3)
        dirs.append(math.cos(psi) * horiz + math.sin(psi) * up)
        tangents.append(np.cross(up, horiz))  # horizontal, perpendicular to the view direction
    z = -np.concatenate(dirs)  # the camera looks along +z, at the object
    x0 = np.concatenate(tangents)
    y0 = np.cross(z, x0)
    base = np.stack([x0, y0, z], axis=1)  # (V, 3, 3)
    return inplane_rotations(inplane_step_deg)[None] @ base[:, None]


def inplane_angles_rad(inplane_step_deg: float) -> np.ndarray:
    """(A,) in-plane angles over [0, 2π) about ``inplane_step_deg`` apart."""
    n = max(1, round(360.0 / float(inplane_step_deg)))
    return 2.0 * math.pi * np.arange(n) / n


def inplane_rotations(inplane_step_deg: float) -> np.ndarray:
    """(A, 3, 3) camera rolls ``Rz(α)`` (see :func:`view_rotations`)."""
    alpha = inplane_angles_rad(inplane_step_deg)
    c, s = np.cos(alpha), np.sin(alpha)
    out = np.zeros((len(alpha), 3, 3))
    out[:, 0, 0] = out[:, 1, 1] = c
    out[:, 0, 1], out[:, 1, 0] = s, -s
    out[:, 2, 2] = 1.0
    return out


def prune_symmetric(rotations: np.ndarray, symmetries: Any, tol_deg: float) -> np.ndarray:
    """Indices of the rotations kept when those a symmetry maps near an already kept one are dropped.

    Rotation k is dropped when ``R_k S`` lies within ``tol_deg`` of a kept ``R_m`` (m < k) for
    some discrete symmetry ``S`` (``obj_from_obj``; identity excluded): both views look the same.

    Args:
        rotations: (N, 3, 3) ``cam_from_obj`` rotations.
        symmetries: (S, 4, 4) or (S, 3, 3) symmetry transforms.
    """
    rot = np.asarray(rotations, dtype=np.float64)
    syms = np.asarray(symmetries, dtype=np.float64).reshape(-1, *np.shape(symmetries)[-2:])[:, :3, :3]
    if len(syms) == 0 or len(rot) == 0:
        return np.arange(len(rot))
    cos_tol = math.cos(math.radians(float(tol_deg)))
    flat = rot.reshape(len(rot), 9)
    keep = np.ones(len(rot), dtype=bool)
    images = np.einsum("nij,sjk->nsik", rot, syms).reshape(len(rot), len(syms), 9)  # R_k S
    for k in range(1, len(rot)):
        # trace(R_mᵀ R_k S) = 1 + 2 cos(angle)
        traces = flat[:k][keep[:k]] @ images[k].T
        if traces.size and (0.5 * (traces.max() - 1.0)) >= cos_tol:
            keep[k] = False
    return np.flatnonzero(keep)


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


def _model_radius(model: ObjectModel) -> float:
    """Largest distance of a vertex from the model's box centre, metres."""
    return float(np.linalg.norm(model.vertices - model.center, axis=1).max())


def _template_camera(model: ObjectModel, distance_m: float, focal_px: float) -> CameraIntrinsics:
    """A square camera just big enough for the model at ``distance_m`` in any roll, centre at the middle."""
    radius = _model_radius(model)
    near = max(distance_m - radius, 0.25 * distance_m)
    half = math.ceil(focal_px * radius / near) + _PAD_PX
    size = 2 * half + 1
    return CameraIntrinsics(fx=focal_px, fy=focal_px, cx=float(half), cy=float(half), width=size, height=size)


def _depth_samples(depth_m: np.ndarray, mask: np.ndarray, centre: tuple[float, float]) -> np.ndarray:
    """(K, 3) ``(dx, dy, z)`` at up to K pixels spread over the mask's interior (NaN padded)."""
    inner = cv2.erode(mask, np.ones((5, 5), np.uint8)) > 0
    if not inner.any():
        inner = mask > 0
    idx = np.flatnonzero(inner.reshape(-1))
    pick = idx[np.unique(np.linspace(0, len(idx) - 1, min(_N_SAMPLES, len(idx))).round().astype(np.int64))]
    rows, cols = np.divmod(pick, mask.shape[1])
    out = np.full((_N_SAMPLES, 3), np.nan, dtype=np.float32)
    out[: len(pick)] = np.stack([cols - centre[0], rows - centre[1], depth_m.reshape(-1)[pick]], axis=1)
    return out


def _render_view(
    model: ObjectModel, rotation: np.ndarray, distance_m: float, intr: CameraIntrinsics, renderer: ModelRenderer
) -> tuple[np.ndarray, np.ndarray]:
    """The shaded render (h, w, 3) uint8 RGB (studio lights, no noise) and its depth (h, w) float32 metres."""
    from posekit.datasets.shaded import shade_render, shot_lights  # training only
    from posekit.datasets.textures import sensor_rgb

    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = np.array([0.0, 0.0, distance_m]) - rotation @ model.center
    out = renderer.render_scene(intr, [(model, pose)], uvs=True)
    lights, ambient = shot_lights(None, False)
    rgb = sensor_rgb(shade_render(model, out, intr, rotation, lights, ambient), np.random.default_rng(0), noise=0.0)
    return rgb, out.depth


def roll_image(image: np.ndarray, alpha_rad: float, centre: tuple[float, float], *, nearest: bool) -> np.ndarray:
    """``image`` as the camera rolled by ``Rz(alpha)`` about its optical axis (through ``centre``) sees it.

    With square pixels the roll is the image rotation ``u' − c = R(α) (u − c)``,
    ``R(α) = [[cos α, sin α], [−sin α, cos α]]``.
    """
    c, s = math.cos(alpha_rad), math.sin(alpha_rad)
    cx, cy = centre
    warp = np.array([[c, s, cx - c * cx - s * cy], [-s, c, cy + s * cx - c * cy]])
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    h, w = image.shape[:2]
    return cv2.warpAffine(image, warp, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


@dataclass
class _Collected:
    """Per-template data gathered while training (lists, one item per added template)."""

    rotations: list[np.ndarray]
    distances: list[float]
    centres: list[tuple[float, float]]
    boxes: list[tuple[float, float, float, float]]
    samples: list[np.ndarray]


def _add_template(
    detector: Any,
    out: _Collected,
    rgb: np.ndarray,
    depth_m: np.ndarray,
    centre: tuple[float, float],
    use_depth: bool,
) -> bool:
    """Add one rendered view to ``detector``; False when it has too few features (or is empty)."""
    mask = np.where(depth_m > 0, np.uint8(255), np.uint8(0))
    if not mask.any():
        return False
    depth_mm = np.rint(depth_m * 1000.0).astype(np.uint16)
    tid, bb = detector.addTemplate([rgb, depth_mm] if use_depth else [rgb], _CLASS_ID, mask)
    if tid < 0:
        return False
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    out.centres.append((centre[0] - bb[0], centre[1] - bb[1]))
    out.boxes.append((cols[0] - bb[0], rows[0] - bb[1], cols[-1] + 1 - bb[0], rows[-1] + 1 - bb[1]))
    out.samples.append(_depth_samples(depth_m, mask, centre))
    return True


def train_templates(
    model: ObjectModel, settings: LinemodSettings, renderer: ModelRenderer | None = None
) -> LinemodTemplates:
    """Render ``model`` over the view sphere and train one LINEMOD detector on the views.

    Each view is rendered once (in-plane angle 0) and rolled for its in-plane angles
    (:func:`roll_image`, exact for a pinhole camera with square pixels).

    Raises:
        InputError: the mesh has no faces, or no view gave a template (too small to hold
            ``num_features`` features at these distances).
    """
    start = time.perf_counter()
    if len(model.faces) == 0:
        raise InputError(f"linemod: model {model.obj_id} ({model.name}): the mesh has no faces, nothing to render")
    renderer = renderer or ModelRenderer()
    up = model.annotations.get("up_axis", (0.0, 0.0, 1.0))
    rots = view_rotations(settings.elevation_deg, settings.view_step_deg, settings.inplane_step_deg, up)
    n_views, n_roll = rots.shape[:2]
    keep = np.ones(n_views * n_roll, dtype=bool)
    if settings.use_symmetries and model.symmetries_discrete:
        tol = 0.5 * min(settings.view_step_deg, settings.inplane_step_deg)
        keep[:] = False
        keep[prune_symmetric(rots.reshape(-1, 3, 3), np.stack(model.symmetries_discrete), tol)] = True
    keep = keep.reshape(n_views, n_roll)
    alphas = inplane_angles_rad(settings.inplane_step_deg)
    detector = make_detector(settings)
    got = _Collected([], [], [], [], [])
    for distance in settings.distances_m:
        intr = _template_camera(model, float(distance), float(settings.focal_px))
        centre = (intr.cx, intr.cy)
        for v in np.flatnonzero(keep.any(axis=1)):
            rgb0, depth0 = _render_view(model, rots[v, 0], float(distance), intr, renderer)
            for a in np.flatnonzero(keep[v]):
                rgb = roll_image(rgb0, alphas[a], centre, nearest=False) if a else rgb0
                depth = roll_image(depth0, alphas[a], centre, nearest=True) if a else depth0
                if _add_template(detector, got, rgb, depth, centre, settings.depth_modality):
                    got.rotations.append(rots[v, a])
                    got.distances.append(float(distance))
    if not got.rotations:
        raise InputError(
            f"linemod: model {model.obj_id} ({model.name}): no view gave a template with "
            f"{settings.num_features} features at distances {list(settings.distances_m)} m"
        )
    return LinemodTemplates(
        detector=detector,
        settings=settings,
        rotations=np.asarray(got.rotations),
        distances_m=np.asarray(got.distances),
        centre_px=np.asarray(got.centres, dtype=np.float64),
        box_px=np.asarray(got.boxes, dtype=np.float64),
        samples=np.asarray(got.samples, dtype=np.float32),
        train_seconds=time.perf_counter() - start,
    )


# --------------------------------------------------------------------------------------------
# Serialisation (for TrainedModelCache's .npz entries)
# --------------------------------------------------------------------------------------------


def templates_to_arrays(bank: LinemodTemplates) -> dict[str, np.ndarray]:
    """The template set as arrays: OpenCV's own ``writeClasses`` file as bytes, and the pose data."""
    with tempfile.TemporaryDirectory() as tmp:
        pattern = os.path.join(tmp, "%s.yml.gz")
        bank.detector.writeClasses(pattern)
        blob = Path(pattern % _CLASS_ID).read_bytes()
    return {
        "detector_yml_gz": np.frombuffer(blob, dtype=np.uint8),
        "settings_json": np.frombuffer(_settings_json(bank.settings).encode(), dtype=np.uint8),
        "rotations": bank.rotations,
        "distances_m": bank.distances_m,
        "centre_px": bank.centre_px,
        "box_px": bank.box_px,
        "samples": bank.samples,
        "train_seconds": np.array(bank.train_seconds),
    }


def _settings_json(settings: LinemodSettings) -> str:
    import json

    return json.dumps(settings.key(), sort_keys=True)


def templates_from_arrays(arrays: dict[str, np.ndarray]) -> LinemodTemplates:
    """Inverse of :func:`templates_to_arrays`."""
    import json

    raw = json.loads(bytes(arrays["settings_json"]).decode())
    settings = LinemodSettings(
        **{
            **raw,
            "elevation_deg": tuple(raw["elevation_deg"]),
            "distances_m": tuple(raw["distances_m"]),
        }
    )
    detector = make_detector(settings)
    with tempfile.TemporaryDirectory() as tmp:
        pattern = os.path.join(tmp, "%s.yml.gz")
        Path(pattern % _CLASS_ID).write_bytes(bytes(arrays["detector_yml_gz"]))
        detector.readClasses([_CLASS_ID], pattern)
    return LinemodTemplates(
        detector=detector,
        settings=settings,
        rotations=np.asarray(arrays["rotations"]),
        distances_m=np.asarray(arrays["distances_m"]),
        centre_px=np.asarray(arrays["centre_px"]),
        box_px=np.asarray(arrays["box_px"]),
        samples=np.asarray(arrays["samples"]),
        train_seconds=float(arrays["train_seconds"]),
    )


_CACHES: dict[str | None, TrainedModelCache] = {}


def trained_templates(model: ObjectModel, settings: LinemodSettings, directory: Path | None = None) -> LinemodTemplates:
    """``model``'s template set for ``settings``, trained once per mesh content and settings.

    Entries live in a process-wide :class:`~posekit.modelcache.TrainedModelCache` (shared by
    every stage that asks for the same mesh and settings) and, with ``directory``, also on disk
    (OpenCV's own template file inside the ``.npz``), where later processes reuse them.
    """
    key = None if directory is None else str(directory)
    cache = _CACHES.get(key)
    if cache is None:
        cache = _CACHES.setdefault(key, TrainedModelCache("linemod", max_items=32, directory=directory))
    return cache.get(
        model,
        settings.key(),
        lambda: train_templates(model, settings),
        to_arrays=templates_to_arrays,
        from_arrays=templates_from_arrays,
    )


# --------------------------------------------------------------------------------------------
# Matching and poses
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LinemodMatch:
    """A raw match: template ``template_id``'s feature box corner at image pixel (x, y), similarity 0..100."""

    template_id: int
    x: int
    y: int
    similarity: float


# Image sides must be multiples of T·2^level at every level (lcm(5, 8·2) = 80), and OpenCV's SSE
# spreading crashes unless every level's width is a multiple of 16 bytes (opencv_contrib PR 4192):
# the width is padded to a multiple of lcm(5, 32) = 160.
_MULTIPLE_H, _MULTIPLE_W = 80, 160


def match_templates(
    bank: LinemodTemplates,
    rgb: np.ndarray,
    depth_m: np.ndarray | None,
    threshold: float,
    roi_xyxy: Any = None,
) -> list[LinemodMatch]:
    """LINEMOD matches of one template set in an image (or a region of it), best first.

    The image (or the region, widened to hold the largest template) is zero-padded to sides that
    are multiples of 80 (height) and 160 (width), as OpenCV's two-level pyramid with T = (5, 8) needs.

    Args:
        rgb: (H, W, 3) uint8 (the templates are RGB too; gradients ignore the channel order).
        depth_m: (H, W) float32 metres (0 = missing); needed when the set has the depth modality.
        threshold: similarity threshold, percent (0..100).
        roi_xyxy: (4,) region to search, px; None = the whole image.
    """
    h, w = rgb.shape[:2]
    x0, y0, x1, y1 = 0, 0, w, h
    if roi_xyxy is not None:
        bw, bh = bank.max_size_px
        rx0, ry0, rx1, ry1 = (float(v) for v in roi_xyxy)
        grow_x = max(0.0, bw + 2 * _PAD_PX - (rx1 - rx0)) / 2.0 + _PAD_PX
        grow_y = max(0.0, bh + 2 * _PAD_PX - (ry1 - ry0)) / 2.0 + _PAD_PX
        x0, x1 = max(0, math.floor(rx0 - grow_x)), min(w, math.ceil(rx1 + grow_x))
        y0, y1 = max(0, math.floor(ry0 - grow_y)), min(h, math.ceil(ry1 + grow_y))
        if x1 <= x0 or y1 <= y0:
            return []
    ph = -(-(y1 - y0) // _MULTIPLE_H) * _MULTIPLE_H
    pw = -(-(x1 - x0) // _MULTIPLE_W) * _MULTIPLE_W
    colour = np.zeros((ph, pw, 3), dtype=np.uint8)
    colour[: y1 - y0, : x1 - x0] = rgb[y0:y1, x0:x1]
    sources = [colour]
    if bank.settings.depth_modality:
        if depth_m is None:
            raise InputError("linemod: these templates use depth, but the frame has none")
        mm = np.zeros((ph, pw), dtype=np.uint16)
        mm[: y1 - y0, : x1 - x0] = np.clip(np.rint(depth_m[y0:y1, x0:x1] * 1000.0), 0, 65535).astype(np.uint16)
        sources.append(mm)
    matches, _ = bank.detector.match(sources, float(threshold), [_CLASS_ID])
    return [LinemodMatch(int(m.template_id), int(m.x) + x0, int(m.y) + y0, float(m.similarity)) for m in matches]


@dataclass(frozen=True)
class MatchPose:
    """The pose a match implies.

    Attributes:
        cam_from_obj: (4, 4) metres.
        box_xyxy: (4,) the template's silhouette box placed at the match, scaled to the distance, px.
        centre_px: (2,) image of the object's box centre.
        depth_inliers: share of the template's depth samples seen in the scene within the tolerance.
    """

    cam_from_obj: np.ndarray
    box_xyxy: np.ndarray
    centre_px: np.ndarray
    depth_inliers: float


def _ray_distances(
    depth_m: np.ndarray, intr: CameraIntrinsics, u: np.ndarray, v: np.ndarray, ray: np.ndarray
) -> np.ndarray:
    """(K,) the scene points at pixels (u, v) (nearest pixel) projected on the unit ``ray``, m; NaN without depth."""
    h, w = depth_m.shape
    col, row = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    z = np.where(inside, depth_m[np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)], 0.0)
    along = ((u - intr.cx) / intr.fx * ray[0] + (v - intr.cy) / intr.fy * ray[1] + ray[2]) * z
    return np.where(z > 0, along, np.nan)


def pose_from_match(
    bank: LinemodTemplates,
    match: LinemodMatch,
    depth_m: np.ndarray,
    intr: CameraIntrinsics,
    model: ObjectModel,
    tolerance_m: float = 0.02,
) -> MatchPose | None:
    """The 6-DoF pose of a match (None when none of its depth samples has scene depth).

    The object's centre pixel is the match corner plus the template's centre offset. Scene and
    template depths at the template's samples, both taken along the centre's viewing ray, give
    the distance (the median difference plus the reference distance); the sample offsets are
    rescaled by reference / found distance and the median taken once more. The template's
    rotation is turned by the smallest rotation taking the optical axis onto that ray.
    """
    k = match.template_id
    ref = float(bank.distances_m[k])
    centre = np.array([match.x, match.y], dtype=np.float64) + bank.centre_px[k]
    ray = np.array([(centre[0] - intr.cx) / intr.fx, (centre[1] - intr.cy) / intr.fy, 1.0])
    ray /= np.linalg.norm(ray)
    samples = bank.samples[k]
    samples = samples[np.isfinite(samples[:, 0])].astype(np.float64)
    distance, scale, resid = ref, 1.0, np.zeros(0)
    for _ in range(2):
        along = _ray_distances(depth_m, intr, centre[0] + samples[:, 0] * scale, centre[1] + samples[:, 1] * scale, ray)
        resid = along - samples[:, 2]
        resid = resid[np.isfinite(resid)]
        if len(resid) == 0:
            return None
        distance = ref + float(np.median(resid))
        if distance <= 0:
            return None
        scale = ref / distance
    inliers = float(np.count_nonzero(np.abs(resid - (distance - ref)) <= tolerance_m)) / max(len(samples), 1)
    rotation = optical_axis_to_ray(ray) @ bank.rotations[k]
    cam_from_obj = np.eye(4)
    cam_from_obj[:3, :3] = rotation
    cam_from_obj[:3, 3] = ray * distance - rotation @ model.center
    corner = np.array([match.x, match.y, match.x, match.y], dtype=np.float64)
    box = centre[[0, 1, 0, 1]] + (corner + bank.box_px[k] - centre[[0, 1, 0, 1]]) * scale
    return MatchPose(cam_from_obj, box, centre, inliers)


def nms_per_object(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices kept by greedy non-maximum suppression (highest score first, stable on ties).

    Args:
        boxes: (N, 4) xyxy px.
        scores: (N,).
    """
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    if len(order) == 0:
        return order
    iou = box_iou(boxes, boxes)
    suppressed = np.zeros(len(order), dtype=bool)
    keep = []
    for i in order:
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= iou[i] > iou_threshold
    return np.asarray(keep, dtype=np.int64)


@dataclass(frozen=True)
class PosedMatch:
    """A match and the pose it implies."""

    match: LinemodMatch
    pose: MatchPose

    @property
    def score(self) -> float:
        """Similarity as a fraction (0..1)."""
        return self.match.similarity / 100.0


def posed_matches(
    bank: LinemodTemplates,
    model: ObjectModel,
    rgb: np.ndarray,
    depth_m: np.ndarray,
    intr: CameraIntrinsics,
    threshold: float,
    *,
    roi_xyxy: Any = None,
    max_candidates: int = 300,
    tolerance_m: float = 0.02,
    min_depth_inliers: float = 0.0,
) -> list[PosedMatch]:
    """The best ``max_candidates`` matches (by similarity) with their poses, those failing the depth check dropped.

    With ``roi_xyxy`` the search runs in that region and a match counts only when its object
    centre lies inside the region.
    """
    out = []
    for match in match_templates(bank, rgb, depth_m, threshold, roi_xyxy)[:max_candidates]:
        pose = pose_from_match(bank, match, depth_m, intr, model, tolerance_m)
        if pose is None or pose.depth_inliers < min_depth_inliers:
            continue
        if roi_xyxy is not None:
            x0, y0, x1, y1 = (float(v) for v in roi_xyxy)
            if not (x0 <= pose.centre_px[0] <= x1 and y0 <= pose.centre_px[1] <= y1):
                continue
        out.append(PosedMatch(match, pose))
    return out
