"""A ``sensor_msgs/LaserScan`` as the cores' :class:`~services.types.ScanData` (issue #11).

Units at the edge (REP 103): a LaserScan carries metres, radians and seconds; inside, dynobs
works in the paper's px and samples (design §3). One per-robot scale ``px_per_m`` converts
(default 20: 1 px = 5 cm, so the paper's 5 px robot radius is 25 cm and its 100 px sonar
range 5 m, and the paper's thresholds keep their meaning). The conversion
(docs/protocol.md, "Scans from a ROS bag"):

- ``ranges_px = ranges_m * px_per_m``; NaN, ``inf``, 0 or less, below ``range_min`` or above
  ``range_max`` become ``inf`` (no echo);
- bearing of beam i: ``angle_min + i * angle_increment`` (the laser frame: x forward, y left,
  counter-clockwise positive, as design §3's robot frame); a negative increment (a scanner
  mounted upside down) is turned round so that increasing beam index is counter-clockwise,
  as design §3 requires;
- ``cone_rad = 0`` (a laser ray), ``sensor_radius_px = 0`` (ranges are from the laser's
  origin, which is the robot frame's origin), ``max_range_px = range_max * px_per_m``.

A scan whose number of ranges does not match its angles
(``round((angle_max - angle_min) / angle_increment) + 1``, within one beam) is refused with a
:class:`LaserScanError` saying both counts: the bearings would be guessed otherwise.

Pure numpy; no ROS, no transport.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.units import DEFAULT_PX_PER_M
from services.types import ScanData

__all__ = ["DEFAULT_PX_PER_M", "LaserScanError", "check_px_per_m", "laser_to_scan_data"]

class LaserScanError(ValueError):
    """A LaserScan that cannot be converted; the message says why."""


def check_px_per_m(px_per_m: float) -> float:
    """`px_per_m` as a float; ValueError unless finite and > 0."""
    value = float(px_per_m)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"px_per_m: must be a finite number > 0, got {px_per_m!r}")
    return value


@dataclass(frozen=True)
class LaserGeometry:
    """The angular fields of a LaserScan (radians, metres)."""

    angle_min: float
    angle_max: float
    angle_increment: float
    range_min: float
    range_max: float


def expected_beams(geometry: LaserGeometry) -> float:
    """How many beams ``angle_min..angle_max`` in steps of ``angle_increment`` hold (a float:
    the caller decides how close to an integer is close enough)."""
    return (geometry.angle_max - geometry.angle_min) / geometry.angle_increment + 1.0


def _check_geometry(geometry: LaserGeometry, count: int) -> None:
    g = geometry
    for name in ("angle_min", "angle_max", "angle_increment", "range_min", "range_max"):
        value = getattr(g, name)
        if not math.isfinite(value):
            raise LaserScanError(f"{name} is {value!r}, not a finite number")
    if g.angle_increment == 0.0:
        raise LaserScanError("angle_increment is 0: the bearings are unknown")
    if not g.range_max > 0.0 or g.range_min < 0.0 or g.range_min >= g.range_max:
        raise LaserScanError(
            f"range_min {g.range_min!r} m and range_max {g.range_max!r} m: need "
            "0 <= range_min < range_max"
        )
    if count == 0:
        raise LaserScanError("no ranges")
    expected = expected_beams(g)
    if abs(expected - count) > 1.0:
        raise LaserScanError(
            f"ranges and angles disagree: {count} ranges, but angle_min {g.angle_min:.6g} .. "
            f"angle_max {g.angle_max:.6g} in steps of {g.angle_increment:.6g} rad gives "
            f"{expected:.1f} beams"
        )


def laser_to_scan_data(
    ranges_m: np.ndarray | list[float],
    geometry: LaserGeometry,
    px_per_m: float = DEFAULT_PX_PER_M,
) -> ScanData:
    """One LaserScan as ScanData in px (see the module docstring); LaserScanError if its
    fields are inconsistent, ValueError for a bad `px_per_m`."""
    scale = check_px_per_m(px_per_m)
    r = np.asarray(ranges_m, dtype=np.float64).reshape(-1)
    _check_geometry(geometry, int(r.shape[0]))
    n = int(r.shape[0])
    bearings = geometry.angle_min + np.arange(n, dtype=np.float64) * geometry.angle_increment
    with np.errstate(invalid="ignore"):
        echo = np.isfinite(r) & (r > 0.0) & (r >= geometry.range_min) & (r <= geometry.range_max)
    ranges_px = np.where(echo, r * scale, np.inf)
    if geometry.angle_increment < 0.0:
        bearings = bearings[::-1].copy()
        ranges_px = ranges_px[::-1].copy()
    return ScanData(
        ranges_px=ranges_px,
        bearings_rad=bearings,
        cone_rad=0.0,
        max_range_px=float(geometry.range_max * scale),
        sensor_radius_px=0.0,
    )
