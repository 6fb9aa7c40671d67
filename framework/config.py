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
from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt, ValidationError, field_validator

from posekit.errors import ConfigError, PluginError
from posekit.registry import Registry
from posekit.stages import Stage, format_validation_error, short_repr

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

#: Limits on what a pipeline YAML may expand to: nesting depth and nodes after alias expansion.
MAX_YAML_DEPTH = 50
MAX_YAML_NODES = 1_000_000
#: Seeds are non-negative and fit numpy's SeedSequence words; frame limits are at most a day.
MAX_SEED = 2**63 - 1
MAX_FRAME_TIMEOUT_S = 86_400.0
#: Names the bench writes beside the pipelines' folders, so no pipeline may take them.
RESERVED_NAMES = frozenset({"metrics.json", "report.md", "report.html", "plots", "effective_config.json"})
_BOOL_TAG = "tag:yaml.org,2002:bool"
_STR_TAG = "tag:yaml.org,2002:str"


class NodeConfig(BaseModel):
    """One node: the method it uses, its params and the nodes whose outputs it consumes."""

    model_config = ConfigDict(extra="forbid")

    uses: str = Field(description="registry name, e.g. refiners.projective_icp")
    inputs: list[str] = Field(default_factory=list, description="upstream node names")
    params: dict[str, Any] = Field(default_factory=dict, description="the method's Params")
    seed: StrictInt | None = Field(
        default=None, ge=0, le=MAX_SEED, description="overrides the pipeline seed for this node"
    )


class OutputsConfig(BaseModel):
    """Which nodes give the pipeline's detections, poses and grasps (inferred when unique)."""

    model_config = ConfigDict(extra="forbid")

    detections: str | None = None
    poses: str | None = None
    grasps: str | None = None


