"""Stage base classes: Detector, Estimator, Refiner, Grasper (and Selector for fan-in).

A method subclasses one of them, declares a pydantic ``Params`` (extra="forbid", defaults from
its paper, a description on every field) and ``requires`` (every input it reads), and
implements one keyword-argument method::

    class MyRefiner(Refiner):
        class Params(StageParams):
            iterations: int = Field(20, ge=1, description="Gauss-Newton iterations per call")
        requires = frozenset({"depth", "mesh"})

        def refine(self, *, frame, hypotheses, models):
            ...

The base class wraps that method so that every call, from the runner or from robot code,
checks the frame against ``requires`` (raising :class:`InputError`) and checks the output
types (raising :class:`PluginError`): a plugin author writes only the method.
"""

from __future__ import annotations

import functools
import reprlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, get_args

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator

from posekit.errors import ConfigError, InputError, PluginError
from posekit.types import Detection, Frame, Grasp, ObjectModel, PoseHypothesis

__all__ = [
    "KNOWN_REQUIREMENTS",
    "STAGE_KINDS",
    "Detector",
    "Estimator",
    "Grasper",
    "Models",
    "Refiner",
    "Selector",
    "Stage",
    "StageParams",
    "format_validation_error",
    "short_repr",
]

Models = Mapping[int, ObjectModel]

#: What a method may declare in ``requires``.
KNOWN_REQUIREMENTS: dict[str, str] = {
    "rgb": "the frame has an RGB image",
    "depth": "the frame has a depth image with at least one valid pixel",
    "mesh": "object models with meshes are given",
    "extrinsics": "the frame has base_from_cam",
    "gt": "the frame's ground truth (oracle methods only)",
    "keypoints": "models carry keypoint annotations (models_info posekit.keypoints)",
    "mask": "input detections carry masks",
}


class StageParams(BaseModel):
    """Base of every method's ``Params``: unknown keys are errors, values are immutable, and a
    boolean is never taken as a number (YAML ``n: true`` is not ``n: 1``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_numbers(cls, value: Any, info: ValidationInfo) -> Any:
        field = cls.model_fields.get(info.field_name or "")
        if field is None or not _is_numeric_only(field.annotation):
            return value
        items = value if isinstance(value, (list, tuple)) else [value]
        if any(isinstance(v, (bool, np.bool_)) for v in items):
            raise ValueError(f"expected a number, got a boolean ({short_repr(value)})")
        return value


def _is_numeric_only(annotation: Any) -> bool:
    """Whether a field's type names int or float (alone or in a list/tuple/union) and never bool."""
    seen: set[Any] = set()
    stack = [annotation]
    while stack:
        item = stack.pop()
        if item is bool or item is Any:
            return False
        if isinstance(item, type):
            seen.add(item)
        stack.extend(a for a in get_args(item) if not isinstance(a, (int, float, str)))
    return bool(seen & {int, float})


