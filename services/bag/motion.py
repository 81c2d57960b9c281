"""Where the scanner was at each scan of a bag: the odometry a bag source publishes (issue #11).

The simulator publishes ``sim/odom`` as per-sample increments (forward step, turn; design §3's
kinematics ``x += d cos(θ + dθ/2)``, ``y += d sin(θ + dθ/2)``, ``θ += dθ``). A bag source gives
the same increments from one of these, chosen once per run (:func:`choose`):

- ``topic``: a ``nav_msgs/Odometry`` topic (``--odom-topic``), its poses interpolated to each
  scan's header stamp;
- ``tf``: the ``/tf`` transform ``odom -> base_link`` (frames configurable), likewise;
- ``scan-matching``: the scanner's own motion, each scan registered against a local map of
  recent keyframes (:class:`ScanMatcher`, an addition for recordings without odometry, e.g.
  ``negative_2``);
- ``stationary``: no odometry at all; every increment is 0, so the world frame is the laser
  frame of the first scan (x forward, y left) and a position / ``px_per_m`` is metres in it.

Increments are the motion from scan k-1 to scan k; scan 0's are 0 (design §3: sample 0 is the
initial sensing): the displacement projected on the mid-step heading (forward) and on its
left normal (sideways, ``d_lateral``), and the turn. Integrated by design §3's kinematics with
the sideways term (``MapBuilder.update``) they give back the poses exactly. The sideways step
matters for a laser mounted off the robot's turning centre (``negative_2``'s right_scan):
while the robot turns, the laser moves sideways, and dropping that step drifted the
integrated pose 1–2 m from the scan-matched one over the recording
(docs/decisions/bag-scan-matching.md). The laser's mounting offset on the base is not applied
(the poses are the laser's own).

Pure numpy; :class:`ScanMatcher` uses ``small_gicp`` (PyPI), imported when it runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from services.types import ScanData

OdomSource = Literal["auto", "topic", "tf", "scan-matching", "stationary"]
ODOM_SOURCES: tuple[OdomSource, ...] = ("auto", "topic", "tf", "scan-matching", "stationary")

__all__ = [
    "ODOM_SOURCES",
    "OdomSource",
    "ScanMatchConfig",
    "ScanMatcher",
    "increments_from_poses",
    "interpolate_poses",
    "scan_points_m",
    "self_echo_beams",
]


def _wrap(a: np.ndarray | float) -> np.ndarray:
    return np.asarray((np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi)


def interpolate_poses(table: np.ndarray, stamps_s: Sequence[float] | np.ndarray) -> np.ndarray:
    """(N, 3) ``[x, y, yaw]`` of a pose table ``[stamp, x, y, yaw]`` (sorted by stamp) at each
    of `stamps_s`, linear in x, y and the unwrapped yaw; held constant before the first and
    after the last row."""
    t = np.asarray(table, dtype=np.float64).reshape(-1, 4)
    if t.shape[0] == 0:
        raise ValueError("pose table is empty")
    s = np.asarray(stamps_s, dtype=np.float64)
    yaw = np.unwrap(t[:, 3])
    return np.column_stack([np.interp(s, t[:, 0], t[:, 1]), np.interp(s, t[:, 0], t[:, 2]),
                            np.interp(s, t[:, 0], yaw)])


def increments_from_poses(poses_m: np.ndarray, px_per_m: float) -> np.ndarray:
    """(N, 3) ``[d_forward px, d_theta rad, d_lateral px]`` per scan of (N, 3) poses
    ``[x m, y m, yaw]``; row 0 is zeros (see the module docstring)."""
    p = np.asarray(poses_m, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((p.shape[0], 3))
    if p.shape[0] < 2:
        return out
    d_theta = _wrap(np.diff(p[:, 2]))
    heading = p[:-1, 2] + 0.5 * d_theta
    dx, dy = np.diff(p[:, 0]), np.diff(p[:, 1])
    c, s = np.cos(heading), np.sin(heading)
    out[1:, 0] = (dx * c + dy * s) * px_per_m
    out[1:, 1] = d_theta
    out[1:, 2] = (-dx * s + dy * c) * px_per_m
    return out


def travel_direction(poses_m: np.ndarray, min_step_m: float = 0.01) -> float:
    """The direction, in the scanner's own frame, in which the scanner travels (rad): the
    circular mean of its steps of at least `min_step_m`, 0 without any.

    A laser mounted sideways (``negative_2``'s right_scan) sees the robot drive along its own
    y axis; design §3's (forward, turn) kinematics can carry that motion only in a frame
    whose x axis points where the robot drives."""
    p = np.asarray(poses_m, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] < 2:
        return 0.0
    d = np.diff(p[:, :2], axis=0)
    c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
    local = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    moving = np.hypot(local[:, 0], local[:, 1]) >= min_step_m
    if not moving.any():
        return 0.0
    u = local[moving] / np.hypot(local[moving, 0], local[moving, 1])[:, None]
    return float(math.atan2(u[:, 1].sum(), u[:, 0].sum()))


def scan_points_m(scan: ScanData, px_per_m: float) -> np.ndarray:
    """(M, 2) echoes of `scan` in its own frame, metres (no-echo beams left out)."""
    echo = np.isfinite(scan.ranges_px)
    r = scan.ranges_px[echo] / px_per_m
    b = scan.bearings_rad[echo]
    return np.column_stack([r * np.cos(b), r * np.sin(b)])


@dataclass(frozen=True)
class ScanMatchConfig:
    """Scan-to-local-map registration with small_gicp's point-to-point ICP (metres).

    Not from the paper (it had wheel odometry); values for an indoor 2-D laser (decision:
    docs/decisions/bag-scan-matching.md)."""

    downsampling_m: float = 0.05
    """Voxel size the clouds are thinned to before matching (one px at px_per_m 20)."""
    max_correspondence_m: float = 0.5
    """Farthest pair of points ICP may match."""
    max_iterations: int = 50
    keyframe_m: float = 0.3
    """A scan becomes the new keyframe once the scanner moved this far from the last one."""
    keyframe_rad: float = math.radians(10.0)
    """... or turned this much."""
    map_keyframes: int = 20
    """Each scan is registered against the union of this many latest keyframes, placed at
    their matched poses (a local map, about 6 m of travel); 1: against the last keyframe
    alone. Chosen on synthetic dev runs (docs/decisions/bag-scan-matching.md)."""
    min_points: int = 20
    """Fewer echoes than this: no match, the scanner is taken to keep its last velocity."""
    self_echo_range_m: float = 1.0
    """Self echoes (:func:`self_echo_beams`): a beam whose echo stays within this range ..."""
    self_echo_spread_m: float = 0.02
    """... and within this interquartile spread over the recording ..."""
    self_echo_fraction: float = 0.9
    """... in at least this fraction of its scans sees the robot's own body, not the world."""

    def __post_init__(self) -> None:
        for name in ("downsampling_m", "max_correspondence_m", "keyframe_m", "keyframe_rad",
                     "self_echo_range_m", "self_echo_spread_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        if self.map_keyframes < 1:
            raise ValueError(f"map_keyframes: must be >= 1, got {self.map_keyframes!r}")
        if self.max_iterations < 1 or self.min_points < 3:
            raise ValueError("max_iterations: must be >= 1; min_points: must be >= 3")
        if not 0.0 < self.self_echo_fraction <= 1.0:
            raise ValueError(
                f"self_echo_fraction: must be in (0, 1], got {self.self_echo_fraction!r}")


def self_echo_beams(scans: Sequence[ScanData], px_per_m: float,
                    config: ScanMatchConfig | None = None) -> np.ndarray:
    """(B,) which beams see the robot's own body in a recording of a *moving* scanner: their
    echo is near (``self_echo_range_m``), present in most scans (``self_echo_fraction``) and
    still (interquartile range ``self_echo_spread_m``) while the world moves past. All False
    when the scans differ in beam count.

    Registering those echoes pulls every match towards no motion: they lie at the same place
    in every scan (docs/decisions/bag-scan-matching.md). The thresholds are set from what a
    body is (a mast, a bumper, a cable within a metre of the laser, still to the centimetre),
    not measured on any recording's score."""
    cfg = config or ScanMatchConfig()
    if not scans or len({s.ranges_px.shape[0] for s in scans}) != 1:
        return np.zeros(scans[0].ranges_px.shape[0] if scans else 0, dtype=bool)
    r = np.stack([np.asarray(s.ranges_px, dtype=float) for s in scans]) / px_per_m
    echo = np.isfinite(r)
    often = echo.mean(axis=0) >= cfg.self_echo_fraction
    out = np.zeros(r.shape[1], dtype=bool)
    if not often.any():
        return out
    seen = np.where(echo[:, often], r[:, often], np.nan)
    q25, q50, q75 = np.nanpercentile(seen, [25, 50, 75], axis=0)
    out[often] = (q50 <= cfg.self_echo_range_m) & (q75 - q25 <= cfg.self_echo_spread_m)
    return out


def _se2(x: float, y: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _transformed(cloud: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(M, 3) points of `cloud` moved by the 4x4 transform `T`."""
    return np.asarray(cloud @ T[:3, :3].T + T[:3, 3])


def _local_map(keys: Sequence[tuple[np.ndarray, np.ndarray]]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The latest keyframe's pose T_world_key, its inverse, and the local map in its frame:
    every keyframe's cloud (each in its own frame, at pose T_world_key_i) moved into it."""
    key_pose, key_cloud = keys[-1]
    to_key = np.linalg.inv(key_pose)
    target = np.concatenate([_transformed(c, to_key @ pose) for pose, c in keys[:-1]]
                            + [key_cloud])
    return key_pose, to_key, target


def _xyyaw(T: np.ndarray) -> tuple[float, float, float]:
    return float(T[0, 3]), float(T[1, 3]), math.atan2(float(T[1, 0]), float(T[0, 0]))


class ScanMatcher:
    """The scanner's pose at each scan from the scans alone (an addition for bags without
    odometry): each scan is registered against a local map, the last ``map_keyframes``
    keyframes at their matched poses, starting from the constant-velocity guess; a scan
    becomes a keyframe after ``keyframe_m``/``keyframe_rad`` of motion from the last one.
    The beams that see the robot's own body (:func:`self_echo_beams`) are left out.

    ``small_gicp`` works in 3-D: the points get z = 0 and the result is read back as x, y,
    yaw. Deterministic (single-threaded).
    """

    def __init__(self, config: ScanMatchConfig | None = None) -> None:
        self.config = config or ScanMatchConfig()
        self.failed = 0
        """Scans that could not be matched (too few points): their motion was extrapolated."""
        self.self_echoes = 0
        """Beams left out of every match as the robot's own body (:func:`self_echo_beams`)."""

    def poses(self, scans: Sequence[ScanData], px_per_m: float) -> np.ndarray:
        """(N, 3) ``[x m, y m, yaw]`` of each scan in the frame of the first."""
        import small_gicp

        cfg = self.config
        out = np.zeros((len(scans), 3))
        if not scans:
            return out
        body = self_echo_beams(scans, px_per_m, cfg)
        self.self_echoes = int(body.sum())
        if self.self_echoes:
            scans = [replace(s, ranges_px=np.where(body, np.inf, s.ranges_px)) for s in scans]
        world = np.eye(4)            # T_world_scan of the latest scan
        velocity = np.eye(4)         # T_prev_cur of the latest step
        # Keyframes (T_world_key, cloud in its own frame), the latest last; a match is in
        # the latest keyframe's frame, the earlier ones moved into it (the local map).
        keys: list[tuple[np.ndarray, np.ndarray]] = [(np.eye(4), self._cloud(scans[0],
                                                                              px_per_m))]
        key_pose, to_key, target = _local_map(keys)
        for k in range(1, len(scans)):
            cloud = self._cloud(scans[k], px_per_m)
            guess = world @ velocity
            if cloud.shape[0] < cfg.min_points or target.shape[0] < cfg.min_points:
                self.failed += 1
                current = guess
            else:
                result = small_gicp.align(
                    target, cloud, to_key @ guess,
                    registration_type="ICP",
                    downsampling_resolution=cfg.downsampling_m,
                    max_correspondence_distance=cfg.max_correspondence_m,
                    max_iterations=cfg.max_iterations, num_threads=1,
                )
                x, y, yaw = _xyyaw(np.asarray(result.T_target_source))
                current = key_pose @ _se2(x, y, yaw)
            velocity = np.linalg.inv(world) @ current
            world = current
            out[k] = _xyyaw(world)
            kx, ky, kyaw = _xyyaw(to_key @ world)
            if math.hypot(kx, ky) > cfg.keyframe_m or abs(kyaw) > cfg.keyframe_rad:
                keys = [*keys, (world, cloud)][-cfg.map_keyframes:]
                key_pose, to_key, target = _local_map(keys)  # only a new keyframe changes it
        return out

    @staticmethod
    def _cloud(scan: ScanData, px_per_m: float) -> np.ndarray:
        xy = scan_points_m(scan, px_per_m)
        return np.column_stack([xy, np.zeros(xy.shape[0])])
