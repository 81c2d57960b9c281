"""Scene families for the failure classes of issue #12: each makes one hard situation happen.

The random suite (:mod:`sim.generator`) meets these situations only now and then; each family
here builds every scene around one of them, so a method's F1 on it is a figure about that
situation. The rest of a scene comes from the random generator's rules (robot speeds 2-5
px/sample and object speeds 3-6 px/sample, paper §2.1; static boxes, posts and walls kept
clear of the robot's nominal path; :class:`sim.generator.GeneratorConfig`).

- ``crossing`` (paper §3.1, Fig. 24): two walkers whose straight courses cross at an angle of
  40-140°, the second passing the crossing point 1-4 samples after the first, so that a
  five-sample window holds both near the same place, while at every instant they are at most
  ``crossing_clearance_px`` apart rim to rim (and never overlap). The crossing point lies
  20-60 px from the robot's nominal position at the crossing. Robot goal-driven.
- ``long-edge`` (§3.2.2, Fig. 28's bar B): one or two thin bars (30-60 px by 3-5 px) moving
  along their own long axis, 3-6 px/sample, passing the robot side-on (the robot-to-bar
  bearing at the encounter within 30° of the bar's normal), so what the sensor sees is a long
  edge sliding along itself: its ends are where the beams stop seeing it, and an edge's
  endpoints, centre and line barely move (the PEMD/PDMD view, §2.2.2). Robot goal-driven.
- ``turning`` (§3.2, STA "susceptible to rotation" §3.2.1): a scripted robot that turns at
  every step (segments of 5-15 samples at 4-12 deg/sample, either sign; no straight segment,
  so |omega| > 2 deg/sample, design §7's rotating threshold, from sample 1 on), and 1-3
  walkers that start beyond sensor range and come within 20-60 px of it, so each is first met
  while the robot turns.

Deterministic like the random suite: scene ``index`` of ``seed`` is the index-th child of
``SeedSequence(seed)`` (salted per family, so ``crossing`` seed 2 and ``random`` seed 2 are
not the same draws), whatever ``count`` a suite has. Every scene goes through
:func:`sim.scenario.parse_scenario`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim.generator import GeneratorConfig, nominal_path
from sim.generator import _place_statics as place_statics
from sim.scenario import Scenario, parse_scenario

__all__ = ["FAMILIES", "FamilyConfig", "family_scenario", "family_suite"]

_MAX_TRIES = 500
"""Rejection-sampling attempts for a family's defining objects before the scene is redrawn."""
_SALT = {"crossing": 0x1C505, "long-edge": 0x10E06, "turning": 0x7075}
"""Per-family salt of the seed sequence (any fixed distinct numbers)."""


@dataclass(frozen=True)
class FamilyConfig:
    """The distributions of the family scenes (paper silent but for the speeds, §2.1)."""

    samples: int = 40
    """Run length, samples: room for the encounter and a few samples on either side."""
    base: GeneratorConfig = field(default_factory=lambda: GeneratorConfig(
        samples=40, static_count=(2, 5)))
    """Robot speeds, object speeds, static objects and gaps, as in the random suite."""
    crossing_angle_deg: tuple[float, float] = (40.0, 140.0)
    """Angle between the two walkers' courses (Fig. 24: 40°)."""
    crossing_gap_samples: tuple[float, float] = (1.0, 4.0)
    """How long after the first walker the second passes the crossing point (Fig. 24: 4)."""
    crossing_clearance_px: float = 15.0
    """At most this rim-to-rim gap between the walkers at their closest (Fig. 24: ~9 px)."""
    bar_length_px: tuple[float, float] = (30.0, 60.0)
    """Long side of a moving bar (Fig. 28's B: 25 px; Table II's walls 30-45 px)."""
    bar_width_px: tuple[float, float] = (3.0, 5.0)
    """Short side of a moving bar (Fig. 28: 3 px)."""
    bar_count: tuple[int, int] = (1, 2)
    """Inclusive range of the number of moving bars in a long-edge scene."""
    side_on_deg: float = 30.0
    """Largest angle between the robot-to-bar bearing at the encounter and the bar's normal."""
    turn_deg: tuple[float, float] = (4.0, 12.0)
    """|turn rate| of every segment of a turning scene, deg/sample (above design §7's 2)."""
    walker_count: tuple[int, int] = (1, 3)
    """Inclusive range of the walkers of a turning scene."""
    enter_margin_px: float = 10.0
    """A turning scene's walker starts at least this far beyond sensor range (rim)."""

    def __post_init__(self) -> None:
        if self.samples < 20 or self.base.samples != self.samples:
            raise ValueError(f"samples: must be >= 20 and equal base.samples, got "
                             f"{self.samples} and {self.base.samples}")
        for key in ("crossing_angle_deg", "crossing_gap_samples", "bar_length_px",
                    "bar_width_px", "turn_deg"):
            lo, hi = getattr(self, key)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
                raise ValueError(f"{key}: must be finite with 0 < low <= high, got {(lo, hi)}")
        for key in ("bar_count", "walker_count"):
            lo_n, hi_n = getattr(self, key)
            if not 1 <= lo_n <= hi_n:
                raise ValueError(f"{key}: must satisfy 1 <= low <= high, got {(lo_n, hi_n)}")


