"""The one generic classifier node: ``python -m services.classifiers.node --method NAME``.

Builds the classifier through the registry (entry points ``dynobs.classifiers``), subscribes
only to the keys its ``inputs`` name, assembles one :class:`~services.types.Observation` per
seq once every needed input of that seq has arrived, and publishes an ``ObjectReport`` on
``perception/{method}/objects`` with the wall time of ``classify`` as ``compute_ms``.

Runtime control (design §4 ``admin/{service}/**``, §8 ``dynobs swap``/``dynobs stop``):

- ``admin/{method}/swap`` with a JSON payload ``{"to": NAME, "weights": PATH}`` (either may be
  left out; selector parameters ``to=``/``weights=`` work too) builds a fresh classifier
  ``NAME`` (default: the current method), calls ``load_weights(PATH)`` on it if asked, and
  installs it between two samples: the sample being classified finishes with the old one,
  every later sample goes to the new one. Any failure (unknown method, import error, bad
  weights, a method without weights, the target already running elsewhere) is an error reply
  and leaves the old classifier running untouched.
- ``admin/{method}/stop`` replies, then ends the loop; the process exits 0.

Choices of this adapter:

- An Observation always has a scan and a pose. For a method that does not list ``scan`` the
  scan is empty (zero beams); for one that does not list ``pose`` every pose field is NaN.
  A method reading what it did not declare thus fails loudly (NaN centres are rejected by
  the codec downstream) instead of silently working here and nowhere else.
- A gap in seq (an input lost) resets the classifier before the next sample, as
  :meth:`Classifier.reset` asks for; so does a new run the source announced (SeqJoiner).
- An exception in ``classify`` is counted and logged (rate-limited); the sample produces no
  report and the node carries on.
- Budgets before work (issue #16): a point window with more finite rows
  (:func:`~services.classifiers.base.count_points`) than the method's
  :meth:`Classifier.points_budget` is joined without its points and never classified, and a
  sample the method refuses (:class:`InputOverBudget`) is not classified either; both count
  as ``over_budget`` on the points key in status, are logged, reset the classifier, and the
  sample gets an EMPTY report, so a lockstep source never waits its await timeout on it.
- Swapping to another method makes this process *be* that service on the network: a new
  :class:`~services.runtime.Node` named after the new method is opened (its own session,
  ``alive/{new}``, ``admin/{new}/**``, ``perception/{new}/objects``) and the old one is
  closed, so ``alive/{old}``, ``admin/{old}/**`` and ``perception/{old}/objects`` disappear.
  Observers see exactly a service leaving and another joining; ``dynobs swap r1 cba1 --to
  cba2`` then ``dynobs swap r1 cba2 --to cba1`` address the process by what it runs now.
  The OS process and its launcher name stay; status reports the start name as ``process``.
  The per-key counters in status restart with the new Node (they count since the swap).
- The old classifier's last sample is ``next_seq - 1`` of the swap reply; the new one takes
  every later sample it can complete. The new Node subscribes and declares its token first,
  a liveliness round trip through the router confirms the declarations arrived (the router
  learns one session's declarations in order), and only then is the old Node's inbox
  drained into the new classifier and the old Node closed, so inputs both methods read are
  not lost. An input only the new method reads cannot be had for samples published before
  its subscription reached the router: such a sample (in practice the one in flight, at
  most one or two) is skipped, counted in ``incomplete``, and the new classifier starts
  after it.
- Swap and stop are served by queryables of this module polled from the node loop (not by
  :meth:`Node.add_admin`, whose handler must reply at once on a Zenoh thread): the reply to a
  swap tells whether the new classifier is *running*, so it can only be sent after the loop
  installed it, and the loop is the only place where that happens between samples.
- Swapping to a method whose token ``alive/{new}`` is already present is refused: two
  processes publishing ``perception/{new}/objects`` would double its votes in fusion.
- Under ``--secure DIR`` (docs/security.md) each Node authenticates as the method it runs:
  the new Node of a swap to OTHER opens its session with OTHER's identity from DIR, which
  the router's access control lets declare ``alive/OTHER`` and put
  ``perception/OTHER/objects`` (and nothing of the old method). Without OTHER's identity in
  DIR (or with ``--secure FILE``, one identity) the swap is refused like any other failure.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from protocol import Features, Message, PointWindow, Pose, Scan, keys
from services.classifiers import registry
from services.classifiers.base import Classifier, InputOverBudget, count_points
from services.convert import detections_to_report, input_values, observation
from services.params import ParamError, add_set_argument, override
from services.runtime import (
    Node,
    NodeConfig,
    SeqJoiner,
    add_node_arguments,
    node_config_from_args,
    setup_logging,
    to_jsonable,
)
from services.types import Detection

log = logging.getLogger("dynobs.classifiers.node")

INPUT_KEYS: dict[str, tuple[Callable[[str], str], type[Message]]] = {
    "scan": (keys.scan, Scan),
    "pose": (keys.pose, Pose),
    "points": (keys.points, PointWindow),
    "features": (keys.features, Features),
}
"""Classifier.inputs name -> (key of design §4, message type); deploy/graph.toml lists the same."""

ADMIN_POLL_S = 0.1
"""Longest wait in the node loop before swap/stop queries are looked at when no input comes."""
BARRIER_TIMEOUT_S = 2.0
"""Wait for the router to confirm the new Node's declarations before a swap completes."""
DRAIN_QUIET_S = 0.02
"""The old inbox counts as drained after this long without a sample (loopback latency)."""


