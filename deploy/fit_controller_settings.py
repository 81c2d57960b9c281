"""``dynobs fit controller-settings``: the dev figures behind the controller's chosen settings.

The avoidance controller's reverse speeds (``ControllerConfig.reverse_speed_share``), the
cost of a predicted contact's depth (``contact_depth_weight``) and how it predicts a track
(``dynamic_hold_samples``, ``velocity_std_gain``) are chosen by hand from collision counts
(held-out protocol, docs/evaluation.md; decisions:
docs/decisions/controller-reverse-and-contact-depth.md,
docs/decisions/controller-track-prediction.md). This command measures them on dev scenes
only and prints the figures the decision files record.

Every goal-driven scene of the given dev seeds runs in process closed loop
(:func:`deploy.inprocess.run_scenario`) with every shipped classifier and the default fusion,
once per setting of :func:`settings`; the scenes are shared among ``--workers`` processes.
Per setting it prints the collisions (the simulator's count of contacts begun), the near
misses (scenes without a collision whose least clearance, robot rim to obstacle, was under
the planner's safety margin of 3 px), the median over scenes of the least clearance, and the
scenes with a collision. ``--grid track-prediction`` compares instead how the planner
predicts a track: how long it keeps moving one that fusion called dynamic
(``dynamic_hold_samples``), and how fast its predicted footprint grows with the velocity's
uncertainty (``velocity_std_gain``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Any

DEFAULT_SEEDS = (1000, 1001, 1002, 1003)
DEFAULT_COUNT = 100
REVERSE_SHARES = (0.0, 0.5, 1.0)
"""``reverse_speed_share`` values compared (0: the forward-only window)."""
DEPTH_WEIGHTS = (0.0, 4.0, 8.0)
"""``contact_depth_weight`` values compared (0: no depth term)."""
METHODS = ("sta", "mba", "cba1", "cba2", "kf")


TRACK_PREDICTIONS = ((0, 0.0), (3, 0.0), (3, 0.5), (3, 1.0))
"""(``dynamic_hold_samples``, ``velocity_std_gain``) pairs compared (0, 0: a track moves
while it is called dynamic, by its velocity taken as exact)."""
GRIDS = ("reverse-depth", "track-prediction")


def settings(grid: str = "reverse-depth") -> list[tuple[str, dict[str, Any]]]:
    """(label, ControllerConfig overrides) of every setting of `grid` (one of :data:`GRIDS`):
    the reverse speeds against the depth cost, or how a track's motion is predicted."""
    if grid == "track-prediction":
        return [(f"dynamic_hold_samples {h}, velocity_std_gain {g:g}",
                 {"dynamic_hold_samples": h, "velocity_std_gain": g})
                for h, g in TRACK_PREDICTIONS]
    return [(f"reverse_speed_share {r:g}, contact_depth_weight {w:g}",
             {"reverse_speed_share": r, "contact_depth_weight": w})
            for r in REVERSE_SHARES for w in DEPTH_WEIGHTS]


def add_parser(sub: Any) -> None:
    """Register ``fit controller-settings`` on the ``fit`` subparsers."""
    p = sub.add_parser("controller-settings",
                       help="measure the controller's chosen settings on dev (prints)")
    p.add_argument("--seeds", default=",".join(map(str, DEFAULT_SEEDS)),
                   help="dev seeds, comma-separated (default %(default)s)")
    p.add_argument("--count", type=int, default=DEFAULT_COUNT,
                   help="scenes of each seed; the goal-driven ones run (default %(default)s)")
    p.add_argument("--workers", type=int, default=2, help="processes (default %(default)s)")
    p.add_argument("--grid", choices=GRIDS, default=GRIDS[0],
                   help="the settings compared (default %(default)s)")
    p.set_defaults(func=run_settings)


def _one(job: tuple[int, int, int, dict[str, Any]]) -> tuple[int, str, int, float]:
    """Run scene `index` of dev seed `seed` closed loop under `overrides`:
    (setting number, scene name, collisions, least clearance px)."""
    number, seed, index, overrides = job
    from deploy.inprocess import avoidance_controller, run_scenario
    from services.classifiers import registry
    from services.fusion.core import Fusion
    from sim.generator import random_scenario

    scenario = random_scenario(seed, index)  # scene `index` of get_suite("dev", count, seed)
    result = run_scenario(scenario, [registry.create(m) for m in METHODS], fusion=Fusion(),
                          controller=avoidance_controller(scenario, overrides=overrides))
    return number, scenario.name, result.collisions, result.min_clearance_px


def run_settings(args: argparse.Namespace) -> int:
    """Carry out ``dynobs fit controller-settings``: print collisions per setting."""
    from services.controller.core import ControllerConfig
    from sim.suites import get_suite, is_dev

    try:
        seeds = [int(s) for s in args.seeds.split(",")]
        if args.count < 1 or args.workers < 1 or not seeds:
            raise ValueError("--count and --workers must be >= 1, with at least one seed")
        for seed in seeds:
            if not is_dev("dev", args.count, seed):
                raise ValueError(f"seed {seed} is not dev data: choose only on dev "
                                 "(docs/evaluation.md)")
    except ValueError as exc:
        print(f"dynobs fit controller-settings: {exc}", file=sys.stderr)
        return 2
    scenes = [(seed, i) for seed in seeds
              for i, s in enumerate(get_suite("dev", args.count, seed)) if s.robot.goal is not None]
    compared = settings(args.grid)
    jobs = [(n, seed, i, overrides) for n, (_, overrides) in enumerate(compared)
            for seed, i in scenes]
    with ProcessPoolExecutor(args.workers) as pool:
        done = list(pool.map(_one, jobs, chunksize=4))
    print(f"dev seeds {','.join(map(str, seeds))}, {len(scenes)} goal-driven scenes of "
          f"{args.count} each, closed loop, every classifier and fusion:")
    print(f"  {'setting':62s} {'collisions':>10s} {'near misses':>11s} "
          f"{'median least clearance px':>25s}  scenes hit")
    shipped = ControllerConfig()
    margin_px = shipped.safety_margin_px
    for n, (label, overrides) in enumerate(compared):
        rows = [r for r in done if r[0] == n]
        if all(getattr(shipped, k) == v for k, v in overrides.items()):
            label += " (shipped)"
        hits = [f"{name} ({c})" for _, name, c, _ in rows if c]
        clearance = statistics.median(r[3] for r in rows)
        near = sum(1 for r in rows if not r[2] and r[3] < margin_px)
        print(f"  {label:62s} {sum(r[2] for r in rows):10d} {near:11d} {clearance:25.1f}  "
              f"{', '.join(hits) or '-'}", flush=True)
    return 0
