"""Simulated recordings of a moving laser, scored against the simulator's truth (issue #11).

No labelled recording of a moving scanner exists here: negative_2 has nothing that moves and
no ground truth, so for a moving scanner only false alarms could be counted, never recall.
This module makes dev data for it, an addition of dynobs:

- the scenes of the random generator at a dev seed (>= 1000; docs/evaluation.md), each put
  in a walled room (:func:`room_scene`: four walls around everything the run will ever
  occupy, ``ROOM_MARGIN_PX`` away, so no walker walks through one) and sensed by a laser like
  leg_tracker's (:data:`LASER`: 768 beams over 270°, 20 m, 2 cm noise);
- played as a recording (:func:`playback`, a :class:`services.bag.source.BagPlayback` at
  20 px/m and about 7.5 Hz, like leg_tracker's), with the motion from the scans
  (``scan-matching``, what ``--scan-matching`` does for negative_2, through the same
  :func:`services.bag.source.scan_matched`) or the simulator's true poses (``truth``);
- run through the classifiers and fusion of a moving scanner's ``dynobs eval --bag``
  (:func:`deploy.bag_eval.run_inprocess`, :func:`deploy.bag_fusion.make_fusion`);
- scored by the simulator's one-to-one rule (:func:`sim.scoring.score_run`, design §7): each
  dynamic output goes from the map builder's world through the scan's pose to the scanner,
  and through the simulator's true pose to the simulator's world.

``python -m deploy.laser_dev --seed 1000 --count 20`` prints each method's figures;
``--set FIELD=VALUE`` changes fusion's config (``--set suppress_duplicates=false``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from services.bag.reader import BagScan
from services.bag.scan import DEFAULT_PX_PER_M
from services.bag.source import BagPlayback, scan_matched
from services.params import add_set_argument
from services.types import PoseEstimate, ScanData
from sim.scenario import ObstacleSpec, Scenario, SensorSpec
from sim.simulation import SimSample

LASER = SensorSpec(count=768, cone_deg=0.0, fov_deg=270.0, max_range=400.0, noise_std=0.4)
"""leg_tracker's lasers (768 beams over 270°), out to 20 m, range noise 2 cm (at 20 px/m)."""
PERIOD_S = 0.133
"""Seconds between scans, about leg_tracker's 7.5 Hz."""
ROOM_MARGIN_PX = 30.0
"""The room's walls stand this far (1.5 m) beyond everything the run occupies."""
WALL_PX = 2.0
"""The walls' thickness (10 cm)."""
Odometry = Literal["scan-matching", "truth"]
METHODS = ("sta", "mba", "kf", "fused")
"""What negative_2 runs with (the CBAs take 40 ms a scan on 768 beams)."""


def room_scene(scene: Scenario) -> Scenario:
    """`scene` sensed by :data:`LASER`, inside four walls around the box that its robot and
    objects occupy over the whole run (simulated once without a controller, as
    :func:`playback` plays it), :data:`ROOM_MARGIN_PX` out."""
    from sim.simulation import Simulation

    sim = Simulation(scene)
    xy: list[np.ndarray] = []
    while not sim.done:
        s = sim.step(None)
        xy.append(np.asarray(s.robot_pose[:2], float)[None, :])
        for o in s.objects:
            if o.polygon is not None:
                xy.append(np.asarray(o.polygon, float))
            elif o.circle is not None:
                cx, cy, r = o.circle
                xy.append(np.array([[cx - r, cy - r], [cx + r, cy + r]]))
    pts = np.concatenate(xy)
    (x0, y0), (x1, y1) = pts.min(axis=0) - ROOM_MARGIN_PX, pts.max(axis=0) + ROOM_MARGIN_PX
    w = WALL_PX
    walls = (
        ObstacleSpec(id="wall-south", polygon=((x0 - w, y0 - w), (x1 + w, y0 - w),
                                               (x1 + w, y0), (x0 - w, y0))),
        ObstacleSpec(id="wall-north", polygon=((x0 - w, y1), (x1 + w, y1),
                                               (x1 + w, y1 + w), (x0 - w, y1 + w))),
        ObstacleSpec(id="wall-west", polygon=((x0 - w, y0), (x0, y0), (x0, y1), (x0 - w, y1))),
        ObstacleSpec(id="wall-east", polygon=((x1, y0), (x1 + w, y0), (x1 + w, y1), (x1, y1))),
    )
    return dataclasses.replace(scene, name=f"{scene.name}-room", sensor=LASER,
                               sample_period_s=PERIOD_S, obstacles=(*scene.obstacles, *walls))