def _rng(family: str, seed: int, index: int) -> np.random.Generator:
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    if index < 0:
        raise ValueError(f"index: must be >= 0, got {index}")
    return np.random.default_rng(np.random.SeedSequence([_SALT[family], seed],
                                                        spawn_key=(index,)))


def _unit(angle_rad: float) -> np.ndarray:
    return np.array([math.cos(angle_rad), math.sin(angle_rad)])


def _goal_robot(rng: np.random.Generator, cfg: FamilyConfig
                ) -> tuple[dict[str, Any], np.ndarray]:
    """A goal-driven robot as the random generator draws one; its table and nominal path."""
    speed = round(float(rng.uniform(*cfg.base.robot_speed_px)), 2)
    start_xy = np.round(rng.uniform(150.0, 250.0, size=2), 2)
    heading_deg = round(float(rng.uniform(-180.0, 180.0)), 2)
    reach = speed * cfg.samples * 1.2
    goal = (round(float(start_xy[0]) + reach * math.cos(math.radians(heading_deg)), 2),
            round(float(start_xy[1]) + reach * math.sin(math.radians(heading_deg)), 2))
    start = (float(start_xy[0]), float(start_xy[1]), math.radians(heading_deg))
    robot = {"radius": cfg.base.robot_radius_px, "start": [start[0], start[1], heading_deg],
             "speed": speed, "goal": list(goal)}
    return robot, nominal_path(start, cfg.samples, speed, goal=goal)[:, :2]


def _turning_robot(rng: np.random.Generator, cfg: FamilyConfig
                   ) -> tuple[dict[str, Any], np.ndarray]:
    """A scripted robot turning at every step (no straight segment)."""
    speed = round(float(rng.uniform(*cfg.base.robot_speed_px)), 2)
    start_xy = np.round(rng.uniform(150.0, 250.0, size=2), 2)
    heading_deg = round(float(rng.uniform(-180.0, 180.0)), 2)
    script: list[tuple[int, float, float]] = []
    t = 0
    while t < cfg.samples - 1:
        turn = float(rng.choice([-1.0, 1.0]) * rng.uniform(*cfg.turn_deg))
        script.append((t, speed, round(turn, 2)))
        t += int(rng.integers(5, 16))
    start = (float(start_xy[0]), float(start_xy[1]), math.radians(heading_deg))
    robot = {"radius": cfg.base.robot_radius_px, "start": [start[0], start[1], heading_deg],
             "speed": speed, "script": [list(row) for row in script]}
    return robot, nominal_path(start, cfg.samples, speed, script=script)[:, :2]


def _clear_of(track: np.ndarray, radius: float, path_xy: np.ndarray,
              statics: list[tuple[dict[str, Any], np.ndarray, float]],
              cfg: FamilyConfig, robot_gap_px: np.ndarray | None = None) -> bool:
    """Whether a (T, 2) centre track of bounding `radius` keeps clear of robot and statics."""
    gap = (np.hypot(*(track - path_xy).T) - radius - cfg.base.robot_radius_px
           if robot_gap_px is None else robot_gap_px)
    if gap.min() < cfg.base.min_pass_px:
        return False
    return all(np.hypot(*(track - c).T).min() >= radius + r + 1.0 for _, c, r in statics)


def _circle(start: np.ndarray, velocity: np.ndarray, radius: float) -> dict[str, Any]:
    return {"circle": [float(start[0]), float(start[1]), round(radius, 2)],
            "velocity": [float(velocity[0]), float(velocity[1])]}


