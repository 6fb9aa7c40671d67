"""Core value types shared by every stage: frames, intrinsics, models and stage outputs.

All types are frozen dataclasses that validate their arrays on construction and raise
:class:`~posekit.errors.InputError` naming the field and the bad value. Units are SI (metres,
radians); poses are named ``dst_from_src`` and are 4×4 homogeneous matrices.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from posekit.errors import InputError

__all__ = [
    "CameraIntrinsics",
    "Detection",
    "Frame",
    "FrameId",
    "Grasp",
    "GroundTruthInstance",
    "ObjectModel",
    "PoseDiagnostics",
    "PoseHypothesis",
    "check_rigid",
]

_RIGID_TOL = 1e-4


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"array of shape {value.shape} and dtype {value.dtype}"
    return repr(value)


def _as_array(
    name: str,
    value: Any,
    shape: tuple[int | None, ...],
    *,
    dtype: Any = np.float64,
    kinds: str = "fiu",
) -> np.ndarray:
    """Check ``value`` is an array of ``shape`` (None = any size) and cast it to ``dtype``."""
    arr = np.asarray(value)
    if arr.dtype.kind not in kinds:
        raise InputError(f"{name}: expected a numeric array, got {_describe(value)}")
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"{name}: expected shape {want}, got {_describe(arr)}")
    return np.ascontiguousarray(arr, dtype=dtype)


def _finite(name: str, arr: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(arr)):
        bad = arr[~np.isfinite(arr)].ravel()[0]
        raise InputError(f"{name}: contains non-finite value {bad}")
    return arr


def check_rigid(name: str, dst_from_src: Any) -> np.ndarray:
    """Validate a 4×4 rigid transform and return it as float64.

    Args:
        name: field name used in the error message.
        dst_from_src: (4, 4) homogeneous transform.

    Raises:
        InputError: wrong shape, non-finite, non-orthonormal rotation, det ≠ +1 or a bad last row.
    """
    mat = _finite(name, _as_array(name, dst_from_src, (4, 4)))
    rot = mat[:3, :3]
    ortho_err = float(np.abs(rot @ rot.T - np.eye(3)).max())
    if ortho_err > _RIGID_TOL or np.linalg.det(rot) < 0:
        raise InputError(
            f"{name}: rotation block is not a proper rotation "
            f"(|R Rᵀ - I|max = {ortho_err:.3g}, det = {np.linalg.det(rot):.3g})"
        )
    if not np.allclose(mat[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise InputError(f"{name}: last row must be [0, 0, 0, 1], got {mat[3].tolist()}")
    return mat


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


# --------------------------------------------------------------------------------------------
# Camera and frame
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels, with optional OpenCV distortion coefficients.

    Attributes:
        fx, fy: focal lengths in px, > 0.
        cx, cy: principal point in px.
        width, height: image size in px, > 0.
        distortion: (k,) OpenCV coefficients (k1, k2, p1, p2[, k3, ...]) or None.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            number = isinstance(value, (int, float, np.integer, np.floating)) and not _is_bool(value)
            if not number or not np.isfinite(value):
                raise InputError(f"intrinsics.{name}: expected a finite number, got {value!r}")
            _set(self, name, float(value))
        for name in ("fx", "fy"):
            if getattr(self, name) <= 0:
                raise InputError(f"intrinsics.{name}: focal length must be > 0, got {getattr(self, name)}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if _is_bool(value) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise InputError(f"intrinsics.{name}: expected a positive integer, got {value!r}")
            _set(self, name, int(value))
        if self.distortion is not None:
            dist = _finite("intrinsics.distortion", _as_array("intrinsics.distortion", self.distortion, (None,)))
            if dist.size not in (4, 5, 8, 12, 14):
                raise InputError(
                    f"intrinsics.distortion: expected 4, 5, 8, 12 or 14 OpenCV coefficients, got {dist.size}"
                )
            _set(self, "distortion", None if not np.any(dist) else _readonly(dist))

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the standard name
        """(3, 3) camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_K(cls, K: Any, width: int, height: int, distortion: Any = None) -> CameraIntrinsics:  # noqa: N802
        """Build from a (3, 3) camera matrix (for example BOP's ``cam_K``)."""
        mat = _as_array("intrinsics.K", K, (3, 3))
        return cls(
            fx=float(mat[0, 0]),
            fy=float(mat[1, 1]),
            cx=float(mat[0, 2]),
            cy=float(mat[1, 2]),
            width=width,
            height=height,
            distortion=distortion,
        )

    def scaled(self, factor: float) -> CameraIntrinsics:
        """Intrinsics of the image resized by ``factor`` (pixel-centre convention)."""
        return CameraIntrinsics(
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
            width=max(1, int(self.width * factor)),
            height=max(1, int(self.height * factor)),
            distortion=self.distortion,
        )

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }
        if self.distortion is not None:
            out["distortion"] = self.distortion.tolist()
        return out


