"""Experience generation for the STA network with the simulator (paper §2.1, Figs. 3a-c).

"The robot is made to approach static and dynamic objects at various orientations and
velocities": each episode here is one robot driving straight at a speed drawn from 2-5
px/sample (§2.1) towards one object — a static box, post or wall placed around its path, or a
walker/box moving at 3-6 px/sample (§2.1) on a course that crosses the robot's path near a
meeting point, from any direction (head-on, transverse, oblique, from behind). The paper's
own ring is simulated with :mod:`sim.world` and :mod:`sim.sensor` directly (the robot's
straight run needs no controller), with its range noise.

Every sensor's readings go through the same fuzzy classifier and temporal order extractor as
at run time; an *experience* is a completed VOC (first near). It is tagged as §2.1 says: 1 if
the object the sensor saw at that first near reading (the simulator's beam owner) was
dynamic, 0 if static. Half the episodes add a static wall farther out, so that sensors also
watch a far background before the object crosses in front of it; the wall is scenery, and
its own experiences are not kept.

The static objects are compact (posts, boxes, walls up to 100 px), as in Fig. 3c. A long
wall met at a grazing angle closes in on a side sensor at several times the robot's speed —
the VOC of a fast dynamic object (Fig. 18's [3, 3] and [2, 3] at 3.2 px/sample); the paper's
examples say its network was not taught such walls as static, and STA by construction cannot
tell the two apart from one sensor's VOC. Rear sensors are left out: §2.1.1 handles them by
a rule, not by the network.

Left out as well, a choice the paper implies but does not state: a *sudden* experience
(one the sensor did not watch close in from far, §2.1.1; see :mod:`.voc`) whose centre-ward
neighbour m saw the same object within the last few samples. Those are the cases Table I
hands to sensor m (Figs. 9, 20): at run time Y_n is then decided by C_m, not by the
network's reading of [0, 0]. Keeping them would teach the network that [0, 0] is often
static, against §2.1 ("[0, 0] ... gets classified as an experience of a dynamic object
irrespective of the robot's velocity").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim.geometry import disc_overlaps_circle, disc_overlaps_polygon
from sim.scenario import ObstacleSpec, SensorSpec
from sim.sensor import RangeSensor
from sim.world import World

from .fuzzy import FuzzyConfig, classify_ranges
from .postprocess import adjacent_table, rear_mask
from .voc import TemporalOrderExtractor, VocConfig


@dataclass(frozen=True)
class DatasetConfig:
    """How many and what kind of simulated approaches make the training set (§2.1)."""

    episodes: int = 3000
    """Simulated approaches; each yields the experiences of all its front sensors."""
    samples: int = 45
    """Samples per episode: long enough for the object to come from out of range to near."""
    robot_speed_range: tuple[float, float] = (2.0, 5.0)
    """px/sample, robot speed drawn uniformly (§2.1: "varied between 2 to 5")."""
    object_speed_range: tuple[float, float] = (3.0, 6.0)
    """px/sample, dynamic object speed drawn uniformly (§2.1: "between 3 and 6")."""
    dynamic_fraction: float = 0.5
    """Share of episodes whose object moves."""
    robot_radius_px: float = 5.0
    """§3: the robot is a circle of radius 5 px; the sensors sit on its rim."""
    sensor: SensorSpec = SensorSpec()
    """The paper's ring (§2.1: 24 sensors, 15° apart, 10° cones)."""
    background_fraction: float = 0.5
    """Share of episodes with a static wall behind the encounter (see ``_background``)."""
    start_clearance_px: float = 40.0
    """Objects are redrawn until none is within this of the robot's centre at sample 0."""
    neighbour_window: int = 5
    """A sudden experience is left out when sensor m saw the object within this many samples
    (the cones leave 5° blind gaps, so m may have lost it a few samples before n picks it up)."""
    holdout_fraction: float = 0.2
    """Share of episodes (the last ones) kept out of training for the confusion matrix."""
    static_side_px: float = 55.0
    """Static objects are centred up to this far either side of the robot's path (paper
    silent; decision: docs/decisions/sta-training-static-side.md)."""
    wall_length_px: tuple[float, float] = (40.0, 100.0)
    """Length range of static walls, at any orientation (up to Fig. 3c's 100 px; longer ones
    met at a grazing angle close in on a side sensor as fast as Fig. 18's walker, see the
    module doc)."""
    meet_side_px: float = 30.0
    """A dynamic object's course crosses at most this far either side of the robot's path
    (§2.1: "at various orientations"; decision: docs/decisions/sta-training-static-side.md)."""

    def __post_init__(self) -> None:
        if self.episodes < 2:
            raise ValueError(f"episodes must be >= 2, got {self.episodes}")
        if self.samples < 2:
            raise ValueError(f"samples must be >= 2, got {self.samples}")
        for key in ("robot_speed_range", "object_speed_range"):
            lo, hi = getattr(self, key)
            if not 0 < lo <= hi:
                raise ValueError(f"{key} must satisfy 0 < low <= high, got {(lo, hi)}")
        if not 0 <= self.dynamic_fraction <= 1:
            raise ValueError(f"dynamic_fraction must be in [0, 1], got {self.dynamic_fraction}")
        if not 0 <= self.background_fraction <= 1:
            raise ValueError(
                f"background_fraction must be in [0, 1], got {self.background_fraction}"
            )
        if not self.start_clearance_px >= 0:
            raise ValueError(
                f"start_clearance_px must be >= 0, got {self.start_clearance_px}"
            )
        if not self.static_side_px >= 0:
            raise ValueError(f"static_side_px must be >= 0, got {self.static_side_px}")
        lo, hi = self.wall_length_px
        if not 0 < lo <= hi:
            raise ValueError(f"wall_length_px must satisfy 0 < low <= high, got {(lo, hi)}")
        if not self.meet_side_px >= 0:
            raise ValueError(f"meet_side_px must be >= 0, got {self.meet_side_px}")
        if self.neighbour_window < 0:
            raise ValueError(f"neighbour_window must be >= 0, got {self.neighbour_window}")
        if not self.robot_radius_px > 0:
            raise ValueError(f"robot_radius_px must be > 0, got {self.robot_radius_px}")
        if not 0 < self.holdout_fraction < 1:
            raise ValueError(f"holdout_fraction must be in (0, 1), got {self.holdout_fraction}")


