"""Avoidance controller: a dynamic window over (v, ω) with a time-to-collision cost.

The paper shows avoidance only as an illustration (Fig. 27); this is dynobs' choice, the
dynamic-window approach (Fox, Burgard & Thrun 1997) adapted to moving obstacles:

- Candidate commands are a grid of forward speeds in [0, cruise_speed], ``reverse_steps``
  reverse speeds down to -``reverse_speed_share`` x cruise_speed, and turn rates in
  [-max_turn, max_turn] per sample (within the robot's limits, which the simulator clips to).
  The robot never speeds up beyond its cruise speed: outrunning a walker is not avoiding it,
  and the paper's scenes are set at the robot's cruise speed. Backing away is an addition of
  ours (the paper's robot only drives at it): a stopped robot cannot get out of the way of a
  walker heading at it, and the sonar ring sees behind as well as ahead. A reverse candidate
  earns no progress toward the goal, so the robot backs off only to keep clear.
- Each candidate is rolled out for ``horizon_samples`` with the unicycle midpoint rule.
  Obstacles are the feature extractor's edges (static, sampled as points) and the fused
  tracks. A *dynamic* track is predicted forward by its velocity, so the rollout is tested
  against where the object will be at each future sample; a static track stays put.
  ``treat_all_static`` predicts every track as standing still — the switch that shows what
  classification buys. Two options, additions of ours, both off by default because on dev
  they collided more (docs/decisions/controller-track-prediction.md): a track fusion called
  dynamic within the last ``dynamic_hold_samples`` samples is still predicted by its
  velocity (:class:`DynamicHold`; fusion may call a walker static for a sample or two), and
  a moving track's footprint grows by ``velocity_std_gain`` velocity standard deviations per
  sample ahead.
- The first future sample at which the robot's disc comes within ``safety_margin_px`` of an
  obstacle is the candidate's time to collision (TTC). Costs: heading error to the goal and
  progress toward it, both taken where the rollout comes closest to the goal (a rollout at
  constant speed overshoots a near goal), 1/TTC, low clearance, and the depth of the deepest
  predicted intrusion into the safety margin (an addition of ours: among candidates that all
  predict a contact, the one that keeps farthest from the obstacle wins, not the one nearest
  the goal). The cheapest wins.
- Within ``goal_tolerance_px`` of the goal the robot stops.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from services.types import PoseEstimate, Segment


@dataclass(frozen=True)
class ObstacleTrack:
    """A fused track as the controller needs it: where it is, how it moves, what it is."""

    position: tuple[float, float]
    velocity: tuple[float, float]
    dynamic: bool
    radius_px: float = 6.0
    """Assumed extent of a track around its centre (walkers are ~6 px in the paper's scenes)."""
    speed_std: float = 0.0
    """Standard deviation of the velocity estimate, px/sample (from the track's covariance)."""


@dataclass(frozen=True)
class ControllerConfig:
    """Dynamic-window parameters; robot limits match sim's defaults (RobotSpec)."""

    robot_radius_px: float = 5.0
    """Paper §3: the robot is a circle of radius 5 px."""
    max_speed: float = 6.0
    """px/sample."""
    cruise_speed: float = 3.2
    """px/sample, the paper's typical robot speed (§2.1)."""
    max_turn_rad: float = float(np.radians(30.0))
    """rad/sample."""
    speed_steps: int = 7
    turn_steps: int = 15
    horizon_samples: int = 10
    """How far ahead commands are rolled out."""
    safety_margin_px: float = 3.0
    """Extra clearance beyond touching that counts as a collision in the rollout."""
    goal_tolerance_px: float = 6.0
    heading_weight: float = 1.0
    progress_weight: float = 1.5
    ttc_weight: float = 8.0
    clearance_weight: float = 2.0
    treat_all_static: bool = False
    """Ignore track velocities: every object is predicted to stand still."""
    edge_sample_px: float = 2.0
    """Spacing of points sampled along static edges."""
    reverse_steps: int = 3
    """Reverse speeds in the window, evenly spaced down to the slowest (0 for none)."""
    reverse_speed_share: float = 1.0
    """The fastest reverse speed as a share of cruise_speed (chosen on dev:
    docs/decisions/controller-reverse-and-contact-depth.md)."""
    contact_depth_weight: float = 4.0
    """Cost of the deepest predicted intrusion into the safety margin, per
    (safety_margin_px + robot_radius_px) of depth (chosen on dev, the same decision)."""
    velocity_std_gain: float = 0.0
    """A moving track's predicted footprint grows by this many velocity standard deviations
    per sample ahead (0: the velocity is taken as exact; more collided on dev, the same
    decision)."""
    dynamic_hold_samples: int = 0
    """A track called dynamic within this many samples is predicted by its velocity (0, the
    default: by its label now only; :class:`DynamicHold`; 3 collided more on dev:
    docs/decisions/controller-track-prediction.md)."""

    def __post_init__(self) -> None:
        for name in ("robot_radius_px", "max_speed", "max_turn_rad", "edge_sample_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")
        if not 0 < self.cruise_speed <= self.max_speed:
            raise ValueError("cruise_speed: must be in (0, max_speed]")
        for name in ("speed_steps", "turn_steps", "horizon_samples"):
            if getattr(self, name) < 2:
                raise ValueError(f"{name}: must be >= 2")
        if self.reverse_steps < 0:
            raise ValueError("reverse_steps: must be >= 0")
        if not 0 <= self.reverse_speed_share <= self.max_speed / self.cruise_speed:
            raise ValueError("reverse_speed_share: must be in [0, max_speed / cruise_speed]")
        if not self.contact_depth_weight >= 0:
            raise ValueError("contact_depth_weight: must be >= 0")
        if not self.velocity_std_gain >= 0:
            raise ValueError("velocity_std_gain: must be >= 0")
        if self.dynamic_hold_samples < 0:
            raise ValueError("dynamic_hold_samples: must be >= 0")


class TrackLike(Protocol):
    """What :class:`DynamicHold` reads of a fused track (``protocol.Track`` or
    ``services.fusion.core.FusedTrack``)."""

    @property
    def id(self) -> int: ...
    @property
    def label(self) -> str: ...
    @property
    def position(self) -> tuple[float, float]: ...
    @property
    def velocity(self) -> tuple[float, float]: ...
    @property
    def covariance(self) -> Any: ...


class DynamicHold:
    """The planner's obstacles from fused tracks, remembering which tracks were dynamic.

    A track is predicted as moving (``ObstacleTrack.dynamic``) while fusion calls it dynamic
    and for `hold_samples` samples after it last did (an addition of ours; 0 reads the label
    alone). Samples are counted by the tracks' ``seq``; a ``seq`` that goes back is a new run
    and forgets everything.
    """

    def __init__(self, hold_samples: int) -> None:
        if hold_samples < 0:
            raise ValueError(f"hold_samples: must be >= 0, got {hold_samples}")
        self.hold_samples = hold_samples
        self._last_dynamic: dict[int, int] = {}
        self._seq: int | None = None

    def obstacles(self, seq: int, tracks: Iterable[TrackLike]) -> list[ObstacleTrack]:
        """The obstacles of the tracks of sample `seq`."""
        if self._seq is not None and seq < self._seq:
            self._last_dynamic.clear()
        self._seq = seq
        out = []
        for t in tracks:
            if t.label == "dynamic":
                self._last_dynamic[t.id] = seq
            last = self._last_dynamic.get(t.id)
            held = last is not None and seq - last <= self.hold_samples
            cov = t.covariance
            out.append(ObstacleTrack(position=(float(t.position[0]), float(t.position[1])),
                                     velocity=(float(t.velocity[0]), float(t.velocity[1])),
                                     dynamic=held,
                                     speed_std=_speed_std(cov[2][2], cov[3][3])))
        self._last_dynamic = {i: s for i, s in self._last_dynamic.items()
                              if seq - s < self.hold_samples}
        return out


def _speed_std(var_vx: float, var_vy: float) -> float:
    """The velocity's standard deviation per axis, averaged over the two (px/sample)."""
    return math.sqrt(max(0.0, (float(var_vx) + float(var_vy)) / 2.0))


def config_for_robot(robot: Any, *, treat_all_static: bool = False) -> ControllerConfig:
    """The planner's limits from a scenario's ``[robot]`` (a ``sim.scenario.RobotSpec``).

    The simulator clips commands to the same limits, so the planner never plans what the
    robot cannot do. Shared by the controller node and the in-process runner.
    """
    return ControllerConfig(
        robot_radius_px=float(robot.radius),
        max_speed=float(robot.max_speed),
        cruise_speed=float(robot.speed),
        max_turn_rad=float(np.radians(robot.max_turn_deg)),
        treat_all_static=treat_all_static,
    )


@dataclass(frozen=True)
class Command:
    speed: float
    """px/sample."""
    omega_rad: float
    """rad/sample."""
    reason: str


def _edge_points(segments: Sequence[Segment], spacing_px: float) -> np.ndarray:
    pts = []
    for seg in segments:
        (x0, y0), (x1, y1) = seg.endpoints
        n = max(2, int(np.hypot(x1 - x0, y1 - y0) / spacing_px) + 1)
        s = np.linspace(0.0, 1.0, n)
        pts.append(np.column_stack([x0 + s * (x1 - x0), y0 + s * (y1 - y0)]))
    return np.concatenate(pts) if pts else np.zeros((0, 2))


def _rollouts(
    pose: PoseEstimate, speeds: np.ndarray, turns: np.ndarray, horizon: int
) -> np.ndarray:
    """(C, H, 3) future (x, y, theta) for each candidate, samples 1..H."""
    v = speeds[:, None]
    w = turns[:, None]
    k = np.arange(1, horizon + 1)[None, :]
    theta_before = pose.theta_rad + w * (k - 1)
    mid = theta_before + w / 2
    x = pose.x + np.cumsum(v * np.cos(mid), axis=1)
    y = pose.y + np.cumsum(v * np.sin(mid), axis=1)
    return np.stack([x, y, theta_before + w], axis=2)


def plan(
    pose: PoseEstimate,
    goal: tuple[float, float],
    segments: Sequence[Segment],
    tracks: Sequence[ObstacleTrack],
    config: ControllerConfig,
) -> Command:
    """The best (speed, turn) for this sample; see the module docstring."""
    cfg = config
    to_goal = np.array(goal) - np.array([pose.x, pose.y])
    dist_goal = float(np.hypot(*to_goal))
    if dist_goal <= cfg.goal_tolerance_px:
        return Command(0.0, 0.0, "goal reached")

    fastest_reverse = cfg.reverse_speed_share * cfg.cruise_speed
    reverse = -fastest_reverse * np.arange(cfg.reverse_steps, 0, -1) / max(cfg.reverse_steps, 1)
    speeds = np.concatenate([reverse, np.linspace(0.0, cfg.cruise_speed, cfg.speed_steps)])
    turns = np.linspace(-cfg.max_turn_rad, cfg.max_turn_rad, cfg.turn_steps)
    sv, tw = (a.ravel() for a in np.meshgrid(speeds, turns, indexing="ij"))
    # Never plan to overshoot the goal within one sample.
    sv = np.minimum(sv, dist_goal)
    H = cfg.horizon_samples
    traj = _rollouts(pose, sv, tw, H)  # (C, H, 3)

    static_pts = _edge_points(segments, cfg.edge_sample_px)  # (S, 2)
    clear = np.full(traj.shape[:2], np.inf)  # (C, H) clearance from robot rim
    if len(static_pts):
        # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b: one matrix product instead of a (C, H, S, 2) array.
        xy = traj[:, :, :2].reshape(-1, 2)
        d2 = (
            (xy**2).sum(axis=1)[:, None]
            + (static_pts**2).sum(axis=1)[None, :]
            - 2.0 * xy @ static_pts.T
        )
        nearest = np.sqrt(np.maximum(d2.min(axis=1), 0.0)).reshape(traj.shape[:2])
        clear = np.minimum(clear, nearest - cfg.robot_radius_px)
    if tracks:
        k = np.arange(1, H + 1)[:, None]
        pos = np.array([t.position for t in tracks])  # (T, 2)
        moving = np.array([t.dynamic and not cfg.treat_all_static for t in tracks])  # (T,)
        vel = np.where(moving[:, None], np.array([t.velocity for t in tracks]), 0.0)
        future = pos[None] + k[:, :, None] * vel[None]  # (H, T, 2)
        radii = np.array([t.radius_px for t in tracks])  # (T,); (H, T) when it grows
        if cfg.velocity_std_gain > 0:
            std = np.where(moving, np.array([t.speed_std for t in tracks]), 0.0)
            radii = radii[None, :] + cfg.velocity_std_gain * k * std[None, :]
        # |traj - future| per (C, H, T): np.linalg.norm(..., axis=3) is sqrt(add.reduce(
        # x * x)) over the two coordinates, i.e. sqrt(dx * dx + dy * dy), here without its
        # (C, H, T, 2) temporaries: the same numbers.
        dx = traj[:, :, None, 0] - future[None, :, :, 0]
        dy = traj[:, :, None, 1] - future[None, :, :, 1]
        dx *= dx
        dy *= dy
        dx += dy
        d = np.sqrt(dx) - radii  # (C, H, T)
        clear = np.minimum(clear, d.min(axis=2) - cfg.robot_radius_px)

    hit = clear < cfg.safety_margin_px
    first_hit = np.where(hit.any(axis=1), hit.argmax(axis=1) + 1, H + 1)  # samples to collision
    min_clear = np.clip(clear.min(axis=1), 0.0, 50.0)
    depth = np.maximum(cfg.safety_margin_px - clear, 0.0).max(axis=1)  # px into the margin

    d_goal = np.hypot(goal[0] - traj[:, :, 0], goal[1] - traj[:, :, 1])  # (C, H)
    nearest = d_goal.argmin(axis=1)
    end = traj[np.arange(len(traj)), nearest]
    goal_dir = np.arctan2(goal[1] - end[:, 1], goal[0] - end[:, 0])
    heading_err = np.abs(np.angle(np.exp(1j * (goal_dir - end[:, 2]))))
    heading_err = np.where(d_goal.min(axis=1) <= cfg.goal_tolerance_px, 0.0, heading_err)
    progress = (dist_goal - d_goal.min(axis=1)) / (cfg.cruise_speed * H)
    # Backing away is for getting out of the way, never a way to the goal: a reverse
    # candidate earns no progress (without this the robot would reverse to a goal behind it).
    progress = np.where(sv < 0.0, np.minimum(progress, 0.0), progress)
    cost = (
        cfg.heading_weight * heading_err / np.pi
        - cfg.progress_weight * progress
        + cfg.ttc_weight * np.where(first_hit <= H, 1.0 / first_hit, 0.0)
        + cfg.clearance_weight / (1.0 + min_clear)
        + 0.1 * np.abs(sv - cfg.cruise_speed) / cfg.cruise_speed
        + cfg.contact_depth_weight * depth / (cfg.safety_margin_px + cfg.robot_radius_px)
    )
    best = int(np.argmin(cost))
    reason = "goal"
    if first_hit[best] <= H:
        reason = f"avoid: contact in {int(first_hit[best])} samples"
    elif bool(hit.any()):
        reason = "avoid"
    return Command(float(sv[best]), float(tw[best]), reason)
