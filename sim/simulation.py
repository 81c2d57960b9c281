"""The run loop: a scenario stepped sample by sample into :class:`SimSample` (architecture.md).

Per call of :meth:`Simulation.step`: the first returns sample 0 (initial sensing, no motion,
zero odometry); each later one moves the obstacles to sample t, moves the robot (the given
command, else the scenario's script, else straight pursuit of its goal), checks for collisions
and senses.

Choices where the paper and docs/design.md are silent:

- Randomness: two independent streams spawned from ``numpy.random.default_rng(seed)``, one
  for odometry and one for the sensor, so changing the sensor (e.g. beam count) leaves the
  odometry noise of a run unchanged. Same seed, same run, bit for bit.
- A script row governs the step from its sample onwards: the motion from t-1 to t uses the
  last row with ``from_sample <= t - 1``.
- Collisions: the robot's disc overlaps an obstacle when the distance from its centre to the
  obstacle's boundary is below its radius (negative inside). Each obstacle entering contact
  counts one collision (also at sample 0); staying in contact does not count again. The robot
  is not stopped: the run goes on, as a test of the perception, not of the physics.
- ``clearance_px`` is the smallest such distance minus the radius (``inf`` in an empty world).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.geometry import FloatArray, point_segment_distance, signed_distance_circle
from sim.kinematics import (
    Pose,
    UnicycleLimits,
    clip_command,
    integrate_pose,
    odometry_increments,
    pursue_goal,
)
from sim.scenario import Scenario
from sim.sensor import RangeSensor
from sim.world import ObjectState, Scene, World

__all__ = ["ObjectState", "SimSample", "Simulation", "signed_distances"]


@dataclass(frozen=True, eq=False)
class SimSample:
    """Everything the simulator knows about one sample: the scan, odometry and ground truth."""

    seq: int
    """Sample index, 0 = initial sensing."""
    ranges_px: np.ndarray
    """(B,) px from each sensor on the rim, ``inf`` = no echo; read-only."""
    bearings_rad: np.ndarray
    """(B,) beam bearings counter-clockwise from the heading; read-only."""
    cone_rad: float
    """Full cone angle of each beam (0 = single ray)."""
    max_range_px: float
    """Readings beyond this are ``inf``."""
    sensor_radius_px: float
    """Distance of the sensors from the robot's centre (its radius)."""
    d_forward_px: float
    """Noisy odometry: forward step from the previous sample."""
    d_theta_rad: float
    """Noisy odometry: turn from the previous sample."""
    robot_pose: tuple[float, float, float]
    """True x px, y px, theta rad."""
    robot_velocity: tuple[float, float]
    """True v px/sample and omega rad/sample of the step into this sample."""
    objects: tuple[ObjectState, ...]
    """Ground truth of every obstacle, in scenario order."""
    beam_owner: tuple[str | None, ...]
    """Obstacle id of each beam's echo, None for no echo."""
    collisions: int
    """Cumulative number of contacts entered so far."""
    clearance_px: float
    """Robot rim to the nearest obstacle boundary now, negative when overlapping."""


