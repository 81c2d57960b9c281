"""Scan -> features latency over Zenoh on loopback (design §8 ``dynobs bench`` ingredient).

Runs the spine (simulator, odometry/map builder, feature extractor; no classifiers) with
:func:`bench.pipeline.run_graph` (the launcher's embedded router and a client in this process
that subscribes to ``sim/scan`` and ``features/objects``). Latency of sample t is the time this
client receives ``features/objects`` seq t minus the ``stamp`` of ``sim/scan`` seq t (set by
the simulator just before publishing); the raw hop is the receive time of ``sim/scan`` itself
minus its stamp, measured in the same run. Same host, so one clock.

    .venv/bin/python -m bench.latency_spine --samples 300 --mode lockstep
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from bench.pipeline import run_graph
from deploy.run_plan import DEFAULT_SCENARIO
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
    got = run_graph(samples, realtime=realtime, port=port, methods=[], scenario=scenario,
                    end_key=keys.features())
    stamps, scan_at, features_at = got["scan_stamp"], got["scan_at"], got["end_at"]
    latency = [features_at[s] - stamps[s] for s in features_at if s in stamps]
    scan_hop = [scan_at[s] - stamps[s] for s in scan_at]
    return {
        "mode": "realtime" if realtime else "lockstep",
        "samples": samples,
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
