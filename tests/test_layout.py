"""The layering of docs/architecture.md, enforced: who may import whom, no cycles, short modules and functions."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = {"posekit": ROOT / "framework", "posekit.plugins": ROOT / "plugins"}
MAX_MODULE_LINES = 800
MAX_FUNCTION_LINES = 80

#: Layer of each top-level part of ``posekit``: a module may import its own layer and those below.
LAYERS = {
    "errors": 0, "types": 0, "hookspecs": 0, "lazy": 0, "process": 0,
    "geometry": 1, "features": 1, "datasets": 1, "metrics": 1, "registration": 1, "learn": 1, "annotate": 1,
    "modelcache": 1,
    "stages": 2, "registry": 2, "config": 2, "testing": 2,
    "plugins": 3,
    "runner": 4, "worker": 4,
    "harness": 5,
    "cli": 6, "__init__": 6,
}  # fmt: skip


def module_files() -> dict[str, Path]:
    """Dotted module name -> file, for every module of framework/ and plugins/."""
    found = {}
    for package, folder in SOURCES.items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"] if rel.name == "__init__" else list(rel.parts)
            name = ".".join([package, *parts]) if parts else package
            if package == "posekit" and parts[:1] == ["plugins"]:
                continue  # framework/plugins would shadow plugins/; there is none
            found[name] = path
    return found


def imports(path: Path, module: str, modules: set[str], *, top_level_only: bool) -> set[str]:
    """posekit modules imported by ``path`` (``from x import y`` counts as x.y alone when that is a module)."""
    tree = ast.parse(path.read_text())
    is_package = path.name == "__init__.py"
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    if top_level_only:  # also imports under top-level if/try (TYPE_CHECKING blocks are not run)
        nodes = [
            n for stmt in tree.body for n in ast.walk(stmt) if not isinstance(stmt, ast.FunctionDef | ast.ClassDef)
        ]
        nodes = [n for n in nodes if not _under_type_checking(tree, n)]
    out = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("posekit"))
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(node, module, is_package)
            if base and base.startswith("posekit"):
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    out.add(sub if sub in modules else base)
    return out


def _under_type_checking(tree: ast.Module, target: ast.AST) -> bool:
    for stmt in tree.body:
        if isinstance(stmt, ast.If) and "TYPE_CHECKING" in ast.unparse(stmt.test):
            if any(n is target for n in ast.walk(stmt)):
                return True
    return False


def _absolute(node: ast.ImportFrom, module: str, is_package: bool) -> str | None:
    if node.level == 0:
        return node.module
    parts = module.split(".")
    base = parts if is_package else parts[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def graph(*, top_level_only: bool) -> dict[str, set[str]]:
    files = module_files()
    edges = {}
    for name, path in files.items():
        targets = imports(path, name, set(files), top_level_only=top_level_only)
        edges[name] = {t for t in targets if t in files and t != name}
    return edges


def layer(module: str) -> tuple[str, int]:
    if module.startswith("posekit.plugins"):
        return "plugins", LAYERS["plugins"]
    part = module.split(".")[1] if "." in module else "__init__"
    assert part in LAYERS, f"{module}: its part {part!r} has no layer in docs/architecture.md (add it to LAYERS)"
    return part, LAYERS[part]


def test_no_plugin_imports_another_plugin() -> None:
    bad = [
        f"{src} imports {dst}"
        for src, dsts in graph(top_level_only=False).items()
        if src.startswith("posekit.plugins.")
        for dst in dsts
        if dst.startswith("posekit.plugins.") and dst.count(".") > 2
    ]
    assert not bad, "plugins import the framework, never another plugin:\n" + "\n".join(sorted(bad))


def test_framework_imports_no_plugin() -> None:
    bad = [
        f"{src} imports {dst}"
        for src, dsts in graph(top_level_only=False).items()
        if not src.startswith("posekit.plugins")
        for dst in dsts
        if dst.startswith("posekit.plugins")
    ]
    assert not bad, "the framework finds plugins through the registry only:\n" + "\n".join(sorted(bad))


def test_layers_import_only_downwards() -> None:
    bad = []
    for src, dsts in graph(top_level_only=False).items():
        src_part, src_rank = layer(src)
        for dst in dsts:
            dst_part, dst_rank = layer(dst)
            if dst_rank > src_rank:
                bad.append(f"{src} ({src_part}, layer {src_rank}) imports {dst} ({dst_part}, layer {dst_rank})")
    assert not bad, "a layer imports only its own and lower layers:\n" + "\n".join(sorted(bad))


def test_no_import_cycles() -> None:
    edges = graph(top_level_only=True)
    state: dict[str, int] = defaultdict(int)  # 0 new, 1 on the stack, 2 done
    stack: list[str] = []
    cycles: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state[nxt] == 1:
                cycles.append(" -> ".join([*stack[stack.index(nxt) :], nxt]))
            elif state[nxt] == 0:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(edges):
        if state[node] == 0:
            visit(node)
    assert not cycles, "module-level import cycles:\n" + "\n".join(cycles)


@pytest.mark.parametrize("package", sorted(SOURCES))
def test_modules_and_functions_are_short(package: str) -> None:
    long_modules, long_functions = [], []
    for path in sorted(SOURCES[package].rglob("*.py")):
        lines = path.read_text().count("\n")
        rel = path.relative_to(ROOT)
        if lines > MAX_MODULE_LINES:
            long_modules.append(f"{rel}: {lines} lines")
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = node.end_lineno - node.lineno + 1  # type: ignore[operator]
                if length > MAX_FUNCTION_LINES:
                    long_functions.append(f"{rel}:{node.lineno} {node.name}: {length} lines")
    assert not long_modules, f"modules over {MAX_MODULE_LINES} lines:\n" + "\n".join(long_modules)
    assert not long_functions, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(long_functions)