def signed_distances(center: tuple[float, float], scene: Scene) -> FloatArray:
    """(M,) distance from a point to each obstacle's boundary in ``scene``, negative inside.

    All polygon edges at once: the distance to each edge and its even-odd crossing are
    elementwise the operations of :func:`signed_distance_polygon` and
    :func:`point_in_polygon` on that polygon (``scene.edge_b`` is each polygon's vertices
    rolled by one, as :func:`polygon_edges` makes them), then the minimum and the crossing
    count per owner: the same numbers as one call per polygon, without a dozen numpy calls
    for each (docs/decisions/same-results-less-time.md).
    """
    c = np.asarray(center, dtype=float).reshape(1, 2)
    out = np.full(len(scene.ids), np.inf)
    owner = scene.edge_owner
    if len(owner):
        a, b = scene.edge_a, scene.edge_b
        d = point_segment_distance(c, a, b)[0]
        px, py = c[:, 0:1], c[:, 1:2]
        ax, ay, bx, by = a[None, :, 0], a[None, :, 1], b[None, :, 0], b[None, :, 1]
        straddles = (ay > py) != (by > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = ax + (py - ay) * (bx - ax) / (by - ay)
        crossings = (straddles & (px < x_cross))[0]
        nearest = np.full(len(scene.ids), np.inf)
        np.minimum.at(nearest, owner, d)
        inside = np.bincount(owner, weights=crossings, minlength=len(scene.ids)) % 2 == 1
        polygons = np.unique(owner)
        out[polygons] = np.where(inside[polygons], -nearest[polygons], nearest[polygons])
    for k, i in enumerate(scene.circle_owner):
        out[i] = signed_distance_circle(c, scene.circles[k])[0]
    return out


class Simulation:
    """Steps a :class:`Scenario`; see the module docstring for the order of events."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        robot = scenario.robot
        self.world = World(scenario.obstacles)
        self.sensor = RangeSensor(scenario.sensor, robot.radius)
        self.limits = UnicycleLimits(robot.max_speed, math.radians(robot.max_turn_deg))
        self._odom_rng, self._sensor_rng = np.random.default_rng(scenario.seed).spawn(2)
        x, y, heading_deg = robot.start
        self._pose: Pose = (float(x), float(y), math.radians(heading_deg))
        self._contacts: frozenset[int] = frozenset()
        self._collisions = 0
        self.sample = 0
        """Index of the sample the next step() returns."""

    @property
    def done(self) -> bool:
        """Whether all ``scenario.samples`` samples have been returned."""
        return self.sample >= self.scenario.samples

    @property
    def pose(self) -> Pose:
        """The robot's true pose at the last returned sample (x px, y px, theta rad)."""
        return self._pose

    def _scenario_command(self) -> tuple[float, float]:
        robot = self.scenario.robot
        if robot.script is not None:
            previous = self.sample - 1
            row = robot.script[0]
            for candidate in robot.script:
                if candidate[0] <= previous:
                    row = candidate
            return clip_command(row[1], math.radians(row[2]), self.limits)
        assert robot.goal is not None  # RobotSpec guarantees goal xor script
        return pursue_goal(self._pose, robot.goal, robot.speed, self.limits)

    def step(self, command: tuple[float, float] | None = None) -> SimSample:
        """Advance to the next sample and return it; ``command`` = (v px, omega rad)/sample."""
        if self.done:
            raise RuntimeError(
                f"simulation of {self.scenario.name!r} is done after "
                f"{self.scenario.samples} samples"
            )
        t = self.sample
        robot = self.scenario.robot
        v, omega = 0.0, 0.0
        d_odom, dtheta_odom = 0.0, 0.0
        if t > 0:
            if command is not None:
                v, omega = clip_command(float(command[0]), float(command[1]), self.limits)
            else:
                v, omega = self._scenario_command()
            self._pose = integrate_pose(self._pose, v, omega)
            d_odom, dtheta_odom = odometry_increments(
                v, omega, robot.odom_noise_forward,
                math.radians(robot.odom_noise_turn_deg), self._odom_rng,
            )

        scene = self.world.scene(t)
        distances = signed_distances((self._pose[0], self._pose[1]), scene)
        contacts = frozenset(int(i) for i in np.flatnonzero(distances < robot.radius))
        self._collisions += len(contacts - self._contacts)
        self._contacts = contacts
        clearance = float(distances.min() - robot.radius) if len(distances) else math.inf

        ranges, owner = self.sensor.measure(self._pose, scene, self._sensor_rng)
        ranges.setflags(write=False)
        ids = scene.ids
        sample = SimSample(
            seq=t,
            ranges_px=ranges,
            bearings_rad=self.sensor.bearings_rad,
            cone_rad=self.sensor.cone_rad,
            max_range_px=self.sensor.max_range_px,
            sensor_radius_px=self.sensor.sensor_radius_px,
            d_forward_px=d_odom,
            d_theta_rad=dtheta_odom,
            robot_pose=self._pose,
            robot_velocity=(v, omega),
            objects=self.world.states(t),
            beam_owner=tuple(ids[o] if o >= 0 else None for o in owner),
            collisions=self._collisions,
            clearance_px=clearance,
        )
        self.sample = t + 1
        return sample
