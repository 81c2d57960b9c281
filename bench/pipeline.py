"""Pipeline latency over Zenoh: scan published -> cmd_vel received, beside the raw hop.

The whole graph runs as processes through :func:`deploy.launcher.run` (embedded router, every
classifier, fusion, the avoidance controller) on a goal-driven scene, and a client in this
process subscribes to ``sim/scan`` and ``control/cmd_vel``. End-to-end latency of sample t is
the receive time of ``cmd_vel`` seq t minus the ``stamp`` of ``sim/scan`` seq t (set by the
simulator as it publishes); same host, so one clock. In the same run, once every service is
up, :func:`bench.hop.hop_latency_ms` measures the raw one-hop latency of a scan-sized
payload through the same router (the launcher holds the simulator back until this client's
liveliness token appears, so the hop is measured on the idle graph, in the same run), and
``overhead_ratio = e2e_p50 / (hops * hop_p50)`` with ``hops = 5`` (sim -> map builder ->
features -> classifier -> fusion -> controller).

Lockstep throughput is the same graph in lockstep: samples per second between the first scan
and the last command.
"""

from __future__ import annotations

import re
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from bench.hop import hop_latency_ms
from deploy.launcher import run as launch
from deploy.run_plan import RunOptions
from protocol import keys
from transport.session import TransportError, client_session

HOPS = 5
PIPELINE_SCENE = Path(__file__).resolve().parents[1] / "sim" / "scenarios" / "paper" / "fig27.toml"


def _with_samples(scenario: Path, samples: int) -> str:
    return re.sub(r"(?m)^samples\s*=\s*\d+", f"samples = {samples}", scenario.read_text())


def run_graph(
    samples: int,
    *,
    realtime: bool,
    port: int,
    methods: Sequence[str],
    scenario: Path = PIPELINE_SCENE,
    end_key: str | None = None,
    before_start: Callable[[str], Any] | None = None,
) -> dict[str, Any]:
    """Run the graph once and time it, all in seconds of this host's clock, per seq:
    ``scan_stamp`` (the simulator's stamp), ``scan_at`` (when this client got the scan) and
    ``end_at`` (when it first got `end_key`, ``control/cmd_vel`` by default).

    `before_start(endpoint)` runs once every service is up and before the first sample; its
    result is returned under ``"before_start"``.
    """

    endpoint = f"tcp/127.0.0.1:{port}"
    scan_stamp: dict[int, float] = {}
    scan_at: dict[int, float] = {}
    cmd_at: dict[int, float] = {}
    stamps: dict[str, dict[int, float]] = {}
    lock = threading.Lock()

    def on_any(s: Any) -> None:
        # Every message's own stamp (taken as its producer publishes it), per key and seq.
        msg = msgpack.unpackb(s.payload.to_bytes(), raw=False)
        if isinstance(msg, dict) and isinstance(msg.get("seq"), int):
            with lock:
                stamps.setdefault(str(s.key_expr), {}).setdefault(msg["seq"], msg["stamp"])

    def on_scan(s: Any) -> None:
        now = time.time()
        msg = msgpack.unpackb(s.payload.to_bytes(), raw=False)
        with lock:
            scan_stamp[msg["seq"]] = msg["stamp"]
            scan_at[msg["seq"]] = now

    def on_cmd(s: Any) -> None:
        now = time.time()
        msg = msgpack.unpackb(s.payload.to_bytes(), raw=False)
        with lock:
            cmd_at.setdefault(msg["seq"], now)

    extra: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / scenario.name
        path.write_text(_with_samples(scenario, samples))
        opts = RunOptions(
            scenario=path,
            methods=list(methods),
            realtime=realtime,
            listen=endpoint,
            wait_for=("bench",),
            status_interval_s=10.0,
            score=False,  # a recorder would be one more subscriber on every key
        )
        result: dict[str, int] = {}
        runner = threading.Thread(target=lambda: result.setdefault("rc", launch(opts)))
        runner.start()
        session = None
        deadline = time.monotonic() + 60.0
        while session is None and time.monotonic() < deadline:
            try:
                session = client_session(endpoint)
            except TransportError:
                time.sleep(0.2)
        if session is None:
            runner.join()
            raise RuntimeError(f"the launcher's router on {endpoint} never came up")
        try:
            session.declare_subscriber(keys.scan(), on_scan)
            session.declare_subscriber(end_key or keys.cmd_vel(), on_cmd)
            session.declare_subscriber(f"{keys.robot_prefix()}/**", on_any)
            if before_start is not None:
                extra["before_start"] = before_start(endpoint)
            token = session.liveliness().declare_token(keys.alive("bench"))
            runner.join()
            token.undeclare()
        finally:
            session.close()
    if result.get("rc") != 0:
        raise RuntimeError(f"the pipeline run failed (launcher exit {result.get('rc')})")
    with lock:
        extra["scan_stamp"] = dict(scan_stamp)
        extra["scan_at"] = dict(scan_at)
        extra["end_at"] = dict(cmd_at)
        extra["stamps"] = {k: dict(v) for k, v in stamps.items()}
    return extra


def realtime_section(methods: Sequence[str], *, samples: int, port: int) -> dict[str, Any]:
    got = run_graph(
        samples,
        realtime=True,
        port=port,
        methods=methods,
        before_start=lambda endpoint: hop_latency_ms(endpoint, count=300),
    )
    stamps, cmds = got["scan_stamp"], got["end_at"]
    e2e = np.array([cmds[s] - stamps[s] for s in cmds if s in stamps]) * 1000.0
    hop = np.array(got["before_start"])
    e2e_p50 = float(np.percentile(e2e, 50)) if e2e.size else float("nan")
    # Where the time goes: each stage's output stamp after its scan's, median over samples.
    stages = {}
    for key, by_seq in sorted(got["stamps"].items()):
        lag = [by_seq[q] - stamps[q] for q in by_seq if q in stamps and q >= 0]
        if lag and key != keys.scan():
            stages[key.removeprefix(keys.robot_prefix() + "/")] = round(
                float(np.percentile(lag, 50)) * 1000.0, 3
            )
    hop_p50 = float(np.percentile(hop, 50)) if hop.size else float("nan")
    return {
        "rate_hz": 10,
        "samples": samples,
        "e2e_p50_ms": round(e2e_p50, 3),
        "e2e_p99_ms": round(float(np.percentile(e2e, 99)), 3) if e2e.size else float("nan"),
        "hop_p50_ms": round(hop_p50, 3),
        "hops": HOPS,
        "overhead_ratio": round(e2e_p50 / (HOPS * hop_p50), 2),
        "dropped": int(samples - len(e2e)),
        "stage_p50_ms": stages,
    }


def lockstep_section(methods: Sequence[str], *, samples: int, port: int) -> dict[str, Any]:
    got = run_graph(samples, realtime=False, port=port, methods=methods)
    stamps, cmds = got["scan_stamp"], got["end_at"]
    if len(cmds) < 2:
        return {"samples_per_s": 0.0, "samples": len(cmds)}
    span = max(cmds.values()) - min(stamps.values())
    return {"samples_per_s": round(len(cmds) / span, 1), "samples": len(cmds)}


def pipeline_section(
    methods: Sequence[str],
    *,
    port: int = 7460,
    samples: int = 300,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The ``pipeline`` part of ``dynobs bench``."""
    if progress:
        progress(f"realtime, {samples} samples at 10 Hz")
    rt = realtime_section(methods, samples=samples, port=port)
    if progress:
        progress("lockstep")
    ls = lockstep_section(methods, samples=min(samples, 200), port=port + 1)
    return {"realtime": rt, "lockstep": ls}