@dataclass(frozen=True)
class Experiences:
    """Tagged experiences; row i is (v_r, y1, y2) -> tag, from episode ``episode[i]``."""

    inputs: np.ndarray
    """(N, 3) float: robot speed px/sample, far count, medium count."""
    tags: np.ndarray
    """(N,) int: 1 dynamic, 0 static (§2.1)."""
    episode: np.ndarray
    """(N,) int: the episode each experience came from."""
    sensor: np.ndarray
    """(N,) int: the sensor that had it."""
    holdout: np.ndarray
    """(N,) bool: from a held-out episode."""


def _box(cx: float, cy: float, w: float, h: float, angle: float) -> tuple[tuple[float, float],
                                                                           ...]:
    c, s = math.cos(angle), math.sin(angle)
    corners = [(-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)]
    return tuple((cx + c * x - s * y, cy + s * x + c * y) for x, y in corners)


def _episode_object(rng: np.random.Generator, v_r: float, dynamic: bool,
                    config: DatasetConfig) -> ObstacleSpec:
    """One object for a robot starting at the origin heading +y at `v_r` px/sample."""
    if not dynamic:
        kind = rng.choice(["box", "post", "wall"], p=[0.4, 0.2, 0.4])
        # Somewhere the robot will pass close to: ahead along its path, off to either side.
        ahead = rng.uniform(60.0, 110.0 + 0.6 * v_r * config.samples)
        side = rng.uniform(-config.static_side_px, config.static_side_px)
        if kind == "post":
            return ObstacleSpec(id="obj", circle=(side, ahead, float(rng.uniform(4.0, 10.0))))
        if kind == "box":
            w, h = rng.uniform(8.0, 35.0, size=2)
            return ObstacleSpec(id="obj", polygon=_box(side, ahead, w, h,
                                                       float(rng.uniform(0, math.pi))))
        length = rng.uniform(*config.wall_length_px)
        return ObstacleSpec(id="obj", polygon=_box(side, ahead, length, 6.0,
                                                   float(rng.uniform(0, math.pi))))
    v_o = float(rng.uniform(*config.object_speed_range))
    # Courses that meet the robot's path: a meeting time, a lateral miss distance, and an
    # approach direction relative to the robot's heading (0 = from behind, 180 = head-on).
    t_meet = float(rng.uniform(8.0, config.samples - 5.0))
    meet = np.array([rng.uniform(-config.meet_side_px, config.meet_side_px),
                     v_r * t_meet + rng.uniform(-20.0, 20.0)])
    approach = float(rng.uniform(-math.pi, math.pi))
    travel = np.array([-math.sin(approach), -math.cos(approach)])
    velocity = v_o * travel
    start = meet - velocity * t_meet
    if rng.random() < 0.7:
        shape = ObstacleSpec(id="obj", circle=(float(start[0]), float(start[1]),
                                               float(rng.uniform(4.0, 10.0))),
                             velocity=(float(velocity[0]), float(velocity[1])))
    else:
        w, h = rng.uniform(8.0, 30.0, size=2)
        shape = ObstacleSpec(id="obj", polygon=_box(float(start[0]), float(start[1]), w, h,
                                                    float(rng.uniform(0, math.pi))),
                             velocity=(float(velocity[0]), float(velocity[1])))
    return shape


