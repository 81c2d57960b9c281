"""Issue #16 items 4 and 7: overload is visible, bounded and counted in a real ``dynobs run``.

Both tests run the real pipeline (``dynobs run --realtime``: router, simulator, odometry,
features, every classifier, fusion, each its own process) on a parked robot amid static boxes
and two looping walkers, and poll ``admin/*/status`` from a client once a second:

- a 360-beam laser at 100 Hz: the stages that cannot keep up (CBA at 360 beams) show it in
  status (queue depth, drops, latency) and on the run's status line, and their latency stays
  bounded instead of growing with the run;
- 10x the default scan rate (100 Hz, the paper's 24-sonar ring) for 10 s: latency stays
  bounded, every scan is accounted for (received, rejected, dropped on purpose or still
  queued) and every service's RSS stays within 20 % of its value after the warm-up;
- the same laser in lockstep: nothing is dropped, every stage answers every sample.

"Bounded" is a behaviour, not a speed: the p99 stays below a generous multiple of the lag
window (``services.inbox.MAX_LAG_S``), and the late latency is no more than three times the
early one plus twice that window (a backlog that piled up would grow with the run's length
instead).
"""

from __future__ import annotations

import contextlib
import io
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from deploy import cli
from protocol import keys
from services.inbox import MAX_LAG_S
from tests.transport.helpers import endpoint, output, process, wait_until
from transport.config import profile, to_zenoh
from transport.session import query_json

pytestmark = pytest.mark.timeout(180)
"""Each overload test is bounded in time (issue #16 item 7): about 25 s each here."""

SCENE = """\
name = "{name}"
description = "A parked robot amid static boxes and two walkers looping every 100 samples."
samples = {samples}
seed = 7
sample_period_s = {period_s}

[sensor]
{sensor}

[robot]
radius = 5
start = [200.0, 100.0, 90.0]
speed = 0.01
script = [[0, 0.01, 0.0]]

[[obstacle]]
id = "walker-a"
circle = [160.0, 100.0, 6.0]
path = [[160.0, 100.0], [200.0, 150.0], [240.0, 100.0], [200.0, 50.0]]
speed = 2.56
loop = true

[[obstacle]]
id = "walker-b"
circle = [200.0, 160.0, 6.0]
path = [[200.0, 160.0], [140.0, 160.0]]
speed = 1.2
loop = true

[[obstacle]]
id = "box-1"
polygon = [[250.0, 150.0], [275.0, 150.0], [275.0, 175.0], [250.0, 175.0]]

[[obstacle]]
id = "wall-2"
polygon = [[245.0, 60.0], [250.0, 60.0], [250.0, 110.0], [245.0, 110.0]]

[[obstacle]]
id = "box-3"
polygon = [[130.0, 40.0], [150.0, 40.0], [150.0, 60.0], [130.0, 60.0]]

[[obstacle]]
id = "post-4"
circle = [150.0, 130.0, 8.0]
"""

LASER = "count = 360\ncone_deg = 0.0\nmax_range = 100.0"
SONAR = "count = 24\ncone_deg = 10.0\nmax_range = 100.0"
RUN_TIMEOUT_S = 240.0
"""The whole run, start-up and shutdown included, is cut off after this long."""
LATENCY_BOUND_S = 20 * MAX_LAG_S
"""A generous multiple of the lag window: no p99 of a run may exceed it."""
WARM_SAMPLES = 200
"""Two cycles of the scene's walkers (100 samples each)."""
CLASSIFIERS = ("sta", "mba", "cba1", "cba2", "kf")
COUNTS_HEADER = r"service\s+key\s+received\s+published"
OVERLOAD_HEADER = r"service\s+inbox\s+peak\s+dropped"


IN_FLIGHT = 10
"""Samples that may be between the simulator and a service when the run ends (a 1/100 of a
1000-sample burst): published, not yet received, never counted by the service."""

def scene(tmp: Path, name: str, samples: int, period_s: float, sensor: str) -> Path:
    path = tmp / f"{name}.toml"
    path.write_text(SCENE.format(name=name, samples=samples, period_s=period_s, sensor=sensor))
    return path


