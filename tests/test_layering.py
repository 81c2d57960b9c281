"""DESIGN §2: pure modules stay pure, and the wire package stands alone."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TRANSPORT = {"zenoh", "msgpack"}
OUR_PACKAGES = {"protocol", "sim", "services", "deploy", "bench"}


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