def _crossing_pair(rng: np.random.Generator, path_xy: np.ndarray,
                   statics: list[tuple[dict[str, Any], np.ndarray, float]],
                   cfg: FamilyConfig) -> list[dict[str, Any]] | None:
    """Two walkers crossing each other's course 1-4 samples apart (Fig. 24)."""
    t = np.arange(cfg.samples)[:, None]
    for _ in range(_MAX_TRIES):
        t_cross = int(rng.integers(8, cfg.samples - 8))
        point = path_xy[t_cross] + rng.uniform(20.0, 60.0) * _unit(rng.uniform(-math.pi,
                                                                                math.pi))
        heading_a = rng.uniform(-math.pi, math.pi)
        heading_b = heading_a + rng.choice([-1.0, 1.0]) * math.radians(
            rng.uniform(*cfg.crossing_angle_deg))
        gap_samples = rng.uniform(*cfg.crossing_gap_samples)
        radii = rng.uniform(4.0, 6.0, size=2)
        walkers = []
        for heading, at, radius in ((heading_a, t_cross, radii[0]),
                                    (heading_b, t_cross + gap_samples, radii[1])):
            velocity = np.round(rng.uniform(*cfg.base.object_speed_px) * _unit(heading), 3)
            start = np.round(point - velocity * at, 2)
            walkers.append((start, velocity, float(radius), start + velocity * t))
        (_, _, ra, ta), (_, _, rb, tb) = walkers
        rim_gap = np.hypot(*(ta - tb).T) - ra - rb
        if not 1.0 <= rim_gap.min() <= cfg.crossing_clearance_px:
            continue
        if not all(_clear_of(track, r, path_xy, statics, cfg) for _, _, r, track in walkers):
            continue
        return [_circle(s, v, r) for s, v, r, _ in walkers]
    return None


def _rectangle(centre: np.ndarray, axis_rad: float, length: float, width: float
               ) -> list[list[float]]:
    u, n = _unit(axis_rad), _unit(axis_rad + math.pi / 2.0)
    corners = [(0.5, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.5, -0.5)]  # counter-clockwise
    return [[round(float(c), 2) for c in centre + a * length * u + b * width * n]
            for a, b in corners]


def _rectangle_gap(track: np.ndarray, axis_rad: float, length: float, width: float,
                   points: np.ndarray) -> np.ndarray:
    """(T,) distance from each point to the rectangle centred at each track row."""
    rel = points - track
    u, n = _unit(axis_rad), _unit(axis_rad + math.pi / 2.0)
    along = np.maximum(np.abs(rel @ u) - length / 2.0, 0.0)
    across = np.maximum(np.abs(rel @ n) - width / 2.0, 0.0)
    return np.hypot(along, across)


def _moving_bars(rng: np.random.Generator, path_xy: np.ndarray,
                 statics: list[tuple[dict[str, Any], np.ndarray, float]],
                 cfg: FamilyConfig) -> list[dict[str, Any]] | None:
    """1-2 bars sliding along their own long axis past the robot, side-on (Fig. 28's B)."""
    count = int(rng.integers(cfg.bar_count[0], cfg.bar_count[1] + 1))
    t = np.arange(cfg.samples)[:, None]
    placed: list[tuple[np.ndarray, float]] = []
    tables: list[dict[str, Any]] = []
    for _ in range(count):
        for _ in range(_MAX_TRIES):
            t_meet = int(rng.integers(6, cfg.samples - 6))
            bearing = rng.uniform(-math.pi, math.pi)
            centre = path_xy[t_meet] + rng.uniform(25.0, 60.0) * _unit(bearing)
            axis = bearing + math.pi / 2.0 + math.radians(rng.uniform(-cfg.side_on_deg,
                                                                      cfg.side_on_deg))
            length = float(rng.uniform(*cfg.bar_length_px))
            width = float(rng.uniform(*cfg.bar_width_px))
            speed = float(rng.uniform(*cfg.base.object_speed_px)) * rng.choice([-1.0, 1.0])
            velocity = np.round(speed * _unit(axis), 3)
            start = np.round(centre - velocity * t_meet, 2)
            track = start + velocity * t
            gap = (_rectangle_gap(track, axis, length, width, path_xy)
                   - cfg.base.robot_radius_px)
            half_diag = 0.5 * math.hypot(length, width)
            if not _clear_of(track, half_diag, path_xy, statics, cfg, robot_gap_px=gap):
                continue
            if any(np.hypot(*(track - other).T).min() < half_diag + r + 1.0
                   for other, r in placed):
                continue
            placed.append((track, half_diag))
            tables.append({"polygon": _rectangle(start, axis, length, width),
                           "velocity": [float(velocity[0]), float(velocity[1])]})
            break
        else:
            return None
    return tables


