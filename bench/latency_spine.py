"""Scan -> features latency over Zenoh on loopback (DESIGN §8 ``dynobs bench`` ingredient).

Runs the spine (simulator, odometry/map builder, feature extractor; no classifiers) through
:func:`deploy.launcher.run` with its embedded router, and a client in this process that
subscribes to ``sim/scan`` and ``features/objects``. Latency of sample t is the time this
client receives ``features/objects`` seq t minus the ``stamp`` of ``sim/scan`` seq t (set by
the simulator just before publishing); the raw hop is the receive time of ``sim/scan`` itself
minus its stamp, measured in the same run. Same host, so one clock.

    .venv/bin/python -m bench.latency_spine --samples 300 --mode lockstep
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from deploy.launcher import DEFAULT_SCENARIO, RunOptions
from deploy.launcher import run as launch
from deploy.zenoh_config import profile, to_zenoh
from protocol import keys


def percentiles_ms(values_s: Sequence[float]) -> dict[str, float]:
    arr = np.asarray(values_s) * 1000.0
    return {
        "n": int(arr.size),
        "p50_ms": float(np.percentile(arr, 50)),
        "p99_ms": float(np.percentile(arr, 99)),
        "max_ms": float(arr.max()),
    }


def measure(samples: int, realtime: bool, port: int, scenario: Path) -> dict[str, object]:
    text = re.sub(r"(?m)^samples\s*=\s*\d+", f"samples = {samples}", scenario.read_text())
    endpoint = f"tcp/127.0.0.1:{port}"
    scan_stamp: dict[int, float] = {}
    scan_hop: list[float] = []
    features_at: dict[int, float] = {}
    lock = threading.Lock()

    def on_scan(s: zenoh.Sample) -> None:
        now = time.time()
        msg = msgpack.unpackb(s.payload.to_bytes(), raw=False)
        with lock:
            scan_stamp[msg["seq"]] = msg["stamp"]
            scan_hop.append(now - msg["stamp"])

    def on_features(s: zenoh.Sample) -> None:
        now = time.time()
        msg = msgpack.unpackb(s.payload.to_bytes(), raw=False)
        with lock:
            features_at[msg["seq"]] = now

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(text)
        opts = RunOptions(scenario=path, methods=[], realtime=realtime, listen=endpoint,
                          score=False, wait_for=("bench",), status_interval_s=5.0)
        result: dict[str, int] = {}
        runner = threading.Thread(target=lambda: result.setdefault("rc", launch(opts)))
        runner.start()
        session = None
        deadline = time.monotonic() + 30.0
        while session is None and time.monotonic() < deadline:
            try:
                session = zenoh.open(to_zenoh(profile("client", connect=[endpoint])))
            except zenoh.ZError:
                time.sleep(0.2)
        if session is None:
            runner.join()
            raise RuntimeError("launcher's router never came up")
        try:
            session.declare_subscriber(keys.scan(), on_scan)
            session.declare_subscriber(keys.features(), on_features)
            token = session.liveliness().declare_token(keys.alive("bench"))
            runner.join()
            token.undeclare()
        finally:
            session.close()
    with lock:
        latency = [features_at[s] - scan_stamp[s] for s in features_at if s in scan_stamp]
    return {
        "mode": "realtime" if realtime else "lockstep",
        "samples": samples,
        "launcher_exit": result.get("rc"),
        "scan_to_features": percentiles_ms(latency),
        "zenoh_hop_scan": percentiles_ms(scan_hop),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, default=300)
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--port", type=int, default=27450)
    parser.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    parser.add_argument("--json", type=Path, default=None, help="also write the result here")
    args = parser.parse_args(argv)
    out = measure(args.samples, args.mode == "realtime", args.port, args.scenario)
    text = json.dumps(out, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0 if out["launcher_exit"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