@dataclass
class Poll:
    at_s: float
    """Seconds since the simulator's first sample was seen published."""
    status: dict[str, dict[str, Any]]
    rss_kb: dict[str, int] = field(default_factory=dict)


@dataclass
class Run:
    log: str
    returncode: int
    polls: list[Poll]
    status_text: str = ""
    """What ``dynobs status`` printed once, STATUS_AT_S into the run."""

    def table(self, header: str) -> list[list[str]]:
        """The rows of the printed end table whose header matches `header` (a regex), each
        split on runs of 2+ spaces."""
        lines = self.log.splitlines()
        start = next(i for i, line in enumerate(lines) if re.match(header, line))
        rows = []
        for line in lines[start + 1:]:
            cells = re.split(r"\s{2,}", line.strip())
            if len(cells) < 3 or not (cells[-1].isdigit() or cells[-1] == "-"):
                break
            rows.append(cells)
        return rows


def _open_client(port: int) -> Any:
    """A client session once the launcher's router listens (None until then)."""
    try:
        return zenoh.open(to_zenoh(profile("client", connect=[endpoint(port)])))
    except zenoh.ZError:
        return None


def _rss_kb(pid: int) -> int | None:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    found = re.search(r"(?m)^VmRSS:\s+(\d+) kB", text)
    return int(found.group(1)) if found else None


def run_polled(scenario: Path, port: int, pace: str = "--realtime") -> Run:
    """``dynobs run --realtime`` (or `pace`) of `scenario`, its status polled once a second."""
    lines: list[str] = []
    polls: list[Poll] = []
    status_text = ""
    with process(["-m", "deploy", "run", str(scenario), pace, "--no-score",
                  "--listen", endpoint(port), "--wait-for", "probe",
                  "--start-timeout-s", "90"]) as proc:
        assert proc.stdout is not None
        reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")),
                                  daemon=True)
        reader.start()
        session = wait_until(lambda: _open_client(port), 30.0, step_s=0.2)
        assert session is not None, output(proc, 1.0)
        deadline = time.monotonic() + RUN_TIMEOUT_S
        try:
            token = session.liveliness().declare_token(keys.alive("probe"))
            first: float | None = None
            while proc.poll() is None and time.monotonic() < deadline:
                replies = query_json(session, keys.admin("*", "status"), 1.0)
                by_service = {str(v["service"]): v for v in replies.values() if "service" in v}
                sim = by_service.get("simulator", {})
                if first is None and sim.get("published_samples"):
                    first = time.monotonic()
                if first is not None:
                    rss = {n: kb for n, st in by_service.items()
                           if (kb := _rss_kb(int(st.get("pid", 0)))) is not None}
                    polls.append(Poll(time.monotonic() - first, by_service, rss))
                    if not status_text and polls[-1].at_s >= STATUS_AT_S:
                        status_text = _status_command(port)
                time.sleep(1.0)
            token.undeclare()
        finally:
            session.close()
        if proc.poll() is None:
            output(proc, 0.1)  # kills it: the run did not end in time
        proc.wait(timeout=30)
        reader.join(timeout=10)
    return Run("".join(lines), proc.returncode, polls, status_text)


STATUS_AT_S = 6.0
"""When (s after the first sample) run_polled asks ``dynobs status`` once."""


