"""One host's share of ``dynobs launch`` while it runs (design §8; the order of events is
:mod:`deploy.launch`'s module doc): its status, its timeouts, what it has seen of the other
hosts (:data:`HOST_AWAY_GRACE_S`), starting its services and waiting for the simulator."""
from __future__ import annotations

import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from deploy.host_plan import HostPlan
from deploy.launch_file import LAUNCHER_PREFIX, SIMULATOR
from deploy.run_plan import has_features, process_specs, scored_methods
from deploy.status import status_line
from deploy.supervisor import ServiceFailed, Supervisor, say, warn
from protocol import keys
from transport.config import RUN_ID_ENV
from transport.session import alive_services, query_json

if TYPE_CHECKING:
    from deploy.recorder import Recorder


@dataclass
class HostState:
    """What ``admin/launch-{host}/status`` answers (read by other hosts and dynobs status)."""

    plan: HostPlan
    run_id: str
    state: str = "starting"
    started: float = field(default_factory=time.monotonic)

    def reply(self) -> dict[str, Any]:
        return {
            "service": self.plan.host.launcher,
            "robot": self.plan.launch.robot,
            "pid": os.getpid(),
            "uptime_s": round(time.monotonic() - self.started, 1),
            "host": self.plan.host.name,
            "launch": self.plan.launch.name,
            "state": self.state,
            "run": self.run_id,
            "services": [s.name for s in self.plan.local],
        }


def without_launchers(statuses: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in statuses.items()
            if not str(v.get("service", "")).startswith(LAUNCHER_PREFIX)}


HOST_AWAY_GRACE_S = 10.0
"""How long another host's launcher token (or, seen from the other hosts, the simulator's)
may be gone before the run fails: a link dropout longer than the host lease but shorter than
this is ridden out, the routers link again by themselves (docs/decisions/host-away-grace.md)."""


@dataclass
class Timeouts:
    start_s: float
    peer_s: float
    quit_s: float
    status_interval_s: float
    away_s: float = HOST_AWAY_GRACE_S


