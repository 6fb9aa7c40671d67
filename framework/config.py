"""Pipeline YAML schema and whole-graph validation.

A pipeline names its nodes, the method each uses, its params and its inputs::

    name: paper000_fibonacci_icp
    nodes:
      detect: {uses: detectors.depth_clusters}
      init:   {uses: estimators.bbox_center, inputs: [detect]}
      refine: {uses: refiners.multistart_icp, inputs: [init], params: {n: 24}}

:func:`check_pipeline` finds every problem at once (YAML syntax with its line, unknown keys,
unknown methods with close names, params, unknown inputs, cycles and edge types) and reports
each as a :class:`ConfigError` reading ``file: node: field: message``. YAML is read with
``yaml.safe_load`` only: a ``!!python/...`` tag is an error and is never executed.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from posekit.errors import ConfigError, PluginError
from posekit.registry import Registry
from posekit.stages import Stage, format_validation_error

__all__ = [
    "NodeConfig",
    "OutputsConfig",
    "PipelineConfig",
    "PipelineSpec",
    "check_pipeline",
    "read_yaml",
    "validate_pipeline",
]

PIPELINE_NODE = "pipeline"  # the "node" part of messages about top-level fields


class NodeConfig(BaseModel):
    """One node: the method it uses, its params and the nodes whose outputs it consumes."""

    model_config = ConfigDict(extra="forbid")

    uses: str = Field(description="registry name, e.g. refiners.projective_icp")
    inputs: list[str] = Field(default_factory=list, description="upstream node names")
    params: dict[str, Any] = Field(default_factory=dict, description="the method's Params")
    seed: int | None = Field(default=None, description="overrides the pipeline seed for this node")


class OutputsConfig(BaseModel):
    """Which nodes give the pipeline's detections, poses and grasps (inferred when unique)."""

    model_config = ConfigDict(extra="forbid")

    detections: str | None = None
    poses: str | None = None
    grasps: str | None = None


class PipelineConfig(BaseModel):
    """The top level of a pipeline YAML."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", description="pipeline name, as its file")
    description: str = ""
    paper: str | None = None
    seed: int = 0
    frame_timeout_s: float | None = Field(default=None, gt=0, description="per-frame limit in workers")
    nodes: dict[str, NodeConfig] = Field(min_length=1)
    outputs: OutputsConfig = Field(default_factory=OutputsConfig)


@dataclass
class PipelineSpec:
    """A validated pipeline: config, topological order and each node's class and types."""

    config: PipelineConfig
    file: str
    order: list[str]
    classes: dict[str, type[Stage]]
    produces: dict[str, str]
    outputs: dict[str, str | None]
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.config.name


def read_yaml(path: str | Path) -> Any:
    """``yaml.safe_load`` a file; ConfigError with the line number on a syntax error."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read: {err.strerror}", file=file) from err
    return parse_yaml(text, file=file)


def parse_yaml(text: str, *, file: str = "<string>") -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "yaml"
        problem = err.problem or str(err)
        if "python/" in str(err):
            problem = f"{problem} (python tags are not allowed; pipelines are read with yaml.safe_load)"
        raise ConfigError(f"invalid YAML: {problem}", file=file, node=where) from err
    except yaml.YAMLError as err:
        raise ConfigError(f"invalid YAML: {err}", file=file) from err


def _suggest(name: str, options: list[str]) -> str:
    close = difflib.get_close_matches(name, options, n=3, cutoff=0.5)
    return f"; did you mean {', '.join(close)}?" if close else f"; known: {', '.join(options) or 'none'}"


class _Problems:
    """Collects the :class:`ConfigError` s of one pipeline file, in the order they are found."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.items: list[ConfigError] = []

    def __call__(self, message: str, node: str = PIPELINE_NODE, fld: str | None = None) -> None:
        self.items.append(ConfigError(message, file=self.file, node=node, field=fld))


