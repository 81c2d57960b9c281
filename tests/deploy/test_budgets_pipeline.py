"""Issue #16 items 2 and 7 on a running pipeline: one hostile message cannot stop a stage, and
10,000 bad ones on every input key are all accounted for.

``dynobs run`` in real time (real service processes, the launcher's Zenoh router on
loopback). A client publishes the probe's hostile payloads (tests/protocol/hostile.py) while
data flows, and shows for each: every scan published from 1 s after it on has its fused
tracks, the rejection is counted in ``status`` with its reason, and every service's resident
memory (VmRSS) stays within 20 % of its baseline.
Ports 28100-28109 are this file's.
"""

from __future__ import annotations

import random
import re
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh

from deploy import cli
from protocol import (
    Features,
    ObjectReport,
    Odometry,
    PointWindow,
    Pose,
    ProtocolError,
    Scan,
    Tracks,
    VelocityCommand,
    decode,
    encode,
    keys,
)
from protocol.codec import MAX_MESSAGE_BYTES
from tests.deploy.test_run import _open_client
from tests.protocol import hostile
from tests.transport.helpers import REPO, endpoint, output, process, wait_until
from transport.session import alive_services, query_json

FIG18 = REPO / "sim/scenarios/paper/fig18.toml"
FIG27 = REPO / "sim/scenarios/paper/fig27.toml"
RSS_SLACK = 0.20


def _scenario(tmp_path: Path, source: Path, samples: int) -> Path:
    out = tmp_path / source.name
    out.write_text(re.sub(r"(?m)^samples\s*=\s*\d+", f"samples = {samples}", source.read_text()))
    return out


def _statuses(s: Any) -> dict[str, dict[str, Any]]:
    """Every service's status (not the probe's own token, which has none)."""
    replies = {name: query_json(s, keys.admin(name, "status"), 2.0).get(keys.admin(name))
               for name in alive_services(s) if name != "probe"}
    return {name: st for name, st in replies.items() if isinstance(st, dict)}


def _status_kib(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1])
    raise AssertionError(f"no {field} for pid {pid}")


def _rss_kib(pid: int) -> int:
    return _status_kib(pid, "VmRSS")


class _Seqs:
    """The seqs of one key's messages as they arrive, with their monotonic arrival time."""

    def __init__(self, s: Any, key: str) -> None:
        self.got: list[tuple[float, int]] = []
        self._lock = threading.Lock()
        s.declare_subscriber(key, self._on)

    def _on(self, sample: Any) -> None:
        try:  # our own bad payloads on the key come back to us too
            seq = decode(sample.payload.to_bytes()).seq
        except ProtocolError:
            return
        with self._lock:
            self.got.append((time.monotonic(), seq))

    def arrivals_since(self, t0: float) -> list[float]:
        """The arrival times from `t0` on."""
        with self._lock:
            return [t for t, _ in self.got if t >= t0]

    def since(self, t0: float) -> list[int]:
        with self._lock:
            return [q for t, q in self.got if t >= t0]

    @property
    def last(self) -> int:
        with self._lock:
            return self.got[-1][1] if self.got else -1


PROBED_SAMPLES = 3000
"""The probed run's length: long enough never to end during the probes (the run is ended
with SIGINT once they are done; a loaded machine once took over 60 s for them)."""


@dataclass
class ProbedRun:
    """A running probed pipeline (:func:`probed_run`): its client session (the prober: it
    puts the hostile messages and reads statuses), the seqs of scans and fused tracks a
    second session has seen, and, once the run is over, the launcher's log."""

    session: Any
    scans: _Seqs
    fused: _Seqs
    log: str = ""


