"""Fusion node: ``perception/*/objects`` (+ ``map/pose``) -> ``perception/fused/tracks``.

Per seq the node gathers the classifiers' ``ObjectReport`` s and, once every *expected*
classifier has answered for that seq or ``deadline_s`` has passed since the first report of
that seq, runs :meth:`Fusion.update` on exactly the reports it has and publishes ``Tracks``
whose ``methods`` are those reports' methods (design §5). The turn rate given to the weighted
vote is the ``Pose`` of the same seq, or 0 when that pose did not arrive.

Choices of this adapter (the paper has no fusion; design §1 and §5 fix only the wire):

- *Expected* classifiers are the live services (liveliness tokens ``alive/*``) that are a
  registered classifier (``services.classifiers.registry.available()``) or have published on
  ``perception/{name}/objects``. A dead classifier's token vanishes with its lease (~1 s), so
  it stops being waited for; a slow or silent one costs at most ``deadline_s`` per seq. A
  report from a method never seen alive on the graph (no ``alive/{method}`` token since the
  node started) is rejected (reason ``unknown_method``): only the graph's classifiers vote.
- The method is the one in the key; a report whose ``method`` field disagrees is counted
  (``mismatched``) and skipped, since votes are keyed by method and two names for one
  publisher would count it twice.
- Seqs are fused in increasing order. When seq s is ready, every older pending seq is fused
  first with what it has (``superseded``): classifiers answer in order, so a classifier that
  answered s will never answer an older seq. A report for a seq at or below the last fused
  one is dropped and counted (``late_reports``); a second report of one method for one seq
  is dropped and counted (``duplicate_reports``); a report or pose more than ``SEQ_WINDOW``
  beyond the last fused seq is rejected (reason ``ahead``), never adopted; before the first
  fused seq, beyond the seq the source will publish next when fusion joined
  (``Node.stream_start_seq``).
- A new run is never inferred from seq 0 alone: a report or pose with seq 0 (or beyond the
  window) starts one only after the source announced it (its ``alive/simulator`` token was
  declared again since the last fused seq) and once at least ``restart_after_seq`` samples
  were fused; the tracks are reset. Otherwise a seq-0 report is late and dropped.
- The node also reads ``sim/scan`` and hands each seq's scan and pose to
  :meth:`Fusion.update`: the track rule's free-space features read them, and so do the
  background model and the free-space gate where they are on (bag runs). A seq whose scan
  has not come is fused without them.
- The vote rule can be read and changed at runtime on ``admin/fusion/rule``: a query with
  the payload (or parameter ``rule``) ``majority|evidence|weighted|any|unanimous`` sets it from the
  next fused seq on; the reply is ``{"ok": bool, "rule": current, ...}``. No payload only
  reads it.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar, cast

import zenoh

from protocol import ObjectReport, Pose, Scan, Track, Tracks, keys
from services import scipy_parts
from services.classifiers import registry
from services.convert import pose_to_estimate, reported_to_detection, scan_to_data
from services.fusion.core import VOTE_RULES, FusedTrack, Fusion, FusionConfig, VoteRule
from services.params import add_set_argument, apply_or_exit, override_with_node, published
from services.runtime import (
    SEQ_WINDOW,
    SOURCE_SERVICE,
    AdminRequest,
    Node,
    NodeConfig,
    add_node_arguments,
    node_config_from_args,
    setup_logging,
)

SERVICE = "fusion"
R = TypeVar("R")


@dataclass(frozen=True)
class FusionNodeConfig:
    """How the node gathers the reports of one seq (dynobs' choices; the paper has no fusion)."""

    deadline_s: float = 0.05
    """Seconds after the first report of a seq after which it is fused with what arrived:
    half of design §3's default sample period of 0.1 s, so fusion keeps the sample rate."""
    max_pending: int = 64
    """Seqs that may wait at once; beyond that the oldest is dropped (counted as overflow)."""
    restart_after_seq: int = 10
    """A seq 0 after this many fused samples is a new run (tracks reset), not a late report."""
    pose_memory: int = 128
    """How many recent poses are kept to look up the turn rate of a seq."""

    def __post_init__(self) -> None:
        if not self.deadline_s > 0:
            raise ValueError(f"deadline_s: must be > 0, got {self.deadline_s}")
        for name in ("max_pending", "restart_after_seq", "pose_memory"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")


@dataclass
class _Pending(Generic[R]):
    first_at: float
    reports: dict[str, R] = field(default_factory=dict)


@dataclass(frozen=True)
class Ready(Generic[R]):
    """One seq to fuse now, with the reports it got and why it is released."""

    seq: int
    reports: dict[str, R]
    why: str
    """``complete`` (every expected method answered), ``deadline`` or ``superseded``."""


class SeqGather(Generic[R]):
    """The per-seq gathering of the node, without Zenoh: the clock is passed in."""

    def __init__(self, deadline_s: float, max_pending: int = 64) -> None:
        if not deadline_s > 0:
            raise ValueError(f"deadline_s: must be > 0, got {deadline_s}")
        if max_pending < 1:
            raise ValueError(f"max_pending: must be >= 1, got {max_pending}")
        self.deadline_s = deadline_s
        self.max_pending = max_pending
        self.last_fused: int | None = None
        self.late = 0
        self.duplicates = 0
        self.overflow = 0
        self._pending: dict[int, _Pending[R]] = {}

    def reset(self) -> None:
        self.last_fused = None
        self._pending.clear()

    def add(self, method: str, seq: int, report: R, now: float) -> bool:
        """Keep `report` for `seq`; False (and counted) if it is late or a duplicate."""
        if self.last_fused is not None and seq <= self.last_fused:
            self.late += 1
            return False
        pending = self._pending.get(seq)
        if pending is None:
            pending = self._pending[seq] = _Pending(first_at=now)
        if method in pending.reports:
            self.duplicates += 1
            return False
        pending.reports[method] = report
        while len(self._pending) > self.max_pending:
            del self._pending[min(self._pending)]
            self.overflow += 1
        return True

    def release(self, expected: Collection[str], now: float) -> list[Ready[R]]:
        """The seqs to fuse now, oldest first (see the module docstring)."""
        newest: int | None = None
        for seq in sorted(self._pending):
            p = self._pending[seq]
            if set(expected) <= p.reports.keys() or now - p.first_at >= self.deadline_s:
                newest = seq
        if newest is None:
            return []
        out = []
        for seq in sorted(s for s in self._pending if s <= newest):
            p = self._pending.pop(seq)
            if set(expected) <= p.reports.keys():
                why = "complete"
            elif now - p.first_at >= self.deadline_s:
                why = "deadline"
            else:
                why = "superseded"
            out.append(Ready(seq, p.reports, why))
        self.last_fused = newest
        return out

    def time_to_deadline(self, now: float) -> float | None:
        """Seconds until the earliest pending seq reaches its deadline (<= 0: passed)."""
        if not self._pending:
            return None
        return min(p.first_at for p in self._pending.values()) + self.deadline_s - now

    @property
    def pending(self) -> int:
        return len(self._pending)


class LiveServices:
    """The service names whose ``alive/{name}`` token is present, fed by a liveliness
    subscriber on Zenoh's threads and read by the node loop."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._names: set[str] = set()
        self._seen: set[str] = set()
        self.announced = False
        """The source (``SOURCE_SERVICE``) declared a token: a new run may start."""

    def on_sample(self, sample: Any) -> None:
        name = keys.service_from_alive_key(str(sample.key_expr))
        if not name:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._names.discard(name)
            else:
                self._names.add(name)
                self._seen.add(name)
                if name == SOURCE_SERVICE:
                    self.announced = True

    def seen(self, name: str) -> bool:
        """Whether ``alive/{name}`` was ever present since the node started."""
        with self._lock:
            return name in self._seen

    def names(self) -> set[str]:
        with self._lock:
            return set(self._names)


def tracks_message(
    fused: Iterable[FusedTrack],
    methods: Iterable[str],
    robot: str,
    seq: int,
    stamp: float,
    compute_ms: float = 0.0,
) -> Tracks:
    """The wire form of one fused seq (a FusedTrack mirrors protocol.Track field by field)."""
    return Tracks(
        robot=robot,
        seq=seq,
        stamp=stamp,
        methods=tuple(sorted(methods)),
        tracks=tuple(
            Track(
                id=int(t.id),
                label=t.label,
                confidence=float(t.confidence),
                votes=dict(t.votes),
                position=(float(t.position[0]), float(t.position[1])),
                velocity=(float(t.velocity[0]), float(t.velocity[1])),
                covariance=tuple(
                    (float(r[0]), float(r[1]), float(r[2]), float(r[3])) for r in t.covariance
                ),
                state=t.state,
            )
            for t in fused
        ),
        compute_ms=compute_ms,
    )


class _RuleControl:
    """The admin handler for ``admin/fusion/rule``; shares a lock with the fusing loop so a
    rule never changes in the middle of one update."""

    def __init__(self, fusion: Fusion, lock: threading.Lock) -> None:
        self._fusion = fusion
        self._lock = lock

    def current(self) -> VoteRule:
        with self._lock:
            return self._fusion.config.vote_rule

    def __call__(self, req: AdminRequest) -> dict[str, Any]:
        try:
            wanted = (req.payload or b"").decode("utf-8").strip()
        except UnicodeDecodeError:
            return {"ok": False, "rule": self.current(), "error": "payload is not UTF-8"}
        wanted = wanted or req.parameters.get("rule", "").strip()
        if not wanted:
            return {"ok": True, "rule": self.current()}
        if wanted not in VOTE_RULES:
            return {"ok": False, "rule": self.current(),
                    "error": f"unknown rule {wanted!r}; one of {list(VOTE_RULES)}"}
        with self._lock:
            previous = self._fusion.config.vote_rule
            self._fusion.set_rule(cast(VoteRule, wanted))  # checked just above
        return {"ok": True, "rule": wanted, "previous": previous}


def run(fusion_config: FusionConfig, node_config: FusionNodeConfig, conf: NodeConfig) -> int:
    fusion = Fusion(fusion_config)
    lock = threading.Lock()
    rule = _RuleControl(fusion, lock)
    registered = set(registry.available())
    live = LiveServices()
    gather: SeqGather[ObjectReport] = SeqGather(node_config.deadline_s, node_config.max_pending)
    with Node(SERVICE, conf, config=published(fusion_config, node_config)) as node:
        robot = conf.robot
        reports_key = keys.perception("*", robot)
        node.subscribe(reports_key, ObjectReport)
        node.subscribe(keys.pose(robot), Pose)
        node.subscribe(keys.scan(robot), Scan)  # the free-space features and gates read it
        out = node.publisher(keys.tracks(robot))
        node.add_admin("rule", rule)
        watcher = node.session.liveliness().declare_subscriber(
            keys.alive("*", robot), live.on_sample, history=True
        )
        try:
            start_seq = node.stream_start_seq()  # the window before the first fused seq
            _loop(node, fusion, lock, gather, live, registered, node_config, out, start_seq)
        finally:
            watcher.undeclare()
    return 0


def _loop(
    node: Node,
    fusion: Fusion,
    lock: threading.Lock,
    gather: SeqGather[ObjectReport],
    live: LiveServices,
    registered: set[str],
    node_config: FusionNodeConfig,
    out: Any,
    start_seq: int = 0,
) -> None:
    robot = node.robot
    published_by: set[str] = set()
    omega_of: dict[int, float] = {}
    scene_of: dict[int, Any] = {}
    """seq -> (Scan, Pose) parts for the background model (only when it is enabled)."""
    counts = {"complete": 0, "deadline": 0, "superseded": 0}
    mismatched = resets = 0
    cpu_spent = 0.0  # this thread's CPU seconds in fusion.update (status compute_cpu_s)
    expected: set[str] = set()

    def status_fields() -> dict[str, Any]:
        """Computed when status is asked for (Node.add_status), not per loop."""
        return {
            "rule": fusion.config.vote_rule,
            "expected_classifiers": sorted(expected),
            "last_fused_seq": gather.last_fused,
            "pending": gather.pending,
            "fused_complete": counts["complete"],
            "fused_by_deadline": counts["deadline"],
            "fused_superseded": counts["superseded"],
            "late_reports": gather.late,
            "duplicate_reports": gather.duplicates,
            "overflow": gather.overflow,
            "mismatched": mismatched,
            "resets": resets,
            "compute_cpu_s": round(cpu_spent, 6),
        }

    def new_run() -> None:
        nonlocal resets
        with lock:
            fusion.reset()
        gather.reset()
        omega_of.clear()
        scene_of.clear()
        resets += 1

    node.add_status(status_fields)
    scipy_parts.warm_up("linear_sum_assignment")  # the first sample's association, loaded now
    node.announce()  # after the status fields: whoever sees the token can read them
    while node.running:
        wait = gather.time_to_deadline(time.monotonic())
        # receive() with a zero timeout returns without reading, hence the floor.
        got = node.receive(timeout_s=0.2 if wait is None else min(0.2, max(0.001, wait)))
        if got is not None:
            msg = got.msg
            last = gather.last_fused
            if last is None:
                live.announced = False  # announced before any fused seq: nothing to reset
            # Before the first fused seq the window starts where the stream was on joining.
            far = msg.seq > (start_seq if last is None else last) + SEQ_WINDOW
            if (live.announced and last is not None and (msg.seq == 0 or far)
                    and last >= node_config.restart_after_seq):
                live.announced = False
                new_run()
                start_seq = msg.seq  # the announced new run starts here
            elif far:
                ref = f"the last fused {last}" if last is not None else f"the start {start_seq}"
                node.reject(got.key, "ahead", f"seq {msg.seq} on {got.key} is over "
                            f"{SEQ_WINDOW} beyond {ref}: ignored")
                msg = None
            if isinstance(msg, Pose | Scan):
                scene_of.setdefault(msg.seq, {})[type(msg).__name__] = msg
                while len(scene_of) > node_config.pose_memory:
                    del scene_of[min(scene_of)]
            if isinstance(msg, Pose):
                omega_of[msg.seq] = float(msg.omega_rad)
                while len(omega_of) > node_config.pose_memory:
                    del omega_of[min(omega_of)]
            elif isinstance(msg, ObjectReport):
                method = keys.method_from_perception_key(got.key)
                if method is None or method != msg.method:
                    mismatched += 1
                    node.record_error(f"report on {got.key} names method {msg.method!r}",
                                      key="mismatch")
                elif not live.seen(method):
                    node.reject(got.key, "unknown_method",
                                f"report from {method!r}, never alive on the graph: ignored")
                else:
                    published_by.add(method)
                    gather.add(method, msg.seq, msg, time.monotonic())
        alive = live.names()
        expected = {n for n in alive if n in registered or n in published_by}
        for ready in gather.release(expected, time.monotonic()):
            detections = {m: [reported_to_detection(o) for o in r.objects]
                          for m, r in ready.reports.items()}
            scene = scene_of.pop(ready.seq, {})
            scan = scan_to_data(scene["Scan"]) if "Scan" in scene else None
            pose = pose_to_estimate(scene["Pose"]) if "Pose" in scene else None
            with lock:
                started, cpu_started = time.perf_counter(), time.thread_time()
                fused = fusion.update(detections, omega_of.get(ready.seq, 0.0), scan=scan,
                                      pose=pose)
                ms = (time.perf_counter() - started) * 1000.0
                cpu_spent += time.thread_time() - cpu_started
            out.put(tracks_message(fused, ready.reports, robot, ready.seq, time.time(), ms))
            counts[ready.why] += 1


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.fusion.node", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_node_arguments(parser)
    parser.add_argument("--deadline-s", type=float, default=None,
                        help="fuse a seq this long after its first report at the latest "
                             f"(default {FusionNodeConfig.deadline_s}; = --set node.deadline_s=S)")
    parser.add_argument("--rule", choices=VOTE_RULES, default=None,
                        help=f"vote rule (default {FusionConfig.vote_rule}; changeable on "
                             "admin/fusion/rule; = --set vote_rule=RULE)")
    add_set_argument(parser, "FusionConfig, or node.FIELD of FusionNodeConfig")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    aliases = [*([] if args.rule is None else [f"vote_rule={args.rule}"]),
               *([] if args.deadline_s is None else [f"node.deadline_s={args.deadline_s!r}"])]
    fusion_config, node_config = apply_or_exit(parser, override_with_node, FusionConfig(),
                                               FusionNodeConfig(), [*aliases, *args.set])
    return run(fusion_config, node_config, node_config_from_args(args))


if __name__ == "__main__":
    raise SystemExit(main())
