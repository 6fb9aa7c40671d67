"""The method registry: ``stage.name`` -> method class.

Built-ins come from ``registry.yaml`` (the single source of truth, shipped inside the wheel);
third-party packages come through the ``posekit.plugins`` entry-point group and the
``posekit_register`` hook. Registration is all or nothing per distribution: a package whose
import, hook or any method fails validation is reported (with its distribution name) in
:attr:`Registry.load_errors` and contributes nothing, while the other packages still load.
"""

from __future__ import annotations

import contextlib
import difflib
import gc
import importlib
import importlib.metadata
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import pluggy
import yaml
from pydantic import BaseModel, ValidationError

from posekit import hookspecs
from posekit.errors import ConfigError, PluginError
from posekit.stages import KNOWN_REQUIREMENTS, STAGE_KINDS, Stage, StageParams

__all__ = ["STAGE_PREFIXES", "MethodInfo", "Registry", "get_registry", "reset_registry"]

#: Registry name prefix -> stage kind.
STAGE_PREFIXES: dict[str, str] = {
    "detectors": "detector",
    "estimators": "estimator",
    "refiners": "refiner",
    "graspers": "grasper",
    "selectors": "selector",
}
BUILTIN_DISTRIBUTION = "posekit"


@dataclass
class MethodInfo:
    """One registered method. The class is imported lazily on first :meth:`load`."""

    name: str
    stage: str
    entry: str
    summary: str = ""
    paper: str | None = None
    requires: frozenset[str] = frozenset()
    distribution: str = BUILTIN_DISTRIBUTION
    cls: type[Stage] | None = field(default=None, repr=False)

    def load(self) -> type[Stage]:
        """Import and validate the class (cached)."""
        if self.cls is None:
            module_name, _, attr = self.entry.partition(":")
            try:
                module = importlib.import_module(module_name)
                cls = getattr(module, attr)
            except Exception as err:  # an import error is the plugin's, reported with its name
                raise PluginError(
                    f"{self.name}: cannot import {self.entry}: {type(err).__name__}: {err}",
                    distribution=self.distribution,
                ) from err
            problems = validate_method_class(self.name, self.stage, cls)
            if problems:
                raise PluginError("; ".join(problems), distribution=self.distribution)
            self.cls = cls
        return self.cls

    def describe(self, *, schema: bool = True, params: bool = True) -> dict[str, Any]:
        """JSON-serialisable description with the params' defaults, and their JSON schema unless ``schema=False``.

        ``params=False`` leaves both out, and a built-in's class is then not imported (its
        ``requires`` are registry.yaml's): the listing of ``posekit plugins`` at a third of the cost.
        """
        described: dict[str, Any] = {
            "name": self.name,
            "stage": self.stage,
            "paper": self.paper,
            "requires": sorted(self.requires),
            "summary": self.summary,
            "distribution": self.distribution,
            "entry": self.entry,
        }
        if self.cls is not None and not self.requires:  # a third-party class states its own
            described["requires"] = sorted(self.cls.requires)
        if not params:
            return described
        cls = self.load()
        params_cls = cls.Params
        described["requires"] = sorted(self.requires or cls.requires)
        described["defaults"] = params_cls().model_dump(mode="json")
        if schema:
            described["params_schema"] = params_cls.model_json_schema()
        return described


def validate_method_class(name: str, stage: str, cls: Any) -> list[str]:
    """Problems that stop ``cls`` from being registered as ``name`` (empty when fine)."""
    problems: list[str] = []
    prefix, dot, short = name.partition(".")
    if not dot or not short or prefix not in STAGE_PREFIXES:
        problems.append(f"{name}: name must be 'STAGE.name' with STAGE one of {sorted(STAGE_PREFIXES)}")
    elif STAGE_PREFIXES[prefix] != stage:
        problems.append(f"{name}: prefix '{prefix}' does not match stage '{stage}'")
    base = STAGE_KINDS.get(stage)
    if base is None:
        problems.append(f"{name}: unknown stage '{stage}' (expected one of {sorted(STAGE_KINDS)})")
        return problems
    if not isinstance(cls, type) or not issubclass(cls, base):
        problems.append(f"{name}: {cls!r} is not a subclass of posekit.stages.{base.__name__}")
        return problems
    params = getattr(cls, "Params", None)
    if not (isinstance(params, type) and issubclass(params, BaseModel)):
        problems.append(f"{name}: Params must be a pydantic model (subclass posekit.StageParams)")
    else:
        if params.model_config.get("extra") != "forbid":
            problems.append(f"{name}: Params must forbid extra keys (subclass posekit.StageParams)")
        try:
            params()
        except ValidationError as err:
            problems.append(f"{name}: Params() without arguments fails: {err.errors()[0]['msg']}")
    unknown = set(cls.requires) - set(KNOWN_REQUIREMENTS)
    if unknown:
        problems.append(f"{name}: unknown requires {sorted(unknown)} (known: {sorted(KNOWN_REQUIREMENTS)})")
    return problems


