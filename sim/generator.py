"""Procedural scenarios: random worlds in the spirit of the paper's simulations (§2.1, §3.1).

The paper trains and tests on scenes where the robot (2–5 px/sample, §2.1) meets static
objects and dynamic ones (3–6 px/sample, §2.1) "at various orientations and velocities"; it
gives no distribution, so this module chooses one and writes it down here:

- The robot starts near the middle of the world with a random heading. It is either
  goal-driven (straight pursuit of a goal about ``samples * speed`` ahead) or scripted: a
  short straight run, then segments of 5–15 samples that each turn at a random rate (one
  segment in three goes straight), at least one of them turning — the rotation the paper
  finds hard for STA (§3.2).
- The robot's *nominal path* is the motion the simulator gives it without a controller
  (the same kinematics, the same script rule). Static objects are kept clear of that whole
  path, not just of the start, so an uncontrolled run never hits a static object and every
  static object is placed beside the path, within sensor range of some part of it.
- 3–8 static objects: boxes, posts (circles) and thin walls 30–45 px long (the walls of
  Fig. 23, Table II), none overlapping another.
- 0–3 dynamic objects (circles), each given a random heading and speed and an *encounter
  sample* at which it is within ``encounter_px`` of the robot's nominal position, so it is
  in sensor range then. A candidate whose predicted gap to the nominal robot ever drops below
  ``min_pass_px``, or that would run through a static object or another dynamic object, is
  drawn again (the paper's objects do not pass through one another).
- Overlap tests use bounding circles: conservative, so objects are never closer than the
  stated gaps.

Every scenario is built as a plain dict and passed through :func:`sim.scenario.parse_scenario`
so it gets the loader's validation, and :func:`sim.scenario.scenario_to_toml` can write it.
Deterministic: the same seed and index give the same scenario, whatever ``count`` a suite has.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.kinematics import Pose, UnicycleLimits, clip_command, integrate_pose, pursue_goal
from sim.scenario import Scenario, parse_scenario

__all__ = ["GeneratorConfig", "nominal_path", "random_scenario", "random_suite"]

_MAX_TRIES = 200
"""Rejection-sampling attempts per object before the object is dropped."""


@dataclass(frozen=True)
class GeneratorConfig:
    """Distributions of the random scenarios; defaults from the paper where it has numbers."""

    samples: int = 60
    """Run length, samples (paper silent; long enough for several encounters)."""
    robot_speed_px: tuple[float, float] = (2.0, 5.0)
    """Robot cruise speed range, px/sample (§2.1: "varied between 2 to 5 pixels per sample")."""
    object_speed_px: tuple[float, float] = (3.0, 6.0)
    """Dynamic object speed range, px/sample (§2.1: "ranged between 3 and 6")."""
    static_count: tuple[int, int] = (3, 8)
    """Inclusive range of the number of static objects (paper silent; Figs. 18–25 have 2–5)."""
    dynamic_count: tuple[int, int] = (0, 3)
    """Inclusive range of the number of dynamic objects (paper silent; Figs. 18–25 have 1–3)."""
    scripted_probability: float = 0.5
    """Chance that the robot follows a turning script rather than pursuing a goal."""
    turn_deg: tuple[float, float] = (3.0, 12.0)
    """Range of |turn rate| of a scripted turning segment, deg/sample (paper silent; above
    the 2 deg/sample at which design §7 calls the robot rotating)."""
    static_offset_px: tuple[float, float] = (15.0, 80.0)
    """Distance of a static object's centre from the path point it is placed beside, px
    (within the 100 px sonar range)."""
    static_gap_px: float = 8.0
    """Least gap between two static objects, and between a static object and the robot's
    nominal path (robot rim), px."""
    encounter_px: tuple[float, float] = (20.0, 60.0)
    """Distance between a dynamic object and the nominal robot at its encounter sample, px."""
    min_pass_px: float = 4.0
    """Least predicted gap between a dynamic object and the nominal robot (rims), px."""
    max_range_px: float = 100.0
    """Sonar range written into each scenario, px (design §6 default)."""
    robot_radius_px: float = 5.0
    """Robot radius, px (§3: "a circle of radius 5 pixels")."""

    def __post_init__(self) -> None:
        if self.samples < 20:
            raise ValueError(f"samples: must be >= 20 to leave room for encounters, "
                             f"got {self.samples}")
        for key in ("robot_speed_px", "object_speed_px", "turn_deg", "static_offset_px",
                    "encounter_px"):
            lo, hi = getattr(self, key)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
                raise ValueError(f"{key}: must be finite with 0 < low <= high, got {(lo, hi)}")
        for key in ("static_count", "dynamic_count"):
            lo_n, hi_n = getattr(self, key)
            if not 0 <= lo_n <= hi_n:
                raise ValueError(f"{key}: must satisfy 0 <= low <= high, got {(lo_n, hi_n)}")
        if not 0.0 <= self.scripted_probability <= 1.0:
            raise ValueError(
                f"scripted_probability: must be in [0, 1], got {self.scripted_probability}"
            )
        for key in ("static_gap_px", "min_pass_px"):
            if not (math.isfinite(getattr(self, key)) and getattr(self, key) >= 0.0):
                raise ValueError(f"{key}: must be finite and >= 0, got {getattr(self, key)}")
        if not self.max_range_px > 0.0:
            raise ValueError(f"max_range_px: must be > 0, got {self.max_range_px}")
        if not self.robot_radius_px > 0.0:
            raise ValueError(f"robot_radius_px: must be > 0, got {self.robot_radius_px}")
        if self.encounter_px[1] >= self.max_range_px:
            raise ValueError(
                f"encounter_px: upper bound {self.encounter_px[1]} must be below "
                f"max_range_px {self.max_range_px} so encounters are in sensor range"
            )


# The robot specs' limits (sim.scenario.RobotSpec defaults); generated scripts stay inside them.
_LIMITS = UnicycleLimits(max_speed_px=6.0, max_turn_rad=math.radians(30.0))


def nominal_path(
    start: Pose,
    samples: int,
    speed_px: float,
    goal: tuple[float, float] | None = None,
    script: list[tuple[int, float, float]] | None = None,
) -> np.ndarray:
    """(samples, 3) robot poses x, y, theta_rad at samples 0.., as the simulator moves it.

    Uses the simulator's rule: the step from t-1 to t follows the last script row with
    ``from_sample <= t - 1``; without a script, straight pursuit of ``goal``. ``start`` has
    its heading in radians.
    """
    if (goal is None) == (script is None):
        raise ValueError("goal: exactly one of goal or script is required")
    poses = np.empty((samples, 3))
    pose: Pose = start
    poses[0] = pose
    for t in range(1, samples):
        if script is not None:
            row = script[0]
            for candidate in script:
                if candidate[0] <= t - 1:
                    row = candidate
            v, w = clip_command(row[1], math.radians(row[2]), _LIMITS)
        else:
            assert goal is not None
            v, w = pursue_goal(pose, goal, speed_px, _LIMITS)
        pose = integrate_pose(pose, v, w)
        poses[t] = pose
    return poses


def _rng_for(rng_or_seed: np.random.Generator | int, index: int) -> np.random.Generator:
    if isinstance(rng_or_seed, np.random.Generator):
        return rng_or_seed
    if isinstance(rng_or_seed, bool) or not isinstance(rng_or_seed, int) or rng_or_seed < 0:
        raise ValueError(f"seed: must be a non-negative integer or a Generator, got "
                         f"{rng_or_seed!r}")
    if index < 0:
        raise ValueError(f"index: must be >= 0, got {index}")
    # Scenario `index` of seed s is the index-th child of SeedSequence(s): independent of how
    # many scenarios a suite asks for.
    return np.random.default_rng(np.random.SeedSequence(rng_or_seed, spawn_key=(index,)))


def _script(rng: np.random.Generator, samples: int, speed: float,
            cfg: GeneratorConfig) -> list[tuple[int, float, float]]:
    rows: list[tuple[int, float, float]] = [(0, speed, 0.0)]
    t = int(rng.integers(2, 6))
    turned = False
    while t < samples - 1:
        straight = rng.random() < 1.0 / 3.0 and turned
        turn = 0.0 if straight else float(
            rng.choice([-1.0, 1.0]) * rng.uniform(*cfg.turn_deg)
        )
        turned = turned or turn != 0.0
        rows.append((t, speed, round(turn, 2)))
        t += int(rng.integers(5, 16))
    return rows


def _static_shape(rng: np.random.Generator, centre: np.ndarray
                  ) -> tuple[dict[str, Any], float]:
    """A box, post or thin wall at ``centre``; returns its obstacle table and bounding radius."""
    kind = rng.choice(["box", "post", "wall"])
    cx, cy = float(centre[0]), float(centre[1])
    if kind == "post":
        r = float(rng.uniform(4.0, 12.0))
        return {"circle": [round(cx, 2), round(cy, 2), round(r, 2)]}, r
    if kind == "wall":
        # Fig. 23 / Table II: long thin static objects 30–45 px.
        half_l, half_w = rng.uniform(15.0, 22.5), rng.uniform(1.5, 2.5)
    else:
        half_l, half_w = rng.uniform(5.0, 20.0), rng.uniform(5.0, 15.0)
    a = float(rng.uniform(0.0, math.pi))
    c, s = math.cos(a), math.sin(a)
    corners = [(half_l, half_w), (-half_l, half_w), (-half_l, -half_w), (half_l, -half_w)]
    # Counter-clockwise order is kept by the rotation.
    polygon = [[round(cx + c * u - s * v, 2), round(cy + s * u + c * v, 2)] for u, v in corners]
    return {"polygon": polygon}, float(math.hypot(half_l, half_w))


def _place_statics(rng: np.random.Generator, path_xy: np.ndarray, cfg: GeneratorConfig
                   ) -> list[tuple[dict[str, Any], np.ndarray, float]]:
    count = int(rng.integers(cfg.static_count[0], cfg.static_count[1] + 1))
    placed: list[tuple[dict[str, Any], np.ndarray, float]] = []
    for _ in range(count):
        for _ in range(_MAX_TRIES):
            anchor = path_xy[int(rng.integers(0, len(path_xy)))]
            bearing = rng.uniform(-math.pi, math.pi)
            dist = rng.uniform(*cfg.static_offset_px)
            centre = anchor + dist * np.array([math.cos(bearing), math.sin(bearing)])
            table, radius = _static_shape(rng, centre)
            to_path = np.hypot(*(path_xy - centre).T).min()
            if to_path < radius + cfg.robot_radius_px + cfg.static_gap_px:
                continue
            if any(np.hypot(*(centre - c)) < radius + r + cfg.static_gap_px
                   for _, c, r in placed):
                continue
            placed.append((table, centre, radius))
            break
    return placed


def _place_dynamics(rng: np.random.Generator, path_xy: np.ndarray,
                    statics: list[tuple[dict[str, Any], np.ndarray, float]],
                    cfg: GeneratorConfig) -> list[dict[str, Any]]:
    count = int(rng.integers(cfg.dynamic_count[0], cfg.dynamic_count[1] + 1))
    samples = len(path_xy)
    t = np.arange(samples)[:, None]
    tracks: list[tuple[np.ndarray, float]] = []
    tables: list[dict[str, Any]] = []
    for _ in range(count):
        for _ in range(_MAX_TRIES):
            radius = float(rng.uniform(4.0, 8.0))
            speed = float(rng.uniform(*cfg.object_speed_px))
            heading = rng.uniform(-math.pi, math.pi)
            velocity = speed * np.array([math.cos(heading), math.sin(heading)])
            t_meet = int(rng.integers(5, samples - 5))
            bearing = rng.uniform(-math.pi, math.pi)
            meet = path_xy[t_meet] + rng.uniform(*cfg.encounter_px) * np.array(
                [math.cos(bearing), math.sin(bearing)]
            )
            start = np.round(meet - velocity * t_meet, 2)
            velocity = np.round(velocity, 3)
            track = start + velocity * t
            gap_robot = np.hypot(*(track - path_xy).T) - radius - cfg.robot_radius_px
            if gap_robot.min() < cfg.min_pass_px:
                continue
            if any(np.hypot(*(track - c).T).min() < radius + r + 1.0 for _, c, r in statics):
                continue
            if any(np.hypot(*(track - other).T).min() < radius + r + 1.0
                   for other, r in tracks):
                continue
            tracks.append((track, radius))
            tables.append({
                "circle": [float(start[0]), float(start[1]), round(radius, 2)],
                "velocity": [float(velocity[0]), float(velocity[1])],
            })
            break
    return tables


def random_scenario(rng_or_seed: np.random.Generator | int, index: int = 0,
                    config: GeneratorConfig | None = None) -> Scenario:
    """One random scenario; an integer seed with ``index`` picks it reproducibly.

    With a ``Generator`` the draws come from it (``index`` only names the scenario).
    """
    cfg = config or GeneratorConfig()
    rng = _rng_for(rng_or_seed, index)
    seeded = not isinstance(rng_or_seed, np.random.Generator)
    name = f"random-{rng_or_seed}-{index:03d}" if seeded else f"random-{index:03d}"

    speed = round(float(rng.uniform(*cfg.robot_speed_px)), 2)
    start_xy = np.round(rng.uniform(150.0, 250.0, size=2), 2)
    heading_deg = round(float(rng.uniform(-180.0, 180.0)), 2)
    start: Pose = (float(start_xy[0]), float(start_xy[1]), math.radians(heading_deg))
    robot: dict[str, Any] = {
        "radius": cfg.robot_radius_px,
        "start": [start[0], start[1], heading_deg],
        "speed": speed,
    }
    scripted = bool(rng.random() < cfg.scripted_probability)
    if scripted:
        script = _script(rng, cfg.samples, speed, cfg)
        robot["script"] = [list(row) for row in script]
        poses = nominal_path(start, cfg.samples, speed, script=script)
    else:
        # Aim a little past where the run ends so the robot never stops short of the goal.
        reach = speed * cfg.samples * 1.2
        aim = math.radians(heading_deg) + rng.uniform(-math.pi / 4.0, math.pi / 4.0)
        goal = (round(start[0] + reach * math.cos(aim), 2),
                round(start[1] + reach * math.sin(aim), 2))
        robot["goal"] = list(goal)
        poses = nominal_path(start, cfg.samples, speed, goal=goal)
    path_xy = poses[:, :2]

    statics = _place_statics(rng, path_xy, cfg)
    dynamics = _place_dynamics(rng, path_xy, statics, cfg)
    obstacles = [{"id": f"static-{i}", **table} for i, (table, _, _) in enumerate(statics)]
    obstacles += [{"id": f"dynamic-{i}", **table} for i, table in enumerate(dynamics)]

    motion = "scripted with turns" if scripted else "goal-driven"
    data: dict[str, Any] = {
        "name": name,
        "description": (f"Generated: {len(statics)} static and {len(dynamics)} dynamic "
                        f"objects, robot {motion} at {speed} px/sample"),
        "samples": cfg.samples,
        "seed": int(rng.integers(0, 2**31 - 1)),
        "sensor": {"max_range": cfg.max_range_px},
        "robot": robot,
        "obstacle": obstacles,
    }
    return parse_scenario(data, source=f"<generator {name}>")


def random_suite(count: int, seed: int = 0, config: GeneratorConfig | None = None
                 ) -> list[Scenario]:
    """``count`` random scenarios; scenario i is the same whatever ``count`` is."""
    if count < 0:
        raise ValueError(f"count: must be >= 0, got {count}")
    return [random_scenario(seed, i, config) for i in range(count)]


def goal_suite(count: int, seed: int = 0, config: GeneratorConfig | None = None
               ) -> list[Scenario]:
    """The first ``count`` goal-driven scenarios of :func:`random_suite` with ``seed``, in
    order and under their own names (``random-SEED-INDEX``): the closed-loop scenes of that
    suite, the scripted ones skipped. ValueError if the generator cannot make that many (it
    makes a scripted scene with ``scripted_probability``, so 1 never gives one)."""
    if count < 0:
        raise ValueError(f"count: must be >= 0, got {count}")
    cfg = config or GeneratorConfig()
    if count and cfg.scripted_probability >= 1.0:
        raise ValueError("goal-driven scenes: scripted_probability is 1, so there are none")
    out: list[Scenario] = []
    index = 0
    while len(out) < count:
        scenario = random_scenario(seed, index, cfg)
        if scenario.robot.goal is not None:
            out.append(scenario)
        index += 1
    return out
