"""Named collections of scenarios for ``dynobs eval --suite NAME`` and the tests.

- ``paper``: the scenes of the paper's figures (``sim/scenarios/paper/*.toml``), in figure
  order (fig3a, fig3b, fig3c, fig7, fig8a, ... fig28).
- ``rotation``: scripted robots that turn a lot among static and dynamic objects
  (``sim/scenarios/rotation/*.toml``), the condition the paper compares the methods on (§3.2).
- ``random``: :func:`sim.generator.random_suite` with a count and a seed. The spec string
  ``"random:COUNT"`` or ``"random:COUNT:SEED"`` sets them inline, so a command line can pass
  one word.
- ``dev``: the random generator with seeds >= :data:`DEV_MIN_SEED` (default
  :data:`DEV_SEED`, :data:`DEV_COUNT` scenes). The only data any number may be fitted or
  chosen on (docs/evaluation.md).
- ``test``: random seeds 2 and 3 (100 scenes each), then ``paper`` and ``rotation``. Only
  reported, never fitted or chosen on (docs/evaluation.md).
- ``goal``: the first COUNT goal-driven scenes of the ``random`` generator with SEED
  (:func:`sim.generator.goal_suite`; default :data:`GOAL_COUNT` of seed :data:`GOAL_SEED`):
  the closed-loop scenes of ``random`` alone, for counting collisions. Seeds 2 and 3 are
  test data (their first 100 scenes hold 56 goal-driven ones each, these among them), seeds
  >= :data:`DEV_MIN_SEED` dev data.
- ``crossing``, ``long-edge``, ``turning``: the failure-class families of
  :mod:`sim.families`, :data:`FAMILY_COUNT` scenes of seed :data:`FAMILY_SEED` by default
  (reported); their seeds >= :data:`DEV_MIN_SEED` are dev data.

Every suite but ``paper``, ``rotation`` and ``test`` takes a count and a seed, as arguments
or inline (``"crossing:10:1000"``).
"""

from __future__ import annotations

import re
from pathlib import Path

from sim.families import FAMILIES, family_suite
from sim.generator import goal_suite, random_suite
from sim.scenario import Scenario, load_scenario

__all__ = [
    "DEFAULT_RANDOM_COUNT",
    "DEFAULT_RANDOM_SEED",
    "DEV_COUNT",
    "DEV_MIN_SEED",
    "DEV_SEED",
    "FAMILY_COUNT",
    "FAMILY_SEED",
    "GOAL_COUNT",
    "GOAL_SEED",
    "SCENARIO_DIR",
    "SUITES",
    "TEST_RANDOM",
    "get_suite",
    "is_dev",
    "scenario_paths",
]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
"""Where the scenario files live (``paper/`` and ``rotation/`` below it)."""
SUITES = ("paper", "rotation", "random", "goal", "dev", "test", *FAMILIES)
"""Every suite name :func:`get_suite` accepts."""
DEFAULT_RANDOM_COUNT = 20
"""Scenarios in the ``random`` suite when no count is given (paper silent)."""
DEFAULT_RANDOM_SEED = 0
"""Seed of the ``random`` suite when none is given."""

DEV_MIN_SEED = 1000
"""Generator seeds from this one up are dev data: the only data a number may be fitted or
chosen on (docs/evaluation.md; decision: docs/decisions/held-out-protocol.md)."""
DEV_SEED = 1000
"""The ``dev`` suite's seed when none is given."""
DEV_COUNT = 40
"""The ``dev`` suite's size when no count is given."""
TEST_RANDOM: tuple[tuple[int, int], ...] = ((100, 2), (100, 3))
"""The random part of ``test``: (count, seed) pairs, reported only."""
FAMILY_COUNT = 30
"""Scenes of a failure-class family when no count is given."""
FAMILY_SEED = 2
"""A family's seed when none is given: its reported (test) scenes."""
GOAL_COUNT = 100
"""Scenes of the ``goal`` suite when no count is given."""
GOAL_SEED = 2
"""The ``goal`` suite's seed when none is given: the goal-driven scenes of test seed 2."""

_FILE_SUITES = {"paper", "rotation"}
_SEEDED = {"random", "goal", "dev", *FAMILIES}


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
    if args and name not in _SEEDED:
        raise ValueError(f"suite: only {sorted(_SEEDED)} take ':COUNT[:SEED]', got {spec!r}")
    if len(args) > 2 or not all(a.isdigit() for a in args):
        raise ValueError(f"suite: expected '{name}:COUNT' or '{name}:COUNT:SEED', got {spec!r}")
    default_count, default_seed = {"dev": (DEV_COUNT, DEV_SEED),
                                   "goal": (GOAL_COUNT, GOAL_SEED)}.get(
        name, (FAMILY_COUNT, FAMILY_SEED) if name in FAMILIES
        else (DEFAULT_RANDOM_COUNT, DEFAULT_RANDOM_SEED))
    if args and count is not None:
        raise ValueError(f"count: given both in {spec!r} and as an argument")
    if len(args) == 2 and seed is not None:
        raise ValueError(f"seed: given both in {spec!r} and as an argument")
    n = int(args[0]) if args else (default_count if count is None else count)
    s = int(args[1]) if len(args) == 2 else (default_seed if seed is None else seed)
    return name, n, s


def is_dev(spec: str, count: int | None = None, seed: int | None = None) -> bool:
    """Whether suite ``spec`` (with ``count``/``seed``) is dev data, i.e. may be fitted on:
    a seeded suite whose seed is at least :data:`DEV_MIN_SEED` (``dev`` always is)."""
    name, _, s = _parse_spec(spec, count, seed)
    return name in _SEEDED and s >= DEV_MIN_SEED


def get_suite(spec: str, count: int | None = None, seed: int | None = None) -> list[Scenario]:
    """The scenarios of suite ``spec`` (a name from :data:`SUITES`, or ``NAME:COUNT[:SEED]``).

    ``count`` and ``seed`` apply to the generated suites only; ``paper``, ``rotation`` and
    ``test`` refuse them rather than silently ignoring them, and ``dev`` refuses a seed below
    :data:`DEV_MIN_SEED` (that would not be dev data).
    """
    name, n, s = _parse_spec(spec, count, seed)
    if name in _FILE_SUITES or name == "test":
        if count is not None or seed is not None:
            raise ValueError(f"suite: {name!r} is a fixed set; count/seed do not apply")
        if name == "test":
            return [*(sc for c, sd in TEST_RANDOM for sc in random_suite(c, sd)),
                    *get_suite("paper"), *get_suite("rotation")]
        return [load_scenario(path) for path in scenario_paths(name)]
    if name in _SEEDED:
        if n < 0:
            raise ValueError(f"count: must be >= 0, got {n}")
        if s < 0:
            raise ValueError(f"seed: must be >= 0, got {s}")
        if name == "dev" and s < DEV_MIN_SEED:
            raise ValueError(f"seed: dev seeds are >= {DEV_MIN_SEED}, got {s} "
                             "(lower seeds are not dev data)")
        if name in FAMILIES:
            return family_suite(name, n, s)
        if name == "goal":
            return goal_suite(n, s)
        return random_suite(n, s)
    raise ValueError(f"suite: unknown suite {spec!r} (known: {', '.join(SUITES)})")
