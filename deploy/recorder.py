"""Record a pipeline run over Zenoh into the :class:`~deploy.inprocess.RunResult` scoring reads.

The recorder runs in the launcher, on the router's own session (not a client of it:
docs/decisions/recorder-on-the-router-session.md). It subscribes to ``sim/truth``, every
``perception/{method}/objects``, ``perception/fused/tracks`` and (when the graph has a feature
extractor) ``features/objects``, then declares the liveliness
token ``alive/recorder`` (after its subscriptions, so a launcher that waits for the token
before starting the simulator can rely on nothing being missed, design §2, §8). The messages
are decoded by the one codec and gathered per seq by :class:`RunAccumulator`, which is pure
and builds the very ``RunResult`` the in-process runner returns, so both paths go through
the same :meth:`RunResult.score` (design §7).

Choices of this module (docs/design.md is silent on them):

- The recorder is a :class:`services.runtime.Node` with ``never_drop=True``: Zenoh's
  callbacks only append the payload to its unbounded inbox; decoding (by the Node, rejects
  counted in its status) happens in :meth:`Recorder.drain` on the caller's thread. Unbounded
  because a recorder that drops a sample silently would make the score wrong; a run is at
  most a few thousand samples.
- Per (method, seq) the first message wins; later ones are counted in ``duplicates``. In
  lockstep there are none; a second report would be a restarted service.
- A seq without a truth frame is left out of the result (scoring needs the truth to judge a
  report) and listed in :meth:`RunAccumulator.missing` under ``"truth"``. A seq with truth but
  without a method's report counts as "reported nothing" for that method and is listed in
  ``missing`` under the method: the score is then computed but is not the in-process one.
- Fused tracks become detections by :func:`services.convert.track_to_detection`, the function
  the in-process runner uses (position, label, confidence, track id), every published track
  whatever its state; truth frames by :func:`services.convert.truth_frame`, likewise.
  The fused ``compute_ms`` is the ``Tracks`` message's.
- With ``features=True`` the centres of each seq's ``features/objects`` segments are kept
  (:func:`services.convert.segments_centers`, as the in-process runner keeps its own) for the
  reference rows of scoring (design §7); a seq without them is listed in ``missing`` under
  ``"features"`` and has no segments in the result.
- Collisions and the minimum clearance are recomputed from the truth (the ``GroundTruth``
  message has neither): the robot's disc of the scenario's radius against every object's
  signed distance, in seq order, counted the way :class:`sim.simulation.Simulation` counts
  (an object entering contact is one collision, also at sample 0). Polygon vertices, circle
  and robot pose cross msgpack as float64, so these are the simulator's numbers exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import numpy as np

from deploy.results import FUSED, RunResult
from protocol import Features, GroundTruth, ObjectReport, Tracks, keys
from services.convert import (
    reported_to_detection,
    segments_centers,
    track_to_detection,
    truth_frame,
)
from services.runtime import Node, NodeConfig
from services.types import Detection
from sim.geometry import signed_distance_circle, signed_distance_polygon

SERVICE = "recorder"
"""The recorder's liveliness name: ``alive/recorder``; pass it to the launcher's wait_for."""
TRUTH = "truth"
"""The :meth:`RunAccumulator.missing` entry for seqs without ground truth."""
FEATURES = "features"
"""The :meth:`RunAccumulator.missing` entry for seqs without the feature extractor's segments."""


@dataclass(frozen=True)
class RunClearance:
    """Collisions and minimum clearance of a run, recomputed from its ground truth."""

    collisions: int
    """Objects that came into contact with the robot's disc (re-entering counts again)."""
    min_clearance_px: float
    """Smallest robot-rim-to-boundary distance, px, negative when overlapping; inf if empty."""


def object_distances_px(center: tuple[float, float], objects: Sequence[Any]) -> np.ndarray:
    """(M,) signed distance from `center` to each object's boundary, negative inside.

    `objects` have ``polygon`` (vertices) or ``circle`` (x, y, r), as ``protocol.TruthObject``
    or ``sim.scoring.TruthObject`` do; the same functions as the simulator's contact check.
    """
    c = np.asarray(center, dtype=float).reshape(1, 2)
    out = np.full(len(objects), np.inf)
    for i, obj in enumerate(objects):
        if obj.polygon is not None:
            out[i] = signed_distance_polygon(c, np.asarray(obj.polygon, dtype=float))[0]
        elif obj.circle is not None:
            out[i] = signed_distance_circle(c, np.asarray(obj.circle, dtype=float))[0]
    return out