def check_inputs(classifier: Classifier) -> list[str]:
    """The classifier's inputs, sorted; ValueError unless a non-empty subset of INPUT_KEYS."""
    needed: list[str] = sorted(classifier.inputs)
    unknown = [n for n in needed if n not in INPUT_KEYS]
    if not needed or unknown:
        raise ValueError(f"classifier {classifier.name!r}: inputs {needed} must be a non-empty "
                         f"subset of {sorted(INPUT_KEYS)}")
    return needed


def settings(classifier: Classifier) -> dict[str, Any]:
    """What ``admin/{method}/config`` answers: the class, its inputs and its config."""
    cls = type(classifier)
    return {"method": classifier.name, "class": f"{cls.__module__}.{cls.__qualname__}",
            "inputs": sorted(classifier.inputs), "config": getattr(classifier, "config", None)}


# ---------------------------------------------------------------------------- swap requests


@dataclass(frozen=True)
class SwapRequest:
    """What ``admin/{method}/swap`` asks for."""

    to: str | None = None
    """Registered classifier name to run from the next sample; None = the current method."""
    weights: Path | None = None
    """File for ``Classifier.load_weights``, as a path on the node's host; None = defaults."""

    def __post_init__(self) -> None:
        if self.to is None and self.weights is None:
            raise ValueError("swap: give 'to' (a method) and/or 'weights' (a file)")
        if self.to is not None:
            keys.perception(self.to)  # raises ValueError naming a malformed method name


def parse_swap_request(payload: bytes | None, parameters: Mapping[str, str]) -> SwapRequest:
    """A SwapRequest from a JSON object payload, else from selector parameters.

    ValueError names the offending field.
    """
    fields: dict[str, Any]
    if payload:
        try:
            fields = json.loads(payload)
        except ValueError as exc:
            raise ValueError(f"swap: payload is not JSON: {exc}") from exc
        if not isinstance(fields, dict):
            raise ValueError("swap: payload must be a JSON object with 'to' and/or 'weights'")
    else:
        fields = dict(parameters)
    unknown = sorted(set(fields) - {"to", "weights"})
    if unknown:
        raise ValueError(f"swap: unknown field(s) {unknown}; expected 'to' and/or 'weights'")
    to, weights = fields.get("to"), fields.get("weights")
    for name, value in (("to", to), ("weights", weights)):
        if value is not None and not (isinstance(value, str) and value):
            raise ValueError(f"swap: {name} must be a non-empty string, got {value!r}")
    return SwapRequest(to=to, weights=Path(weights) if weights is not None else None)


def build_classifier(request: SwapRequest, current: str, sets: Sequence[str] = ()) -> Classifier:
    """A fresh classifier for `request`; whatever goes wrong raises, nothing is installed.

    A fresh instance is built even for ``weights`` alone, so a ``load_weights`` that fails
    half-way can never leave the running classifier in a mixed state. `sets` (``--set
    FIELD=VALUE``) override fields of its ``config`` dataclass: it is then built again as
    ``cls(config=...)`` (ParamError, a ValueError, if a field or value does not fit).
    """
    name = request.to or current
    classifier = registry.create(name)
    if sets:
        config = override(getattr(classifier, "config", None), sets)
        classifier = type(classifier)(config=config)  # type: ignore[call-arg]
    if classifier.name != name:
        raise ValueError(f"classifier registered as {name!r} calls itself {classifier.name!r}")
    check_inputs(classifier)
    if request.weights is not None:
        classifier.load_weights(request.weights)
    return classifier