class Staging:
    """What ``posekit_register(registry)`` receives: collects one package's methods."""

    def __init__(self, distribution: str) -> None:
        self.distribution = distribution
        self.added: list[tuple[MethodInfo, bool]] = []

    def add(
        self,
        cls: type[Stage],
        *,
        name: str,
        summary: str = "",
        paper: str | None = None,
        replace: bool = False,
    ) -> None:
        """Stage ``cls`` under ``name`` (``replace=True`` to override an existing method)."""
        info = MethodInfo(
            name=name,
            stage=STAGE_PREFIXES.get(name.partition(".")[0], getattr(cls, "kind", "")),
            entry=f"{getattr(cls, '__module__', '?')}:{getattr(cls, '__qualname__', cls)!s}",
            summary=summary,
            paper=paper,
            requires=frozenset(getattr(cls, "requires", ())),
            distribution=self.distribution,
            cls=None,
        )
        info.cls = cls  # already imported: validated in Registry.commit
        self.added.append((info, replace))


class Registry:
    """Name -> :class:`MethodInfo`, plus the pluggy manager that carries observer hooks."""

    def __init__(self) -> None:
        self.methods: dict[str, MethodInfo] = {}
        self.load_errors: list[PluginError] = []
        self.pm = pluggy.PluginManager(hookspecs.PROJECT)
        self.pm.add_hookspecs(hookspecs)

    # -- lookup -------------------------------------------------------------------------------

    def names(self, stage: str | None = None) -> list[str]:
        return sorted(n for n, m in self.methods.items() if stage is None or m.stage == stage)

    def get(self, name: str) -> MethodInfo:
        """The method called ``name``; ConfigError listing close names when unknown."""
        try:
            return self.methods[name]
        except KeyError:
            raise ConfigError(self.unknown_message(name), field="uses") from None

    def unknown_message(self, name: str) -> str:
        close = difflib.get_close_matches(name, self.methods, n=3, cutoff=0.75)
        if not close:  # also match on the short name, across stages
            short = name.rpartition(".")[2]
            close = [n for n in self.methods if difflib.get_close_matches(short, [n.rpartition(".")[2]])]
        hint = f"; did you mean {', '.join(close)}?" if close else f"; known: {', '.join(self.names())}"
        return f"unknown method {name!r}{hint}"

    def build(self, name: str, params: Any = None, *, seed: int = 0) -> Stage:
        """Instantiate method ``name`` with ``params`` (dict or Params)."""
        return self.get(name).load()(params, seed=seed)

    # -- registration -------------------------------------------------------------------------

    def add(
        self,
        cls: type[Stage],
        *,
        name: str,
        summary: str = "",
        paper: str | None = None,
        replace: bool = False,
        distribution: str = BUILTIN_DISTRIBUTION,
    ) -> None:
        """Register one already-imported class (validated now); PluginError when invalid."""
        staging = Staging(distribution)
        staging.add(cls, name=name, summary=summary, paper=paper, replace=replace)
        self.commit(staging)

    def commit(self, staging: Staging) -> None:
        """Validate every method staged by one package, then register all of them, or none."""
        problems: list[str] = []
        seen: set[str] = set()
        for info, replace in staging.added:
            problems += validate_method_class(info.name, info.stage, info.cls)
            if info.name in seen:
                problems.append(f"{info.name}: added twice by the same package")
            seen.add(info.name)
            if info.name in self.methods and not replace:
                other = self.methods[info.name].distribution
                problems.append(f"{info.name}: already registered by '{other}' (pass replace=True to override)")
        if problems:
            raise PluginError("; ".join(problems), distribution=staging.distribution)
        for info, _ in staging.added:
            self.methods[info.name] = info

    def load_builtins(self, path: Path | None = None) -> None:
        """Read ``registry.yaml`` (lazy: classes are imported on first use)."""
        if path is None:
            text = resources.files("posekit").joinpath("registry.yaml").read_text(encoding="utf-8")
            source = "registry.yaml"
        else:
            text, source = Path(path).read_text(encoding="utf-8"), str(path)
        data = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader)) or {}  # libyaml: 10× faster
        for i, entry in enumerate(data.get("methods") or []):
            where = f"{source}: methods[{i}]"
            missing = [k for k in ("name", "stage", "entry") if k not in entry]
            if missing:
                raise PluginError(f"{where}: missing {missing}", distribution=BUILTIN_DISTRIBUTION)
            requires = frozenset(entry.get("requires") or ())
            unknown = requires - set(KNOWN_REQUIREMENTS)
            if unknown:
                raise PluginError(f"{where}: unknown requires {sorted(unknown)}", distribution=BUILTIN_DISTRIBUTION)
            if entry["name"] in self.methods:
                raise PluginError(f"{where}: duplicate name {entry['name']}", distribution=BUILTIN_DISTRIBUTION)
            self.methods[entry["name"]] = MethodInfo(
                name=entry["name"],
                stage=entry["stage"],
                entry=entry["entry"],
                summary=entry.get("summary", ""),
                paper=None if entry.get("paper") is None else str(entry["paper"]),
                requires=requires,
            )

    def load_entry_points(self, entry_points: Iterable[importlib.metadata.EntryPoint] | None = None) -> None:
        """Import third-party packages of the ``posekit.plugins`` group, one distribution at a time."""
        if entry_points is None:
            entry_points = importlib.metadata.entry_points(group=hookspecs.ENTRY_POINT_GROUP)
        by_dist: dict[str, list[importlib.metadata.EntryPoint]] = {}
        for ep in entry_points:
            dist = ep.dist.name if ep.dist is not None else ep.value
            by_dist.setdefault(dist, []).append(ep)
        for dist in sorted(by_dist):
            try:
                self._load_distribution(dist, by_dist[dist])
            except PluginError as err:
                self.load_errors.append(err)

    def _load_distribution(self, dist: str, eps: list[importlib.metadata.EntryPoint]) -> None:
        modules = []
        for ep in eps:
            try:
                modules.append((ep, ep.load()))
            except Exception as err:
                raise PluginError(
                    f"entry point {ep.name} = {ep.value!r} failed to import: {type(err).__name__}: {err}",
                    distribution=dist,
                ) from err
        registered = []
        try:
            for ep, module in modules:
                plugin_name = f"{dist}:{ep.name}"
                if self.pm.get_plugin(plugin_name) is None:
                    self.pm.register(module, name=plugin_name)
                registered.append(plugin_name)
            staging = Staging(dist)
            for ep, module in modules:
                impl = getattr(module, "posekit_register", None)
                if impl is None:
                    continue
                try:
                    impl(registry=staging)
                except Exception as err:
                    raise PluginError(
                        f"posekit_register in {ep.value} raised {type(err).__name__}: {err}",
                        distribution=dist,
                    ) from err
            self.commit(staging)
        except pluggy.PluginValidationError as err:
            self._unregister(registered)
            raise PluginError(f"invalid hook implementation: {err}", distribution=dist) from err
        except PluginError:
            self._unregister(registered)
            raise

    def _unregister(self, plugin_names: list[str]) -> None:
        for plugin_name in plugin_names:
            plugin = self.pm.get_plugin(plugin_name)
            if plugin is not None:
                self.pm.unregister(plugin)

    # -- observers ----------------------------------------------------------------------------

    @property
    def hook(self) -> Any:
        return self.pm.hook

    def describe(self, stage: str | None = None, *, schema: bool = True, params: bool = True) -> list[dict[str, Any]]:
        """Every method's :meth:`MethodInfo.describe`, in name order (``stage`` filters)."""
        with _collection_paused():
            return [self.methods[n].describe(schema=schema, params=params) for n in self.names(stage)]


@contextlib.contextmanager
def _collection_paused() -> Iterator[None]:
    """No cyclic garbage collection while plugin modules import: their classes live for the process,
    and the collector's passes over them are a tenth of ``posekit plugins``."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


_DEFAULT: Registry | None = None


def get_registry(*, entry_points: bool = True) -> Registry:
    """The process-wide registry: built-ins plus installed plugin packages (cached)."""
    global _DEFAULT
    if _DEFAULT is None:
        registry = Registry()
        registry.load_builtins()
        if entry_points:
            registry.load_entry_points()
        _DEFAULT = registry
    return _DEFAULT


def reset_registry() -> None:
    """Forget the cached registry (tests, or after installing a plugin in-process)."""
    global _DEFAULT
    _DEFAULT = None
    importlib.invalidate_caches()


def params_defaults(params_cls: type[StageParams]) -> dict[str, Any]:
    return params_cls().model_dump(mode="json")
