"""CBA-I and CBA-II on the paper's Figs. 23-25: per-object accuracy and per-sample compute.

    .venv/bin/python -m bench.cba_figures               # tables + ring/fan timing + scaling
    .venv/bin/python -m bench.cba_figures --no-timing   # accuracy tables only

Accuracy: the scene runs sim -> MapBuilder -> analyse (the same cores the nodes run); from
sample 5 on (a full five-sample window) every reported cluster is attributed to the truth
object owning most of its vectors (the simulator's per-beam owner), and counted correct when
its label matches that object's motion at that sample. Clusters owned mostly by an outlier
source (an id starting with ``post``) are counted under that id: any report there is a failure
of the noise rule.

Timing: ``deploy.inprocess.run_scenario`` times each ``classify`` call; percentiles over every
sample of the three scenes, on the 24-sonar ring as written and re-sensed with an N-beam
single-ray fan (``SensorSpec(count=N, cone_deg=0)``). The growth exponent is the slope of
log p50 against log beams. The machine is shared: compare within one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deploy.inprocess import run_scenario
from services.classifiers.cba import (
    Cba1Classifier,
    Cba2Classifier,
    ClusterReport,
    Stages,
    cba1_stages,
    cba2_stages,
)
from services.odometry.core import MapBuilder, MapBuilderConfig
from services.types import PoseEstimate, ScanData
from sim.scenario import Scenario, SensorSpec, load_scenario
from sim.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ("fig23", "fig24", "fig25")
SCALING_BEAMS = (24, 90, 180, 360, 720)
Analyse = Callable[[np.ndarray, PoseEstimate | None], Stages]
ANALYSE: dict[str, Analyse] = {"cba1": cba1_stages, "cba2": cba2_stages}


def figure(name: str) -> Scenario:
    """The paper scene ``name`` (e.g. "fig23") from sim/scenarios/paper."""
    return load_scenario(ROOT / "sim" / "scenarios" / "paper" / f"{name}.toml")


@dataclass(frozen=True)
class SampleResult:
    """One sample's clusters, each attributed to its majority owner."""

    seq: int
    window_points: int
    """Rows in the five-sample window."""
    clusters: tuple[tuple[str, str, bool, ClusterReport], ...]
    """(owner id, label, owner truly dynamic, report) per reported cluster."""
    owner_points: dict[str, int]
    """Window rows per truth object."""
    stages: Stages
    """Every intermediate result of the method on this window."""
    row_owner: tuple[str, ...]
    """Truth object owning each row of ``stages.points`` ("None" for none)."""

    def owner_of(self, indices: np.ndarray) -> str:
        """The truth object owning most of the rows ``indices`` (ties: lowest id)."""
        ids = [self.row_owner[i] for i in indices]
        return max(sorted(set(ids)), key=ids.count)


def run_figure(scenario: Scenario, analyse: Analyse, first_seq: int = 5) -> list[SampleResult]:
    """Every sample from ``first_seq`` of ``scenario`` through the map builder and ``analyse``."""
    sim = Simulation(scenario)
    x, y, heading_deg = scenario.robot.start
    builder = MapBuilder(MapBuilderConfig(start_pose=(x, y, math.radians(heading_deg))))
    owners: dict[int, tuple[str | None, ...]] = {}
    out: list[SampleResult] = []
    while not sim.done:
        s = sim.step()
        owners[s.seq] = s.beam_owner
        scan = ScanData(
            s.ranges_px, s.bearings_rad, s.cone_rad, s.max_range_px, s.sensor_radius_px
        )
        pose, points = builder.update(s.seq, s.d_forward_px, s.d_theta_rad, scan)
        if s.seq < first_seq:
            continue
        dynamic = {o.id: o.dynamic for o in s.objects}
        st = analyse(points, pose)
        row_owner = tuple(str(owners[int(p[2])][int(p[3])]) for p in st.points)
        counts: dict[str, int] = defaultdict(int)
        for o in row_owner:
            counts[o] += 1
        clusters = []
        for r in st.reports:
            ids = [row_owner[i] for i in r.stats.indices]
            owner = max(sorted(set(ids)), key=ids.count)
            clusters.append((owner, r.label, dynamic.get(owner, False), r))
        out.append(
            SampleResult(s.seq, len(points), tuple(clusters), dict(counts), st, row_owner)
        )
    return out


