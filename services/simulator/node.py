"""Simulator node: publishes ``sim/scan``, ``sim/odom`` and ``sim/truth`` for every sample.

Pacing (design §8 ``--realtime|--lockstep``):

- ``--lockstep`` (default): after publishing sample t, wait until every key given with
  ``--await`` has published seq t, then simulate t+1. A wait that exceeds
  ``--await-timeout-s`` is logged, counted (status ``lockstep_timeouts``, and which keys
  were missing) and the run goes on; it is never skipped silently. Without ``--await`` the
  run is as fast as the simulator goes.
- ``--realtime``: one sample per ``sample_period_s`` of the scenario, wall clock.

Motion: with ``--controlled`` the robot obeys ``control/cmd_vel``. In lockstep the command
with seq t drives the step to t+1 (await ``control/cmd_vel`` to make that deterministic); in
real time the latest command applies, and when none arrived for 3 periods the robot stops
(v = omega = 0) rather than carrying on blind. Without ``--controlled`` the scenario's own
script or goal pursuit moves it (``Simulation.step(None)``).

At the end nothing more is published; status says ``done: true`` and the node declares the
liveliness token ``alive/simulator/done`` (what the launcher waits for, without asking for
the status); it exits 0, or with ``--linger`` keeps its admin queryables and that token up
until SIGINT/SIGTERM so the launcher can read the final counts.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from protocol import Header, VelocityCommand, keys
from services.convert import sample_to_odometry, sample_to_scan, sample_to_truth
from services.params import add_set_argument, apply_or_exit, override_node, published
from services.runtime import (
    Node,
    NodeConfig,
    add_node_arguments,
    node_config_from_args,
    setup_logging,
)
from sim.scenario import load_scenario
from sim.simulation import Simulation

log = logging.getLogger("dynobs.simulator")

SERVICE = "simulator"
STALE_COMMAND_PERIODS = 3
"""Real time: with no command for this many sample periods the robot stops."""


@dataclass(frozen=True)
class SimulatorNodeConfig:
    """How the simulator runs (its world is the scenario file); ``--set node.FIELD=VALUE``,
    the flags of :func:`main` are aliases."""

    pacing: Literal["lockstep", "realtime"] = "lockstep"
    """``lockstep``: wait for `awaits` after each sample; ``realtime``: one sample per
    ``sample_period_s`` of the scenario (``--lockstep``/``--realtime``)."""
    awaits: tuple[str, ...] = ()
    """Lockstep: full keys that must publish seq t before t+1 is simulated (``--await``)."""
    await_timeout_s: float = 10.0
    """Lockstep: longest wait for `awaits`; then the sample counts as a timeout."""
    controlled: bool = False
    """Drive by ``control/cmd_vel`` instead of the scenario's own motion (``--controlled``)."""
    linger: bool = False
    """After the last sample keep the admin queryables until stopped (``--linger``)."""
    match_timeout_s: float = 5.0
    """How long to wait for a subscriber on ``sim/scan`` before sample 0."""

    def __post_init__(self) -> None:
        if self.pacing not in ("lockstep", "realtime"):
            raise ValueError(f"pacing: must be lockstep or realtime, got {self.pacing!r}")
        if not self.await_timeout_s > 0:
            raise ValueError(f"await_timeout_s: must be positive, got {self.await_timeout_s}")
        if not self.match_timeout_s >= 0:
            raise ValueError(f"match_timeout_s: must be >= 0, got {self.match_timeout_s}")