def _check_nodes(raw_nodes: Any, err: _Problems) -> dict[str, NodeConfig]:
    """Each node's structure, one at a time, so that one bad node does not hide the others."""
    nodes: dict[str, NodeConfig] = {}
    if not isinstance(raw_nodes, dict):
        return nodes
    for node_name, raw in raw_nodes.items():
        node_name = str(node_name)
        if not isinstance(raw, dict):
            err(f"a node must be a mapping with 'uses', got {raw!r}", node_name, "uses")
            continue
        try:
            nodes[node_name] = NodeConfig.model_validate(raw)
        except ValidationError as verr:
            for loc, msg, unknown in format_validation_error(verr):
                if unknown:
                    msg = f"unknown key {loc!r} (allowed: {', '.join(NodeConfig.model_fields)})"
                err(msg, node_name, loc)
    return nodes


def _check_top(data: dict[str, Any], nodes: dict[str, NodeConfig], err: _Problems) -> PipelineConfig | None:
    """The top-level fields (node problems are already reported per node)."""
    raw_nodes = data.get("nodes")
    top = {k: v for k, v in data.items() if k != "nodes"}
    if "nodes" in data:
        top["nodes"] = {n: c.model_dump() for n, c in nodes.items()} if isinstance(raw_nodes, dict) else raw_nodes
    try:
        return PipelineConfig.model_validate(top)
    except ValidationError as verr:
        for loc, msg, unknown in format_validation_error(verr):
            if loc.startswith("nodes.") and isinstance(raw_nodes, dict):
                continue  # already reported per node
            if unknown:
                msg = f"unknown key {loc!r} (allowed: {', '.join(PipelineConfig.model_fields)})"
            err(msg, PIPELINE_NODE, loc)
    return None


def _check_params(node_name: str, node: NodeConfig, cls: type[Stage], err: _Problems) -> None:
    try:
        cls.Params.model_validate(node.params)
    except ValidationError as verr:
        for loc, msg, unknown in format_validation_error(verr):
            if unknown:
                known = ", ".join(cls.Params.model_fields) or "none"
                value = node.params.get(loc.split(".")[0])
                msg = f"unknown parameter of {node.uses} (got {value!r}; known: {known})"
            err(msg, node_name, f"params.{loc}")


def _check_methods(nodes: dict[str, NodeConfig], registry: Registry, err: _Problems) -> dict[str, type[Stage]]:
    """Each node's method class (registered and importable), with its params checked."""
    classes: dict[str, type[Stage]] = {}
    for node_name, node in nodes.items():
        if node.uses not in registry.methods:
            err(registry.unknown_message(node.uses), node_name, "uses")
            continue
        try:
            cls = registry.get(node.uses).load()
        except PluginError as perr:
            err(str(perr), node_name, "uses")
            continue
        classes[node_name] = cls
        _check_params(node_name, node, cls, err)
    return classes


def _check_graph(nodes: dict[str, NodeConfig], err: _Problems) -> list[str]:
    """Unknown and self inputs, and cycles; returns the topological order of the acyclic part."""
    for node_name, node in nodes.items():
        for upstream in node.inputs:
            if upstream not in nodes:
                err(f"unknown node {upstream!r}{_suggest(upstream, sorted(nodes))}", node_name, "inputs")
            elif upstream == node_name:
                err("a node cannot take its own output", node_name, "inputs")
    order, cycle = _toposort({n: [u for u in c.inputs if u in nodes] for n, c in nodes.items()})
    if cycle:
        err(f"cycle {' -> '.join(cycle)}", cycle[0], "inputs")
    return order


def _node_output(
    node_name: str,
    node: NodeConfig,
    cls: type[Stage],
    produces: dict[str, str],
    nodes: dict[str, NodeConfig],
    err: _Problems,
) -> str | None:
    """The kind a node produces given its inputs' kinds, or None when its edges do not fit."""
    kinds = {u: produces.get(u) for u in node.inputs}
    known_kinds = {k for k in kinds.values() if k is not None}
    if cls.consumes is None:
        if node.inputs:
            err(f"{node.uses} is a {cls.kind} and reads only the frame; it takes no inputs", node_name, "inputs")
        return cls.produces
    if not node.inputs:
        err(f"{node.uses} consumes {cls.consumes}; give it inputs", node_name, "inputs")
        return None
    if cls.consumes == "any":  # selector: all inputs of one type, which it then produces
        if len(known_kinds) > 1:
            err(f"a selector's inputs must all be of one type, got {kinds}", node_name, "inputs")
            return None
        return known_kinds.pop() if known_kinds else None
    for upstream, kind in kinds.items():
        if kind is not None and kind != cls.consumes:
            err(
                f"{node.uses} consumes {cls.consumes}, but {upstream!r} ({nodes[upstream].uses}) produces {kind}",
                node_name,
                "inputs",
            )
    return cls.produces