def _status_command(port: int) -> str:
    """``dynobs status``'s output (run in this process, as a user would from a shell)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main(["status", "--connect", endpoint(port)]) == 0
    return out.getvalue()


def latest(run: Run, service: str) -> dict[str, Any]:
    """The last status `service` answered in the polls."""
    found = [p.status[service] for p in run.polls if service in p.status]
    assert found, f"{service} never answered: {run.log}"
    return found[-1]


def _latency_series(run: Run, service: str) -> list[tuple[float, float, float]]:
    """(at_s, p50 s, p99 s) of every poll in which `service` reported a latency."""
    out = []
    for poll in run.polls:
        lat = poll.status.get(service, {}).get("latency_ms")
        if lat:
            out.append((poll.at_s, lat["p50"] / 1000.0, lat["p99"] / 1000.0))
    return out


def assert_latency_bounded(run: Run) -> None:
    """No p99 above LATENCY_BOUND_S; the last third's p50 at most three times the first
    third's plus twice the lag window (generous: the host's load changes during a run; a
    piling backlog grows with the run instead, to 19 s at the end of the laser run before
    issue #16, docs/decisions/inbox-overload.md)."""
    measured = 0
    for service in sorted({n for p in run.polls for n in p.status}):
        series = _latency_series(run, service)
        if len(series) < 6:
            continue
        measured += 1
        worst = max(p99 for _, _, p99 in series)
        assert worst < LATENCY_BOUND_S, (service, series)
        third = len(series) // 3
        early = sum(p50 for _, p50, _ in series[:third]) / third
        late = sum(p50 for _, p50, _ in series[-third:]) / third
        assert late <= 3 * early + 2 * MAX_LAG_S, (service, series)
    assert measured >= 5, "too few services reported a latency over the run"


def assert_every_scan_accounted_for(run: Run, samples: int) -> None:
    """At the end, each consumer of the simulator's keys received, rejected or dropped on
    purpose every sample, but for what was still in its inbox (and the one in its hand)."""
    counts = run.table(COUNTS_HEADER)
    depth = {row[0]: int(row[1]) for row in run.table(OVERLOAD_HEADER)}
    checked = 0
    for service, key, received, _published, rejected, dropped in counts:
        if key not in ("sim/scan", "sim/odom") or service == "simulator":
            continue
        checked += 1
        unaccounted = samples - int(received) - int(rejected) - int(dropped)
        # The run ends on the simulator's done token (deploy/launcher.py), so the last few
        # samples may still be on the wire when the services are stopped: IN_FLIGHT of them.
        assert 0 <= unaccounted <= depth[service] + 1 + IN_FLIGHT, (
            service, key, unaccounted, run.log)
    assert checked >= 4  # odometry x2, features, sta, mba


def test_a_360_beam_laser_at_100_hz_shows_its_overload_in_status(tmp_path: Path) -> None:
    samples = 1200  # 12 s at 100 Hz
    run = run_polled(scene(tmp_path, "laser100", samples, 0.01, LASER), 28201)
    assert run.returncode == 0, run.log
    assert f"{samples} samples published" in run.log, run.log
    end = next(p for p in reversed(run.polls) if all(m in p.status for m in CLASSIFIERS))
    last = {m: end.status[m] for m in CLASSIFIERS}
    # Judged against what the simulator had published in the same poll (the last poll may
    # come before the run's last sample).
    sim_published = int(end.status.get("simulator", {}).get("published_samples", samples))
    behind = []
    for method in CLASSIFIERS:
        st = last[method]
        published = st["keys"][keys.perception(method)]["published"]
        if published < 0.9 * sim_published:
            behind.append(method)
            # Falling behind is visible: drops (as such), a queue, a latency: as `behind` in
            # its own inbox, or in its joiner as samples lost because an upstream stage
            # dropped their other part, or skipped because an upstream stage dropped all of
            # them (kf behind features): under heavy load any of them comes first.
            seq_in = st.get("seq_inputs", {})
            lost = sum(seq_in.get("lost", {}).values()) + seq_in.get("skipped", 0)
            assert st["dropped"]["behind"] > 0 or lost > 0, (method, st)
            assert st["inbox_peak"] > 0 and st["inbox"]["peak_bytes"] > 0, (method, st)
            assert st["latency_ms"] is not None and st["latency_ms"]["p50"] > 0, (method, st)
            dropped_keys = sum(c["dropped"] for c in st["keys"].values())
            assert dropped_keys == sum(st["dropped"].values()), st
    # CBA's cost grows with the beams (bench laser360): at 100 Hz it cannot keep up here
    # (at 50 Hz it kept up in 6 of 7 runs on an idle machine: all 3 runs of the base tree
    # and 3 of 4 of this one).
    assert {"cba1", "cba2"} & set(behind), {m: last[m]["keys"] for m in CLASSIFIERS}
    # The run's status line and its end table say so too.
    assert re.search(r"(?m)^\[.*\| cba[12] \d+ (q\d+ )?drop \d+ \d+/\d+ms", run.log), run.log
    overload = {row[0]: row for row in run.table(OVERLOAD_HEADER)}
    assert any("behind" in overload[m][3] for m in behind), run.log
    # And `dynobs status`, asked during the run: each classifier's queue, drops and latency.
    for method in CLASSIFIERS:
        assert re.search(rf"(?m)^{method}: .*\n  inbox \d+ \(peak \d+, .*\)  dropped .*"
                         r"  latency p50 \d+ ms p99 \d+ ms", run.status_text), run.status_text
    assert re.search(r"(?m)^cba[12]: .*\n  inbox .*  dropped behind [1-9]", run.status_text) or (
        not {"cba1", "cba2"} & set(behind)), run.status_text
    assert_latency_bounded(run)
    assert_every_scan_accounted_for(run, samples)


