"""Which ends of a visible edge are the object's own corners (paper §3.2, limitation 2).

PEMD (§2.2.2) reads motion from the endpoints, and PDMD (Eqs. 1–3) from the centre they
define. Both assume the ends are fixed points of the object. An end is only that when the
scan saw the object *stop* there; otherwise it is where the sensor stopped seeing it:

- the beam beyond the end has no echo although the edge's line would lie within range along
  it: the object ended between the two beams — a true end (to within the beam gap);
- the beam beyond the end echoes farther than the edge's line would be along it: the beam
  passed the object (a convex corner, or free space in front of something farther) — true;
- the beam beyond the end echoes *nearer* than the line: something in front hides the rest
  of the edge (the occlusion of Fig. 12) — clipped;
- the beam beyond echoes *on* the line: the surface runs on and the feature extractor only
  cut it there (two fragments of one face, or a corner it could not resolve) — clipped;
- the line along the beam beyond would lie beyond ``max_range`` (or the beam never meets the
  line, or there is no beam beyond: the end of a fan's coverage): the edge may run on out of
  sight — clipped. This is §3.2's "very long" edge: its ends slide with the robot's beams.

A clipped end moves with the robot, not with the object: a static wall beside a turning robot
shows ends gliding along it, which is exactly the signature of PEMD's parallel motion.

An edge of one echo has no line; the surface is taken to face the robot, i.e. the range
along the neighbouring beams is predicted as the echo's own range, and one clipped side makes
the echo an unreliable point (the nearest point in the cone of a sonar slides along a face
it sees at grazing incidence), so both "ends" are clipped then.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.odometry.core import is_full_ring
from services.types import PoseEstimate, ScanData, Segment


@dataclass(frozen=True)
class EndConfig:
    """Tolerances of the end test; the paper gives none (§3.2 only names the limitation)."""

    beyond_margin_px: float = 2.0
    """The next beam out must echo at least this much beyond the edge's line for the end to be
    true (4σ of the sonar noise); an echo nearer than that is an occluder or the same surface
    running on."""
    range_margin_px: float = 2.0
    """With no echo on the neighbour, the edge is taken to run on out of range when its line
    would lie beyond ``max_range − range_margin_px`` along that beam."""

    def __post_init__(self) -> None:
        for name in ("beyond_margin_px", "range_margin_px"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite px value >= 0, got {value!r}")


def _range_to_line(
    sensor_x: float, sensor_y: float, ray_x: float, ray_y: float,
    point_x: float, point_y: float, dir_x: float, dir_y: float,
) -> float:
    """Range along the ray from the sensor to the line ``point + λ·direction``; inf if the
    ray is parallel to it or meets it behind the sensor."""
    denom = ray_x * dir_y - ray_y * dir_x
    if abs(denom) < 1e-9:
        return math.inf
    rel_x, rel_y = point_x - sensor_x, point_y - sensor_y
    r = (rel_x * dir_y - rel_y * dir_x) / denom
    return r if r > 0.0 else math.inf


@dataclass(frozen=True)
class EndInfo:
    """What the scan says about the two ends of an edge, in the order of its ``endpoints``."""

    clipped: tuple[bool, bool]
    """The end is where the sensors stopped seeing the edge, not the object's corner."""
    quantum_px: tuple[float, float]
    """How far the object's corner may lie beyond a true end: the distance from the end to
    where the next beam out would have met the edge's line (inf when clipped, 0 when the scan
    gives no evidence). At grazing incidence this is much more than the edge's echo spacing."""


NO_EVIDENCE = EndInfo(clipped=(False, False), quantum_px=(0.0, 0.0))


def examine_ends(
    segment: Segment,
    scan: ScanData,
    pose: PoseEstimate,
    config: EndConfig = EndConfig(),
    ring: bool | None = None,
) -> EndInfo:
    """Which ends of ``segment`` are clipped, and how well the true ones are known.

    ``scan`` is the sweep the segment was extracted from and ``pose`` the pose it was projected
    with (both as the classifier receives them). A scan without beams, or one that does not
    cover the segment's beams, gives no evidence (:data:`NO_EVIDENCE`, the paper's own view).
    ``ring`` is ``is_full_ring(scan.bearings_rad)``; the classifier passes it once per scan
    rather than have it recomputed for every edge (it is computed here when None).
    """
    return examine_all_ends([segment], scan, pose, config, ring)[0]