def _laser_scan(sample: SimSample) -> ScanData:
    """The simulator's scan as a bag's scan: ranges from the robot's centre (the simulator's
    rays start on the rim, along their own bearing, so the rim's radius adds to an echo)."""
    rim = sample.sensor_radius_px
    ranges = np.where(np.isfinite(sample.ranges_px), sample.ranges_px + rim, np.inf)
    return ScanData(ranges, sample.bearings_rad, 0.0, sample.max_range_px + rim, 0.0)


def playback(scene: Scenario, odometry: Odometry = "scan-matching"
             ) -> tuple[BagPlayback, list[SimSample], float]:
    """`scene` (a :func:`room_scene`) played without a controller as a recording of a moving
    laser; with its samples, and the travel's direction in the laser frame that the scan
    matcher turned the scans by (0 with ``truth``)."""
    from services.bag.motion import ScanMatchConfig, increments_from_poses
    from sim.simulation import Simulation

    sim = Simulation(scene)
    samples: list[SimSample] = []
    while not sim.done:
        samples.append(sim.step(None))
    scans = [BagScan(k, k * PERIOD_S, "laser", _laser_scan(s))
             for k, s in enumerate(samples)]
    px = DEFAULT_PX_PER_M
    if odometry == "truth":
        poses = np.array([[s.robot_pose[0] / px, s.robot_pose[1] / px, s.robot_pose[2]]
                          for s in samples])
        described, mount = "truth (the simulator's poses)", 0.0
    else:
        scans, poses, described, mount = scan_matched(scans, px, ScanMatchConfig())
    played = BagPlayback(path=Path(f"sim:{scene.name}"), topic="/scan", scans=tuple(scans),
                         increments=increments_from_poses(poses, px), odometry=described,
                         stationary=False, sample_period_s=PERIOD_S, px_per_m=px)
    return played, samples, mount


def to_sim_px(xy_px: np.ndarray, pose: PoseEstimate, sample: SimSample, mount_rad: float,
              px_per_m: float) -> np.ndarray:
    """(K, 2) points of the map builder's world at one scan, in the simulator's world: through
    the scan's `pose` to the scanner (turned back by `mount_rad`, the travel's direction that
    the scan matcher turned the scans by), then through the scan's true pose."""
    from deploy.bag_eval import in_scanner_m

    local = in_scanner_m(np.asarray(xy_px, float).reshape(-1, 2), pose, px_per_m) * px_per_m
    c_m, s_m = math.cos(mount_rad), math.sin(mount_rad)
    lx, ly = c_m * local[:, 0] - s_m * local[:, 1], s_m * local[:, 0] + c_m * local[:, 1]
    x, y, th = sample.robot_pose
    c, s = math.cos(th), math.sin(th)
    return np.column_stack([x + c * lx - s * ly, y + s * lx + c * ly])


def reported_in_sim(run: Any, method: str, samples: Sequence[SimSample], mount_rad: float,
                    px_per_m: float) -> list[list[Any]]:
    """Per scan `method`'s outputs as :class:`sim.scoring.ReportedPoint` in the simulator's
    world (:func:`to_sim_px`)."""
    from sim.scoring import ReportedPoint

    out: list[list[Any]] = []
    for k, found in enumerate(run.detections[method]):
        xy = to_sim_px(np.array([d.center for d in found], float), run.poses[k], samples[k],
                       mount_rad, px_per_m)
        out.append([ReportedPoint((float(p[0]), float(p[1])), d.label)
                    for p, d in zip(xy, found, strict=True)])
    return out