@dataclass(frozen=True)
class FrameId:
    """Identifies a frame as BOP does: scene and image ids."""

    scene_id: int = 0
    im_id: int = 0

    def __str__(self) -> str:
        return f"{self.scene_id:06d}/{self.im_id:06d}"


@dataclass(frozen=True, eq=False)
class GroundTruthInstance:
    """One annotated object instance of a frame (only the oracle detector and metrics see these).

    Attributes:
        obj_id: object id.
        cam_from_obj: (4, 4) GT pose, metres.
        bbox_visib_xyxy: (4,) visible box in px (pixel-edge coordinates, see :class:`Detection`), or None.
        mask_visib: (H, W) bool visible mask, or None.
        visib_fract: visible fraction in [0, 1], or None.
    """

    obj_id: int
    cam_from_obj: np.ndarray
    bbox_visib_xyxy: np.ndarray | None = None
    mask_visib: np.ndarray | None = None
    visib_fract: float | None = None

    def __post_init__(self) -> None:
        _set(self, "cam_from_obj", _readonly(check_rigid("gt.cam_from_obj", self.cam_from_obj)))
        if self.bbox_visib_xyxy is not None:
            box = _finite("gt.bbox_visib_xyxy", _as_array("gt.bbox_visib_xyxy", self.bbox_visib_xyxy, (4,)))
            _set(self, "bbox_visib_xyxy", _readonly(box))
        if self.mask_visib is not None:
            mask = np.asarray(self.mask_visib)
            if mask.ndim != 2:
                raise InputError(f"gt.mask_visib: expected shape (H, W), got {_describe(mask)}")
            _set(self, "mask_visib", _readonly(mask.astype(bool)))
        if self.visib_fract is not None:
            number = isinstance(self.visib_fract, (int, float, np.integer, np.floating))
            fract = float(self.visib_fract) if number and not _is_bool(self.visib_fract) else float("nan")
            if not 0.0 <= fract <= 1.0:
                raise InputError(f"gt.visib_fract: expected a fraction in [0, 1], got {self.visib_fract!r}")
            _set(self, "visib_fract", fract)
        if _is_bool(self.obj_id) or not isinstance(self.obj_id, (int, np.integer)) or self.obj_id < 0:
            raise InputError(f"gt.obj_id: expected a non-negative integer, got {self.obj_id!r}")
        _set(self, "obj_id", int(self.obj_id))


def _is_bool(value: Any) -> bool:
    return isinstance(value, (bool, np.bool_))


def _checked_gt(gt: Any, size: tuple[int, int]) -> tuple[GroundTruthInstance, ...]:
    """``gt`` as a tuple of GroundTruthInstance whose masks have the frame's (H, W)."""
    if isinstance(gt, (str, bytes, Mapping)) or not isinstance(gt, Iterable):
        raise InputError(f"frame.gt: expected a sequence of GroundTruthInstance, got {type(gt).__name__}")
    out = tuple(gt)
    for i, inst in enumerate(out):
        if not isinstance(inst, GroundTruthInstance):
            raise InputError(f"frame.gt[{i}]: expected GroundTruthInstance, got {type(inst).__name__} {inst!r:.60}")
        if inst.mask_visib is not None and inst.mask_visib.shape != size:
            raise InputError(
                f"frame.gt[{i}].mask_visib: mask is {inst.mask_visib.shape[1]}×{inst.mask_visib.shape[0]} "
                f"but the frame is {size[1]}×{size[0]}"
            )
    return out


