"""The DAG runner: one validated pipeline, run frame by frame.

For each frame the nodes run in topological order. Every node is timed. A node that raises
records the error for that frame; its downstream nodes are skipped with that reason, and the
next frame runs as usual. Observers hear about every node and frame through the pluggy hooks
``posekit_stage_finished`` and ``posekit_frame_finished``.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posekit.config import PipelineSpec, validate_pipeline
from posekit.errors import PosekitError
from posekit.lazy import open3d
from posekit.lazy import warm as warm_deferred_imports
from posekit.registry import Registry, get_registry
from posekit.stages import Models, Selector, Stage
from posekit.types import Detection, Frame, FrameId, Grasp, PoseHypothesis

__all__ = ["FrameResult", "Pipeline", "load_pipeline"]


@dataclass
class FrameResult:
    """What a pipeline produced for one frame.

    Attributes:
        frame_id: the frame.
        pipeline: pipeline name.
        detections, poses, grasps: the pipeline's outputs (see ``outputs:`` in the YAML).
        node_seconds: wall time of each node that ran.
        errors: node -> error message, for nodes that failed, were skipped or timed out.
        node_outputs: every node's output list (None for nodes that did not finish).
        seconds: wall time of the whole frame.
        diagnostics: node -> what the node recorded leaving out (:meth:`Stage.diagnose`), for the
            nodes that recorded something.
    """

    frame_id: FrameId
    pipeline: str
    detections: list[Detection] = field(default_factory=list)
    poses: list[PoseHypothesis] = field(default_factory=list)
    grasps: list[Grasp] = field(default_factory=list)
    node_seconds: dict[str, float] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    node_outputs: dict[str, list[Any] | None] = field(default_factory=dict)
    seconds: float = 0.0
    base_from_cam: np.ndarray | None = None
    diagnostics: dict[str, list[dict[str, Any]]] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.errors

    def to_record(self) -> dict[str, Any]:
        """One ``predictions.jsonl`` record (JSON-serialisable)."""
        return {
            "scene_id": self.frame_id.scene_id,
            "im_id": self.frame_id.im_id,
            "pipeline": self.pipeline,
            "detections": [d.to_dict() for d in self.detections],
            "poses": [self._pose_dict(p) for p in self.poses],
            "grasps": [g.to_dict() for g in self.grasps],
            "node_seconds": {k: round(v, 6) for k, v in self.node_seconds.items()},
            "seconds": round(self.seconds, 6),
            "errors": dict(self.errors),
            "diagnostics": {k: list(v) for k, v in self.diagnostics.items()},
        }

    def _pose_dict(self, pose: PoseHypothesis) -> dict[str, Any]:
        """The pose's dict, with ``base_from_obj`` when the frame had extrinsics."""
        out = pose.to_dict()
        if self.base_from_cam is not None:
            out["base_from_obj"] = (np.asarray(self.base_from_cam) @ pose.cam_from_obj).tolist()
        return out


