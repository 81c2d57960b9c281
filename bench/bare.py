"""One process of the bare graph: the service graph with no work in it, the bench's yardstick.

``dynobs bench`` runs the real graph, then this one: the same processes (one per service of
the graph, plus a router process in the launcher's place), the same keys, the same payload
sizes (each output's median size in the real run), and no work: a process publishes each of
its outputs for seq t as soon as every input it waits for has brought seq t, exactly the
inputs the real service waits for. The simulator's stand-in publishes ``sim/*`` every period.
What such a graph costs (latency, CPU per sample, memory) is what Zenoh, Python and the
process structure cost; the real graph's excess over it is this project's.

Payload: 8 bytes seq (int64, little-endian), 8 bytes stamp (float64 wall-clock seconds, when
published), zeros up to the recorded size. Like a node, each process declares
``alive/{service}`` after its subscriptions and publishers, answers ``admin/{service}/status``
(pid, per-key counts, ``done`` for the simulator) and exits 0 on SIGTERM or SIGINT. The plan
(a JSON file: per service, the keys it waits for and the size of each output) is written by
:func:`bench.pipeline.bare_plan`.

    python -m bench.bare --plan PLAN.json --service odometry --connect tcp/127.0.0.1:7461
    python -m bench.bare --router tcp/127.0.0.1:7461
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import struct
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from protocol import keys
from transport.session import client_session, router_session

HEADER = struct.Struct("<qd")
"""seq, stamp: the first 16 bytes of every bare payload."""
KEEP_SEQS = 50
"""Seqs still incomplete this far behind the newest are forgotten (as a node's inbox does)."""


def payload(seq: int, size: int) -> bytes:
    """A bare payload of `size` bytes (at least the header) for `seq`, stamped now."""
    head = HEADER.pack(seq, time.time())
    return head + bytes(max(0, size - len(head)))


def read_header(data: bytes) -> tuple[int, float]:
    seq, stamp = HEADER.unpack_from(data)
    return int(seq), float(stamp)


class _Stop:
    def __init__(self) -> None:
        self.event = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self.event.set())


def _serve(service: str, robot: str, session: Any, counts: dict[str, dict[str, int]],
           extra: dict[str, Any]) -> Any:
    key = keys.admin(service, "status", robot)
    started = time.monotonic()

    def on_query(query: Any) -> None:
        body = {"service": service, "robot": robot, "pid": os.getpid(),
                "uptime_s": round(time.monotonic() - started, 1),
                "keys": {k: dict(c) for k, c in counts.items()}, **extra}
        query.reply(key, json.dumps(body))

    return session.declare_queryable(key, on_query)


def run_service(service: str, plan: dict[str, Any], connect: str, robot: str) -> int:
    """Forward, or (the simulator's stand-in) publish every period, until stopped."""
    stop = _Stop()
    waits = set(plan["waits"])
    outputs: dict[str, int] = plan["outputs"]
    counts = {k: {"received": 0, "published": 0, "rejected": 0, "dropped": 0}
              for k in [*plan["subscribe"], *waits, *outputs]}
    extra: dict[str, Any] = {}
    inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    session = client_session(connect)
    declared = [session.declare_subscriber(
        k, lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes())))
        for k in plan["subscribe"]]
    pubs = {k: session.declare_publisher(k) for k in outputs}
    declared.append(_serve(service, robot, session, counts, extra))
    token = session.liveliness().declare_token(keys.alive(service, robot))

    def publish(seq: int) -> None:
        for k, size in outputs.items():
            pubs[k].put(payload(seq, size))
            counts[k]["published"] += 1

    try:
        if plan.get("source"):
            _source(plan["source"], publish, stop.event, inbox, counts)
            extra["done"] = True
            stop.event.wait()
        else:
            _forward(waits, publish, stop.event, inbox, counts)
    finally:
        token.undeclare()
        for d in [*declared, *pubs.values()]:
            d.undeclare()
        session.close()
    return 0


def _count(item: tuple[str, bytes], counts: dict[str, dict[str, int]]) -> str:
    key = item[0]
    if key in counts:  # every key waited for is there from the start (no resizing under a query)
        counts[key]["received"] += 1
    return key


def _source(source: dict[str, Any], publish: Any, stop: threading.Event,
            inbox: queue.SimpleQueue[tuple[str, bytes]], counts: dict[str, dict[str, int]]
            ) -> None:
    period_s, samples = float(source["period_s"]), int(source["samples"])
    start = time.monotonic()
    for seq in range(samples):
        if stop.is_set():
            return
        publish(seq)
        due = start + (seq + 1) * period_s
        while (left := due - time.monotonic()) > 0:  # read cmd_vel meanwhile, as the sim does
            try:
                _count(inbox.get(timeout=left), counts)
            except queue.Empty:
                break


def _forward(waits: set[str], publish: Any, stop: threading.Event,
             inbox: queue.SimpleQueue[tuple[str, bytes]], counts: dict[str, dict[str, int]]
             ) -> None:
    pending: dict[int, set[str]] = {}
    newest = -1
    while not stop.is_set():
        try:
            item = inbox.get(timeout=0.2)
        except queue.Empty:
            continue
        key = _count(item, counts)
        seq, _stamp = read_header(item[1])
        if key not in waits or seq < newest - KEEP_SEQS:
            continue
        have = pending.setdefault(seq, set())
        have.add(key)
        if have >= waits:
            del pending[seq]
            publish(seq)
        if seq > newest:
            newest = seq
            for old in [s for s in pending if s < newest - KEEP_SEQS]:
                del pending[old]


def run_router(listen: str) -> int:
    """The launcher's stand-in: only the router, until stopped."""
    stop = _Stop()
    session = router_session(listen)
    try:
        stop.event.wait()
    finally:
        session.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bare", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--router", metavar="ENDPOINT", help="be the router, listening here")
    parser.add_argument("--plan", type=Path)
    parser.add_argument("--service")
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", metavar="ENDPOINT")
    parser.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    args = parser.parse_args(argv)
    if args.router:
        return run_router(args.router)
    if args.plan is None or args.service is None:
        parser.error("--plan and --service, or --router")
    plan = json.loads(args.plan.read_text())[args.service]
    return run_service(args.service, plan, args.connect, args.robot)


if __name__ == "__main__":
    raise SystemExit(main())