def short_repr(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to about ``limit`` characters, without building the whole repr of a huge value."""
    text = _REPR.repr(value)
    return text if len(text) <= limit else f"{text[: limit - 3]}..."


_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 80
_REPR.maxlevel = 3


class NoParams(StageParams):
    """A method without parameters."""


def format_validation_error(err: ValidationError) -> list[tuple[str, str, bool]]:
    """(field path, message with the bad value, is-unknown-key) for each problem of a pydantic error."""
    out = []
    for item in err.errors():
        loc = ".".join(str(p) for p in item["loc"]) or "params"
        unknown = item["type"] == "extra_forbidden"
        msg = "unknown parameter" if unknown else item["msg"]
        if "input" in item and not isinstance(item["input"], dict):
            msg = f"{msg} (got {short_repr(item['input'])})"
        out.append((loc, msg, unknown))
    return out


class Stage:
    """Common base: params, requirements, seeding and input/output checks."""

    #: "detector", "estimator", "refiner", "grasper" or "selector".
    kind: ClassVar[str] = ""
    #: Type of the list each call returns: "detections", "poses" or "grasps".
    produces: ClassVar[str] = ""
    #: Type of the upstream outputs it consumes (None: it reads only the frame).
    consumes: ClassVar[str | None] = None
    #: The method's own parameters.
    Params: ClassVar[type[StageParams]] = NoParams
    #: What the method needs, from :data:`KNOWN_REQUIREMENTS`: every such input it reads (an
    #: input it only uses when present, such as RGB for colour, may stay undeclared).
    requires: ClassVar[frozenset[str]] = frozenset()
    #: Name of the single method a subclass implements.
    _call_name: ClassVar[str] = ""

    def __init__(self, params: StageParams | Mapping[str, Any] | None = None, *, seed: int = 0) -> None:
        """Build the method.

        Args:
            params: a ``Params`` instance, or a mapping validated into one (None: defaults).
            seed: base seed; every random choice derives from it and the frame id.

        Raises:
            ConfigError: the params do not validate (names the field and the bad value).
        """
        if isinstance(params, self.Params):
            self.params = params
        else:
            try:
                self.params = self.Params.model_validate(dict(params or {}))
            except ValidationError as err:
                field, msg, _ = format_validation_error(err)[0]
                raise ConfigError(msg, node=type(self).__name__, field=f"params.{field}") from err
        self.seed = int(seed)

    # -- helpers for subclasses -------------------------------------------------------------

    def rng(self, frame: Frame, *extra: int) -> np.random.Generator:
        """A generator seeded by (seed, scene_id, im_id, *extra): independent of frame order."""
        fid = frame.frame_id
        return np.random.default_rng([self.seed, fid.scene_id, fid.im_id, *extra])

    def diagnose(self, reason: str, **fields: Any) -> None:
        """Record why the current call left something out (a region "rejected by size", say).

        ``fields`` are JSON-serialisable details (a box, a measured size). The runner writes the
        records of each call into ``predictions.jsonl`` under ``diagnostics`` and the report counts
        them by reason; :attr:`last_diagnostics` holds them until the next call.
        """
        self.__dict__.setdefault("_diagnostics", []).append({"reason": str(reason), **fields})

    @property
    def last_diagnostics(self) -> list[dict[str, Any]]:
        """The :meth:`diagnose` records of the latest call (empty before the first)."""
        return list(self.__dict__.get("_diagnostics", ()))

    # -- checks -----------------------------------------------------------------------------

    @classmethod
    def check_inputs(cls, frame: Frame, models: Models, upstream: Sequence[Any] = ()) -> None:
        """Raise InputError when ``frame``/``models``/``upstream`` do not meet ``requires``."""
        if not isinstance(frame, Frame):
            raise InputError(f"{cls.__name__}: frame: expected a posekit Frame, got {type(frame).__name__}")
        _check_frame(cls.__name__, frame, cls.requires)
        _check_models(cls.__name__, models, cls.requires)
        _check_upstream(cls.__name__, frame, models, upstream, cls.requires, cls.consumes)

    @classmethod
    def check_outputs(cls, result: Any) -> list[Any]:
        """Raise PluginError unless ``result`` is a list of the produced type."""
        want = {"detections": Detection, "poses": PoseHypothesis, "grasps": Grasp}[cls.produces]
        if not isinstance(result, list):
            raise PluginError(
                f"{cls.__name__}.{cls._call_name} returned {type(result).__name__}, expected list[{want.__name__}]"
            )
        for i, item in enumerate(result):
            if not isinstance(item, want):
                raise PluginError(
                    f"{cls.__name__}.{cls._call_name} returned {type(item).__name__} at index {i}, "
                    f"expected {want.__name__}"
                )
        return result

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        name = cls._call_name
        impl = cls.__dict__.get(name)
        if impl is None or getattr(impl, "_posekit_checked", False):
            return
        upstream_arg = {
            "detect": "detections",  # a prompted detector's; none for the others
            "estimate": "detections",
            "refine": "hypotheses",
            "plan": "poses",
            "select": None,
        }.get(name)
        setattr(cls, name, _checked(impl, upstream_arg))

    def describe(self) -> dict[str, Any]:
        """Effective params as a JSON-serialisable dict."""
        return self.params.model_dump(mode="json")

    def warm_up(self, models: Models) -> None:
        """Do now what the first frame would otherwise pay for: load libraries and models, fill
        per-model caches. Workers call it before their first frame, so that frame times are the
        method's own; robot code may call it after loading the pipeline. The default does nothing.
        """


def _check_frame(name: str, frame: Frame, need: frozenset[str]) -> None:
    """The frame's rgb, depth, extrinsics and ground truth, as far as ``need`` asks for them."""
    fid = frame.frame_id
    if "rgb" in need and frame.rgb is None:
        raise InputError(f"{name}: frame {fid}: rgb: this method needs an RGB image, got None")
    if "depth" in need:
        if frame.depth is None:
            raise InputError(f"{name}: frame {fid}: depth: this method needs depth, got None")
        if not frame.has_valid_depth:
            raise InputError(f"{name}: frame {fid}: depth: no valid pixel (all zero, NaN or inf)")
    if "extrinsics" in need and frame.base_from_cam is None:
        raise InputError(f"{name}: frame {fid}: base_from_cam: this method needs extrinsics")
    if "gt" in need and frame.gt is None:
        raise InputError(f"{name}: frame {fid}: gt: this oracle needs ground truth, got None")


def _check_models(name: str, models: Models, need: frozenset[str]) -> None:
    """The models' types, and their meshes and keypoint annotations when ``need`` asks for them."""
    if "mesh" in need and not models:
        raise InputError(f"{name}: models: this method needs object models, got none")
    for model_id, model in models.items():
        if not isinstance(model, ObjectModel):
            raise InputError(f"{name}: models[{model_id}]: expected ObjectModel, got {model!r}")
    if "keypoints" in need:
        missing = [m.obj_id for m in models.values() if "keypoints" not in m.annotations]
        if missing:
            raise InputError(
                f"{name}: models {missing}: annotations.keypoints: this method needs "
                "keypoints in models_info (key 'posekit')"
            )


def _check_upstream(
    name: str, frame: Frame, models: Models, upstream: Sequence[Any], need: frozenset[str], consumes: str | None
) -> None:
    """Each upstream item's type, model, mask and mask shape."""
    want_type = {"detections": Detection, "poses": PoseHypothesis}.get(consumes or "")
    for i, item in enumerate(upstream):
        if want_type is not None and not isinstance(item, want_type):
            raise InputError(f"{name}: input {i}: expected {want_type.__name__}, got {type(item).__name__}")
        obj_id = getattr(item, "obj_id", None)
        if "mesh" in need and obj_id is not None and obj_id not in models:
            raise InputError(f"{name}: input {i}: obj_id {obj_id} has no model (models: {sorted(models)})")
        if "mask" in need and isinstance(item, Detection) and item.mask is None:
            raise InputError(f"{name}: input {i}: mask: this method needs detection masks")
        mask = getattr(item, "mask", None)
        if mask is not None and mask.shape != frame.shape:
            raise InputError(f"{name}: input {i}: mask shape {mask.shape} does not match frame {frame.shape}")


def _checked(impl: Callable[..., Any], upstream_arg: str | None) -> Callable[..., Any]:
    @functools.wraps(impl)
    def wrapper(self: Stage, *args: Any, **kwargs: Any) -> list[Any]:
        if args:
            raise TypeError(f"{type(self).__name__}.{impl.__name__} takes keyword arguments only")
        frame = kwargs.get("frame")
        models = kwargs.get("models") or {}
        if upstream_arg is None:  # selector: a list of lists
            upstream = [item for group in kwargs.get("inputs", []) for item in group]
        else:
            upstream = list(kwargs.get(upstream_arg) or [])
        self.check_inputs(frame, models, upstream)  # type: ignore[arg-type]
        self.__dict__["_diagnostics"] = []
        return type(self).check_outputs(impl(self, **kwargs))

    wrapper._posekit_checked = True  # type: ignore[attr-defined]
    return wrapper


class Detector(Stage):
    """Finds object instances in a frame: ``detect(frame=, models=) -> list[Detection]``.

    A *prompted* detector (a segmenter prompted by boxes, such as ``detectors.sam_onnx``) sets
    ``consumes = "detections"``: its pipeline node takes inputs, and it is called as
    ``detect(frame=, models=, detections=)`` with the upstream detections.
    """

    kind = "detector"
    produces = "detections"
    consumes: ClassVar[str | None] = None
    _call_name = "detect"

    def detect(self, *, frame: Frame, models: Models) -> list[Detection]:
        raise NotImplementedError


class Estimator(Stage):
    """Initial 6-DoF poses from detections: ``estimate(frame=, detections=, models=)``."""

    kind = "estimator"
    produces = "poses"
    consumes = "detections"
    _call_name = "estimate"

    def estimate(self, *, frame: Frame, detections: list[Detection], models: Models) -> list[PoseHypothesis]:
        raise NotImplementedError


class Refiner(Stage):
    """Improves pose hypotheses: ``refine(frame=, hypotheses=, models=)``."""

    kind = "refiner"
    produces = "poses"
    consumes = "poses"
    _call_name = "refine"

    def refine(self, *, frame: Frame, hypotheses: list[PoseHypothesis], models: Models) -> list[PoseHypothesis]:
        raise NotImplementedError


class ReachSettings(BaseModel):
    """Where the robot is and which way is down, for a grasper's reachability check (a Params mixin)."""

    gravity_cam: tuple[float, float, float] = Field(
        (0.0, 1.0, 0.0), description="gravity in the camera frame when the frame has no base_from_cam"
    )
    robot_cam: tuple[float, float, float] | None = Field(
        None, description="robot base position in the camera frame, m (None: from base_from_cam, else the camera)"
    )
    reach_radius_m: float = Field(1.0, gt=0, description="workspace sphere radius around the robot base, m")


class Grasper(Stage):
    """Plans grasps on estimated poses: ``plan(frame=, poses=, models=) -> list[Grasp]``."""

    kind = "grasper"
    produces = "grasps"
    consumes = "poses"
    _call_name = "plan"

    def plan(self, *, frame: Frame, poses: list[PoseHypothesis], models: Models) -> list[Grasp]:
        raise NotImplementedError

    @staticmethod
    def reachability(
        frame: Frame, position_cam: np.ndarray, approaches_cam: np.ndarray, in_workspace: bool
    ) -> np.ndarray:
        """(K,) in [0, 1] for K approaches (K, 3) at one position (3,), camera frame: a plugin's
        ``posekit_grasp_reachability`` answer, else 1 where ``in_workspace`` (the grasper's own test)."""
        from posekit.registry import get_registry

        answer = get_registry().hook.posekit_grasp_reachability(
            frame=frame, position_cam=position_cam, approaches_cam=approaches_cam
        )
        if answer is not None:
            return np.clip(np.asarray(answer, dtype=float).reshape(len(approaches_cam)), 0.0, 1.0)
        return np.full(len(approaches_cam), 1.0 if in_workspace else 0.0)


class Selector(Stage):
    """Fan-in: merges the outputs of several nodes of one type: ``select(frame=, inputs=, models=)``.

    ``produces`` and ``consumes`` are those of its inputs and are set by the runner.
    """

    kind = "selector"
    produces = "any"
    consumes = "any"
    _call_name = "select"

    def select(self, *, frame: Frame, inputs: list[list[Any]], models: Models) -> list[Any]:
        raise NotImplementedError

    @classmethod
    def check_outputs(cls, result: Any) -> list[Any]:
        if not isinstance(result, list):
            raise PluginError(f"{cls.__name__}.select returned {type(result).__name__}, expected a list")
        return result


STAGE_KINDS: dict[str, type[Stage]] = {
    "detector": Detector,
    "estimator": Estimator,
    "refiner": Refiner,
    "grasper": Grasper,
    "selector": Selector,
}
