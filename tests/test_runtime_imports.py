"""torch is for training only (issue #13): no service and no command but ``dynobs train``
imports it. Nor does a service module import scipy.optimize (the scoring's assignment and
the fits use it: about 40 MB and 0.7 s in every process that imports it). Each check runs in a
fresh interpreter, so nothing another test imported counts."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.fresh_python import FreshChecks

ROOT = Path(__file__).resolve().parents[1]
NODE_MODULES = sorted(
    ".".join(p.relative_to(ROOT).with_suffix("").parts)
    for p in (ROOT / "services").rglob("node.py")
)


_CHECKS = FreshChecks()


@pytest.fixture(scope="module", autouse=True)
def _start_every_check() -> Iterator[None]:
    """Every fresh-interpreter check below started at once (tests/fresh_python.py)."""
    codes = [_node_code(m) for m in NODE_MODULES] + [REGISTRY_CODE, TRAINING_CODE]
    with _CHECKS.started(codes):
        yield


_fresh = _CHECKS.result


def _node_code(module: str) -> str:
    return (f"import sys, {module}\nassert 'torch' not in sys.modules, 'torch'\n"
            "assert 'scipy.optimize' not in sys.modules, 'scipy.optimize'")


REGISTRY_CODE = (
    "import sys\n"
    "import services.classifiers.node\n"
    "from services.classifiers import registry\n"
    "names = registry.available()\n"
    "assert {'sta', 'mba', 'cba1', 'cba2', 'kf'} <= set(names), names\n"
    "for name in names:\n"
    "    registry.create(name)\n"
    "assert 'torch' not in sys.modules, 'torch'\n"
)
TRAINING_CODE = (
    "import sys\n"
    "import services.classifiers.sta.train\n"
    "assert 'torch' not in sys.modules, 'the train module imports torch only to train'\n"
    "import services.classifiers.sta.fit\n"
    "assert 'torch' in sys.modules\n"
)


def test_every_node_module_is_found() -> None:
    assert "services.classifiers.node" in NODE_MODULES
    assert {"services.fusion.node", "services.simulator.node"} <= set(NODE_MODULES)


@pytest.mark.parametrize("module", NODE_MODULES)
def test_a_node_does_not_import_torch(module: str) -> None:
    run = _fresh(_node_code(module))
    assert run.returncode == 0, run.stderr


def test_building_every_registered_classifier_does_not_import_torch() -> None:
    run = _fresh(REGISTRY_CODE)
    assert run.returncode == 0, run.stderr


def test_training_is_where_torch_is() -> None:
    run = _fresh(TRAINING_CODE)
    assert run.returncode == 0, run.stderr