def test_ten_times_the_scan_rate_for_10_s_keeps_latency_bounded_and_memory_flat(
    tmp_path: Path,
) -> None:
    samples = 1000  # 10 s at 100 Hz, 10x the default 0.1 s sample period
    run = run_polled(scene(tmp_path, "sonar100", samples, 0.01, SONAR), 28202)
    assert run.returncode == 0, run.log
    assert f"{samples} samples published" in run.log, run.log
    assert_latency_bounded(run)
    assert_every_scan_accounted_for(run, samples)
    # Memory: each service's RSS at the end of the burst within 20 % of its RSS once warm:
    # the first poll after WARM_SAMPLES (the scene repeats every 100 samples, so every
    # service has seen all of it: its lazy imports done, its arrays at their sizes).
    running = [p for p in run.polls
               if "simulator" in p.status and not p.status["simulator"].get("done")]
    warm_at = next(p.at_s for p in running
                   if p.status["simulator"].get("published_samples", 0) >= WARM_SAMPLES)
    assert running[-1].at_s - warm_at >= 5.0, [p.at_s for p in run.polls]
    services = {"odometry", "features", "fusion", "simulator", *CLASSIFIERS}
    for name in sorted(services):
        rss = [p.rss_kb[name] for p in running if p.at_s >= warm_at and name in p.rss_kb]
        assert len(rss) >= 3, (name, rss)
        assert 0.8 <= rss[-1] / rss[0] <= 1.2, (name, rss)
    end = running[-1]
    # What was dropped is counted per reason, and the per-key counts add up to it.
    for name, st in end.status.items():
        if "keys" in st:
            assert sum(c["dropped"] for c in st["keys"].values()) == sum(
                st["dropped"].values()), (name, st)


def test_the_same_laser_in_lockstep_drops_nothing(tmp_path: Path) -> None:
    """Lockstep waits for the slowest stage instead: nothing falls behind, nothing is dropped,
    every stage answers every sample (design §2: lockstep equals the in-process run)."""
    samples = 30
    run = run_polled(scene(tmp_path, "laser_lockstep", samples, 0.02, LASER), 28203,
                     pace="--lockstep")
    assert run.returncode == 0, run.log
    assert f"{samples} samples published, 0 lockstep timeouts" in run.log, run.log
    counts = run.table(COUNTS_HEADER)
    for service, key, _received, published, _rejected, dropped in counts:
        assert dropped == "0", (service, key, run.log)
        own = "perception/fused/tracks" if service == "fusion" else f"perception/{service}/objects"
        if key == own:
            assert published == str(samples), (service, key, run.log)
    overload = run.table(OVERLOAD_HEADER)
    assert len(overload) >= 9 and all(row[3] == "0" for row in overload), run.log
    assert {"cba1", "cba2"} <= {row[0] for row in overload if row[4] != "-"}, run.log


if __name__ == "__main__":
    pytest.main([__file__, "-q"])
