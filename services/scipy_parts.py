"""Two of scipy's compiled routines, loaded on first use without the packages around them.

``from scipy.optimize import linear_sum_assignment`` runs ``scipy.optimize``'s package
import, which brings linalg, sparse, special and fft: about 46 MB per process for one small
C routine; ``scipy.spatial`` brings its distance and transform modules on the way to
``cKDTree`` (16 MB more than the tree needs). Every service process paid that, and the
launcher too, which builds every classifier once to check it loads. Here the extension
module file itself is loaded (``scipy/optimize/_lsap*.so``, ``scipy/spatial/_ckdtree*.so``):
the same compiled code scipy's own names point at, so the same results; and only when a
routine is first called, or asked for by :func:`warm_up` (a service, before it announces
itself), so a process that never assigns or searches never pays. If scipy's
layout differs (another version), the ordinary import is used instead.
(decision: docs/decisions/lean-processes.md)
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np


def _extension(name: str) -> ModuleType:
    """The compiled module `name` (``scipy.optimize._lsap``), its package's ``__init__``
    not run; registered in ``sys.modules`` so a later ordinary import reuses it."""
    loaded = sys.modules.get(name)
    if loaded is not None:
        return loaded
    try:
        import scipy

        *parents, leaf = name.split(".")[1:]
        folder = Path(scipy.__file__).parent.joinpath(*parents)
        path = next(folder / (leaf + s) for s in importlib.machinery.EXTENSION_SUFFIXES
                    if (folder / (leaf + s)).is_file())
        loader = importlib.machinery.ExtensionFileLoader(name, str(path))
        spec = importlib.util.spec_from_file_location(name, path, loader=loader)
        if spec is None:
            raise ImportError(name)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
        return module
    except Exception:
        return importlib.import_module(name)


ROUTINES = {"linear_sum_assignment": "scipy.optimize._lsap", "kd_tree": "scipy.spatial._ckdtree"}
"""Each routine here and the compiled module it comes from."""


def warm_up(*routines: str) -> None:
    """Load the compiled modules of `routines` (names of :data:`ROUTINES`) now rather than on
    first use. A service calls it before it announces itself, so that its first sample costs
    what every other one does: loading ``_ckdtree`` took about 150 ms and ``_lsap`` about
    20 ms on this project's machine, paid by sample 0 or 1 of every run until then."""
    for routine in routines:
        _extension(ROUTINES[routine])


def linear_sum_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.optimize.linear_sum_assignment(cost)``: rows and columns of the assignment
    of least total cost."""
    rows, cols = _extension(ROUTINES["linear_sum_assignment"]).linear_sum_assignment(cost)
    return rows, cols


def kd_tree(points: np.ndarray) -> Any:
    """``scipy.spatial.cKDTree(points)``."""
    return _extension(ROUTINES["kd_tree"]).cKDTree(points)
