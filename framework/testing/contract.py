"""The contract checks every posekit method must pass (:func:`check_contract`).

1. **params**: every ``Params`` field has a description, the defaults build and round-trip, an
   unknown key is a :class:`ConfigError` naming it, and the schema is JSON;
2. **types**: a list of what the stage produces, naming only objects that exist;
3. **bad input**: :class:`InputError` for frames that miss what ``requires`` declares (all-zero
   or missing depth, missing RGB, ground truth or extrinsics) and for unknown objects;
4. **undeclared inputs**: with each input it does not declare absent ("rgb", "depth",
   "extrinsics" set to None; "mesh": mesh arrays that raise on any use, caught even when the
   method swallows the error, and no models at all unless it declares "keypoints"; "keypoints":
   no keypoint annotations; "mask": unmasked upstream detections; "gt": always hidden), the
   method still runs, though it may return fewer results;
5. **determinism**: two instances with one seed, and one instance called twice, agree.

A method that needs another scene than :func:`~posekit.testing.scenes.default_scene` names one
of :mod:`posekit.testing.scenes` in its ``contract_scene()``, and sets ``contract_params``.
"""

from __future__ import annotations

import copy
import json
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from pydantic import BaseModel

from posekit.errors import ConfigError, InputError
from posekit.stages import Stage
from posekit.testing.scenes import ContractScene, default_scene
from posekit.types import Detection, Frame, Grasp, ObjectModel, PoseHypothesis

__all__ = ["ContractReport", "check_contract", "undocumented_params"]


@dataclass
class ContractReport:
    """Which checks ran (for the record; a failure raises AssertionError)."""

    method: str
    checks: list[str] = field(default_factory=list)
    outputs: int = 0


def _resolve(method: str | type[Stage], registry: Any) -> tuple[str, type[Stage]]:
    if isinstance(method, str):
        from posekit.registry import get_registry

        return method, (registry or get_registry()).get(method).load()
    return f"{method.__module__}.{method.__qualname__}", method


def _call(
    stage: Stage, scene: ContractScene, frame: Frame | Any = None, upstream: list[Any] | None = None
) -> list[Any]:
    frame = scene.frame if frame is None else frame
    if isinstance(frame, Frame) and "gt" not in stage.requires:
        frame = frame.without_gt()
    models = scene.models
    kind = stage.kind
    if kind == "detector" and stage.consumes == "detections":  # prompted by upstream boxes
        dets = scene.detections if upstream is None else upstream
        return stage.detect(frame=frame, models=models, detections=dets)  # type: ignore[attr-defined]
    if kind == "detector":
        return stage.detect(frame=frame, models=models)  # type: ignore[attr-defined]
    if kind == "estimator":
        dets = scene.detections if upstream is None else upstream
        return stage.estimate(frame=frame, detections=dets, models=models)  # type: ignore[attr-defined]
    if kind == "refiner":
        hyps = scene.hypotheses if upstream is None else upstream
        return stage.refine(frame=frame, hypotheses=hyps, models=models)  # type: ignore[attr-defined]
    if kind == "grasper":
        poses = scene.poses if upstream is None else upstream
        return stage.plan(frame=frame, poses=poses, models=models)  # type: ignore[attr-defined]
    if kind == "selector":
        groups = [scene.hypotheses, scene.poses] if upstream is None else [upstream]
        return stage.select(frame=frame, inputs=groups, models=models)  # type: ignore[attr-defined]
    raise AssertionError(f"unknown stage kind {kind!r}")


def _canonical(outputs: list[Any]) -> str:
    return json.dumps([o.to_dict() for o in outputs], sort_keys=True, default=str)


def _unknown_object_input(stage: Stage, scene: ContractScene) -> list[Any] | None:
    if stage.kind == "estimator" and scene.detections:
        return [replace(scene.detections[0], obj_id=999)]
    if stage.kind in ("refiner", "grasper") and (scene.hypotheses or scene.poses):
        src = (scene.hypotheses or scene.poses)[0]
        return [replace(src, obj_id=999)]
    return None