# ---------------------------------------------------------------------------- one attachment


class _Attachment:
    """One classifier presented on the network as service ``classifier.name``: its Node,
    subscriptions, publisher, token and the swap/stop queryables."""

    def __init__(self, classifier: Classifier, conf: NodeConfig, process: str) -> None:
        self.classifier = classifier
        self.method = classifier.name
        self.needed = check_inputs(classifier)
        self.conf = conf
        # Under --secure the session authenticates as the method it runs (never another
        # --identity): each method's identity may declare only its own token and keys.
        self.node = Node(self.method, replace(conf, identity=None), config=settings(classifier),
                         handle_signals=False)
        self.part_of: dict[str, str] = {}
        self.joiner: SeqJoiner[Message] = SeqJoiner(self.needed)
        self.last_seq: int | None = None
        """Last seq this classifier classified."""
        self.started_after: int | None = None
        """Last seq the classifier before this one classified (None: the first one)."""
        self.resets = 0
        self.compute_cpu_s = 0.0
        """CPU seconds of this thread inside ``classify`` (status ``compute_cpu_s``: the bench
        subtracts it from the process's CPU)."""
        self._process = process
        self._queryables: dict[str, Any] = {}
        self._over_budget: dict[int, PointWindow] = {}
        """Per seq the empty window that stands for one over the points budget (the sample
        is reported empty if it completes with it)."""

    def open(self, swaps: int) -> None:
        node = self.node
        node.__enter__()
        try:
            robot = self.conf.robot
            for name in self.needed:
                key_of, msg_type = INPUT_KEYS[name]
                self.part_of[key_of(robot)] = name
                node.subscribe(key_of(robot), msg_type)
            self.out = node.publisher(keys.perception(self.method, robot))
            for what in ("swap", "stop"):
                # Default handler = a FIFO channel: the loop takes queries with try_recv().
                self._queryables[what] = node.session.declare_queryable(
                    keys.admin(self.method, what, robot))
            node.set_status(process=self._process, swaps=swaps)
            node.add_status(lambda: {"incomplete": self.joiner.dropped, "resets": self.resets,
                                     "seq_inputs": self.joiner.counts(),
                                     "compute_cpu_s": round(self.compute_cpu_s, 6)})
            node.watch_source(self.joiner.announce_restart)
            self.joiner.start_seq = node.stream_start_seq()  # the window before the first
            self.classifier.warm_up()  # its first sample then costs what the others do
            node.announce()
        except BaseException:
            self.close()
            raise

    def barrier(self) -> None:
        """Return once the router has seen every declaration of this Node (see module doc)."""
        selector = keys.alive(self.method, self.conf.robot)
        for _reply in self.node.session.liveliness().get(selector, timeout=BARRIER_TIMEOUT_S):
            pass

    def others_running(self, method: str) -> bool:
        """True if some service holds ``alive/{method}`` (another process, as it is not us)."""
        selector = keys.alive(method, self.conf.robot)
        replies = self.node.session.liveliness().get(selector, timeout=BARRIER_TIMEOUT_S)
        return any(r.ok is not None for r in replies)

    def next_query(self) -> tuple[str, Any] | None:
        for what, queryable in self._queryables.items():
            query = queryable.try_recv()
            if query is not None:
                return what, query
        return None

    def reply(self, query: Any, what: str, body: Any) -> None:
        with query:
            query.reply(keys.admin(self.method, what, self.conf.robot),
                        json.dumps(to_jsonable(body)))

    def take_over(self, old: _Attachment) -> None:
        """Continue after `old`'s last sample with the samples it received but did not read.

        Only the joiner's position is taken over (parts of samples `old` classified are
        stale); ``last_seq`` stays None since a fresh classifier has no history a gap could
        break, so a sample skipped at the switch is no reason to reset or warn.
        """
        self.joiner.last_seq = old.joiner.last_seq
        self.joiner.start_seq = old.joiner.start_seq
        self.started_after = old.last_classified
        quiet_since = time.monotonic()
        while time.monotonic() - quiet_since < DRAIN_QUIET_S:
            got = old.node.receive(timeout_s=DRAIN_QUIET_S)
            if got is None:
                continue
            quiet_since = time.monotonic()
            part = old.part_of[got.key]
            if part in self.needed:
                self.feed(part, got.msg)

    @property
    def last_classified(self) -> int | None:
        """Last seq any classifier of this process classified."""
        return self.last_seq if self.last_seq is not None else self.started_after

    def on_received(self, key: str, msg: Message) -> None:
        self.feed(self.part_of[key], msg)

    def feed(self, part: str, msg: Message) -> None:
        """One decoded input; classifies and publishes when it completes a sample."""
        node = self.node
        limit = self.classifier.points_budget()
        # Finite rows are at most all rows: only a window with more rows than the budget
        # needs counting (the count is a few numpy passes over it, every sample).
        if limit is not None and isinstance(msg, PointWindow) and len(msg.points) > limit:
            rows = count_points(msg.points)
            if rows > limit:
                node.reject(keys.points(self.conf.robot), "over_budget",
                            f"{self.method}: window seq {msg.seq} of {rows} points exceeds "
                            f"its budget of {limit}: empty report")
                if part in self.joiner._pending.get(msg.seq, {}):
                    return  # that seq has a window already: keep it (a hostile extra one)
                # Joined without its points (not held), so the sample still completes and
                # gets its (empty) report: a lockstep source never waits for it. A valid
                # window of the seq arriving later replaces the marker and is classified.
                msg = PointWindow(robot=msg.robot, seq=msg.seq, stamp=msg.stamp,
                                  points=np.zeros((0, 4)), window=msg.window)
                self._over_budget[msg.seq] = msg
        done = self.joiner.add(part, msg.seq, msg)
        if done is None:
            return
        seq, parts = done
        if self.last_seq is not None and seq != self.last_seq + 1:
            self.classifier.reset()
            self.resets += 1
            node.record_error(f"seq {seq} after {self.last_seq}: classifier reset", key="gap")
        self.last_seq = seq
        over = parts.get("points") is self._over_budget.get(seq, False)
        # Seqs whose window was refused but never completed are forgotten with them.
        self._over_budget = {s: m for s, m in self._over_budget.items() if s > seq}
        detections: list[Detection] = []
        compute_ms = 0.0
        try:
            if not over:
                obs = observation(seq, self.needed, input_values(parts))
                started, cpu_started = time.perf_counter(), time.thread_time()
                try:
                    detections = self.classifier.classify(obs)
                except InputOverBudget as exc:
                    node.reject(keys.points(self.conf.robot), "over_budget",
                                f"seq {seq}: {exc}: empty report")
                    over = True
                compute_ms = (time.perf_counter() - started) * 1000.0
                self.compute_cpu_s += time.thread_time() - cpu_started
            if over:  # the method did not see this sample: no history may bridge it
                self.classifier.reset()
            report = detections_to_report(
                detections, self.method, self.conf.robot, seq, time.time(), compute_ms
            )
        except Exception as exc:  # a classifier bug must not take the pipeline down
            node.record_error(f"seq {seq}: {type(exc).__name__}: {exc}", key="classify")
            return
        self.out.put(report)

    def close(self) -> None:
        for queryable in self._queryables.values():
            try:
                queryable.undeclare()
            except Exception as err:  # the session may already be gone; best-effort
                log.debug("undeclare failed: %s", err)
        self._queryables.clear()
        self.node.__exit__(None, None, None)