def clearance_from_truth(
    poses: Iterable[tuple[float, float, float]],
    objects_per_sample: Iterable[Sequence[Any]],
    robot_radius_px: float,
) -> RunClearance:
    """Collisions and minimum clearance over samples given in seq order (Simulation's rules)."""
    if not (math.isfinite(robot_radius_px) and robot_radius_px >= 0.0):
        raise ValueError(f"robot_radius_px: must be finite and >= 0, got {robot_radius_px}")
    contacts: frozenset[str] = frozenset()
    collisions = 0
    min_clearance_px = math.inf
    for pose, objects in zip(poses, objects_per_sample, strict=True):
        distances = object_distances_px((pose[0], pose[1]), objects)
        now = frozenset(
            str(obj.id) for obj, d in zip(objects, distances, strict=True) if d < robot_radius_px
        )
        collisions += len(now - contacts)
        contacts = now
        if len(distances):
            min_clearance_px = min(min_clearance_px, float(distances.min() - robot_radius_px))
    return RunClearance(collisions, min_clearance_px)


@dataclass
class RunAccumulator:
    """Per-seq truth and per-method reports of one run; pure (no Zenoh)."""

    scenario: str
    """The scenario's name, for the result."""
    samples: int
    """How many samples the run has (seq 0 .. samples-1)."""
    methods: tuple[str, ...]
    """The methods expected, in result order (classifiers, then ``fused`` if fused)."""
    robot_radius_px: float
    """The scenario's robot radius, for collisions and clearance."""
    features: bool = False
    """Expect ``features/objects`` and keep its segment centres (the reference rows)."""
    duplicates: int = 0
    """Messages for a (method, seq) or truth seq already recorded; the first one is kept."""
    unexpected: int = 0
    """Messages of a method not in ``methods`` or with a seq outside the run."""
    _truth: dict[int, GroundTruth] = field(default_factory=dict, repr=False)
    _reports: dict[str, dict[int, tuple[tuple[Detection, ...], float]]] = field(
        default_factory=dict, repr=False
    )
    _centers: dict[int, tuple[tuple[float, float], ...]] = field(
        default_factory=dict, repr=False
    )

    def __post_init__(self) -> None:
        if self.samples < 0:
            raise ValueError(f"samples: must be >= 0, got {self.samples}")
        if len(set(self.methods)) != len(self.methods):
            raise ValueError(f"methods: names must be unique, got {list(self.methods)}")
        if not (math.isfinite(self.robot_radius_px) and self.robot_radius_px >= 0.0):
            raise ValueError(
                f"robot_radius_px: must be finite and >= 0, got {self.robot_radius_px}"
            )
        self._reports = {m: {} for m in self.methods}

    def _in_run(self, seq: int) -> bool:
        if 0 <= seq < self.samples:
            return True
        self.unexpected += 1
        return False

    def add_truth(self, msg: GroundTruth) -> None:
        if not self._in_run(msg.seq):
            return
        if msg.seq in self._truth:
            self.duplicates += 1
            return
        self._truth[msg.seq] = msg

    def add_features(self, msg: Features) -> None:
        """The feature extractor's segments of one seq (only their centres are kept)."""
        if not self.features:
            self.unexpected += 1
            return
        if not self._in_run(msg.seq):
            return
        if msg.seq in self._centers:
            self.duplicates += 1
            return
        self._centers[msg.seq] = segments_centers(msg.objects)

    def add_detections(
        self, method: str, seq: int, detections: tuple[Detection, ...], compute_ms: float
    ) -> None:
        """Method `method`'s objects at `seq` (a classifier's report or fused tracks)."""
        per_seq = self._reports.get(method)
        if per_seq is None:
            self.unexpected += 1
            return
        if not self._in_run(seq):
            return
        if seq in per_seq:
            self.duplicates += 1
            return
        per_seq[seq] = (detections, compute_ms)

    def add_report(self, method: str, msg: ObjectReport) -> None:
        """A classifier's report; `method` is the one in the key it came on."""
        found = tuple(reported_to_detection(o) for o in msg.objects)
        self.add_detections(method, msg.seq, found, float(msg.compute_ms))

    def add_tracks(self, msg: Tracks) -> None:
        found = tuple(track_to_detection(t) for t in msg.tracks)
        self.add_detections(FUSED, msg.seq, found, msg.compute_ms)

    def missing(self) -> dict[str, list[int]]:
        """Seqs not received, under ``"truth"`` and each method; only non-empty entries."""
        out: dict[str, list[int]] = {}
        truth = [s for s in range(self.samples) if s not in self._truth]
        if truth:
            out[TRUTH] = truth
        if self.features:
            lost = [s for s in range(self.samples) if s not in self._centers]
            if lost:
                out[FEATURES] = lost
        for m in self.methods:
            lost = [s for s in range(self.samples) if s not in self._reports[m]]
            if lost:
                out[m] = lost
        return out

    @property
    def complete(self) -> bool:
        return not self.missing()

    def result(self) -> RunResult:
        """The run as the in-process runner would report it (see the module docstring)."""
        seqs = sorted(self._truth)
        truths = [self._truth[s] for s in seqs]
        clearance = clearance_from_truth(
            (t.robot_pose for t in truths), (t.objects for t in truths), self.robot_radius_px
        )
        detections: dict[str, tuple[tuple[Detection, ...], ...]] = {}
        compute_ms: dict[str, tuple[float, ...]] = {}
        for m in self.methods:
            got = [self._reports[m].get(s, ((), math.nan)) for s in seqs]
            detections[m] = tuple(d for d, _ in got)
            compute_ms[m] = tuple(ms for _, ms in got)
        return RunResult(
            scenario=self.scenario,
            methods=self.methods,
            frames=tuple(truth_frame(t) for t in truths),
            detections=detections,
            compute_ms=compute_ms,
            collisions=clearance.collisions,
            min_clearance_px=clearance.min_clearance_px,
            segment_centers=tuple(self._centers.get(s, ()) for s in seqs)
            if self.features
            else None,
        )