def accuracy_table(results: Sequence[SampleResult]) -> dict[str, tuple[int, int]]:
    """Per owner id: (correctly labelled clusters, reported clusters)."""
    hits: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for sr in results:
        for owner, label, dyn, _ in sr.clusters:
            hits[owner][0] += int((label == "dynamic") == dyn)
            hits[owner][1] += 1
    return {k: (v[0], v[1]) for k, v in sorted(hits.items())}


def sample_table(results: Sequence[SampleResult], owners: Sequence[str]) -> dict[str, list[int]]:
    """Per owner: [samples where all its clusters are correct and it has exactly one cluster,
    samples where it was reported at all, samples where it was in the window]."""
    out = {o: [0, 0, 0] for o in owners}
    for sr in results:
        for o in owners:
            mine = [c for c in sr.clusters if c[0] == o]
            if sr.owner_points.get(o, 0) > 0:
                out[o][2] += 1
            if mine:
                out[o][1] += 1
                if len(mine) == 1 and all((c[1] == "dynamic") == c[2] for c in mine):
                    out[o][0] += 1
    return out


def timings(
    scenes: Sequence[Scenario], beams: int | None
) -> dict[str, list[float]]:
    """Per method, every sample's classify time (ms) over ``scenes`` with the sensor swapped."""
    out: dict[str, list[float]] = {"cba1": [], "cba2": []}
    for scene in scenes:
        if beams is not None:
            scene = dataclasses.replace(scene, sensor=SensorSpec(count=beams, cone_deg=0.0))
        res = run_scenario(scene, [Cba1Classifier(), Cba2Classifier()])
        for m in out:
            out[m].extend(res.compute_ms[m])
    return out


def _pct(v: Sequence[float]) -> tuple[float, float]:
    a = np.asarray(v, dtype=float)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-timing", action="store_true", help="accuracy tables only")
    ap.add_argument("--figures", default=",".join(FIGURES))
    args = ap.parse_args(argv)
    names = args.figures.split(",")
    for name in names:
        sc = figure(name)
        for method, fn in ANALYSE.items():
            res = run_figure(sc, fn)
            pts = [r.window_points for r in res]
            acc = accuracy_table(res)
            ids = [o.id for o in sc.obstacles]
            per_sample = sample_table(res, ids)
            cells = "  ".join(f"{k}: {c}/{t}" for k, (c, t) in acc.items())
            print(f"{name} {method} window {min(pts)}-{max(pts)} (mean {np.mean(pts):.0f}) pts")
            print(f"  clusters correct/reported  {cells}")
            cells = "  ".join(f"{k}: {a}/{b}/{c}" for k, (a, b, c) in per_sample.items())
            print(f"  samples one-correct/reported/in-window  {cells}")
    if args.no_timing:
        return
    scenes = [figure(n) for n in names]
    for label, beams in (("ring24", None), ("fan360", 360)):
        t = timings(scenes, beams)
        cells = "  ".join(
            f"{m} p50/p99 {_pct(v)[0]:.2f}/{_pct(v)[1]:.2f} ms" for m, v in t.items()
        )
        print(f"{label}: {cells}")
    p50: dict[str, list[float]] = {"cba1": [], "cba2": []}
    for n in SCALING_BEAMS:
        t = timings(scenes, n)
        for m in p50:
            p50[m].append(_pct(t[m])[0])
    for m, v in p50.items():
        slope = float(np.polyfit(np.log(SCALING_BEAMS), np.log(v), 1)[0])
        row = "  ".join(f"{b}: {x:.2f}" for b, x in zip(SCALING_BEAMS, v, strict=True))
        print(f"scaling {m} p50 ms  {row}  exponent {slope:.2f}")


if __name__ == "__main__":
    main()
