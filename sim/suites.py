"""Named collections of scenarios for ``dynobs eval --suite NAME`` and the tests.

- ``paper``: the scenes of the paper's figures (``sim/scenarios/paper/*.toml``), in figure
  order (fig3a, fig3b, fig3c, fig7, fig8a, ... fig28).
- ``rotation``: scripted robots that turn a lot among static and dynamic objects
  (``sim/scenarios/rotation/*.toml``), the condition the paper compares the methods on (§3.2).
- ``random``: :func:`sim.generator.random_suite` with a count and a seed. The spec string
  ``"random:COUNT"`` or ``"random:COUNT:SEED"`` sets them inline, so a command line can pass
  one word.
"""

from __future__ import annotations

import re
from pathlib import Path

from sim.generator import random_suite
from sim.scenario import Scenario, load_scenario

__all__ = [
    "DEFAULT_RANDOM_COUNT",
    "DEFAULT_RANDOM_SEED",
    "SCENARIO_DIR",
    "SUITES",
    "get_suite",
    "scenario_paths",
]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
"""Where the scenario files live (``paper/`` and ``rotation/`` below it)."""
SUITES = ("paper", "rotation", "random")
"""Every suite name :func:`get_suite` accepts."""
DEFAULT_RANDOM_COUNT = 20
"""Scenarios in the ``random`` suite when no count is given (paper silent)."""
DEFAULT_RANDOM_SEED = 0
"""Seed of the ``random`` suite when none is given."""

_FILE_SUITES = {"paper", "rotation"}


def _natural_key(path: Path) -> tuple[object, ...]:
    # "fig3a" < "fig8b" < "fig18": compare digit runs as numbers.
    return tuple(int(part) if part.isdigit() else part
                 for part in re.split(r"(\d+)", path.stem))


def scenario_paths(name: str) -> list[Path]:
    """The TOML files of the file-backed suite ``name`` ("paper" or "rotation"), sorted."""
    if name not in _FILE_SUITES:
        raise ValueError(f"suite: {name!r} is not file-backed (one of {sorted(_FILE_SUITES)})")
    return sorted((SCENARIO_DIR / name).glob("*.toml"), key=_natural_key)


def _parse_spec(spec: str, count: int | None, seed: int | None) -> tuple[str, int, int]:
    name, *args = spec.split(":")
    if args and name != "random":
        raise ValueError(f"suite: only 'random' takes ':COUNT[:SEED]', got {spec!r}")
    if len(args) > 2 or not all(a.isdigit() for a in args):
        raise ValueError(f"suite: expected 'random:COUNT' or 'random:COUNT:SEED', got {spec!r}")
    if args and count is not None:
        raise ValueError(f"count: given both in {spec!r} and as an argument")
    if len(args) == 2 and seed is not None:
        raise ValueError(f"seed: given both in {spec!r} and as an argument")
    n = int(args[0]) if args else (DEFAULT_RANDOM_COUNT if count is None else count)
    s = int(args[1]) if len(args) == 2 else (DEFAULT_RANDOM_SEED if seed is None else seed)
    return name, n, s


def get_suite(spec: str, count: int | None = None, seed: int | None = None) -> list[Scenario]:
    """The scenarios of suite ``spec`` (a name from :data:`SUITES`, or ``random:COUNT[:SEED]``).

    ``count`` and ``seed`` apply to ``random`` only; file-backed suites refuse them rather than
    silently ignoring them.
    """
    name, n, s = _parse_spec(spec, count, seed)
    if name in _FILE_SUITES:
        if count is not None or seed is not None:
            raise ValueError(f"suite: {name!r} is a fixed set of files; count/seed do not apply")
        return [load_scenario(path) for path in scenario_paths(name)]
    if name == "random":
        if n < 0:
            raise ValueError(f"count: must be >= 0, got {n}")
        if s < 0:
            raise ValueError(f"seed: must be >= 0, got {s}")
        return random_suite(n, s)
    raise ValueError(f"suite: unknown suite {spec!r} (known: {', '.join(SUITES)})")
