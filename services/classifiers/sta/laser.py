"""STA on a laser scanner: every beam a sensor, or virtual sonars (an addition, issue #11).

STA (paper §2.1) is defined for the ring of 24 sonars, 15° apart: each sensor's sequence of
fuzzy range classes, its VOC, Table I's neighbour sensor "m = n + 1 if n < 11 else n - 1", the
rear-sensor rule. A laser has hundreds of single rays over 180–270°: a person covers tens of
beams, and no beam has a cone.

What STA does with a laser (decision: docs/decisions/sta-laser-beams.md): by default
(``mode = "beams"``) **every beam is a sensor**, each a single ray (cone 0): STA's per-sensor
machinery runs unchanged on it — the fuzzy classes, the sequence and its VOC, the network,
Table I with the adjacent beam towards the heading as sensor m (by bearing, as on the ring),
the rear-sensor rule for beams looking more than 90° off the heading, the carrying from beam
to beam — and the dynamic beams go through the feature extractor for the objects.

``mode = "virtual-sonars"`` reads the laser as **virtual sonars** instead, one per 15° sector
centred where the paper's ring has its sensors (bearing ``(k - 11) * 15°``), each reading the
*minimum* range over the beams of its sector (what a sonar's echo is: the nearest reflector in
its cone), with a cone as wide as the sector; sectors the laser covers less than half of are
left out (a 270° laser gives 18 or 19). It is the closest thing to the paper's ring, but it is
blind wherever a near edge shares a sector with the walker: on ``positive_1``, where the
person walks through a doorway 1 m from the scanner, the door frame is every sector's minimum
and STA found the person in 0 of 182 labelled scans, against 168 of 182 on every beam.

A scan with a cone (a sonar ring) or no more beams than ``sonar_count`` is never changed.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from services.types import Observation, ScanData

__all__ = ["LaserConfig", "adapt_observation", "virtual_sonars"]


@dataclass(frozen=True)
class LaserConfig:
    """How STA reads a laser scan (see the module docstring)."""

    mode: Literal["beams", "virtual-sonars"] = "beams"
    """``beams``: every beam is a sensor; ``virtual-sonars``: the minimum over each 15°
    sector (decision: docs/decisions/sta-laser-beams.md)."""
    sector_deg: float = 15.0
    """Width and spacing of a virtual sonar (the paper's ring spacing, §2.1)."""
    sonar_count: int = 24
    """A scan with this many beams or fewer, or with a cone, is a sonar ring: left as it is."""
    min_coverage: float = 0.5
    """A sector is a virtual sonar when the laser's beams cover at least this share of it."""

    def __post_init__(self) -> None:
        if self.mode not in ("virtual-sonars", "beams"):
            raise ValueError(f"mode: virtual-sonars or beams, got {self.mode!r}")
        if not 0.0 < self.sector_deg <= 180.0:
            raise ValueError(f"sector_deg: must be in (0, 180], got {self.sector_deg!r}")
        if self.sonar_count < 1 or not 0.0 < self.min_coverage <= 1.0:
            raise ValueError("sonar_count: must be >= 1; min_coverage: in (0, 1]")


def is_laser(scan: ScanData, config: LaserConfig = LaserConfig()) -> bool:
    return scan.cone_rad == 0.0 and int(scan.ranges_px.shape[0]) > config.sonar_count


@functools.lru_cache(maxsize=16)
def _sectors(raw: bytes, sector_deg: float, min_coverage: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """(sector centre bearings (S,), sector index of every beam (B,), -1 = none) for the
    bearings in `raw`."""
    b = np.frombuffer(raw, dtype=np.float64)
    width = math.radians(sector_deg)
    # Centres at multiples of the width (k - 11) * 15° for the paper's ring.
    index = np.floor((b + 0.5 * width) / width).astype(np.int64)
    spacing = float(np.median(np.abs(np.diff(b)))) if b.size > 1 else width
    centres: list[float] = []
    members = np.full(b.shape[0], -1, dtype=np.int64)
    for j in np.unique(index):
        inside = index == j
        if inside.sum() * spacing >= min_coverage * width:
            members[inside] = len(centres)
            centres.append(float(j) * width)
    out_c = np.array(centres)
    out_c.setflags(write=False)
    members.setflags(write=False)
    return out_c, members


def virtual_sonars(scan: ScanData, config: LaserConfig = LaserConfig()) -> ScanData:
    """The laser `scan` as virtual sonars (module docstring): per sector the minimum range,
    ``inf`` when no beam of it echoed; cone = the sector width."""
    raw = np.ascontiguousarray(scan.bearings_rad, dtype=np.float64).tobytes()
    centres, members = _sectors(raw, float(config.sector_deg), float(config.min_coverage))
    ranges = np.full(centres.shape[0], np.inf)
    ok = members >= 0
    np.minimum.at(ranges, members[ok], np.asarray(scan.ranges_px, dtype=np.float64)[ok])
    return ScanData(
        ranges_px=ranges,
        bearings_rad=centres.copy(),
        cone_rad=math.radians(config.sector_deg),
        max_range_px=float(scan.max_range_px),
        sensor_radius_px=float(scan.sensor_radius_px),
    )


def adapt_observation(obs: Observation, config: LaserConfig = LaserConfig()) -> Observation:
    """`obs` with its laser scan read as virtual sonars (in ``virtual-sonars`` mode); in
    ``beams`` mode, and for a sonar ring, `obs` itself."""
    if config.mode == "beams" or not is_laser(obs.scan, config):
        return obs
    return replace(obs, scan=virtual_sonars(obs.scan, config))