class PipelineConfig(BaseModel):
    """The top level of a pipeline YAML."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=100, description="pipeline name, as its file")
    description: str = ""
    paper: str | None = None
    seed: StrictInt = Field(0, ge=0, le=MAX_SEED, description="base seed of every node")
    frame_timeout_s: StrictFloat | None = Field(
        default=None, gt=0, le=MAX_FRAME_TIMEOUT_S, allow_inf_nan=False, description="per-frame limit in workers, s"
    )
    nodes: dict[str, NodeConfig] = Field(min_length=1)
    outputs: OutputsConfig = Field(default_factory=OutputsConfig)

    @field_validator("name")
    @classmethod
    def _not_reserved(cls, name: str) -> str:
        if name.lower() in RESERVED_NAMES:
            raise ValueError(f"{short_repr(name)} is reserved for a bench output ({', '.join(sorted(RESERVED_NAMES))})")
        return name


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
    """Read a pipeline file as UTF-8 YAML; ConfigError naming the line on any problem."""
    file = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as err:
        raise ConfigError(f"cannot read: {err.strerror}", file=file) from err
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw[: err.start].count(b"\n") + 1
        raise ConfigError(
            f"not UTF-8 text: byte 0x{raw[err.start]:02x} at offset {err.start}; save the file as UTF-8",
            file=file,
            node=f"line {line}",
        ) from err
    return parse_yaml(text, file=file)


def parse_yaml(text: str, *, file: str = "<string>") -> Any:
    """``yaml.safe_load`` with limits on nesting and alias expansion (see :class:`_PipelineLoader`)."""
    loader = None
    try:
        _check_depth(text, file)
        loader = _PipelineLoader(text)
        data = loader.get_single_data()
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "yaml"
        problem = err.problem or str(err)
        if "python/" in str(err):
            problem = f"{problem} (python tags are not allowed; pipelines are read with yaml.safe_load)"
        raise ConfigError(f"invalid YAML: {problem}", file=file, node=where) from err
    except yaml.YAMLError as err:
        raise ConfigError(f"invalid YAML: {err}", file=file) from err
    except ValueError as err:  # a scalar the constructor cannot convert, such as a 5,000-digit integer
        raise ConfigError(f"invalid YAML: {str(err)[:200]}", file=file) from err
    except RecursionError as err:
        raise ConfigError(f"invalid YAML: nested deeper than {MAX_YAML_DEPTH} levels", file=file) from err
    finally:
        if loader is not None:
            loader.dispose()
    _check_expansion(data, file)
    return data


class _PipelineLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """safe_load (libyaml when installed) with mapping keys such as ``on``/``yes`` read as strings."""

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        # YAML 1.1 reads a key `on:` or `no:` as a boolean; a pipeline's keys are names
        self.flatten_mapping(node)
        for key_node, _ in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag == _BOOL_TAG:
                key_node.tag = _STR_TAG
        return super().construct_mapping(node, deep=deep)


def _check_depth(text: str, file: str) -> None:
    """ConfigError when collections nest deeper than :data:`MAX_YAML_DEPTH` (read as events, without recursion)."""
    depth = 0
    for event in yaml.parse(text, Loader=_PipelineLoader):
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_YAML_DEPTH:
                mark = event.start_mark
                raise ConfigError(
                    f"invalid YAML: nested deeper than {MAX_YAML_DEPTH} levels",
                    file=file,
                    node=f"line {mark.line + 1}, column {mark.column + 1}",
                )
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1


def _check_expansion(data: Any, file: str) -> None:
    """ConfigError when aliases expand ``data`` past :data:`MAX_YAML_NODES` nodes or into a cycle."""
    sizes: dict[int, int] = {}
    open_ids: set[int] = set()
    stack: list[tuple[Any, bool]] = [(data, False)]
    while stack:
        obj, done = stack.pop()
        if not isinstance(obj, (dict, list)):
            continue
        children = [*obj.keys(), *obj.values()] if isinstance(obj, dict) else obj
        key = id(obj)
        if done:
            open_ids.discard(key)
            sizes[key] = 1 + sum(sizes.get(id(c), 1) for c in children)
            if sizes[key] > MAX_YAML_NODES:
                raise ConfigError(
                    f"invalid YAML: aliases expand to more than {MAX_YAML_NODES} values "
                    "(an alias bomb?); write the values out",
                    file=file,
                )
            continue
        if key in sizes:
            continue
        if key in open_ids:
            raise ConfigError("invalid YAML: an alias refers to its own parent (a recursive structure)", file=file)
        open_ids.add(key)
        stack.append((obj, True))
        stack.extend((c, False) for c in children if isinstance(c, (dict, list)) and id(c) not in sizes)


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
            err(f"a node must be a mapping with 'uses', got {short_repr(raw)}", node_name, "uses")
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
                msg = f"unknown parameter of {node.uses} (got {short_repr(value)}; known: {known})"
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
                err(f"unknown node {short_repr(upstream)}{_suggest(upstream, sorted(nodes))}", node_name, "inputs")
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
                f"{node.uses} consumes {cls.consumes}, "
                f"but {short_repr(upstream)} ({nodes[upstream].uses}) produces {kind}",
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
                where = f"outputs.{kind}"
                err(f"unknown node {short_repr(chosen)}{_suggest(chosen, sorted(nodes))}", PIPELINE_NODE, where)
            elif produces.get(chosen) != kind:
                where = f"outputs.{kind}"
                err(f"node {short_repr(chosen)} produces {produces.get(chosen)}, not {kind}", PIPELINE_NODE, where)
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
    """Kahn's order by rounds, each round in declaration order; also one cycle (as a closed path).

    Linear in nodes and edges: a node's round is one more than its latest input's."""
    rank = {n: i for i, n in enumerate(deps)}
    users: dict[str, list[str]] = {n: [] for n in deps}
    waiting = {n: len(set(d)) for n, d in deps.items()}
    for n, d in deps.items():
        for u in set(d):
            users[u].append(n)
    level = dict.fromkeys(deps, 0)
    ready = [n for n, k in waiting.items() if k == 0]
    done: list[str] = []
    while ready:
        n = ready.pop()
        done.append(n)
        for user in users[n]:
            level[user] = max(level[user], level[n] + 1)
            waiting[user] -= 1
            if waiting[user] == 0:
                ready.append(user)
    order = sorted(done, key=lambda n: (level[n], rank[n]))
    remaining = {n: deps[n] for n in deps if waiting[n] > 0}
    if not remaining:
        return order, []
    # walk back along unresolved inputs until a node repeats
    path = [next(iter(remaining))]
    seen = {path[0]: 0}
    while True:
        nxt = min(u for u in remaining[path[-1]] if u in remaining)
        if nxt in seen:
            cycle = [*path[seen[nxt] :], nxt]
            return order, cycle[::-1]
        seen[nxt] = len(path)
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