class Pipeline:
    """A validated, built pipeline; call it on a frame: ``result = pipe(frame, models)``."""

    def __init__(self, spec: PipelineSpec, registry: Registry) -> None:
        self.spec = spec
        self.registry = registry
        config = spec.config
        self.nodes: dict[str, Stage] = {}
        for node_name in spec.order:
            node = config.nodes[node_name]
            seed = config.seed if node.seed is None else node.seed
            try:
                self.nodes[node_name] = spec.classes[node_name](node.params, seed=seed)
            except PosekitError as err:
                err.args = (f"{spec.file}: {node_name}: {err}",)
                raise

    @property
    def name(self) -> str:
        return self.spec.name

    def effective_config(self) -> dict[str, Any]:
        """The config as run: every node's params with defaults filled in, plus provenance."""
        config = self.spec.config
        nodes = {}
        for node_name in self.spec.order:
            node = config.nodes[node_name]
            info = self.registry.get(node.uses)
            nodes[node_name] = {
                "uses": node.uses,
                "inputs": list(node.inputs),
                "params": self.nodes[node_name].describe(),
                "seed": config.seed if node.seed is None else node.seed,
                "distribution": info.distribution,
            }
        return {
            "name": config.name,
            "description": config.description,
            "paper": config.paper,
            "seed": config.seed,
            "frame_timeout_s": config.frame_timeout_s,
            "source": self.spec.file,
            "order": list(self.spec.order),
            "outputs": dict(self.spec.outputs),
            "nodes": nodes,
        }

    def warm_up(self, models: Models) -> dict[str, str]:
        """Load now what the first frame would: the deferred libraries (``posekit.lazy``: cv2, scipy,
        trimesh; open3d) and each node's :meth:`Stage.warm_up`. Returns ``{node: error}`` for the
        nodes whose warm-up failed; their first frame reports the same failure where it belongs.
        """
        warm_deferred_imports()
        open3d()
        failed = {}
        for node_name, stage in self.nodes.items():
            try:
                stage.warm_up(models)
            except Exception as err:  # the frame that needs it fails with the node's name
                failed[node_name] = _format_error(err)
        return failed

    def __call__(self, frame: Frame, models: Models) -> FrameResult:
        """Run every node on ``frame``; never raises for a node's failure."""
        warm_deferred_imports()  # posekit.lazy: loaded before any node, and never by two threads at once
        result = FrameResult(frame_id=frame.frame_id, pipeline=self.name, base_from_cam=frame.base_from_cam)
        hook = self.registry.hook
        frame_no_gt = frame.without_gt()
        start = time.perf_counter()
        for node_name in self.spec.order:
            node_cfg = self.spec.config.nodes[node_name]
            failed = [u for u in node_cfg.inputs if result.node_outputs.get(u) is None]
            if failed:
                reason = f"skipped: upstream node {failed[0]!r} did not finish"
                result.errors[node_name] = reason
                result.node_outputs[node_name] = None
                continue
            stage = self.nodes[node_name]
            stage_frame = frame if "gt" in stage.requires else frame_no_gt
            upstream = [result.node_outputs[u] or [] for u in node_cfg.inputs]
            hook.posekit_stage_started(pipeline=self.name, node=node_name, frame_id=frame.frame_id)
            t0 = time.perf_counter()
            error = None
            try:
                outputs = _call_stage(stage, stage_frame, upstream, models)
                if isinstance(stage, Selector):
                    _check_selector_output(node_name, outputs, self.spec.produces.get(node_name))
            except (Exception, SystemExit) as err:  # fault isolation (a plugin's sys.exit too): record, go on
                outputs = None
                error = _format_error(err)
            seconds = time.perf_counter() - t0
            result.node_seconds[node_name] = seconds
            result.node_outputs[node_name] = outputs
            notes = stage.last_diagnostics
            if notes:
                result.diagnostics[node_name] = notes
            if error is not None:
                result.errors[node_name] = error
            hook.posekit_stage_finished(
                pipeline=self.name, node=node_name, frame_id=frame.frame_id, seconds=seconds, error=error
            )
        result.seconds = time.perf_counter() - start
        for kind in ("detections", "poses", "grasps"):
            node_name = self.spec.outputs.get(kind)
            if node_name is not None:
                setattr(result, kind, list(result.node_outputs.get(node_name) or []))
        hook.posekit_frame_finished(pipeline=self.name, frame_id=frame.frame_id, result=result)
        return result

    def run(self, frames: Iterable[Frame], models: Models) -> Iterator[FrameResult]:
        """Run frame after frame (in this process, without a time limit)."""
        for frame in frames:
            yield self(frame, models)


def _call_stage(stage: Stage, frame: Frame, upstream: list[list[Any]], models: Models) -> list[Any]:
    kind = stage.kind
    if kind == "selector":
        return stage.select(frame=frame, inputs=upstream, models=models)  # type: ignore[attr-defined]
    merged = [item for group in upstream for item in group]  # fan-in: concatenation
    if kind == "detector":
        if stage.consumes == "detections":  # a prompted detector (a segmenter fed with boxes)
            return stage.detect(frame=frame, models=models, detections=merged)  # type: ignore[attr-defined]
        return stage.detect(frame=frame, models=models)  # type: ignore[attr-defined]
    if kind == "estimator":
        return stage.estimate(frame=frame, detections=merged, models=models)  # type: ignore[attr-defined]
    if kind == "refiner":
        return stage.refine(frame=frame, hypotheses=merged, models=models)  # type: ignore[attr-defined]
    if kind == "grasper":
        return stage.plan(frame=frame, poses=merged, models=models)  # type: ignore[attr-defined]
    raise AssertionError(f"unknown stage kind {kind}")


_KIND_TYPES = {"detections": Detection, "poses": PoseHypothesis, "grasps": Grasp}


def _check_selector_output(node: str, outputs: list[Any], kind: str | None) -> None:
    want = _KIND_TYPES.get(kind or "")
    bad = [type(o).__name__ for o in outputs if want is not None and not isinstance(o, want)]
    if bad:
        raise TypeError(f"selector {node} returned {bad[0]} among {kind}")


def _format_error(err: BaseException) -> str:
    text = f"{type(err).__name__}: {err}"
    if not isinstance(err, PosekitError):  # an unexpected bug: keep where it happened
        tb = traceback.extract_tb(err.__traceback__)
        if tb:
            last = tb[-1]
            text += f" (at {Path(last.filename).name}:{last.lineno} in {last.name})"
    return text


def load_pipeline(source: str | Path | Mapping[str, Any], *, registry: Registry | None = None) -> Pipeline:
    """Validate and build a pipeline from a YAML path (or a parsed mapping).

    Raises:
        ConfigError: listing every problem as ``file: node: field: message``.
    """
    registry = registry or get_registry()
    spec = validate_pipeline(dict(source) if isinstance(source, Mapping) else source, registry)
    return Pipeline(spec, registry)