# ---------------------------------------------------------------------------- the service


class ClassifierService:
    """Runs one classifier at a time under its own name; swaps it on request between samples.

    Use :meth:`run` from the main thread; :meth:`stop` is safe from any thread or signal.
    """

    def __init__(self, classifier: Classifier, conf: NodeConfig,
                 sets: Sequence[str] = ()) -> None:
        check_inputs(classifier)
        self.conf = conf
        self.process = classifier.name
        """The method the process started with (its launcher name)."""
        self.sets = tuple(sets)
        """``--set`` overrides of the start method's config; a swap back to that method (or
        a weights swap) keeps them, a swap to another method builds it with its defaults."""
        self.swaps = 0
        self._first = classifier
        self._stop = threading.Event()
        self._current: _Attachment | None = None

    @property
    def method(self) -> str:
        """The method running now."""
        return self._current.method if self._current is not None else self._first.name

    def stop(self) -> None:
        self._stop.set()
        current = self._current
        if current is not None:
            current.node.stop()

    def run(self) -> int:
        current = _Attachment(self._first, self.conf, self.process)
        current.open(self.swaps)
        self._current = current
        try:
            while not self._stop.is_set() and current.node.running:
                got = current.node.receive(timeout_s=ADMIN_POLL_S)
                if got is not None:
                    current.on_received(got.key, got.msg)
                request = current.next_query()
                if request is None:
                    continue
                what, query = request
                if what == "stop":
                    current.reply(query, "stop", {"stopping": True, "service": current.method,
                                                  "process": self.process, "pid": os.getpid()})
                    break
                current = self._swap(current, query)
                self._current = current
        finally:
            self._current = None
            current.close()
        return 0

    def _swap(self, current: _Attachment, query: Any) -> _Attachment:
        """Serve one swap query; the attachment that runs from the next sample on."""
        old_method = current.method
        try:
            payload = query.payload.to_bytes() if query.payload is not None else None
            request = parse_swap_request(payload, dict(query.parameters))
            target = request.to or old_method
            if target != old_method and current.others_running(target):
                raise ValueError(f"{target} is already running (alive/{target} is present)")
            classifier = build_classifier(request, old_method,
                                          self.sets if target == self.process else ())
            if classifier.name == old_method:
                # Same service name, same keys: only the object changes, between two samples.
                current.classifier = classifier
                current.node.set_status(swaps=self.swaps + 1)
                nxt = current
            else:
                nxt = _Attachment(classifier, self.conf, self.process)
                nxt.open(self.swaps + 1)
        except Exception as exc:
            message = f"{type(exc).__name__}: {exc}"
            current.node.record_error(f"swap refused, still running {old_method}: {message}",
                                      key="swap")
            with query:
                query.reply_err(message)
            return current
        try:
            if nxt is not current:
                nxt.barrier()
                nxt.take_over(current)
        except Exception as exc:
            # The new Node is declared but could not be confirmed: keep the old one.
            nxt.close()
            message = f"{type(exc).__name__}: {exc}"
            current.node.record_error(f"swap failed, still running {old_method}: {message}",
                                      key="swap")
            with query:
                query.reply_err(message)
            return current
        self.swaps += 1
        last = current.last_classified
        next_seq = last + 1 if last is not None else None
        log.info("swapped %s -> %s%s", old_method, nxt.method,
                 f" with weights {request.weights}" if request.weights else "")
        current.reply(query, "swap", {"ok": True, "previous": old_method, "method": nxt.method,
                                      "weights": request.weights, "process": self.process,
                                      "pid": os.getpid(), "next_seq": next_seq})
        if nxt is not current:
            current.close()
        return nxt