@dataclass(frozen=True, eq=False)
class Frame:
    """One RGB-D frame.

    Attributes:
        rgb: (H, W, 3) uint8 in RGB order, or None for a depth-only sensor.
        depth: (H, W) float32 metres, 0 = missing (NaN/inf are converted to 0), or None.
        intrinsics: camera intrinsics; width and height must match the images.
        base_from_cam: optional (4, 4) camera extrinsics in the robot base frame.
        frame_id: scene and image id.
        gt: ground-truth instances, hidden by the runner from every stage that does not
            declare ``requires = {"gt"}``.
    """

    rgb: np.ndarray | None
    depth: np.ndarray | None
    intrinsics: CameraIntrinsics
    base_from_cam: np.ndarray | None = None
    frame_id: FrameId = field(default_factory=FrameId)
    gt: tuple[GroundTruthInstance, ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.intrinsics, CameraIntrinsics):
            raise InputError(f"frame.intrinsics: expected CameraIntrinsics, got {self.intrinsics!r}")
        if self.rgb is None and self.depth is None:
            raise InputError("frame: needs rgb, depth or both; got neither")
        size = (self.intrinsics.height, self.intrinsics.width)
        if self.rgb is not None:
            rgb = np.asarray(self.rgb)
            if rgb.dtype != np.uint8:
                raise InputError(f"frame.rgb: expected dtype uint8, got {_describe(rgb)}")
            if rgb.ndim != 3 or rgb.shape[2] != 3:
                raise InputError(f"frame.rgb: expected shape (H, W, 3), got {_describe(rgb)}")
            if rgb.shape[:2] != size:
                raise InputError(
                    f"frame.rgb: image is {rgb.shape[1]}×{rgb.shape[0]} but intrinsics say "
                    f"{self.intrinsics.width}×{self.intrinsics.height}"
                )
            _set(self, "rgb", _readonly(np.ascontiguousarray(rgb)))
        if self.depth is not None:
            depth = np.asarray(self.depth)
            if depth.dtype.kind != "f":
                hint = " (convert uint16 depth with depth_scale to metres first)" if depth.dtype.kind in "ui" else ""
                raise InputError(f"frame.depth: expected float metres, got {_describe(depth)}{hint}")
            if depth.ndim != 2:
                raise InputError(f"frame.depth: expected shape (H, W), got {_describe(depth)}")
            if depth.shape != size:
                raise InputError(
                    f"frame.depth: image is {depth.shape[1]}×{depth.shape[0]} but intrinsics say "
                    f"{self.intrinsics.width}×{self.intrinsics.height}"
                )
            depth = np.array(depth, dtype=np.float32)  # always a private copy
            depth[~np.isfinite(depth)] = 0.0
            if np.any(depth < 0):
                raise InputError(f"frame.depth: negative depth {float(depth.min())} m; use 0 for missing")
            _set(self, "depth", _readonly(depth))
        if self.base_from_cam is not None:
            _set(self, "base_from_cam", _readonly(check_rigid("frame.base_from_cam", self.base_from_cam)))
        if not isinstance(self.frame_id, FrameId):
            raise InputError(f"frame.frame_id: expected FrameId, got {self.frame_id!r}")
        if self.gt is not None:
            _set(self, "gt", _checked_gt(self.gt, size))

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the images."""
        return (self.intrinsics.height, self.intrinsics.width)

    @property
    def has_valid_depth(self) -> bool:
        """Whether any depth pixel is valid (> 0); computed once per frame and cached."""
        cached = self.__dict__.get("_has_valid_depth")
        if cached is None:
            cached = self.depth is not None and bool(np.any(self.depth > 0))
            object.__setattr__(self, "_has_valid_depth", cached)
        return cached

    def without_gt(self) -> Frame:
        """This frame with the ground truth removed (what a non-oracle stage sees).

        A shallow copy: the images are already validated and read-only, so they are shared
        rather than checked again (at 1280×720 that check costs about a millisecond per call).
        """
        if self.gt is None:
            return self
        out = copy.copy(self)
        object.__setattr__(out, "gt", None)
        return out

    def with_extrinsics(self, base_from_cam: np.ndarray | None) -> Frame:
        return replace(self, base_from_cam=base_from_cam)


# --------------------------------------------------------------------------------------------
# Object models
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A known object's 3-D model, in metres, in the object frame.

    Attributes:
        obj_id: positive integer id (BOP ``obj_%06d``).
        name: human-readable name.
        vertices: (N, 3) float64 metres.
        faces: (M, 3) int64 vertex indices.
        vertex_normals: (N, 3) unit normals or None.
        diameter: largest distance between two vertices, metres.
        bbox_min: (3,) box minimum in the object frame, metres.
        bbox_size: (3,) box size, metres.
        symmetries_discrete: tuple of (4, 4) obj_from_obj transforms (identity excluded).
        symmetries_continuous: tuple of {"axis": (3,), "offset": (3,) metres}.
        annotations: posekit-specific per-object data (keypoints, grasp points, ...) as read
            from the ``posekit`` key of models_info, in metres.
        vertex_colors: (N, 3) uint8 or None; a textured model's are its texture sampled at the
            vertices' uv (for consumers that read colours per vertex).
        uv: (N, 2) float32 or float64 texture coordinates per vertex, or None: u to the right and v
            up (trimesh's and OpenGL's convention), 0..1 across the image and wrapping outside.
        texture: (h, w, 3) uint8 RGB image that ``uv`` indexes, or None; given with ``uv`` or not at all.
    """

    obj_id: int
    name: str
    vertices: np.ndarray
    faces: np.ndarray
    diameter: float
    bbox_min: np.ndarray
    bbox_size: np.ndarray
    vertex_normals: np.ndarray | None = None
    symmetries_discrete: tuple[np.ndarray, ...] = ()
    symmetries_continuous: tuple[dict[str, np.ndarray], ...] = ()
    annotations: dict[str, Any] = field(default_factory=dict)
    vertex_colors: np.ndarray | None = None
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None

    def __post_init__(self) -> None:
        where = f"model {self.obj_id}"
        if not isinstance(self.obj_id, (int, np.integer)) or self.obj_id < 0:
            raise InputError(f"{where}: obj_id must be a non-negative integer, got {self.obj_id!r}")
        _set(self, "obj_id", int(self.obj_id))
        verts = _finite(f"{where}.vertices", _as_array(f"{where}.vertices", self.vertices, (None, 3)))
        if len(verts) == 0:
            raise InputError(f"{where}.vertices: the mesh has no vertices")
        faces = _as_array(f"{where}.faces", self.faces, (None, 3), dtype=np.int64, kinds="iu")
        if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
            raise InputError(
                f"{where}.faces: index {int(faces.max()) if faces.max() >= len(verts) else int(faces.min())} "
                f"out of range for {len(verts)} vertices"
            )
        _set(self, "vertices", _readonly(verts))
        _set(self, "faces", _readonly(faces))
        if self.vertex_normals is not None:
            normals = _as_array(f"{where}.vertex_normals", self.vertex_normals, (len(verts), 3))
            _set(self, "vertex_normals", _readonly(normals))
        if self.vertex_colors is not None:
            colors = _as_array(f"{where}.vertex_colors", self.vertex_colors, (len(verts), 3), dtype=np.uint8)
            _set(self, "vertex_colors", _readonly(colors))
        uv, texture = _checked_texture(where, len(verts), self.uv, self.texture)
        _set(self, "uv", uv)
        _set(self, "texture", texture)
        if not np.isfinite(self.diameter) or self.diameter <= 0:
            raise InputError(f"{where}.diameter: must be > 0 metres, got {self.diameter!r}")
        _set(self, "diameter", float(self.diameter))
        _set(self, "bbox_min", _readonly(_as_array(f"{where}.bbox_min", self.bbox_min, (3,))))
        _set(self, "bbox_size", _readonly(_as_array(f"{where}.bbox_size", self.bbox_size, (3,))))
        syms = tuple(_readonly(check_rigid(f"{where}.symmetries_discrete", s)) for s in self.symmetries_discrete)
        _set(self, "symmetries_discrete", syms)
        cont = []
        for sym in self.symmetries_continuous:
            axis = _as_array(f"{where}.symmetries_continuous.axis", sym["axis"], (3,))
            norm = np.linalg.norm(axis)
            if norm < 1e-9:
                raise InputError(f"{where}.symmetries_continuous.axis: zero axis")
            offset = _as_array(f"{where}.symmetries_continuous.offset", sym.get("offset", np.zeros(3)), (3,))
            cont.append({"axis": axis / norm, "offset": offset})
        _set(self, "symmetries_continuous", tuple(cont))

    @classmethod
    def from_arrays(
        cls,
        obj_id: int,
        vertices: Any,
        faces: Any,
        *,
        name: str | None = None,
        **kwargs: Any,
    ) -> ObjectModel:
        """Build a model from vertices (metres) and faces, computing diameter and box.

        Extra keyword arguments are passed to the constructor (normals, symmetries, ...).
        """
        verts = _finite(f"model {obj_id}.vertices", _as_array(f"model {obj_id}.vertices", vertices, (None, 3)))
        if len(verts) == 0:
            raise InputError(f"model {obj_id}.vertices: the mesh has no vertices")
        kwargs.setdefault("diameter", mesh_diameter(verts))
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        kwargs.setdefault("bbox_min", lo)
        kwargs.setdefault("bbox_size", hi - lo)
        return cls(obj_id=obj_id, name=name or f"obj_{obj_id:06d}", vertices=verts, faces=faces, **kwargs)

    @property
    def center(self) -> np.ndarray:
        """(3,) centre of the bounding box in the object frame."""
        return self.bbox_min + 0.5 * self.bbox_size

    @property
    def is_symmetric(self) -> bool:
        return bool(self.symmetries_discrete or self.symmetries_continuous)


