"""Per-method compute cost on the sonar ring and on laser fans, and how it grows with beams.

Each method runs inside the in-process runner (``deploy.inprocess``), which times every
``classify`` call; the figures are percentiles over all samples of the scenes. The scenes are
the paper suite's, re-sensed with the sensor swapped: the 24-sonar ring as written, or an
N-beam full-circle laser fan (``cone_deg = 0``) for the scaling curve. Timings on this shared
machine are noisy: compare methods within one run, not across runs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from deploy.inprocess import run_scenario
from services.classifiers import registry
from sim.scenario import Scenario, SensorSpec

SCALING_BEAMS = (24, 90, 180, 360, 720)
"""Beam counts of the scaling curve; the exponent is fitted from 90 beams up."""


def with_sensor(scenario: Scenario, beams: int | None) -> Scenario:
    """`scenario` as written (None) or re-sensed with a `beams`-ray full-circle laser fan."""
    if beams is None:
        return scenario
    fan = SensorSpec(
        count=beams,
        cone_deg=0.0,
        fov_deg=360.0,
        max_range=scenario.sensor.max_range,
        noise_std=scenario.sensor.noise_std,
        dropout=scenario.sensor.dropout,
    )
    return dataclasses.replace(scenario, sensor=fan)


def method_timings(
    methods: Sequence[str],
    scenes: Sequence[Scenario],
    beams: int | None,
    max_samples: int | None = None,
) -> dict[str, list[float]]:
    """Per method, every sample's ``classify`` time in ms over `scenes`."""
    out: dict[str, list[float]] = {m: [] for m in methods}
    for scene in scenes:
        scene = with_sensor(scene, beams)
        if max_samples is not None and scene.samples > max_samples:
            scene = dataclasses.replace(scene, samples=max_samples)
        result = run_scenario(scene, [registry.create(m) for m in methods])
        for m in methods:
            out[m].extend(result.compute_ms[m])
    return out


def percentiles(samples_ms: Sequence[float]) -> dict[str, float]:
    arr = np.asarray(samples_ms, dtype=float)
    if arr.size == 0:
        return {"p50_ms": math.nan, "p99_ms": math.nan}
    return {
        "p50_ms": round(float(np.percentile(arr, 50)), 4),
        "p99_ms": round(float(np.percentile(arr, 99)), 4),
    }


def fit_exponent(beams: Sequence[int], times_ms: Sequence[float], from_beams: int = 90) -> float:
    """Slope of log time against log beams over the points with beams >= `from_beams`."""
    pts = [(b, t) for b, t in zip(beams, times_ms, strict=True) if b >= from_beams and t > 0]
    if len(pts) < 2:
        return math.nan
    x = np.log([p[0] for p in pts])
    y = np.log([p[1] for p in pts])
    return round(float(np.polyfit(x, y, 1)[0]), 3)


def compute_section(
    methods: Sequence[str],
    scenes: Sequence[Scenario],
    *,
    max_samples: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The ``compute`` part of ``dynobs bench``: sonar24 and laser360 percentiles."""
    section: dict[str, Any] = {}
    for label, beams in (("sonar24", None), ("laser360", 360)):
        if progress:
            progress(f"compute {label}")
        timings = method_timings(methods, scenes, beams, max_samples)
        section[label] = {m: percentiles(t) for m, t in timings.items()}
    return section


def scaling_section(
    methods: Sequence[str],
    scenes: Sequence[Scenario],
    *,
    beams: Sequence[int] = SCALING_BEAMS,
    max_samples: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The ``scaling`` part: p50 per beam count and the fitted exponent, per method."""
    p50: dict[str, list[float]] = {m: [] for m in methods}
    for n in beams:
        if progress:
            progress(f"scaling {n} beams")
        timings = method_timings(methods, scenes, n, max_samples)
        for m in methods:
            p50[m].append(percentiles(timings[m])["p50_ms"])
    return {
        m: {"beams": list(beams), "p50_ms": p50[m], "exponent": fit_exponent(beams, p50[m])}
        for m in methods
    }