def _check_edges(
    order: list[str], nodes: dict[str, NodeConfig], classes: dict[str, type[Stage]], err: _Problems
) -> dict[str, str]:
    """Node name -> the kind it produces, checking every edge's types in topological order."""
    produces: dict[str, str] = {}
    for node_name in order:
        cls = classes.get(node_name)
        if cls is None:
            continue
        kind = _node_output(node_name, nodes[node_name], cls, produces, nodes, err)
        if kind is not None:
            produces[node_name] = kind
    return produces


def _choose_outputs(
    config: PipelineConfig,
    nodes: dict[str, NodeConfig],
    order: list[str],
    produces: dict[str, str],
    err: _Problems,
) -> dict[str, str | None]:
    """The node giving the pipeline's detections, poses and grasps: as chosen, or the unique sink."""
    outputs: dict[str, str | None] = {}
    for kind in ("detections", "poses", "grasps"):
        chosen = getattr(config.outputs, kind)
        if chosen is not None:
            if chosen not in nodes:
                err(f"unknown node {chosen!r}{_suggest(chosen, sorted(nodes))}", PIPELINE_NODE, f"outputs.{kind}")
            elif produces.get(chosen) != kind:
                err(f"node {chosen!r} produces {produces.get(chosen)}, not {kind}", PIPELINE_NODE, f"outputs.{kind}")
            outputs[kind] = chosen
            continue
        candidates = [n for n in order if produces.get(n) == kind]
        consumed = {u for n in candidates for u in nodes[n].inputs}
        sinks = [n for n in candidates if n not in consumed]
        if len(sinks) > 1:
            err(
                f"several nodes produce final {kind} ({', '.join(sinks)}); choose one with outputs.{kind}",
                PIPELINE_NODE,
                f"outputs.{kind}",
            )
        outputs[kind] = sinks[0] if sinks else None
    return outputs


def check_pipeline(
    data: Any, registry: Registry, *, file: str = "<pipeline>"
) -> tuple[PipelineSpec | None, list[ConfigError]]:
    """Validate a parsed pipeline. Returns the spec (None when invalid) and every problem found."""
    err = _Problems(file)
    if not isinstance(data, dict):
        err(f"a pipeline must be a mapping with 'name' and 'nodes', got {type(data).__name__}")
        return None, err.items
    nodes = _check_nodes(data.get("nodes"), err)
    config = _check_top(data, nodes, err)
    classes = _check_methods(nodes, registry, err)
    order = _check_graph(nodes, err)
    produces = _check_edges(order, nodes, classes, err)
    outputs: dict[str, str | None] = {}
    if config is not None and not err.items:
        outputs = _choose_outputs(config, nodes, order, produces, err)
    if err.items or config is None:
        return None, err.items
    return PipelineSpec(config, file, order, classes, produces, outputs), err.items


def _toposort(deps: dict[str, list[str]]) -> tuple[list[str], list[str]]:
    """Kahn's order in declaration order; also one cycle (as a closed path) if there is one."""
    order: list[str] = []
    remaining = {n: set(d) for n, d in deps.items()}
    while True:
        ready = [n for n, d in remaining.items() if not d]
        if not ready:
            break
        for n in ready:
            order.append(n)
            del remaining[n]
        for d in remaining.values():
            d.difference_update(ready)
    if not remaining:
        return order, []
    # walk back along unresolved inputs until a node repeats
    start = next(iter(remaining))
    path = [start]
    while True:
        nxt = sorted(remaining[path[-1]])[0]
        if nxt in path:
            cycle = [*path[path.index(nxt) :], nxt]
            return order, cycle[::-1]
        path.append(nxt)


def validate_pipeline(source: str | Path | dict[str, Any], registry: Registry) -> PipelineSpec:
    """Parse (when given a path) and validate; raise ConfigError listing every problem."""
    if isinstance(source, dict):
        data, file = source, "<dict>"
    else:
        data, file = read_yaml(source), str(source)
    spec, problems = check_pipeline(data, registry, file=file)
    if problems:
        raise ConfigError.many(problems)
    assert spec is not None
    return spec