@contextmanager
def probed_run(tmp_path: Path, port: int) -> Iterator[ProbedRun]:
    """``dynobs run --realtime`` of fig18 with kf, mba, cba1, cba2 and fusion, started by a
    client's ``probe`` token; yields once 30 fused messages are in, then ends the run with
    SIGINT (its log in :attr:`ProbedRun.log`)."""
    scenario = _scenario(tmp_path, FIG18, PROBED_SAMPLES)
    argv = ["-m", "deploy", "run", str(scenario), "--realtime", "--methods", "kf,mba,cba1,cba2",
            "--listen", endpoint(port), "--wait-for", "probe"]
    with process(argv) as proc:
        s = wait_until(lambda: _open_client(port), 60.0, step_s=0.2)
        assert s is not None, output(proc, 1.0)
        # The rates are watched from a session of its own, as another user would: what the
        # prober's own link does with its oversized puts is not the pipeline's rate.
        watcher = _open_client(port)
        assert watcher is not None
        try:
            run = ProbedRun(s, _Seqs(watcher, keys.scan()), _Seqs(watcher, keys.tracks()))
            token = s.liveliness().declare_token(keys.alive("probe"))
            assert wait_until(lambda: len(run.fused.got) >= 30, 60.0), output(proc, 1.0)
            yield run
            token.undeclare()
            proc.send_signal(signal.SIGINT)
            run.log = output(proc, 30.0)
        finally:
            watcher.close()
            s.close()


def _rss(statuses: dict[str, dict[str, Any]]) -> dict[str, int]:
    return {name: _rss_kib(st["pid"]) for name, st in statuses.items()}


def _hit(s: Any, payloads: list[tuple[str, bytes]], scans: _Seqs, fused: _Seqs) -> None:
    for key, payload in payloads:
        s.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    # From the end of the puts: a burst of 50 MB with BLOCK can take seconds to leave on a
    # loaded machine, and the scans of that time say nothing about the stages.
    _keeps_the_scan_rate(scans, fused, time.monotonic(), watch_s=10.0, session=s)


def _published(session: Any) -> Any:
    """The simulator's ``published_samples`` (its status), for a failure's message."""
    st = query_json(session, keys.admin("simulator"), 2.0).get(keys.admin("simulator"))
    return st.get("published_samples") if isinstance(st, dict) else st


def _keeps_the_scan_rate(scans: _Seqs, fused: _Seqs, hit_at: float, watch_s: float,
                         session: Any) -> None:
    """Every scan published from 1 s after the hostile message on has its fused tracks: the
    first 5 or more of them, watched for at most `watch_s` after that second (the wait ends
    as soon as 5 are in; a simulator that stopped for good still fails it)."""
    time.sleep(max(0.0, hit_at + 1.0 - time.monotonic()))
    wait_until(lambda: len(scans.since(hit_at + 1.0)) >= 5, watch_s)
    expected = set(scans.since(hit_at + 1.0))
    # Which stopped: the simulator, or the watch. Seen here about once in 15 runs: "3 scans
    # seen in 10.0 s (last seen 284); published_samples 265, 2 s later 285". The cause: the
    # launcher's recorder, a client of the router in the router's own process, stalled
    # that router for 5 s under the oversized BLOCK puts (docs/decisions/
    # recorder-on-the-router-session.md; tests/deploy/test_router_process.py).
    if len(expected) < 5:
        first = _published(session)
        time.sleep(2.0)
        raise AssertionError(f"{len(expected)} scans seen in {watch_s} s (last seen "
                             f"{scans.last}); the simulator's published_samples: {first}, "
                             f"2 s later {_published(session)}")
    # 15 s, not 5: once a full run of the suite here saw seqs 273-277 untracked after 5 s.
    # Whether they came later or were let go by a stage behind was not recorded; the
    # message now names every stage's drops.
    if not wait_until(lambda: expected <= set(fused.since(hit_at)), 15.0):
        dropped = {name: st.get("dropped") for name, st in _statuses(session).items()}
        raise AssertionError(f"scans {sorted(expected - set(fused.since(hit_at)))} have no "
                             f"fused tracks; each stage's drops: {dropped}")