def evaluate(seed: int, count: int, odometry: Odometry = "scan-matching",
             methods: Sequence[str] = METHODS, fusion_set: Sequence[str] = ()
             ) -> dict[str, Any]:
    """Every scene of the dev random suite (`seed`, `count`) as a moving-laser recording:
    per method the pooled one-to-one score and the dynamic outputs that are false per scan.
    `fusion_set` (``FIELD=VALUE``, as the fusion node's ``--set``) changes fusion's config
    after the bag run's settings. ValueError for a seed that is not dev or a bad setting."""
    from deploy.bag_eval import run_inprocess
    from deploy.bag_fusion import make_classifier, make_fusion
    from services.convert import truth_frame
    from sim.scoring import pool, score_run
    from sim.suites import get_suite, is_dev

    if not is_dev("random", count, seed):
        raise ValueError(f"seed {seed} is not dev data (>= 1000): choose only on dev "
                         "(docs/evaluation.md)")
    if count < 1:
        raise ValueError(f"--count: at least one scene, got {count}")

    scores: dict[str, list[Any]] = {m: [] for m in methods}
    scans = 0
    for scene in get_suite("random", count, seed):
        played, samples, mount = playback(room_scene(scene), odometry)
        classifiers = [make_classifier(m, played) for m in methods if m != "fused"]
        run = run_inprocess(played, classifiers,
                            make_fusion(played, sets=fusion_set) if "fused" in methods else None)
        frames = [truth_frame(s) for s in samples]
        scans += len(samples)
        for m in methods:
            scores[m].append(score_run(frames, reported_in_sim(run, m, samples, mount,
                                                               played.px_per_m)))
    out: dict[str, Any] = {"seed": seed, "scenes": count, "scans": scans, "odometry": odometry,
                           "fusion_set": list(fusion_set), "methods": {}}
    for m in methods:
        o = pool(scores[m]).overall
        out["methods"][m] = {"tp": o.tp, "fp": o.fp, "fn": o.fn, "precision": o.precision,
                             "recall": o.recall, "f1": o.f1,
                             "false_per_scan": round(o.fp / scans, 4) if scans else None,
                             "time_to_detect": o.time_to_detect}
    return out


def format_table(doc: dict[str, Any]) -> str:
    """The figures of :func:`evaluate` as a Markdown table."""
    sets = "".join(f", --set {a}" for a in doc.get("fusion_set", ()))
    lines = [f"moving laser, dev random seed {doc['seed']}, {doc['scenes']} scenes, "
             f"{doc['scans']} scans, odometry {doc['odometry']}{sets}",
             "| method | TP | FP | FN | precision | recall | F1 | false / scan | time to detect |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for m, r in doc["methods"].items():
        cells = [f"{r[k]:.2f}" if isinstance(r[k], float) else str(r[k])
                 for k in ("precision", "recall", "f1")]
        ttd = "–" if r["time_to_detect"] is None else f"{r['time_to_detect']:.1f}"
        lines.append(f"| {m} | {r['tp']} | {r['fp']} | {r['fn']} | {' | '.join(cells)} | "
                     f"{r['false_per_scan']:.3f} | {ttd} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.laser_dev", description=__doc__
                                     and __doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=1000, help="a dev seed (>= 1000)")
    parser.add_argument("--count", type=int, default=20, help="scenes")
    parser.add_argument("--odometry", choices=("scan-matching", "truth"),
                        default="scan-matching")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    add_set_argument(parser, "fusion's config, after the bag run's settings")
    args = parser.parse_args(argv)
    try:
        doc = evaluate(args.seed, args.count, args.odometry, fusion_set=args.set)
    except ValueError as exc:
        print(f"laser_dev: {exc}", file=sys.stderr)
        return 2
    print(format_table(doc))
    if args.json:
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
