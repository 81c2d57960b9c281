"""The raw one-hop Zenoh latency, the yardstick for the pipeline's end-to-end figure.

Two client sessions in this process, both connected to the same router the pipeline uses:
one publishes a scan-sized msgpack payload (a real encoded ``Scan`` of the sonar ring), the
other receives it. Both clocks are this process's ``perf_counter``, so no clock sync is
involved. Publishing is paced so that the figure is latency, not queueing.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from protocol import Scan, encode
from transport.config import profile
from transport.session import open_session

BENCH_KEY = "dynobs/bench/hop"


def scan_payload(beams: int = 24) -> bytes:
    """An encoded Scan of `beams` beams: what the first hop of the pipeline carries."""
    ranges = np.linspace(10.0, 90.0, beams)
    ranges[::5] = math.inf
    msg = Scan(
        robot="bench",
        seq=0,
        stamp=time.time(),
        ranges=ranges,
        bearings_rad=np.radians((np.arange(beams) - (beams // 2 - 1)) * 360.0 / beams),
        cone_rad=math.radians(10.0),
        max_range=100.0,
        sensor_radius=5.0,
    )
    return encode(msg)


def hop_latency_ms(
    router_endpoint: str, *, count: int = 300, period_s: float = 0.005, beams: int = 24
) -> list[float]:
    """`count` one-hop latencies in ms through the router at `router_endpoint`."""

    payload = scan_payload(beams)
    sent: dict[int, float] = {}
    latencies: list[float] = []
    done = threading.Event()

    def on_sample(sample: Any) -> None:
        now = time.perf_counter()
        data = sample.payload.to_bytes()
        i = int.from_bytes(data[:4], "little")
        if i in sent:
            latencies.append((now - sent.pop(i)) * 1000.0)
        if len(latencies) >= count:
            done.set()

    conf = profile("client", connect=(router_endpoint,))
    with open_session(conf) as rx, open_session(conf) as tx:
        sub = rx.declare_subscriber(BENCH_KEY, on_sample)
        pub = tx.declare_publisher(BENCH_KEY)
        time.sleep(0.3)  # let the subscription propagate through the router
        for i in range(count + 20):
            if done.is_set():
                break
            sent[i] = time.perf_counter()
            pub.put(i.to_bytes(4, "little") + payload)
            time.sleep(period_s)
        done.wait(timeout=2.0)
        sub.undeclare()
        pub.undeclare()
    return latencies[:count]