@pytest.mark.timeout(150)
def test_hostile_messages_are_refused_before_work_and_fused_output_keeps_the_scan_rate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    port = 28100
    with probed_run(tmp_path, port) as run:
        s, scans, fused = run.session, run.scans, run.fused
        before = _statuses(s)
        baseline = _rss(before)
        probes: list[tuple[str, bytes]] = [
            # First, on a clean link (see the assert on its count below)
            (keys.features(), hostile.many_element_features(seq=scans.last + 2)),
            # 16 MB: over Zenoh's receive cap (RX_MAX_MESSAGE_BYTES), dropped by the router
            (keys.features(), hostile.big_features(seq=scans.last + 2)),
            (keys.perception("madeup"), hostile.big_report("madeup", seq=scans.last + 2)),
            # 7.8 MB: the largest that reaches a service, over its type's budget
            (keys.features(), hostile.big_features(scans.last + 2, MAX_MESSAGE_BYTES)),
            (keys.perception("madeup"),
             hostile.big_report("madeup", scans.last + 2, MAX_MESSAGE_BYTES)),
            (keys.points(), hostile.big_window(20_000, seq=scans.last + 2)),  # 0.74 MB
            (keys.points(), hostile.big_window(50_000, seq=scans.last + 2)),  # 1.85 MB
            (keys.points(), hostile.window(hostile.time_span_rows(scans.last + 2),
                                           scans.last + 2)),
        ]
        for key, payload in probes:
            _hit(s, [(key, payload)], scans, fused)
        big = probes[1:7]  # again: the receivers' memory reaches a plateau and stays
        _hit(s, big, scans, fused)
        rss1 = _rss(_statuses(s))
        _hit(s, big, scans, fused)
        after = _statuses(s)
        rss2 = _rss(after)
        shared = {name: _status_kib(st["pid"], "RssShmem") for name, st in after.items()}
        capsys.readouterr()
        assert cli.main(["status", "--connect", endpoint(port)]) == 0
        text = capsys.readouterr().out
    assert set(after) >= {"kf", "mba", "cba1", "cba2", "fusion", "features", "odometry"}, (
        run.log)
    # The recorder is left out: it keeps every sample of the run for the score
    # (deploy/recorder.py), so its memory grows with the run, probes or not.
    names = [name for name in baseline if name != "recorder"]
    rows = {n: tuple(r[n] for r in (baseline, rss1, rss2)) for n in names}
    print("RSS KiB (baseline, after 2 rounds, after 3 rounds):", rows)
    print("over 20 %:", {n: round(r[2] / r[0] - 1, 3) for n, r in rows.items()
                         if r[2] > r[0] * (1 + RSS_SLACK)})
    for name, (base, _, third) in rows.items():
        # The 20 %, on the whole resident memory (VmRSS): with glibc's thresholds
        # fixed (services/memory.py) freed payload buffers go back to the system
        # (docs/decisions/malloc-thresholds.md), and with Zenoh's shared memory off
        # (transport/config.py) no sender's pool is mapped into a receiver
        # (docs/decisions/no-zenoh-shared-memory.md).
        assert third <= base * (1 + RSS_SLACK), (name, rows)
        assert shared[name] == 0, (name, shared)
    by = {name: {key: c["rejected_by"] for key, c in st["keys"].items()}
          for name, st in after.items()}
    # The 7.8 MB payloads (three per key) that reach a service are refused by their budget.
    # The three 16 MB ones are over Zenoh's receive cap, which Zenoh 1.10 enforces only now
    # and then (one right after a dropped one may pass whole: docs/decisions/
    # rx-max-message-size.md); those that pass are refused by the budget too, the others
    # never reach a service. Fewer than three were counted once: fusion's 2, in 1 of about
    # 46 runs here on a loaded machine (whether Zenoh or fusion's inbox let the third go was
    # not recorded: the message now shows the key's drops). Every one counted is refused by
    # its budget and by nothing else.
    # The one many-element Features is refused by its element budget, once: it goes first, on
    # a clean link. Sent right after the oversized ones, it was counted twice in some runs
    # (2 of 3 one day; cause not found, a guess: Zenoh 1.10's reassembly right after it
    # dropped an over-cap message on the link); sent first, once in 4 of 4 runs.
    for name in ("kf", "mba"):
        assert by[name][keys.features()].get("too_many_elements") == 1, by[name]
        assert 1 <= by[name][keys.features()].get("too_large", 0) <= 6, by[name]
    assert by["fusion"][keys.perception("*")].keys() == {"too_large"}, by["fusion"]
    assert 1 <= by["fusion"][keys.perception("*")]["too_large"] <= 6, (
        by["fusion"], after["fusion"]["keys"][keys.perception("*")]["dropped_by"])
    # dynobs status names the reasons too
    assert re.search(r"features/objects .* too_large [1-6]  too_many_elements 1", text), text
    assert re.search(r"map/points .* over_budget 6", text), text
    for name in ("cba1", "cba2"):
        assert by[name][keys.points()] == {"over_budget": 6}, by[name]
        assert after[name]["pid"] == before[name]["pid"]  # never restarted


