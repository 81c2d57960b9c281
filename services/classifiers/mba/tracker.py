"""Object tracker of the MBA (paper §2.2.1, "Object Tracking", Fig. 12).

Each sample's edges from the feature extractor are tracked through their centres by nearest
neighbour in the Euclidean metric. Nearest neighbour is done as an optimal one-to-one
assignment (scipy's linear_sum_assignment on centre distances) so two close edges cannot
both claim one track; pairs farther apart than ``gate_px`` are never matched.

Fig. 12 (partial occlusion): the centre of an edge that gets partly hidden jumps by up to half
its length, beyond the gate. Tracks and edges left over after the nearest-neighbour step are
paired when their lines are compatible: directions within ``occlusion_angle_deg`` and the new
edge lying on the old line within ``occlusion_offset_px`` (the paper's "gradients and
intercepts compatible"; comparing raw intercepts would be meaningless for steep lines, so the
intercept is compared as the perpendicular offset at the object) and overlapping the old edge
along the line. The jump would look like motion to PEMD and PDMD, so the track's history is
restarted at that sample (it keeps its id).

Lifecycle (the paper leaves it out): an unmatched edge opens a new track (ids count up from 1
and are never reused within a run); a track not matched in a sample is *lost* but stays
matchable for ``max_missed_samples`` samples, after which it is retired and forgotten.

Merges (the paper leaves them out too): when two objects come so close that the feature
extractor returns one edge for both, nearest neighbour gives that edge to one of their tracks
and the other goes unmatched. The winner's point records the loser as ``contested_by``; the
classifier then restarts the winner (:meth:`ObjectTracker.restart`) when the two disagree on
their label, so that neither a dynamic verdict nor a static history is handed from one object
to the other.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.scipy_parts import linear_sum_assignment
from services.types import Segment


@dataclass(frozen=True)
class TrackerConfig:
    """Object tracker parameters; the paper gives none (§2.2.1)."""

    gate_px: float = 12.0
    """Largest centre distance between samples for a nearest-neighbour match: the 4 px/sample
    of the fastest paper objects plus the centre's jitter from beam sampling (a 24-sonar ring
    hits an edge 40 px away every ~10 px, so the centre moves up to ~5 px when a beam enters
    or leaves)."""
    occlusion_angle_deg: float = 12.0
    """Fig. 12 case: largest difference of line direction for an occluded edge to continue a
    track."""
    occlusion_offset_px: float = 4.0
    """Fig. 12 case: largest perpendicular distance of the new edge's centre from the old line
    (and of the old centre from the new line)."""
    max_missed_samples: int = 3
    """A lost track stays matchable this many samples, then is retired."""
    history_samples: int = 12
    """Samples of history kept per track (at least PEMD's n_th_max and PDMD's window)."""

    def __post_init__(self) -> None:
        if not (self.gate_px > 0 and math.isfinite(self.gate_px)):
            raise ValueError(f"gate_px must be a positive finite px value, got {self.gate_px}")
        if not 0 <= self.occlusion_angle_deg < 90:
            raise ValueError(
                f"occlusion_angle_deg must be in [0, 90), got {self.occlusion_angle_deg}"
            )
        if not self.occlusion_offset_px >= 0:
            raise ValueError(f"occlusion_offset_px must be >= 0, got {self.occlusion_offset_px}")
        if self.max_missed_samples < 0:
            raise ValueError(f"max_missed_samples must be >= 0, got {self.max_missed_samples}")
        if self.history_samples < 2:
            raise ValueError(f"history_samples must be at least 2, got {self.history_samples}")


@dataclass(frozen=True)
class TrackPoint:
    """One sample of a track: the matched edge, its ends in a fixed order."""

    seq: int
    center: np.ndarray
    """(2,) px, world frame."""
    ends: np.ndarray
    """(2, 2) px: row 0 the clockwise-most end as seen from the robot, row 1 the other, so the
    same physical end stays in the same row while the robot turns (beam order alone flips
    when an edge straddles the ring's wrap behind the robot)."""
    segment: Segment
    robot_xy: np.ndarray
    """(2,) px: the robot's centre at this sample (from the pose estimate)."""
    robot_theta_rad: float
    reacquired: bool = False
    """True when this sample continued the track through the Fig. 12 occlusion test."""
    end_clipped: tuple[bool, bool] = (False, False)
    """Per row of ``ends``: the end is where the sensors stopped seeing the edge, not the
    object's corner (:mod:`.ends`, §3.2 limitation 2)."""
    end_quantum_px: tuple[float, float] = (0.0, 0.0)
    """Per row of ``ends``: how far the object's corner may lie beyond that end (:mod:`.ends`);
    0 when unknown."""
    contested_by: tuple[int, ...] = ()
    """Other tracks, left without an edge this sample, whose last centre is also within the
    gate of this edge: the edge may be two objects merged into one (see the module doc)."""


@dataclass(eq=False)
class Track:
    """A tracked object; ``history`` holds the samples since the last occlusion restart."""

    id: int
    history: deque[TrackPoint]
    missed: int = 0
    """Consecutive samples without a match."""
    first_seq: int = 0

    @property
    def last(self) -> TrackPoint:
        return self.history[-1]

    @property
    def state(self) -> str:
        """"active" when matched in the latest sample, else "lost"."""
        return "active" if self.missed == 0 else "lost"

    def recent(self, samples: int) -> list[TrackPoint]:
        """The points of the last ``samples`` samples (by sample index, gaps count)."""
        newest = self.history[-1].seq
        return [p for p in self.history if p.seq > newest - samples]


def _line_direction(segment: Segment) -> float | None:
    """Direction of the edge's line in rad, modulo π, from its slope; None if undefined."""
    if math.isnan(segment.slope):
        return None
    return math.pi / 2 if math.isinf(segment.slope) else math.atan(segment.slope)


def _line_offset(segment: Segment, point: np.ndarray) -> float:
    """Perpendicular distance of ``point`` from the edge's line (slope, intercept)."""
    if math.isinf(segment.slope):
        return abs(float(point[0]) - segment.intercept)
    m, b = segment.slope, segment.intercept
    return abs(m * float(point[0]) - float(point[1]) + b) / math.hypot(m, 1.0)


def _ordered_ends(
    segment: Segment, robot_x: float, robot_y: float
) -> tuple[np.ndarray, bool]:
    """The ends, clockwise-most first, and whether that reversed ``segment.endpoints``."""
    (x0, y0), (x1, y1) = segment.endpoints
    x0, y0, x1, y1 = float(x0), float(y0), float(x1), float(y1)
    ax, ay, bx, by = x0 - robot_x, y0 - robot_y, x1 - robot_x, y1 - robot_y
    # a cross b > 0: b lies counter-clockwise of a, i.e. a is the clockwise end. (Plain floats
    # and one array: this runs for every edge every sample.)
    if ax * by - ay * bx >= 0:
        return np.array([[x0, y0], [x1, y1]]), False
    return np.array([[x1, y1], [x0, y0]]), True


class ObjectTracker:
    """Tracks edges across samples (§2.2.1); one :meth:`update` per sample, in order."""

    def __init__(self, config: TrackerConfig = TrackerConfig()) -> None:
        self.config = config
        self._tracks: dict[int, Track] = {}
        self._next_id = 1

    @property
    def tracks(self) -> list[Track]:
        """Every live track, active and lost."""
        return list(self._tracks.values())

    def reset(self) -> None:
        self._tracks.clear()
        self._next_id = 1

    def restart(self, track_id: int) -> None:
        """Drop a track's history but its latest point (it keeps its id): what came before
        belongs to another object, or to another part of this one."""
        track = self._tracks.get(track_id)
        if track is not None and len(track.history) > 1:
            latest = track.history[-1]
            track.history.clear()
            track.history.append(latest)

    def update(
        self,
        seq: int,
        segments: Sequence[Segment],
        robot_xy: tuple[float, float],
        robot_theta_rad: float = 0.0,
        end_clipped: Sequence[tuple[bool, bool]] | None = None,
        end_quantum_px: Sequence[tuple[float, float]] | None = None,
    ) -> list[Track]:
        """Match this sample's edges; returns the track of each edge, in the edges' order.

        The robot's pose (estimated) is stored with each point for PDMD and PEMD;
        ``end_clipped`` and ``end_quantum_px`` (per edge, in the order of its ``endpoints``)
        likewise."""
        for name, given in (("end_clipped", end_clipped), ("end_quantum_px", end_quantum_px)):
            if given is not None and len(given) != len(segments):
                raise ValueError(
                    f"{name} must have one pair per segment ({len(segments)}), got {len(given)}"
                )
        robot = np.asarray(robot_xy, dtype=float)
        robot_x, robot_y = robot.tolist()
        centers = np.array([s.center for s in segments], dtype=float).reshape(-1, 2)
        live = list(self._tracks.values())
        assigned: dict[int, Track] = {}
        reacquired: set[int] = set()

        if live and len(segments):
            last = np.array([t.last.center for t in live]).reshape(-1, 2)
            cost = np.hypot(
                last[:, None, 0] - centers[None, :, 0], last[:, None, 1] - centers[None, :, 1]
            )
            gate = self.config.gate_px
            within = [
                (r, c)
                for r, row in enumerate(cost.tolist())
                for c, value in enumerate(row)
                if value <= gate
            ]
            if len({r for r, _ in within}) == len(within) == len({c for _, c in within}):
                # No edge or track has two candidates: the assignment below would take every
                # one of these pairs (each saves the 1e9 of an unmatched one), so it is skipped.
                for r, c in within:
                    assigned[c] = live[r]
            else:
                gated = np.where(cost <= gate, cost, 1e9)
                rows, cols = linear_sum_assignment(gated)
                for r, c in zip(rows, cols, strict=True):
                    if cost[r, c] <= gate:
                        assigned[int(c)] = live[int(r)]

        taken = {t.id for t in assigned.values()}
        leftover_tracks = [t for t in live if t.id not in taken]
        leftover_segments = [i for i in range(len(segments)) if i not in assigned]
        for i, track in self._occlusion_pairs(leftover_tracks, leftover_segments, segments):
            assigned[i] = track
            reacquired.add(i)

        matched_ids = {t.id for t in assigned.values()}
        unmatched = [t for t in live if t.id not in matched_ids]
        contested: dict[int, tuple[int, ...]] = {}
        for i in assigned:
            rivals = tuple(
                t.id
                for t in unmatched
                if math.dist(t.last.center, centers[i]) <= self.config.gate_px
            )
            if rivals:
                contested[i] = rivals
        for track in live:
            if track.id not in matched_ids:
                track.missed += 1
                if track.missed > self.config.max_missed_samples:
                    del self._tracks[track.id]

        result: list[Track] = []
        for i, segment in enumerate(segments):
            ends, flipped = _ordered_ends(segment, robot_x, robot_y)
            clip = (False, False) if end_clipped is None else tuple(end_clipped[i])
            quantum = (0.0, 0.0) if end_quantum_px is None else tuple(end_quantum_px[i])
            point = TrackPoint(
                seq=seq,
                center=centers[i].copy(),
                ends=ends,
                segment=segment,
                robot_xy=robot,
                robot_theta_rad=float(robot_theta_rad),
                reacquired=i in reacquired,
                end_clipped=(bool(clip[1]), bool(clip[0])) if flipped else (
                    bool(clip[0]), bool(clip[1])),
                end_quantum_px=(float(quantum[1]), float(quantum[0])) if flipped else (
                    float(quantum[0]), float(quantum[1])),
                contested_by=contested.get(i, ()),
            )
            found = assigned.get(i)
            if found is None:
                track = Track(
                    id=self._next_id,
                    history=deque(maxlen=self.config.history_samples),
                    first_seq=seq,
                )
                self._next_id += 1
                self._tracks[track.id] = track
            else:
                track = found
                if point.reacquired:
                    track.history.clear()
            track.missed = 0
            track.history.append(point)
            result.append(track)
        return result

    def _occlusion_pairs(
        self, tracks: list[Track], indices: list[int], segments: Sequence[Segment]
    ) -> list[tuple[int, Track]]:
        """Fig. 12: greedy pairing, smallest line offset first, of compatible lines."""
        cfg = self.config
        candidates: list[tuple[float, int, Track]] = []
        for track in tracks:
            old = track.last.segment
            old_dir = _line_direction(old)
            if old_dir is None:
                continue
            old_ends = np.asarray(old.endpoints, dtype=float).reshape(2, 2)
            axis = np.array([math.cos(old_dir), math.sin(old_dir)])
            old_lo, old_hi = sorted(float(e @ axis) for e in old_ends)
            for i in indices:
                new = segments[i]
                new_dir = _line_direction(new)
                if new_dir is None:
                    continue
                turn = abs(new_dir - old_dir) % math.pi
                if math.degrees(min(turn, math.pi - turn)) > cfg.occlusion_angle_deg:
                    continue
                new_center = np.asarray(new.center, dtype=float)
                offset = max(
                    _line_offset(old, new_center), _line_offset(new, track.last.center)
                )
                if offset > cfg.occlusion_offset_px:
                    continue
                new_ends = np.asarray(new.endpoints, dtype=float).reshape(2, 2)
                new_lo, new_hi = sorted(float(e @ axis) for e in new_ends)
                # The visible part of a partly hidden edge lies within the old edge, give or
                # take what the object moves in a sample.
                if new_lo > old_hi + cfg.gate_px or new_hi < old_lo - cfg.gate_px:
                    continue
                candidates.append((offset, i, track))
        candidates.sort(key=lambda c: c[0])
        pairs: list[tuple[int, Track]] = []
        used_tracks: set[int] = set()
        used_segments: set[int] = set()
        for _, i, track in candidates:
            if i in used_segments or track.id in used_tracks:
                continue
            used_segments.add(i)
            used_tracks.add(track.id)
            pairs.append((i, track))
        return pairs
