"""Post-processing of STA (paper §2.1.1, Table I, Fig. 10; §2.2's rotation extrapolation).

Pure functions over sensor indices, fuzzy classes and range histories; the classifier wires
them together.
"""

from __future__ import annotations

import math

import numpy as np

from .fuzzy import FuzzyClass, FuzzyConfig, classify_ranges

TABLE_I: dict[tuple[int, int, int], int] = {
    (0, 0, 0): 0,
    (0, 0, 1): 0,
    (0, 1, 0): 1,
    (0, 1, 1): 0,
    (1, 0, 0): 0,
    (1, 0, 1): 0,
    (1, 1, 0): 1,
    (1, 1, 1): 1,
}
"""Table I of §2.1.1: (C_m, C_n, C) -> Y_n, verbatim."""


def table_i(c_m: int, c_n: int, c: int) -> int:
    """Y_n of Table I: sensor n's network output C_n, its centre-ward neighbour's C_m and the
    comparator C (1 = the two latest readings are in the same or adjacent fuzzy sets)."""
    try:
        return TABLE_I[(int(c_m), int(c_n), int(c))]
    except KeyError:
        raise ValueError(f"Table I inputs must be 0 or 1, got ({c_m}, {c_n}, {c})") from None


def centre_beam(bearings_rad: np.ndarray) -> int:
    """Index of the beam closest to straight ahead: 11 on the 24-ring, N//2 - 1 on an N-ring,
    the middle beam of a fan (docs/architecture.md's numbering)."""
    b = np.asarray(bearings_rad, dtype=float)
    wrapped = np.angle(np.exp(1j * b))
    return int(np.argmin(np.abs(wrapped)))


def adjacent_towards_centre(n: int, centre: int, n_beams: int) -> int:
    """Sensor m of Table I: ``m = n + 1 if n < centre else n - 1`` (§2.1.1, with centre = 11
    on the paper's ring). As the formula has it, the centre sensor itself pairs with the one
    on its right; the result is kept inside 0..n_beams-1."""
    m = n + 1 if n < centre else n - 1
    return min(max(m, 0), n_beams - 1)


def adjacent_table(bearings_rad: np.ndarray) -> np.ndarray:
    """(B,) int: sensor m for every sensor n of this ring or fan."""
    b = np.asarray(bearings_rad)
    c = centre_beam(b)
    return np.array([adjacent_towards_centre(n, c, len(b)) for n in range(len(b))], dtype=int)


def rear_mask(bearings_rad: np.ndarray, rear_beyond_rad: float = math.pi / 2) -> np.ndarray:
    """(B,) bool: sensors looking behind the robot (|bearing| > `rear_beyond_rad`), to which
    the rear-sensor rule of §2.1.1 applies instead of the network. On the 24-ring with the
    default 90°: sensors 0-4 and 18-23 (5 and 17 look straight sideways)."""
    wrapped = np.angle(np.exp(1j * np.asarray(bearings_rad, dtype=float)))
    return np.asarray(np.abs(wrapped) > rear_beyond_rad + 1e-9)