# ------------------------------------------------------------------ item 7: 10,000 bad messages

GARBAGE_TOTAL = 10_000
PRE_RECEIVE = ("decode", "too_large", "too_many_elements", "robot")
"""Reasons a message is refused before it counts as ``received`` (Node._open)."""


def _valid(cls: type, seq: int) -> bytes:
    """One ordinary message of `cls`: the sample of tests/protocol/samples.py at `seq`."""
    from tests.protocol.samples import every_message

    msg = next(m for m in every_message() if type(m) is cls)
    raw = msgpack.unpackb(encode(msg), raw=False)
    raw["seq"] = seq
    return msgpack.packb(raw)


def _refused(data: bytes, cls: type) -> bool:
    try:
        decode(data, expected=cls)
    except ProtocolError:
        return True
    return False


def _oversized(cls: type, rng: random.Random) -> bytes:
    raw = msgpack.unpackb(_valid(cls, 1), raw=False)
    raw["robot"] = "r" * (cls.BUDGET.max_bytes + 1 - len(msgpack.packb(raw)) + rng.randrange(8))
    return msgpack.packb(raw)


def _bad(cls: type, rng: random.Random) -> tuple[str, bytes]:
    """One payload the codec refuses, of a random kind: garbage, truncated, mutated, or a
    wrong field (type, NaN, version, tag)."""
    while True:
        kind = rng.choice(("garbage", "truncated", "mutated", "field"))
        valid = _valid(cls, rng.randrange(1, 10**6))
        if kind == "garbage":
            data = rng.randbytes(rng.randrange(1, 300))
        elif kind == "truncated":
            data = valid[: rng.randrange(0, len(valid))]
        elif kind == "mutated":
            buf = bytearray(valid)
            for _ in range(rng.randrange(1, 4)):
                buf[rng.randrange(len(buf))] = rng.randrange(256)
            data = bytes(buf)
        else:
            raw = msgpack.unpackb(valid, raw=False)
            field = rng.choice(sorted(raw))
            raw[field] = rng.choice(["x", -1.5, None, [1, 2], {"a": 1}, float("nan"), 2**64 - 1])
            data = msgpack.packb(raw)
        if _refused(data, cls):
            return kind, data


def _garbage_plan(input_keys: dict[str, type], rng: random.Random) -> list[tuple[str, bytes]]:
    """GARBAGE_TOTAL refused payloads spread over `input_keys`; a few oversized per key (one
    byte over its type's budget, so at most 8 MiB each)."""
    plan: list[tuple[str, bytes]] = []
    per_key = GARBAGE_TOTAL // len(input_keys)
    for i, (key, cls) in enumerate(input_keys.items()):
        n = per_key + (GARBAGE_TOTAL - per_key * len(input_keys) if i == 0 else 0)
        big = 2 if cls.BUDGET.max_bytes > 1 << 20 else 50
        plan += [(key, _oversized(cls, rng)) for _ in range(big)]
        plan += [(key, _bad(cls, rng)[1]) for _ in range(n - big)]
    rng.shuffle(plan)
    return plan


def _outputs(service: str) -> set[str]:
    """The keys `service` publishes (deploy/graph.toml), whose counters status lists too."""
    return {"odometry": {keys.pose(), keys.points()}, "features": {keys.features()},
            "fusion": {keys.tracks()}, "controller": {keys.cmd_vel()},
            "simulator": {keys.scan(), keys.odom(), keys.truth()}}.get(
                service, {keys.perception(service)})