def run(classifier: Classifier, conf: NodeConfig, sets: Sequence[str] = ()) -> int:
    """Run `classifier` as a service until SIGINT/SIGTERM or ``admin/{method}/stop``; `sets`
    as :class:`ClassifierService` keeps them."""
    service = ClassifierService(classifier, conf, sets)
    old: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():

        def on_signal(signum: int, _frame: FrameType | None) -> None:
            log.info("%s: %s, stopping", service.method, signal.Signals(signum).name)
            service.stop()

        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, on_signal)
    try:
        return service.run()
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.classifiers.node",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", required=True,
                        help=f"registered classifier ({', '.join(registry.available())})")
    parser.add_argument("--weights", type=Path, default=None,
                        help="load these weights into the classifier before it starts")
    add_node_arguments(parser)
    add_set_argument(parser, "the method's config dataclass (MbaConfig, StaConfig ...)")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    try:
        classifier = build_classifier(SwapRequest(args.method, args.weights), args.method,
                                      args.set)
    except ParamError as exc:
        parser.error(f"--set: {args.method}: {exc}")
    except Exception as exc:
        parser.error(f"{type(exc).__name__}: {exc}")
    return run(classifier, node_config_from_args(args), args.set)


if __name__ == "__main__":
    raise SystemExit(main())
