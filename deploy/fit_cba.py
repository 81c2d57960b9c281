"""``dynobs fit cba``: the figures behind CBA's hand-chosen thresholds, re-measured on dev.

Three CBA numbers were chosen by looking at figures of random seed 1 (a reported suite):
``still_max_scatter_px`` (docs/decisions/cba-standing-cluster.md) and
``pemd_min_speed_px_per_sample`` / ``pemd_max_scatter_ratio``
(docs/decisions/cba-pemd-steady-centroid.md). This command remeasures those figures on dev
scenes only (held-out protocol, docs/evaluation.md) and prints them with the setting a
written rule picks; the code's defaults are set by hand from them (the decision files record
the figures and the choice).

Per dev scene: sim -> map builder -> CBA-I's chain (``cba1_stages``) from sample 5 on (a full
window); every reported cluster is attributed to the truth object owning most of its vectors
(the simulator's per-beam owner; no owner = a phantom, counted static). For each cluster the
per-sample centroid motion (``centroid_motion``), whether it holds several objects at one
instant (``subdivides``) and the rule that decided are kept; the thresholds' effects are then
counted on those records, each threshold on the clusters it decides:

- standing-cluster test: clusters with a shape (major std >= ``min_shape_std_px``), slower
  than ``min_speed_px_per_sample`` and not holding several objects: how many static and
  dynamic ones a scatter bound keeps "still" (static). Rule: the bound with the most static
  minus dynamic clusters kept.
- PEMD steadiness: clusters on which PEMD fired (rule ``pemd`` or ``unsteady``), not holding
  several objects: right (dynamic owner) and wrong (static) verdicts kept by each (minimum
  speed, scatter ratio). Rule: the most right minus wrong verdicts kept.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from typing import Any

STILL_GRID = (2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0)
SPEED_GRID = (1.0, 1.5, 2.0, 2.5, 3.0)
RATIO_GRID = (0.5, 0.75, 1.0, 1.5)


@dataclass(frozen=True)
class ClusterRecord:
    """What the threshold choices read of one reported CBA-I cluster."""

    dynamic: bool
    several_owners: bool
    """More than one truth object owns vectors of the cluster (a mixture)."""
    rule: str
    major_std_px: float
    speed_px: float
    scatter_px: float
    line_scatter_px: float
    several: bool


def add_parser(sub: Any) -> None:
    """Register ``fit cba`` on the ``fit`` subparsers."""
    p = sub.add_parser("cba", help="re-measure CBA's hand-chosen thresholds on dev (prints)")
    p.add_argument("--suite", default="dev", help="a dev suite (see dynobs fit fusion)")
    p.add_argument("--count", type=int, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--f1", metavar="SPEED,RATIO,STILL", action="append", default=[],
                   help="instead: F1 of cba1 and cba2 with these pemd_min_speed_px_per_sample,"
                   " pemd_max_scatter_ratio and still_max_scatter_px (repeatable)")
    p.set_defaults(func=run_cba)


def records(scenario: Any, first_seq: int = 5) -> list[ClusterRecord]:
    """Every CBA-I cluster of `scenario` from `first_seq` on, attributed to its owner."""
    from services.classifiers.cba import cba1_stages
    from services.classifiers.cba.classify import (
        ClassifyConfig,
        centroid_motion,
        line_scatter_px,
        sensor_origin,
        subdivides,
    )
    from services.convert import sample_to_scan_data, scenario_start_pose
    from services.odometry.core import MapBuilder, MapBuilderConfig
    from sim.simulation import Simulation

    cfg = ClassifyConfig()
    sim = Simulation(scenario)
    builder = MapBuilder(MapBuilderConfig(start_pose=scenario_start_pose(scenario)))
    owners: dict[int, tuple[str | None, ...]] = {}
    out: list[ClusterRecord] = []
    while not sim.done:
        s = sim.step()
        owners[s.seq] = s.beam_owner
        pose, points = builder.update(s.seq, s.d_forward_px, s.d_theta_rad,
                                      sample_to_scan_data(s))
        if s.seq < first_seq:
            continue
        moving = {o.id: o.dynamic for o in s.objects}
        st = cba1_stages(points, pose)
        row_owner = [owners[int(p[2])][int(p[3])] for p in st.points]
        xy, t, beams = st.points[:, :2], st.points[:, 2], st.points[:, 3].astype(int)
        origin = sensor_origin(pose, cfg)
        for r in st.reports:
            idx = r.stats.indices
            ids = [str(row_owner[i]) for i in idx]
            owner = max(sorted(set(ids)), key=ids.count)
            speed, scatter = centroid_motion(xy[idx], t[idx])
            several = subdivides(xy[idx], t[idx], beams[idx], cfg.decouple_link_px, origin,
                                 cfg.decouple_link_rad)
            out.append(ClusterRecord(
                dynamic=moving.get(owner, False), several_owners=len(set(ids)) > 1,
                rule=r.rule,
                major_std_px=float(math.sqrt(r.stats.eigvals_px2[0])), speed_px=speed,
                scatter_px=scatter, line_scatter_px=line_scatter_px(scatter, t[idx]),
                several=several))
    return out


def still_table(recs: list[ClusterRecord]) -> list[tuple[float, int, int]]:
    """(bound, static kept still, dynamic kept still) per bound of :data:`STILL_GRID`."""
    from services.classifiers.cba.classify import ClassifyConfig

    cfg = ClassifyConfig()
    slow = [r for r in recs if r.major_std_px >= cfg.min_shape_std_px and not r.several
            and r.speed_px < cfg.min_speed_px_per_sample]
    return [(b, sum(1 for r in slow if not r.dynamic and r.scatter_px <= b),
             sum(1 for r in slow if r.dynamic and r.scatter_px <= b)) for b in STILL_GRID]


def scatter_medians(recs: list[ClusterRecord]) -> list[tuple[str, float, int]]:
    """Median centroid scatter of slow, shaped clusters: static single-owner ones, dynamic
    ones, and mixtures (several owners, or several objects at one instant)."""
    import statistics

    from services.classifiers.cba.classify import ClassifyConfig

    cfg = ClassifyConfig()
    slow = [r for r in recs if r.major_std_px >= cfg.min_shape_std_px
            and r.speed_px < cfg.min_speed_px_per_sample]
    groups = {
        "static": [r.scatter_px for r in slow if not r.dynamic and not r.several_owners],
        "dynamic": [r.scatter_px for r in slow if r.dynamic and not r.several_owners],
        "mixtures": [r.scatter_px for r in slow if r.several_owners or r.several],
    }
    return [(k, statistics.median(v) if v else math.nan, len(v)) for k, v in groups.items()]


def cba_f1(scenarios: Any, text: str) -> dict[str, float]:
    """Pooled F1 (design §7, in process, open loop) of cba1 and cba2 with the settings
    ``SPEED,RATIO,STILL``."""
    import dataclasses

    from deploy.inprocess import run_scenario
    from services.classifiers.cba.classifier import (
        Cba1Classifier,
        Cba1Config,
        Cba2Classifier,
        Cba2Config,
    )
    from sim.scoring import pool

    speed, ratio, still = (float(v) for v in text.split(","))

    def tuned(cfg: Any) -> Any:
        classify = dataclasses.replace(cfg.classify, pemd_min_speed_px_per_sample=speed,
                                       pemd_max_scatter_ratio=ratio,
                                       still_max_scatter_px=still)
        return dataclasses.replace(cfg, classify=classify)

    scores: dict[str, list[Any]] = {"cba1": [], "cba2": []}
    for sc in scenarios:
        result = run_scenario(sc, [Cba1Classifier(tuned(Cba1Config())),
                                   Cba2Classifier(tuned(Cba2Config()))])
        for m, score in result.score().items():
            scores[m].append(score)
    return {m: pool(v).overall.f1 for m, v in scores.items()}


def pemd_table(recs: list[ClusterRecord]) -> list[tuple[float, float, int, int]]:
    """(min speed, ratio, right kept, wrong kept) over the grids, on PEMD-fired clusters."""
    fired = [r for r in recs if r.rule in ("pemd", "unsteady") and not r.several]
    rows = []
    for v in SPEED_GRID:
        for q in RATIO_GRID:
            kept = [r for r in fired if r.speed_px >= v and r.line_scatter_px <= q * r.speed_px]
            rows.append((v, q, sum(r.dynamic for r in kept), sum(not r.dynamic for r in kept)))
    return rows


def run_cba(args: argparse.Namespace) -> int:
    """Carry out ``dynobs fit cba``: print the dev figures and what the rules pick."""
    from sim.suites import get_suite, is_dev

    try:
        if not is_dev(args.suite, args.count, args.seed):
            raise ValueError(f"{args.suite!r} is not dev data (docs/evaluation.md)")
        scenarios = get_suite(args.suite, args.count, args.seed)
    except ValueError as exc:
        print(f"dynobs fit cba: --suite: {exc}", file=sys.stderr)
        return 2
    if args.f1:
        for text in args.f1:
            print(f"{text}: " + "  ".join(f"{m} F1 {f:.3f}"
                                          for m, f in cba_f1(scenarios, text).items()))
        return 0
    recs = [r for sc in scenarios for r in records(sc)]
    fired = [r for r in recs if r.rule in ("pemd", "unsteady") and not r.several]
    print(f"{len(scenarios)} scenes, {len(recs)} CBA-I clusters")
    print("standing-cluster scatter bound: static kept, dynamic kept")
    still = still_table(recs)
    for b, s, d in still:
        print(f"  {b:4.1f} px  {s:6d}  {d:6d}")
    print("median centroid scatter of slow clusters with a shape (px): " + ", ".join(
        f"{name} {median:.2f} (n={n})" for name, median, n in scatter_medians(recs)))
    right = sum(r.dynamic for r in fired)
    print(f"PEMD fired: {right} right, {len(fired) - right} wrong; kept by (speed, ratio):")
    pemd = pemd_table(recs)
    for v, q, ok, bad in pemd:
        print(f"  {v:3.1f} px/sample  {q:4.2f}  right {ok:5d}  wrong {bad:5d}")
    best = max(pemd, key=lambda row: (row[2] - row[3], row[0], -row[1]))
    print(f"  pick: speed {best[0]}, ratio {best[1]}")
    return 0