def rear_rule(voc: np.ndarray, classes: np.ndarray, history_px: np.ndarray | None = None,
              min_closing_px: float = 0.0, max_step_px: float = math.inf,
              min_readings: int = 3, closing_px: np.ndarray | None = None) -> np.ndarray:
    """(B,) bool: the rear-sensor rule of §2.1.1 for every sensor.

    An object approaching from behind is dynamic "when the second component in the VOC of a
    rear sensor takes a finite value, indicating a decrease in the experience of the object
    from far to medium": the sequence holds a far reading and has now come closer than far
    (medium, or straight to near). A sequence that starts at medium is not a decrease the
    sensor witnessed, so it does not fire.

    §2.1.1 also says what the decrease must be: "one need only check for an average decrease
    in distance of separation over a time window". With `history_px` ((B, k) last readings of
    each sequence, oldest first, NaN before it began) the rule also needs the least-squares
    closing rate over those readings to be at least `min_closing_px` per sample, over at
    least `min_readings` of them, with no single step closer than `max_step_px`. Without it
    a static object that sits at the far/medium crossover and flickers across it by sensor
    noise fires, and so does a rear cone that is swept past a receding object onto a nearer
    static one behind the robot (a jump in, not an approach). A real overtaker closes
    steadily, by at most its own speed per sample (the robot moves away from it).

    `closing_px` is ``closing_rate_px(history_px)`` when the caller has it already (the
    classifier needs it for the carrier too); it is computed here when None.
    """
    v = np.asarray(voc)
    c = np.asarray(classes)
    fires = (v[:, 0] >= 1) & (c >= FuzzyClass.MEDIUM)
    if history_px is not None:
        h = np.asarray(history_px, dtype=float)
        with np.errstate(invalid="ignore"):
            steps = -np.diff(h, axis=1)
            steady = ~np.any(steps > max_step_px, axis=1)
        enough = np.isfinite(h).sum(axis=1) >= min_readings
        closing = closing_rate_px(h) if closing_px is None else closing_px
        fires &= (closing >= min_closing_px) & steady & enough
    return np.asarray(fires)


def closing_rate_px(history_px: np.ndarray) -> np.ndarray:
    """(B,) least-squares rate at which each row's readings fall, px/sample (positive =
    closing); NaN where a row has fewer than two finite readings. Rows are oldest first."""
    h = np.atleast_2d(np.asarray(history_px, dtype=float))
    ok = np.isfinite(h)
    n = ok.sum(axis=1)
    t = np.broadcast_to(np.arange(h.shape[1], dtype=float), h.shape)
    hz = np.where(ok, h, 0.0)
    tz = np.where(ok, t, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        t_mean = tz.sum(axis=1) / n
        h_mean = hz.sum(axis=1) / n
        dt = np.where(ok, t - t_mean[:, None], 0.0)
        dh = np.where(ok, h - h_mean[:, None], 0.0)
        slope = (dt * dh).sum(axis=1) / (dt * dt).sum(axis=1)
    return np.where(n >= 2, -slope, np.nan)


_FUZZY = FuzzyConfig()


def extrapolate_voc(
    history_px: np.ndarray,
    voc: tuple[int, int],
    fuzzy: FuzzyConfig = _FUZZY,
    min_closing_px: float = 0.5,
    max_steps: int = 60,
) -> tuple[int, int] | None:
    """Complete an unfinished VOC from the readings before a rotation (§2.2).

    The paper says only that STA "completes the unfinished VOC" from "the range samples
    acquired until the instant of rotation". Here: a least-squares line through the last
    readings of the sequence (`history_px`, oldest first, NaN = before the sequence began; at
    least two needed) gives the closing rate; the readings it predicts, one per sample, are
    classified by the fuzzy sets and counted into far/medium until the first predicted near.
    The result is the VOC the sensor would have completed had the robot kept straight and the
    object its course. None when there is nothing to complete: fewer than two readings, the
    range not falling by at least `min_closing_px` per sample, or near not reached within
    `max_steps` samples.
    """
    h = np.asarray(history_px, dtype=float)
    h = h[np.isfinite(h)]
    if h.size < 2:
        return None
    t = np.arange(h.size, dtype=float)
    slope = float(np.polyfit(t, h, 1)[0])
    closing = -slope
    if closing < min_closing_px:
        return None
    level = float(np.polyval(np.polyfit(t, h, 1), t[-1]))
    steps = np.arange(1, max_steps + 1)
    predicted = level - closing * steps
    classes = classify_ranges(np.maximum(predicted, 0.0), fuzzy)
    near = np.nonzero(classes >= FuzzyClass.NEAR)[0]
    if near.size == 0:
        return None
    ahead = classes[: near[0]]
    return (
        int(voc[0] + np.count_nonzero(ahead == FuzzyClass.FAR)),
        int(voc[1] + np.count_nonzero(ahead == FuzzyClass.MEDIUM)),
    )