def _entering_walkers(rng: np.random.Generator, path_xy: np.ndarray,
                      statics: list[tuple[dict[str, Any], np.ndarray, float]],
                      cfg: FamilyConfig) -> list[dict[str, Any]] | None:
    """1-3 walkers that start beyond sensor range and come within 20-60 px of the robot."""
    count = int(rng.integers(cfg.walker_count[0], cfg.walker_count[1] + 1))
    t = np.arange(cfg.samples)[:, None]
    tracks: list[tuple[np.ndarray, float]] = []
    tables: list[dict[str, Any]] = []
    for _ in range(count):
        for _ in range(_MAX_TRIES):
            radius = float(rng.uniform(4.0, 8.0))
            velocity = np.round(rng.uniform(*cfg.base.object_speed_px)
                                * _unit(rng.uniform(-math.pi, math.pi)), 3)
            t_meet = int(rng.integers(10, cfg.samples - 5))
            meet = path_xy[t_meet] + rng.uniform(20.0, 60.0) * _unit(rng.uniform(-math.pi,
                                                                                 math.pi))
            start = np.round(meet - velocity * t_meet, 2)
            track = start + velocity * t
            rim = np.hypot(*(track[0] - path_xy[0])) - radius - cfg.base.robot_radius_px
            if rim < cfg.base.max_range_px + cfg.enter_margin_px:
                continue
            if not _clear_of(track, radius, path_xy, statics, cfg):
                continue
            if any(np.hypot(*(track - o).T).min() < radius + r + 1.0 for o, r in tracks):
                continue
            tracks.append((track, radius))
            tables.append(_circle(start, velocity, radius))
            break
        else:
            return None
    return tables


_Builder = Callable[[np.random.Generator, np.ndarray,
                     list[tuple[dict[str, Any], np.ndarray, float]], FamilyConfig],
                    list[dict[str, Any]] | None]
_FAMILY: dict[str, tuple[bool, _Builder, str]] = {
    "crossing": (False, _crossing_pair, "two walkers crossing 1-4 samples apart"),
    "long-edge": (False, _moving_bars, "bars moving along their own long edge"),
    "turning": (True, _entering_walkers, "walkers first met while the robot turns"),
}
FAMILIES: tuple[str, ...] = tuple(_FAMILY)
"""The family names, as ``sim.suites`` offers them."""


def family_scenario(family: str, seed: int, index: int = 0,
                    config: FamilyConfig | None = None) -> Scenario:
    """Scene ``index`` of ``family`` with ``seed`` (deterministic; see the module docstring)."""
    if family not in _FAMILY:
        raise ValueError(f"family: unknown {family!r} (known: {', '.join(FAMILIES)})")
    cfg = config or FamilyConfig()
    turning, build, what = _FAMILY[family]
    rng = _rng(family, seed, index)
    for _ in range(_MAX_TRIES):
        robot, path_xy = (_turning_robot if turning else _goal_robot)(rng, cfg)
        statics = place_statics(rng, path_xy, cfg.base)
        movers = build(rng, path_xy, statics, cfg)
        if movers is not None:
            break
    else:
        raise RuntimeError(f"{family} seed {seed} index {index}: no scene after {_MAX_TRIES} "
                           "tries")
    name = f"{family}-{seed}-{index:03d}"
    obstacles = [{"id": f"static-{i}", **table} for i, (table, _, _) in enumerate(statics)]
    obstacles += [{"id": f"dynamic-{i}", **table} for i, table in enumerate(movers)]
    data: dict[str, Any] = {
        "name": name,
        "description": f"Family {family}: {what}; {len(statics)} static objects",
        "samples": cfg.samples,
        "seed": int(rng.integers(0, 2**31 - 1)),
        "sensor": {"max_range": cfg.base.max_range_px},
        "robot": robot,
        "obstacle": obstacles,
    }
    return parse_scenario(data, source=f"<family {name}>")


def family_suite(family: str, count: int, seed: int,
                 config: FamilyConfig | None = None) -> list[Scenario]:
    """``count`` scenes of ``family``; scene i is the same whatever ``count`` is."""
    if count < 0:
        raise ValueError(f"count: must be >= 0, got {count}")
    return [family_scenario(family, seed, i, config) for i in range(count)]