def _accounted(statuses: dict[str, dict[str, Any]], sent: dict[str, int]) -> dict[str, Any]:
    """Per service and subscribed key: (received + refused before receipt + dropped, what
    was sent on the keys it covers); the pairs that differ."""
    off = {}
    for name, st in statuses.items():
        for sub, c in st["keys"].items():
            if sub in _outputs(name) or name == "recorder":  # it reads once the run starts
                continue
            got = c["received"] + c["dropped"] + sum(c["rejected_by"].get(r, 0)
                                                     for r in PRE_RECEIVE)
            want = sum(n for key, n in sent.items()
                       if zenoh.KeyExpr(sub).intersects(zenoh.KeyExpr(key)))
            if got != want or c["received"] != 0:
                off[f"{name} {sub}"] = (got, want, c)
    return off


@pytest.mark.timeout(180)
def test_ten_thousand_bad_messages_on_every_input_key_are_counted_and_the_run_goes_on(
    tmp_path: Path,
) -> None:
    port = 28101
    scenario = _scenario(tmp_path, FIG27, 60)
    inputs = {keys.scan(): Scan, keys.odom(): Odometry, keys.pose(): Pose,
              keys.points(): PointWindow, keys.features(): Features,
              keys.perception("sta"): ObjectReport, keys.perception("madeup"): ObjectReport,
              keys.tracks(): Tracks, keys.cmd_vel(): VelocityCommand}
    plan = _garbage_plan(inputs, random.Random(16))
    # cmd_vel's subscriber is the simulator, which starts last: its share goes during the run.
    during = [(key, payload) for key, payload in plan if key == keys.cmd_vel()]
    before = [(key, payload) for key, payload in plan if key != keys.cmd_vel()]
    sent: dict[str, int] = {}
    for key, _ in before:
        sent[key] = sent.get(key, 0) + 1
    argv = ["-m", "deploy", "run", str(scenario), "--realtime", "--methods", "sta,mba,cba1",
            "--listen", endpoint(port), "--wait-for", "probe", "--start-timeout-s", "120"]
    with process(argv) as proc:
        s = wait_until(lambda: _open_client(port), 60.0, step_s=0.2)
        assert s is not None, output(proc, 1.0)
        try:
            scans, fused = _Seqs(s, keys.scan()), _Seqs(s, keys.tracks())
            want = {"odometry", "features", "sta", "mba", "cba1", "fusion", "controller"}
            assert wait_until(lambda: want <= set(_statuses(s)), 60.0), output(proc, 1.0)
            # Before the simulator starts (it waits for our token) nothing else flows, so
            # every count is ours.
            pubs = {key: s.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                    for key in inputs}
            assert wait_until(lambda: all(pubs[k].matching_status.matching for k in sent), 10.0)
            for key, payload in before:
                pubs[key].put(payload)
            adds_up = wait_until(lambda: not _accounted(_statuses(s), sent), 60.0)
            statuses = _statuses(s)
            assert adds_up, _accounted(statuses, sent)
            pids = {name: st["pid"] for name, st in statuses.items()}
            token = s.liveliness().declare_token(keys.alive("probe"))  # the run starts now
            assert wait_until(lambda: len(scans.got) >= 10, 60.0), output(proc, 1.0)
            for key, payload in during:
                pubs[key].put(payload)

            def simulator_refused() -> int:
                c = _statuses(s).get("simulator", {}).get("keys", {}).get(keys.cmd_vel(), {})
                return sum(c.get("rejected_by", {}).get(r, 0) for r in PRE_RECEIVE)

            assert wait_until(lambda: simulator_refused() == len(during), 20.0), (
                simulator_refused(), len(during))
            end = _statuses(s)
            assert wait_until(lambda: len(scans.got) >= 60, 60.0), output(proc, 1.0)
            token.undeclare()
            log = output(proc, 60.0)
        finally:
            s.close()
    assert proc.returncode == 0, log
    assert {name: st["pid"] for name, st in end.items() if name in pids} == pids, log
    # The outputs continue: every scan of the run has its fused tracks.
    assert set(q for _, q in scans.got) <= set(q for _, q in fused.got), log
    assert sum(sent.values()) + len(during) == GARBAGE_TOTAL