_FUZZY = FuzzyConfig()
_VOC = VocConfig()


def generate_experiences(
    config: DatasetConfig = DatasetConfig(),
    seed: int = 0,
    fuzzy: FuzzyConfig = _FUZZY,
    voc: VocConfig = _VOC,
    progress: Callable[[int], None] | None = None,
) -> Experiences:
    """Simulate `config.episodes` approaches and return their tagged experiences.

    Episode i draws from ``default_rng([seed, i])``, so the data set depends only on the seed
    and the configs. `progress(i)` is called after every episode.
    """
    sensor = RangeSensor(config.sensor, config.robot_radius_px)
    bearings = sensor.bearings_rad
    front = ~rear_mask(bearings)
    adjacent = adjacent_table(bearings)
    n_beams = len(bearings)
    n_train = int(round(config.episodes * (1 - config.holdout_fraction)))
    rows: list[tuple[float, int, int, int, int, int, bool]] = []
    for i in range(config.episodes):
        rng = np.random.default_rng([seed, i])
        v_r = float(rng.uniform(*config.robot_speed_range))
        dynamic = bool(rng.random() < config.dynamic_fraction)
        while True:
            obstacles = [_episode_object(rng, v_r, dynamic, config)]
            if rng.random() < config.background_fraction:
                obstacles.append(_background(rng, v_r, config))
            world = World(obstacles)
            # An object on top of the start would be an experience with no approach at all.
            if not _overlaps((0.0, 0.0, 0.0), config.start_clearance_px, world, 0,
                             len(obstacles)):
                break
        extractor = TemporalOrderExtractor(n_beams, voc)
        last_seen = np.full(n_beams, -10**6)
        for t in range(config.samples):
            pose = (0.0, v_r * t, math.pi / 2)
            ranges, owner = sensor.measure(pose, world.scene(t), rng)
            if _overlaps(pose, config.robot_radius_px, world, t, len(obstacles)):
                break
            classes = classify_ranges(ranges, fuzzy)
            step = extractor.update(ranges, classes)
            for n in np.nonzero(step.completed & front)[0]:
                if owner[n] != 0 or extractor.length[n] > t:
                    # Only the episode's object makes experiences (the background is scenery);
                    # a sequence begun at sample 0 has an unknown past.
                    continue
                if step.sudden[n] and t - last_seen[adjacent[n]] <= config.neighbour_window:
                    continue
                rows.append((v_r, int(step.voc[n, 0]), int(step.voc[n, 1]), int(dynamic), i,
                             int(n), i >= n_train))
            last_seen[owner >= 0] = t
        if progress is not None:
            progress(i)
    if not rows:
        raise ValueError("the simulated episodes produced no experiences; check DatasetConfig")
    arr = np.array(rows, dtype=float)
    return Experiences(
        inputs=arr[:, 0:3].copy(),
        tags=arr[:, 3].astype(np.int64),
        episode=arr[:, 4].astype(np.int64),
        sensor=arr[:, 5].astype(np.int64),
        holdout=arr[:, 6].astype(bool),
    )


def _overlaps(pose: tuple[float, float, float], radius: float, world: World, t: int,
              count: int) -> bool:
    """Whether the robot disc touches any obstacle at sample t: the approach is over."""
    centre = np.array(pose[:2])
    for state in world.states(t)[:count]:
        if state.circle is not None:
            if disc_overlaps_circle(centre, radius, np.array(state.circle)):
                return True
        elif state.polygon is not None and disc_overlaps_polygon(centre, radius, state.polygon):
            return True
    return False


def _background(rng: np.random.Generator, v_r: float, config: DatasetConfig) -> ObstacleSpec:
    """A long static wall farther out than the main object's encounter, so sensors watch
    something at far range before the object crosses in front of it (Fig. 19's VOCs
    [7, 0] and [8, 0]: far for several samples, then suddenly near)."""
    ahead = rng.uniform(110.0, 90.0 + v_r * config.samples)
    side = rng.uniform(-80.0, 80.0)
    length = rng.uniform(120.0, 300.0)
    angle = float(rng.uniform(-0.7, 0.7)) if rng.random() < 0.6 else float(
        rng.uniform(math.pi / 2 - 0.5, math.pi / 2 + 0.5))
    return ObstacleSpec(id="background", polygon=_box(side, ahead, length, 6.0, angle))