class Recorder:
    """Records one run, from the router's own session, into a :class:`RunAccumulator`; a
    context manager.

    A :class:`services.runtime.Node` named `service` in the recorders' mode (an unbounded
    inbox, decoding on the caller's thread), declared on `session`: the launcher's own router
    session. Not a client session of its own: a client linked to the router of its own
    process can stall that router (a message sent with BLOCK waits on the thread that routes
    it while the link's queue is full, and the same threads would have to read that link;
    docs/decisions/recorder-on-the-router-session.md). On entry: subscribes, then declares
    ``alive/{service}``; ``admin/{service}/status`` shows what it received. Signals are left
    to the caller (the launcher). On exit: undeclares everything; the session stays open.
    Read the recording with :meth:`wait_complete` / :meth:`drain` and
    ``accumulator.result()``.
    """

    def __init__(
        self,
        accumulator: RunAccumulator,
        session: Any,
        robot: str = keys.DEFAULT_ROBOT,
        service: str = SERVICE,
    ) -> None:
        keys.alive(service, robot)  # a bad name fails here, not after declaring anything
        self.accumulator = accumulator
        self.robot = robot
        self.service = service
        settings = {"scenario": accumulator.scenario, "samples": accumulator.samples,
                    "methods": accumulator.methods}
        self._node = Node(service, NodeConfig(robot=robot), config=settings,
                          handle_signals=False, never_drop=True, session=session)

    def __enter__(self) -> Recorder:
        node = self._node
        node.__enter__()
        try:
            for key in (keys.truth(self.robot), keys.perception("*", self.robot),
                        keys.tracks(self.robot)):
                node.subscribe(key)
            if self.accumulator.features:
                node.subscribe(keys.features(self.robot))
            node.announce()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        self._node.__exit__(None, None, None)

    @property
    def rejected(self) -> int:
        """Payloads the codec refused (counted, skipped)."""
        return sum(int(c["rejected"]) for c in self._node.status()["keys"].values())

    @property
    def last_error(self) -> str | None:
        error = self._node.status()["last_error"]
        return str(error) if error is not None else None

    def drain(self) -> int:
        """Decode and file everything received so far; returns how many messages were filed."""
        filed = 0
        acc = self.accumulator
        for got in self._node.drain():
            msg = got.msg
            method = keys.method_from_perception_key(got.key)
            if isinstance(msg, GroundTruth):
                acc.add_truth(msg)
            elif isinstance(msg, Tracks):
                acc.add_tracks(msg)
            elif isinstance(msg, Features):
                acc.add_features(msg)
            elif isinstance(msg, ObjectReport) and method is not None:
                acc.add_report(method, msg)
            else:
                acc.unexpected += 1
                continue
            filed += 1
        self._node.set_status(duplicates=acc.duplicates, unexpected=acc.unexpected)
        return filed

    def wait_complete(self, timeout_s: float, poll_s: float = 0.05) -> bool:
        """Drain until every expected message is there or `timeout_s` passed; True if complete.

        After the simulator's last sample the last reports may still be on their way to this
        subscriber (the simulator's own receipt of them says nothing about ours).
        """
        deadline = time.monotonic() + timeout_s
        while True:
            self.drain()
            if self.accumulator.complete:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)


def describe_missing(missing: Mapping[str, Sequence[int]], limit: int = 8) -> str:
    """One line per stream: which seqs never arrived (at most `limit` listed)."""
    lines = []
    for name, seqs in missing.items():
        shown = ", ".join(str(s) for s in seqs[:limit]) + (" ..." if len(seqs) > limit else "")
        lines.append(f"{name}: {len(seqs)} samples missing ({shown})")
    return "\n".join(lines)