def _checked_texture(where: str, n_vertices: int, uv: Any, texture: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Validated read-only ``uv`` (N, 2) and ``texture`` (h, w, 3) uint8 of a model, or (None, None)."""
    if (uv is None) != (texture is None):
        given, lacking = ("uv", "texture") if texture is None else ("texture", "uv")
        raise InputError(f"{where}.{lacking}: missing; a model with {given} needs both uv (N, 2) and texture (h, w, 3)")
    if uv is None:
        return None, None
    dtype = np.float32 if np.asarray(uv).dtype == np.float32 else np.float64
    uv_arr = _finite(f"{where}.uv", _as_array(f"{where}.uv", uv, (n_vertices, 2), dtype=dtype))
    image = np.asarray(texture)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
        raise InputError(f"{where}.texture: expected a non-empty (h, w, 3) uint8 RGB image, got {_describe(image)}")
    return _readonly(uv_arr), _readonly(np.ascontiguousarray(image))


def mesh_diameter(vertices: np.ndarray) -> float:
    """Largest distance between two vertices, via the convex hull.

    Args:
        vertices: (N, 3).
    """
    pts = np.asarray(vertices, dtype=np.float64)
    if len(pts) > 4:
        try:
            from scipy.spatial import ConvexHull

            pts = pts[ConvexHull(pts).vertices]
        except Exception:  # degenerate (flat) point sets: fall back to all points
            pass
    if len(pts) > 4000:  # bound the O(n²) pass
        pts = pts[np.random.default_rng(0).choice(len(pts), 4000, replace=False)]
    diff = pts[:, None, :] - pts[None, :, :]
    return float(np.sqrt((diff**2).sum(-1).max()))


# --------------------------------------------------------------------------------------------
# Stage outputs
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Detection:
    """One detected object instance.

    Attributes:
        obj_id: object id when the detector classifies by model, else None.
        label: class label when the detector works by name, else None.
        score: confidence in [0, 1].
        bbox_xyxy: (4,) box in px (x0, y0, x1, y1), x1 ≥ x0 and y1 ≥ y0, in pixel-edge
            coordinates as detectors output them: a box covering pixel columns xmin..xmax has
            x0 = xmin and x1 = xmax + 1 (BOP's ``bbox_visib`` x, y, w, h has w = xmax − xmin and is
            converted at the I/O boundary).
        mask: (H, W) bool or None.
        keypoints: (K, 2) px or None.
        angle_rad: in-plane rotation (paper 002 r_z) or None.
        extra: free-form detector output (JSON-serialisable).
    """

    obj_id: int | None
    score: float
    bbox_xyxy: np.ndarray
    label: str | None = None
    mask: np.ndarray | None = None
    keypoints: np.ndarray | None = None
    angle_rad: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.obj_id is None and self.label is None:
            raise InputError("detection: needs obj_id or label")
        if self.obj_id is not None:
            _set(self, "obj_id", int(self.obj_id))
        if not np.isfinite(self.score):
            raise InputError(f"detection.score: expected a finite number, got {self.score!r}")
        _set(self, "score", float(self.score))
        box = _finite("detection.bbox_xyxy", _as_array("detection.bbox_xyxy", self.bbox_xyxy, (4,)))
        if box[2] < box[0] or box[3] < box[1]:
            raise InputError(f"detection.bbox_xyxy: expected x0 ≤ x1 and y0 ≤ y1, got {box.tolist()}")
        _set(self, "bbox_xyxy", _readonly(box))
        if self.mask is not None:
            mask = np.asarray(self.mask)
            if mask.ndim != 2:
                raise InputError(f"detection.mask: expected shape (H, W), got {_describe(mask)}")
            _set(self, "mask", _readonly(mask.astype(bool)))
        if self.keypoints is not None:
            kps = _as_array("detection.keypoints", self.keypoints, (None, 2))
            _set(self, "keypoints", _readonly(kps))
        if self.angle_rad is not None:
            _set(self, "angle_rad", float(self.angle_rad))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "obj_id": self.obj_id,
            "label": self.label,
            "score": self.score,
            "bbox_xyxy": self.bbox_xyxy.tolist(),
        }
        if self.mask is not None:
            out["mask_area_px"] = int(self.mask.sum())
        if self.keypoints is not None:
            out["keypoints"] = self.keypoints.tolist()
        if self.angle_rad is not None:
            out["angle_rad"] = self.angle_rad
        if self.extra:
            out["extra"] = self.extra
        return out


@dataclass(frozen=True)
class PoseDiagnostics:
    """How an estimate was obtained (all optional)."""

    fit_error: float | None = None
    inlier_ratio: float | None = None
    iterations: int | None = None
    converged: bool | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out = {
            k: v
            for k, v in (
                ("fit_error", self.fit_error),
                ("inlier_ratio", self.inlier_ratio),
                ("iterations", self.iterations),
                ("converged", self.converged),
            )
            if v is not None
        }
        out.update(self.extra)
        return out


@dataclass(frozen=True, eq=False)
class PoseHypothesis:
    """A 6-DoF pose estimate of one object instance.

    Attributes:
        obj_id: object id.
        cam_from_obj: (4, 4) rigid transform, metres.
        score: confidence, higher is better.
        detection: the detection it came from, or None.
        diagnostics: fit error, inlier ratio, iterations, convergence.
    """

    obj_id: int
    cam_from_obj: np.ndarray
    score: float = 1.0
    detection: Detection | None = None
    diagnostics: PoseDiagnostics = field(default_factory=PoseDiagnostics)

    def __post_init__(self) -> None:
        _set(self, "obj_id", int(self.obj_id))
        _set(self, "cam_from_obj", _readonly(check_rigid("pose.cam_from_obj", self.cam_from_obj)))
        if not np.isfinite(self.score):
            raise InputError(f"pose.score: expected a finite number, got {self.score!r}")
        _set(self, "score", float(self.score))

    def with_pose(self, cam_from_obj: np.ndarray, **changes: Any) -> PoseHypothesis:
        """A copy with a new pose (and optionally new score / diagnostics)."""
        return replace(self, cam_from_obj=cam_from_obj, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {
            "obj_id": self.obj_id,
            "score": self.score,
            "cam_from_obj": self.cam_from_obj.tolist(),
            "diagnostics": self.diagnostics.to_dict(),
            "detection": None if self.detection is None else self.detection.to_dict(),
        }


GripperKind = Literal["parallel", "suction"]


@dataclass(frozen=True, eq=False)
class Grasp:
    """A planned grasp.

    Attributes:
        obj_id: the object grasped.
        cam_from_gripper: (4, 4) gripper pose; the gripper's +z is the approach direction and
            +x the closing direction (parallel) — the usual tool-frame convention.
        approach: (3,) unit approach direction in the camera frame.
        width: opening in metres (0 for suction).
        score: higher is better.
        pre_grasp_cam_from_gripper: (4, 4) pose before the approach.
        kind: "parallel" or "suction".
        base_from_gripper: (4, 4) when the frame has extrinsics, else None.
        obj_from_gripper: (4, 4) the grasp in the object frame (for outcome checks), or None.
    """

    obj_id: int
    cam_from_gripper: np.ndarray
    approach: np.ndarray
    width: float
    score: float
    pre_grasp_cam_from_gripper: np.ndarray
    kind: GripperKind = "parallel"
    base_from_gripper: np.ndarray | None = None
    obj_from_gripper: np.ndarray | None = None

    def __post_init__(self) -> None:
        _set(self, "obj_id", int(self.obj_id))
        _set(self, "cam_from_gripper", _readonly(check_rigid("grasp.cam_from_gripper", self.cam_from_gripper)))
        pre = check_rigid("grasp.pre_grasp_cam_from_gripper", self.pre_grasp_cam_from_gripper)
        _set(self, "pre_grasp_cam_from_gripper", _readonly(pre))
        approach = _finite("grasp.approach", _as_array("grasp.approach", self.approach, (3,)))
        norm = np.linalg.norm(approach)
        if abs(norm - 1.0) > 1e-3:
            raise InputError(f"grasp.approach: expected a unit vector, got norm {norm:.4g}")
        _set(self, "approach", _readonly(approach / norm))
        if not np.isfinite(self.width) or self.width < 0:
            raise InputError(f"grasp.width: expected ≥ 0 metres, got {self.width!r}")
        _set(self, "width", float(self.width))
        _set(self, "score", float(self.score))
        if self.kind not in ("parallel", "suction"):
            raise InputError(f"grasp.kind: expected 'parallel' or 'suction', got {self.kind!r}")
        for name in ("base_from_gripper", "obj_from_gripper"):
            value = getattr(self, name)
            if value is not None:
                _set(self, name, _readonly(check_rigid(f"grasp.{name}", value)))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "obj_id": self.obj_id,
            "kind": self.kind,
            "score": self.score,
            "width": self.width,
            "approach": self.approach.tolist(),
            "cam_from_gripper": self.cam_from_gripper.tolist(),
            "pre_grasp_cam_from_gripper": self.pre_grasp_cam_from_gripper.tolist(),
        }
        for name in ("base_from_gripper", "obj_from_gripper"):
            value = getattr(self, name)
            if value is not None:
                out[name] = value.tolist()
        return out