class HostRun:
    """One host's share while it runs: its router session, its launcher token and status,
    its supervisor, and what it has seen of the other hosts."""

    def __init__(self, plan_: HostPlan, session: Any, timeouts: Timeouts,
                 run_id: str) -> None:
        self.plan = plan_
        self.launch = plan_.launch
        self.robot = plan_.launch.robot
        self.session = session
        self.timeouts = timeouts
        self.state = HostState(plan_, run_id)
        self.other_hosts = {h.launcher: h.name for h in self.launch.hosts if h is not plan_.host}
        self.sim_host = self.launch.host_of(SIMULATOR).name
        self.remote = plan_.remote_services()
        self.seen_hosts: set[str] = set()
        self.away_since: dict[str, float] = {}
        """Seen before, missing now: since when (:data:`HOST_AWAY_GRACE_S`)."""
        self.finished = False
        width = max(len(s.name) for s in plan_.local) if plan_.local else 8
        self.sup = Supervisor(self.alive, width, env={RUN_ID_ENV: run_id})

    def alive(self) -> set[str]:
        names = alive_services(self.session, self.robot, timeout_s=0.5)
        self.seen_hosts.update(names & set(self.other_hosts))
        return names

    def away_too_long(self, name: str, present: bool, what: str) -> bool:
        """Whether `name`, seen before, has been missing for longer than the grace."""
        now = time.monotonic()
        if present:
            if self.away_since.pop(name, None) is not None:
                say(f"{what} is back")
            return False
        if name not in self.away_since:
            self.away_since[name] = now
            warn(f"warning: {what} is out of sight; waiting up to {self.timeouts.away_s:g} s "
                 "for it")
        return now - self.away_since[name] > self.timeouts.away_s

    def check_hosts(self, names: set[str]) -> None:
        """ServiceFailed when a host seen before is gone while the run is not done."""
        gone = sorted(self.other_hosts[n] for n in self.seen_hosts
                      if self.away_too_long(n, n in names, f"host {self.other_hosts[n]}"))
        if gone and not self.finished:
            raise ServiceFailed(f"host {', '.join(gone)} went away before the run finished")

    def where(self, names: set[str]) -> str:
        host = self.plan.host.name
        return ", ".join(f"{n} (host {self.remote.get(n, self.other_hosts.get(n, host))})"
                         for n in sorted(names))

    def start(self, recorder: Recorder | None) -> None:
        """This host's services; on the simulator's host, then everyone else's (and the
        recorder) before the simulator."""
        from deploy.recorder import SERVICE as RECORDER

        specs = process_specs(self.plan.graph, self.plan.opts, {s.name for s in self.plan.local})
        own = [s for s in specs if s.name != SIMULATOR]
        self.sup.start_all(own)
        self.sup.wait_alive({s.name for s in own}, self.timeouts.start_s,
                            f"host {self.plan.host.name}'s services", self.check_hosts,
                            self.where)
        if self.plan.runs_simulator:
            self.state.state = "waiting for the other hosts"
            want = set(self.remote) | ({RECORDER} if recorder is not None else set())
            self.sup.wait_alive(want, self.timeouts.peer_s, "services", self.check_hosts,
                                self.where)
            self.sup.start_all(s for s in specs if s.name == SIMULATOR)
        self.state.state = "running"

    def sim_done(self) -> bool:
        st = query_json(self.session, keys.admin(SIMULATOR, "status", self.robot), 0.5)
        sim_status: dict[str, Any] = next(iter(st.values()), {})
        return bool(sim_status.get("done"))

    def _check_running(self, started: float, sim_seen: bool) -> bool:
        """One look at the graph while the run goes on; whether the simulator is seen."""
        names = self.alive()
        self.sup.poll()
        if self.sup.failed:
            raise ServiceFailed(f"{', '.join(self.sup.failed)} failed")
        self.check_hosts(names)
        sim = f"the simulator (host {self.sim_host})"
        if SIMULATOR in names:
            self.away_too_long(SIMULATOR, True, sim)
            return True
        if sim_seen and not self.plan.runs_simulator:
            if self.away_too_long(SIMULATOR, False, sim):
                raise ServiceFailed(f"{sim} went away before it was done")
            return True
        if not self.plan.runs_simulator and time.monotonic() - started > self.timeouts.peer_s:
            raise ServiceFailed(f"the simulator (host {self.sim_host}) did not start within "
                                f"{self.timeouts.peer_s:g} s")
        return sim_seen

    def until_done(self, recorder: Recorder | None) -> None:
        admin_all = keys.admin("*", "status", self.robot)
        started = time.monotonic()
        next_line = started + self.timeouts.status_interval_s
        next_note = started + 5.0
        sim_seen = False
        while not self.sim_done():
            try:
                sim_seen = self._check_running(started, sim_seen)
            except ServiceFailed:
                # Another host leaves as soon as it sees the simulator done, which may be
                # just before this host looks: only a run that is not done has failed.
                if self.sup.failed or not self.sim_done():
                    raise
                return
            if recorder is not None:
                recorder.drain()
            now = time.monotonic()
            if not sim_seen and now >= next_note:
                say(f"waiting for the simulator (host {self.sim_host})")
                next_note = now + 5.0
            if sim_seen and now >= next_line:
                statuses = without_launchers(query_json(self.session, admin_all, 0.5))
                say(status_line(statuses, now - started))
                next_line = now + self.timeouts.status_interval_s
            time.sleep(0.2)

    def final_statuses(self, recorder: Recorder | None) -> dict[str, Any]:
        """The counts at the end: every host's on the simulator's host, which then waits for
        the other hosts to leave first (so none of them can miss the end); this host's own
        elsewhere."""
        admin_all = keys.admin("*", "status", self.robot)
        if not self.plan.runs_simulator:
            mine = {s.name for s in self.plan.local}
            return {k: v for k, v in query_json(self.session, admin_all, 1.0).items()
                    if v.get("service") in mine}
        final = without_launchers(query_json(self.session, admin_all, 1.0))
        if recorder is not None:
            recorder.wait_complete(5.0)
        deadline = time.monotonic() + self.timeouts.quit_s
        while (left := self.alive() & set(self.other_hosts)) and time.monotonic() < deadline:
            time.sleep(0.2)
        if left:
            warn(f"warning: host {', '.join(sorted(self.other_hosts[n] for n in left))} still "
                 f"up after {self.timeouts.quit_s:g} s; stopping anyway")
        return final


def recorder_for(plan_: HostPlan, session: Any) -> Recorder | None:
    """The scoring recorder, on the simulator's host unless scoring is off; declared on that
    host's router `session` (deploy/recorder.py)."""
    if not (plan_.runs_simulator and plan_.launch.score):
        return None
    from deploy.recorder import Recorder, RunAccumulator
    from sim.scenario import load_scenario

    scene = load_scenario(plan_.opts.scenario)
    accumulator = RunAccumulator(scene.name, scene.samples, tuple(scored_methods(plan_.graph)),
                                 float(scene.robot.radius), features=has_features(plan_.graph))
    recorder = Recorder(accumulator, session, plan_.launch.robot)
    recorder.__enter__()
    return recorder