def _nested_models(annotation: Any) -> Iterator[type[BaseModel]]:
    """The pydantic models inside a field's annotation (``Sub``, ``Sub | None``, ``list[Sub]``, ...)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        yield annotation
    for arg in typing.get_args(annotation):
        yield from _nested_models(arg)


def undocumented_params(params_cls: type[BaseModel], prefix: str = "") -> list[str]:
    """Dotted names of the fields of ``params_cls`` (and of its nested models) without a description."""
    missing: list[str] = []
    for name, info in params_cls.model_fields.items():
        if not (info.description or "").strip():
            missing.append(prefix + name)
        for sub in _nested_models(info.annotation):
            if sub is not params_cls:
                missing.extend(undocumented_params(sub, f"{prefix}{name}."))
    return missing


class _AbsentReadError(Exception):
    """A method used an input that the contract made absent because it is not in ``requires``."""


class _Absent:
    """Stands in for an undeclared input that cannot be None (a model's mesh arrays).

    Any use (attribute, index, len, iteration, numpy conversion, arithmetic, comparison) raises,
    and is logged so that a read is caught even when the method swallows the error.
    """

    __slots__ = ("_log", "_what")
    __array_ufunc__ = None  # numpy defers to the reflected operators below

    def __init__(self, what: str, log: list[str]) -> None:
        self._what = what
        self._log = log

    def _read(self, *_args: Any, **_kwargs: Any) -> Any:
        self._log.append(self._what)
        raise _AbsentReadError(f"{self._what} is absent (not declared in requires)")

    def __getattr__(self, name: str) -> Any:
        return self._read()

    def __repr__(self) -> str:
        return f"<absent {self._what}>"


# Special methods are looked up on the type, past __getattr__: each one is set explicitly.
for _op in (
    "getitem len iter contains array bool float int index hash eq ne lt le gt ge neg pos abs "
    "add radd sub rsub mul rmul truediv rtruediv floordiv rfloordiv pow rpow matmul rmatmul"
).split():
    setattr(_Absent, f"__{_op}__", _Absent._read)

_MESH_FIELDS = ("vertices", "faces", "vertex_normals", "vertex_colors", "uv", "texture")


def _without_mesh(model: ObjectModel, log: list[str]) -> ObjectModel:
    """A copy of ``model`` whose mesh arrays are absent; its models_info data (diameter, box, ...) stay."""
    out = copy.copy(model)
    for attr in _MESH_FIELDS:
        if getattr(model, attr) is not None:
            object.__setattr__(out, attr, _Absent(f"models[{model.obj_id}].{attr}", log))
    return out


def _unmasked(item: Any) -> Any:
    if isinstance(item, Detection):
        return item if item.mask is None else replace(item, mask=None)
    if isinstance(item, PoseHypothesis) and item.detection is not None and item.detection.mask is not None:
        return replace(item, detection=replace(item.detection, mask=None))
    return item


@dataclass
class _AbsentCase:
    requirement: str  # the undeclared requirement, e.g. "rgb"
    reads: str  # what a failing method read, for messages: "frame.rgb"
    absent: str  # how it was made absent: "frame.rgb = None"
    scene: ContractScene
    log: list[str] = field(default_factory=list)  # reads of _Absent stand-ins


def _absent_cases(requires: frozenset[str], consumes: str | None, scene: ContractScene) -> list[_AbsentCase]:
    """One scene per undeclared input that ``scene`` has, with that input absent."""
    cases: list[_AbsentCase] = []
    frame = scene.frame
    # A Frame needs an image, so rgb and depth are each dropped only while the other is there.
    droppable = {"rgb": frame.depth is not None, "depth": frame.rgb is not None, "base_from_cam": True}
    for req, attr in (("rgb", "rgb"), ("depth", "depth"), ("extrinsics", "base_from_cam")):
        if req not in requires and getattr(frame, attr) is not None and droppable[attr]:
            bare = replace(scene, frame=replace(frame, **{attr: None}))
            cases.append(_AbsentCase(req, f"frame.{attr}", f"frame.{attr} = None", bare))
    if "mesh" not in requires and scene.models:
        case = _AbsentCase("mesh", "the models' meshes", "models without meshes", scene)
        case.scene = replace(scene, models={k: _without_mesh(m, case.log) for k, m in scene.models.items()})
        cases.append(case)
        if "keypoints" not in requires:
            cases.append(_AbsentCase("mesh", "models", "no models (models = {})", replace(scene, models={})))
    if "keypoints" not in requires and any("keypoints" in m.annotations for m in scene.models.values()):
        models = {
            k: replace(m, annotations={a: v for a, v in m.annotations.items() if a != "keypoints"})
            for k, m in scene.models.items()
        }
        kps = "annotations['keypoints']"
        cases.append(_AbsentCase("keypoints", f"models' {kps}", f"models without {kps}", replace(scene, models=models)))
    upstream = [*scene.detections, *scene.hypotheses, *scene.poses]
    if "mask" not in requires and consumes is not None and any(_unmasked(item) is not item for item in upstream):
        unmasked = replace(
            scene,
            detections=[_unmasked(d) for d in scene.detections],
            hypotheses=[_unmasked(h) for h in scene.hypotheses],
            poses=[_unmasked(p) for p in scene.poses],
        )
        cases.append(_AbsentCase("mask", "detection masks", "upstream detections without masks", unmasked))
    return cases


def check_contract(
    method: str | type[Stage],
    *,
    params: Mapping[str, Any] | None = None,
    scene: ContractScene | None = None,
    seed: int = 0,
    registry: Any = None,
) -> ContractReport:
    """Run the contract checks on a method class or registry name; AssertionError on failure."""
    name, cls = _resolve(method, registry)
    if params is None:
        params = getattr(cls, "contract_params", None) or {}
    if scene is None:
        factory = getattr(cls, "contract_scene", None)
        scene = factory() if factory is not None else default_scene()
    report = ContractReport(method=name)
    stage = _check_params(name, cls, params, seed)
    report.checks.append("params")
    outputs = _check_types(name, cls, stage, scene)
    report.outputs = len(outputs)
    report.checks.append("types")
    n_bad = _check_bad_input(name, cls, stage, scene)
    report.checks.append(f"bad input ({n_bad} cases)")
    n_absent = _check_absent_inputs(name, cls, params, seed, scene)
    report.checks.append(f"undeclared inputs absent ({n_absent} cases)")
    _check_determinism(name, cls, params, seed, scene, stage, outputs)
    report.checks.append("determinism")
    return report


def _check_params(name: str, cls: type[Stage], params: Mapping[str, Any], seed: int) -> Stage:
    """Check 1 (built first: that also resolves the annotations of nested models); the stage built with ``params``."""
    defaults = cls.Params()
    undocumented = undocumented_params(cls.Params)
    assert not undocumented, (
        f"{name}: Params field(s) without a description: {', '.join(undocumented)} "
        "(give each one Field(..., description=...))"
    )
    json.dumps(cls.Params.model_json_schema())
    assert cls.Params.model_validate(defaults.model_dump()) == defaults, f"{name}: Params defaults do not round-trip"
    try:
        cls({**params, "__contract_unknown_key__": 1}, seed=seed)
    except ConfigError as err:
        assert "__contract_unknown_key__" in str(err), f"{name}: unknown-key error does not name the key: {err}"
    else:
        raise AssertionError(f"{name}: Params accepted an unknown key (it must forbid extra keys)")
    return cls(params, seed=seed)


def _check_types(name: str, cls: type[Stage], stage: Stage, scene: ContractScene) -> list[Any]:
    """Check 2: the outputs are a list of the stage's product, naming only known objects; the outputs."""
    produced = {"detections": Detection, "poses": PoseHypothesis, "grasps": Grasp}
    outputs = _call(stage, scene)
    assert isinstance(outputs, list), f"{name}: returned {type(outputs).__name__}, expected a list"
    want = produced.get(cls.produces)
    if want is None:  # a selector returns what it was given
        want = PoseHypothesis
    for item in outputs:
        assert isinstance(item, want), f"{name}: returned {type(item).__name__}, expected {want.__name__}"
        obj_id = getattr(item, "obj_id", None)
        if obj_id is not None and "mesh" in cls.requires:
            assert obj_id in scene.models, f"{name}: output names obj_id {obj_id}, which has no model"
    return outputs


def _bad_input_cases(cls: type[Stage], stage: Stage, scene: ContractScene) -> list[tuple[str, Any, list[Any] | None]]:
    """(label, frame, upstream or None) of each input that must raise InputError."""
    cases: list[tuple[str, Any, list[Any] | None]] = [("not a Frame", "not a frame", None)]
    frame = scene.frame
    if "depth" in cls.requires:
        cases.append(("all-zero depth", replace(frame, depth=np.zeros_like(frame.depth)), None))
        if frame.rgb is not None:
            cases.append(("no depth", replace(frame, depth=None), None))
    if "rgb" in cls.requires and frame.depth is not None:
        cases.append(("no rgb", replace(frame, rgb=None), None))
    if "gt" in cls.requires:
        cases.append(("no ground truth", frame.without_gt(), None))
    if "extrinsics" in cls.requires:
        cases.append(("no extrinsics", replace(frame, base_from_cam=None), None))
    if "mesh" in cls.requires:
        unknown = _unknown_object_input(stage, scene)
        if unknown is not None:
            cases.append(("unknown obj_id", frame, unknown))
    return cases


def _check_bad_input(name: str, cls: type[Stage], stage: Stage, scene: ContractScene) -> int:
    """Check 3: each bad input raises InputError; the number of cases."""
    cases = _bad_input_cases(cls, stage, scene)
    for label, bad_frame, upstream in cases:
        try:
            _call(stage, scene, frame=bad_frame, upstream=upstream)
        except InputError:
            continue
        raise AssertionError(f"{name}: {label}: expected InputError, got a result")
    return len(cases)


def _check_absent_inputs(
    name: str, cls: type[Stage], params: Mapping[str, Any], seed: int, scene: ContractScene
) -> int:
    """Check 4: undeclared inputs absent, a fresh instance each so that no cache hides a read; the number of cases."""
    cases = _absent_cases(frozenset(cls.requires), cls.consumes, scene)
    for case in cases:
        try:
            _call(cls(params, seed=seed), case.scene)
        except Exception as err:
            reads = case.log[0] if case.log else case.reads
            raise AssertionError(
                f"{name}: reads {reads} without declaring {case.requirement!r} in requires: "
                f"with {case.absent} it raised {type(err).__name__}: {err}"
            ) from err
        if case.log:
            raise AssertionError(
                f"{name}: reads {case.log[0]} without declaring {case.requirement!r} in requires "
                f"(with {case.absent} that read raised, and the method caught it)"
            )
    return len(cases)


def _check_determinism(
    name: str,
    cls: type[Stage],
    params: Mapping[str, Any],
    seed: int,
    scene: ContractScene,
    stage: Stage,
    outputs: list[Any],
) -> None:
    """Check 5: a second instance with the same seed, and a second call of ``stage``, reproduce ``outputs``."""
    again = cls(params, seed=seed)
    first, second, repeat = _canonical(outputs), _canonical(_call(again, scene)), _canonical(_call(stage, scene))
    assert first == second, f"{name}: two instances with seed {seed} gave different outputs"
    assert first == repeat, f"{name}: the same instance gave different outputs on a second call"