class _Sweep:
    """One scan as plain floats, read once for all the edges of a sample."""

    __slots__ = (
        "beyond_margin", "bearings", "max_range", "n", "range_margin", "ranges", "rim", "ring",
        "rx", "ry", "theta",
    )

    def __init__(
        self, ranges: list[float], bearings: list[float], ring: bool, scan: ScanData,
        pose: PoseEstimate, config: EndConfig,
    ) -> None:
        self.ranges = ranges
        self.bearings = bearings
        self.n = len(ranges)
        self.ring = ring
        self.rx, self.ry = float(pose.x), float(pose.y)
        self.theta = pose.theta_rad
        self.rim = scan.sensor_radius_px
        self.max_range = scan.max_range_px
        self.range_margin = config.range_margin_px
        self.beyond_margin = config.beyond_margin_px

    def judge(
        self, end_beam: int, step: int, end_x: float, end_y: float, single: bool,
        line: tuple[float, float, float, float],
    ) -> tuple[bool, float, float]:
        """(clipped, offset x, offset y) of the end at ``end_beam``, the next beam out being
        ``end_beam + step``; the offset runs from the end to where that beam meets the edge's
        line (``line`` = point, direction) and is 0 for a clipped end."""
        n = self.n
        k = end_beam + step
        if self.ring:
            k %= n
        elif not 0 <= k < n:
            return True, 0.0, 0.0  # the edge runs off the fan's coverage
        angle = self.theta + self.bearings[k]
        ray_x, ray_y = math.cos(angle), math.sin(angle)
        sx, sy = self.rx + self.rim * ray_x, self.ry + self.rim * ray_y
        predicted = (
            self.ranges[end_beam] if single else _range_to_line(sx, sy, ray_x, ray_y, *line)
        )
        if not math.isfinite(predicted):
            return True, 0.0, 0.0
        seen = self.ranges[k]
        if not math.isfinite(seen) or seen >= self.max_range:
            clipped = predicted > self.max_range - self.range_margin
        else:
            # Nearer than the line: an occluder. On the line: the surface runs on into the
            # next beam and the feature extractor only cut it there (a corner it could not
            # resolve, or two fragments of one face). Either way the object does not end here.
            clipped = seen < predicted + self.beyond_margin
        if clipped:
            return True, 0.0, 0.0
        return False, sx + predicted * ray_x - end_x, sy + predicted * ray_y - end_y


def examine_all_ends(
    segments: Sequence[Segment],
    scan: ScanData,
    pose: PoseEstimate,
    config: EndConfig = EndConfig(),
    ring: bool | None = None,
) -> list[EndInfo]:
    """:func:`examine_ends` of each of ``segments`` (§3.2, limitation 2), the scan read once:
    the classifier asks for every edge of every sample."""
    ranges = np.asarray(scan.ranges_px, dtype=float)
    n = int(ranges.shape[0])
    bearings = np.asarray(scan.bearings_rad, dtype=float)
    sweep: _Sweep | None = None
    # Per edge, (clipped, offset) of both ends; the offsets' lengths (the quanta) are taken in
    # one np.hypot call below. Plain floats: two ends per edge, every edge every sample, and
    # numpy's per-call overhead on (2,) vectors dominated. Same IEEE arithmetic; hypot stays
    # numpy's (math.hypot rounds differently in the last ulp).
    judged: list[tuple[tuple[bool, float, float], tuple[bool, float, float]] | None] = []
    for segment in segments:
        beams = segment.beams
        if n == 0 or not beams or max(beams) >= n or min(beams) < 0:
            judged.append(None)
            continue
        if sweep is None:
            if ring is None:
                ring = is_full_ring(bearings)
            sweep = _Sweep(ranges.tolist(), bearings.tolist(), ring, scan, pose, config)
        (e0x, e0y), (e1x, e1y) = segment.endpoints
        e0x, e0y, e1x, e1y = float(e0x), float(e0y), float(e1x), float(e1y)
        dx, dy = e1x - e0x, e1y - e0y
        # hypot(dx, dy) >= max(|dx|, |dy|), so only a near-zero span needs it computed.
        single = len(beams) == 1 or (
            abs(dx) < 2e-9 and abs(dy) < 2e-9 and float(np.hypot(dx, dy)) < 1e-9
        )
        line = (e0x, e0y, dx, dy)
        judged.append((
            sweep.judge(beams[0], -1, e0x, e0y, single, line),
            sweep.judge(beams[-1], +1, e1x, e1y, single, line),
        ))

    offsets = [end for pair in judged if pair is not None for end in pair if not end[0]]
    lengths = (
        np.hypot([o[1] for o in offsets], [o[2] for o in offsets]).tolist() if offsets else []
    )
    infos = []
    taken = 0
    for pair in judged:
        if pair is None:
            infos.append(NO_EVIDENCE)
            continue
        quantum = []
        for clipped, _, _ in pair:
            if clipped:
                quantum.append(math.inf)
            else:
                quantum.append(lengths[taken])
                taken += 1
        infos.append(
            EndInfo(clipped=(pair[0][0], pair[1][0]), quantum_px=(quantum[0], quantum[1]))
        )
    return infos