def run(scenario_path: Path, conf: NodeConfig,
        config: SimulatorNodeConfig = SimulatorNodeConfig()) -> int:
    realtime = config.pacing == "realtime"
    awaits, await_timeout_s = config.awaits, config.await_timeout_s
    controlled, linger, match_timeout_s = config.controlled, config.linger, config.match_timeout_s
    scenario = load_scenario(scenario_path)
    sim = Simulation(scenario)
    period_s = float(scenario.sample_period_s)
    settings = published(None, config, scenario=str(scenario_path), name=scenario.name,
                         samples=scenario.samples, sample_period_s=period_s)
    with Node(SERVICE, conf, config=settings) as node:
        robot = conf.robot
        scan_out = node.publisher(keys.scan(robot))
        odom_out = node.publisher(keys.odom(robot))
        truth_out = node.publisher(keys.truth(robot))
        cmd_key = keys.cmd_vel(robot)
        if controlled:
            node.subscribe(cmd_key, VelocityCommand)
        for key in awaits:  # only their seq is read: the header, not the body
            if key != cmd_key or not controlled:
                node.subscribe(key, Header)
        node.announce()
        timeouts = 0
        missing_total: dict[str, int] = {}
        node.set_status(done=False, published_samples=0, lockstep_timeouts=0)

        # Subscribers that joined before us are routed only once the router has told this
        # session about them; publishing earlier would lose sample 0.
        deadline = time.monotonic() + match_timeout_s
        while node.running and not scan_out.matching and time.monotonic() < deadline:
            node.wait(0.02)
        if not scan_out.matching:
            log.warning("no subscriber on %s after %.1f s; publishing anyway",
                        scan_out.key, match_timeout_s)

        command: tuple[float, float] | None = (0.0, 0.0) if controlled else None
        last_cmd_at = -float("inf")
        started = time.monotonic()
        cpu_spent = 0.0  # this thread's CPU seconds stepping the world (status compute_cpu_s)
        while node.running and not sim.done:
            if realtime and controlled and time.monotonic() - last_cmd_at > (
                STALE_COMMAND_PERIODS * period_s
            ):
                command = (0.0, 0.0)
            cpu_started = time.thread_time()
            sample = sim.step(command)
            cpu_spent += time.thread_time() - cpu_started
            stamp = time.time()
            odom_out.put(sample_to_odometry(sample, robot, stamp))
            truth_out.put(sample_to_truth(sample, robot, stamp))
            scan_out.put(sample_to_scan(sample, robot, stamp))
            node.set_status(published_samples=sample.seq + 1, compute_cpu_s=round(cpu_spent, 6))

            if realtime:
                until = started + (sample.seq + 1) * period_s
                while node.running and (remaining := until - time.monotonic()) > 0:
                    got = node.receive(timeout_s=remaining)
                    if got is not None and isinstance(got.msg, VelocityCommand):
                        command = (got.msg.speed, got.msg.omega_rad)
                        last_cmd_at = time.monotonic()
                continue

            pending = set(awaits)
            until = time.monotonic() + await_timeout_s
            while pending and node.running:
                got = node.receive(timeout_s=max(0.0, until - time.monotonic()))
                if got is None:
                    break
                if got.msg.seq != sample.seq:
                    continue  # a late answer to an earlier, timed-out sample
                pending.discard(got.key)
                if isinstance(got.msg, VelocityCommand):
                    command = (got.msg.speed, got.msg.omega_rad)
            if pending and node.running:
                timeouts += 1
                for key in pending:
                    missing_total[key] = missing_total.get(key, 0) + 1
                node.record_error(
                    f"lockstep: no answer for seq {sample.seq} within {await_timeout_s:g} s "
                    f"on {sorted(pending)}",
                    key="lockstep",
                )
                node.set_status(lockstep_timeouts=timeouts, lockstep_missing=missing_total)

        finished = sim.done
        node.set_status(done=finished)
        if finished:
            node.announce_done()
        if finished:
            log.info("%s: %d samples published, %d lockstep timeouts",
                     scenario.name, scenario.samples, timeouts)
        if linger:
            while node.running:
                node.wait(0.5)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.simulator.node", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenario", type=Path, help="scenario TOML file (design §6)")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--realtime", action="store_true",
                      help="one sample per sample_period_s (= --set node.pacing=realtime)")
    pace.add_argument("--lockstep", action="store_true",
                      help="wait for --await keys (default; = --set node.pacing=lockstep)")
    parser.add_argument("--await", dest="awaits", action="append", default=[], metavar="KEY",
                        help="full key that must publish seq t before t+1 (repeatable; all of "
                             "them = --set node.awaits=KEY,KEY...)")
    parser.add_argument("--await-timeout-s", type=float, default=None,
                        help=f"(default {SimulatorNodeConfig.await_timeout_s}; "
                             "= --set node.await_timeout_s=S)")
    parser.add_argument("--controlled", action="store_true",
                        help="drive by control/cmd_vel instead of the scenario's own motion "
                             "(= --set node.controlled=true)")
    parser.add_argument("--linger", action="store_true",
                        help="after the last sample keep the admin queryables until stopped "
                             "(= --set node.linger=true)")
    parser.add_argument("--match-timeout-s", type=float, default=None,
                        help="how long to wait for a subscriber on sim/scan before sample 0 "
                             f"(default {SimulatorNodeConfig.match_timeout_s}; "
                             "= --set node.match_timeout_s=S)")
    add_node_arguments(parser)
    add_set_argument(parser, "the simulator's settings, node.FIELD of SimulatorNodeConfig")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    aliases = [
        *(["node.pacing=realtime"] if args.realtime else []),
        *(["node.pacing=lockstep"] if args.lockstep else []),
        *([f"node.awaits={json.dumps(args.awaits)}"] if args.awaits else []),
        *([] if args.await_timeout_s is None
          else [f"node.await_timeout_s={args.await_timeout_s!r}"]),
        *(["node.controlled=true"] if args.controlled else []),
        *(["node.linger=true"] if args.linger else []),
        *([] if args.match_timeout_s is None
          else [f"node.match_timeout_s={args.match_timeout_s!r}"]),
    ]
    config = apply_or_exit(parser, override_node, SimulatorNodeConfig(), [*aliases, *args.set])
    return run(args.scenario, node_config_from_args(args), config)

if __name__ == "__main__":
    raise SystemExit(main())
