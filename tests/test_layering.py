"""design §2: pure modules stay pure, layers point one way, and nothing imports in a cycle.

Layers: ``protocol`` <- ``transport`` <- ``services`` <- ``deploy`` / ``bench``; ``sim`` imports
nothing of ours. The import graph is read from the source (every ``import`` statement,
including those inside functions and under ``TYPE_CHECKING``), module by module.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TRANSPORT = {"zenoh", "msgpack"}
OUR_PACKAGES = {"protocol", "transport", "sim", "services", "deploy", "bench"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found


def _pure_modules() -> list[Path]:
    pure = list((ROOT / "sim").rglob("*.py"))
    pure += [p for p in (ROOT / "services").rglob("*.py") if p.stem == "core" or "core" in p.parts]
    pure.append(ROOT / "services" / "types.py")
    # A classifier package is all algorithm; only the shared generic node talks to Zenoh.
    classifiers = ROOT / "services" / "classifiers"
    for pkg in classifiers.iterdir():
        if pkg.is_dir() and (pkg / "__init__.py").exists():
            pure += list(pkg.rglob("*.py"))
    pure += [classifiers / "base.py", classifiers / "registry.py"]
    return sorted(set(pure))


@pytest.mark.parametrize("path", _pure_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_pure_modules_import_no_transport(path: Path) -> None:
    bad = _imports(path) & (TRANSPORT | {"protocol"})
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


@pytest.mark.parametrize("path", sorted((ROOT / "sim").rglob("*.py")), ids=lambda p: p.name)
def test_sim_imports_none_of_our_other_packages(path: Path) -> None:
    bad = _imports(path) & (OUR_PACKAGES - {"sim"})
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


@pytest.mark.parametrize("path", sorted((ROOT / "protocol").rglob("*.py")), ids=lambda p: p.name)
def test_protocol_imports_nothing_of_ours(path: Path) -> None:
    bad = _imports(path) & (OUR_PACKAGES - {"protocol"})
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


# ---------------------------------------------------------------------------- the import graph


def _module_files() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for package in sorted(OUR_PACKAGES):
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


MODULES = _module_files()


def _owner(name: str) -> str | None:
    """The module of ours that `name` (a module or a name inside one) lives in."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _targets(module: str, path: Path) -> Iterator[str]:
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                full = f"{source}.{alias.name}"
                yield full if full in MODULES else source


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules of ours it imports (anywhere in its body)."""
    graph: dict[str, set[str]] = {}
    for module, path in MODULES.items():
        owners = {_owner(t) for t in _targets(module, path)}
        graph[module] = {o for o in owners if o is not None and o != module}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_cycle_finder_finds_a_cycle() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_anywhere() -> None:
    assert cycles(import_graph()) == []


LAYER_MAY_IMPORT = {
    "protocol": {"protocol"},
    "transport": {"protocol", "transport"},
    "sim": {"sim"},
    "services": {"protocol", "transport", "sim", "services"},
    "deploy": OUR_PACKAGES - {"bench"},
    "bench": OUR_PACKAGES,
}


def test_layers_point_one_way() -> None:
    bad = []
    for module, targets in import_graph().items():
        allowed = LAYER_MAY_IMPORT[module.split(".")[0]]
        bad += [f"{module} -> {t}" for t in sorted(targets) if t.split(".")[0] not in allowed]
    assert bad == []


def test_the_graph_sees_function_level_imports() -> None:
    # transport.session imports protocol at module level; deploy.cli imports deploy.launcher
    # inside build_parser: both must be edges, or the layer test above would be blind.
    graph = import_graph()
    assert "protocol.keys" in graph["transport.session"] or "protocol" in graph["transport.session"]
    assert "deploy.launcher" in graph["deploy.cli"]


# ---------------------------------------------------------------------------- deploy stays small

MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80


@pytest.mark.parametrize("path", sorted((ROOT / "deploy").rglob("*.py")), ids=lambda p: p.name)
def test_deploy_modules_and_functions_stay_small(path: Path) -> None:
    lines = path.read_text().count("\n")
    assert lines <= MAX_MODULE_LINES, f"{path.name}: {lines} lines"
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno is not None
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert long == [], f"{path.name}: {long}"
