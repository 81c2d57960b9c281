"""The graph over Zenoh beside the bare graph: latency, CPU per sample and memory per process.

Real time, at 10 Hz on a goal-driven scene (fig27, the closed loop, its own 130 samples:
after them the robot is at its goal and sees nothing): first the real graph, ``dynobs run
--realtime --no-score`` as its own process (the launcher: router and supervisor) with
every classifier, fusion and the avoidance controller; then, in the same bench run, the bare
graph (:mod:`bench.bare`): the same processes, keys and payload sizes
(each key's median size in the real run) with no work in them. For each:

- ``e2e_p50_ms``/``e2e_p99_ms``: sample t's ``control/cmd_vel`` receive time minus the stamp
  of ``sim/scan`` t (taken as the simulator publishes it), seen by a client in this process
  (same host, so one clock);
- ``cpu_ms_per_sample`` per process: its CPU time (:func:`proc_cpu_s`) between two
  samples of the steady state (after :data:`WARMUP` samples, until :data:`TAIL` before the
  end), divided by the samples in between; ``rss_mb`` per process (``VmRSS`` at the end of
  that window).

The real graph's per-process CPU minus that service's compute is its overhead, which the
targets compare with the bare graph's same process. The compute is what the node itself spent
in its core in CPU seconds over the same window (every node publishes ``compute_cpu_s`` in
its status: the same load, the same process); the in-process run of the same cores
(:func:`bench.codec.fig27_run`, also CPU seconds) is listed beside it.
(The ``compute_ms`` the nodes report is wall-clock time, which on a loaded machine includes
time other processes ran: it goes into ``compute_p99_ms``, the latency it adds.) After the
window the real run swaps a classifier (``dynobs swap``) and times the command until the
fused tracks show the new method.

Lockstep throughput is the real graph in lockstep: samples per second between the first scan
and the last command.
"""

from __future__ import annotations

import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from bench.bare import read_header
from deploy.graph import Graph, load_graph, resolve_key
from protocol import keys
from services.classifiers import registry
from services.classifiers.node import INPUT_KEYS
from transport.session import TransportError, alive_services, client_session, query_json

PIPELINE_SCENE = Path(__file__).resolve().parents[1] / "sim" / "scenarios" / "paper" / "fig27.toml"
WARMUP = 20
"""Samples before the CPU window opens (imports, JIT-free warm caches, first tracks)."""
TAIL = 5
"""The window closes this many samples before the last."""
SWAP_SAMPLES = 40
"""Samples the real-time run goes on after the window, for the swap."""
LAUNCHER = "launcher"
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
_CPUCLOCK_SCHED = 2
"""The kernel's per-process CPU clock of scheduler runtime (include/linux/posix-timers.h)."""


def scene_samples(scenario: Path = PIPELINE_SCENE) -> int:
    """The scene's own sample count."""
    from sim.scenario import load_scenario

    return int(load_scenario(scenario).samples)


def _with_samples(scenario: Path, samples: int) -> str:
    return re.sub(r"(?m)^samples\s*=\s*\d+", f"samples = {samples}", scenario.read_text())


def proc_cpu_s(pid: int) -> float:
    """CPU seconds `pid` has run, all its threads, ended ones too (nan when it is gone).

    Read from the process's CPU-time clock (Linux ``clock_getcpuclockid(pid)``, i.e. clock id
    ``(~pid << 3) | CPUCLOCK_SCHED``): the kernel's scheduler runtime in ns, the same total as
    utime + stime of ``/proc/<pid>/stat``, which are reported in clock ticks (10 ms), too
    coarse for the bare graph's ~80 ms per process over the window. Where that clock cannot be
    read, the ticks."""
    try:
        return time.clock_gettime((~pid << 3) | _CPUCLOCK_SCHED)
    except (OSError, OverflowError):
        pass
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def proc_rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


class _Probe:
    """The bench's client: scan stamps, end-key arrivals, every key's sizes and stamps, and
    a CPU snapshot of every process at two seqs of the steady state."""

    def __init__(self, endpoint: str, end_key: str, window: tuple[int, int] | None,
                 pids: Callable[[Any], dict[str, int]], bare: bool) -> None:
        self.scan_stamp: dict[int, float] = {}
        self.scan_at: dict[int, float] = {}
        self.end_at: dict[int, float] = {}
        self.stamps: dict[str, dict[int, float]] = {}
        self.sizes: dict[str, list[int]] = {}
        self.compute_ms: dict[str, dict[int, float]] = {}
        self.tracks_methods: list[tuple[float, tuple[str, ...]]] = []
        self.snapshots: list[tuple[int, dict[str, float]]] = []
        self.rss_mb: dict[str, float] = {}
        self.pids: dict[str, int] = {}
        self.core_cpu: list[dict[str, float]] = []
        self._bare, self._window, self._pids = bare, window, pids
        self._lock = threading.Lock()
        self._marks = [threading.Event(), threading.Event()]
        self.session = _connect(endpoint)
        self._declared = [
            self.session.declare_subscriber(keys.scan(), self._on_scan),
            self.session.declare_subscriber(end_key, self._on_end),
            self.session.declare_subscriber(f"{keys.robot_prefix()}/**", self._on_any),
        ]
        self._watch = threading.Thread(target=self._snapshots, daemon=True)
        if window is not None:
            self._watch.start()

    def _header(self, data: bytes) -> tuple[int, float, dict[str, Any]]:
        if self._bare:
            seq, stamp = read_header(data)
            return seq, stamp, {}
        msg = msgpack.unpackb(data, raw=False)
        return int(msg["seq"]), float(msg["stamp"]), msg

    def _on_scan(self, s: Any) -> None:
        now = time.time()
        seq, stamp, _ = self._header(s.payload.to_bytes())
        with self._lock:
            self.scan_stamp[seq], self.scan_at[seq] = stamp, now
        if self._window is not None:
            for mark, at in zip(self._marks, self._window, strict=True):
                if seq >= at:
                    mark.set()

    def _on_end(self, s: Any) -> None:
        now = time.time()
        seq, _stamp, _ = self._header(s.payload.to_bytes())
        with self._lock:
            self.end_at.setdefault(seq, now)

    def _on_any(self, s: Any) -> None:
        data = s.payload.to_bytes()
        key = str(s.key_expr)
        seq, stamp, msg = self._header(data)
        with self._lock:
            self.sizes.setdefault(key, []).append(len(data))
            self.stamps.setdefault(key, {}).setdefault(seq, stamp)
            if "compute_ms" in msg:
                self.compute_ms.setdefault(key, {})[seq] = float(msg["compute_ms"])
            if msg.get("type") == "Tracks":
                self.tracks_methods.append((time.monotonic(), tuple(msg["methods"])))

    def _snapshots(self) -> None:
        for i, mark in enumerate(self._marks):
            mark.wait()
            if i == 0:
                self.pids = self._pids(self.session)
            if not self._bare:  # each node's own CPU seconds in its core, read just before
                self.core_cpu.append(_core_cpu_s(self.session))
            with self._lock:
                seq = max(self.scan_stamp)
            cpu = {name: proc_cpu_s(pid) for name, pid in self.pids.items()}
            self.snapshots.append((seq, cpu))
        self.rss_mb = {name: proc_rss_mb(pid) for name, pid in self.pids.items()}

    def close(self) -> None:
        for d in self._declared:
            d.undeclare()
        self.session.close()

    def cpu_ms_per_sample(self) -> dict[str, float]:
        if len(self.snapshots) < 2:
            return {}
        (a, ca), (b, cb) = self.snapshots
        return {n: round((cb[n] - ca[n]) * 1000.0 / max(1, b - a), 3) for n in ca}

    def core_ms_per_sample(self) -> dict[str, float]:
        """Per service, the CPU ms per sample its node spent in its core over the window
        (``compute_cpu_s`` of its status)."""
        if len(self.snapshots) < 2 or len(self.core_cpu) < 2:
            return {}
        (a, _), (b, _) = self.snapshots
        first, last = self.core_cpu
        return {n: round((last[n] - first[n]) * 1000.0 / max(1, b - a), 3)
                for n in first if n in last}


def _connect(endpoint: str, timeout_s: float = 60.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return client_session(endpoint)
        except TransportError:
            if time.monotonic() > deadline:
                raise RuntimeError(f"no router on {endpoint}") from None
            time.sleep(0.2)


def _core_cpu_s(session: Any) -> dict[str, float]:
    return {str(v["service"]): float(v["compute_cpu_s"])
            for v in query_json(session, keys.admin("*", "status"), 2.0).values()
            if isinstance(v, dict) and "compute_cpu_s" in v and "service" in v}


def _status_pids(launcher_pid: int) -> Callable[[Any], dict[str, int]]:
    def pids(session: Any) -> dict[str, int]:
        found = {str(v["service"]): int(v["pid"])
                 for v in query_json(session, keys.admin("*", "status"), 2.0).values()
                 if isinstance(v, dict) and "pid" in v and "service" in v}
        return {LAUNCHER: launcher_pid, **found}
    return pids


def run_graph(
    samples: int,
    *,
    realtime: bool,
    port: int,
    methods: Sequence[str],
    scenario: Path = PIPELINE_SCENE,
    end_key: str | None = None,
    window: tuple[int, int] | None = None,
    during: Callable[[_Probe, str], Any] | None = None,
) -> dict[str, Any]:
    """Run the real graph once (``dynobs run --no-score`` as its own process) and time it,
    in seconds of this host's clock, per seq: ``scan_stamp``, ``scan_at`` (when this client
    got the scan), ``end_at`` (when it first got `end_key`, ``control/cmd_vel`` by default);
    also every key's ``stamps`` and ``sizes``, and, with `window`, CPU and RSS per process.
    `during(probe, endpoint)` runs once the window has closed, while the run goes on."""
    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / scenario.name
        path.write_text(_with_samples(scenario, samples))
        cmd = [sys.executable, "-m", "deploy", "run", str(path), "--listen", endpoint,
               "--methods", ",".join(methods) or "none", "--wait-for", "bench", "--no-score",
               "--realtime" if realtime else "--lockstep"]
        with open(Path(tmp) / "run.log", "w") as log:
            launcher = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
            probe = None
            extra: dict[str, Any] = {}
            try:
                probe = _Probe(endpoint, end_key or keys.cmd_vel(), window,
                               _status_pids(launcher.pid), bare=False)
                token = probe.session.liveliness().declare_token(keys.alive("bench"))
                if during is not None and window is not None:
                    probe._marks[1].wait(timeout=samples * 0.2 + 120)
                    probe._watch.join(timeout=10)
                    extra["during"] = during(probe, endpoint)
                rc = launcher.wait(timeout=samples * 0.2 + 180)
                token.undeclare()
            finally:
                if launcher.poll() is None:
                    launcher.terminate()
                    launcher.wait(timeout=30)
                if probe is not None:
                    if probe._watch.is_alive():
                        probe._watch.join(timeout=5)
                    probe.close()
            if rc != 0:
                log.flush()
                tail = (Path(tmp) / "run.log").read_text()[-3000:]
                raise RuntimeError(f"the pipeline run failed (launcher exit {rc}):\n{tail}")
    return {**_results(probe), **extra}


def _results(probe: _Probe) -> dict[str, Any]:
    return {
        "scan_stamp": dict(probe.scan_stamp), "scan_at": dict(probe.scan_at),
        "end_at": dict(probe.end_at), "stamps": {k: dict(v) for k, v in probe.stamps.items()},
        "sizes": {k: int(statistics.median(v)) for k, v in probe.sizes.items()},
        "compute_ms": {k: dict(v) for k, v in probe.compute_ms.items()},
        "cpu_ms_per_sample": probe.cpu_ms_per_sample(), "rss_mb": dict(probe.rss_mb),
        "core_ms_per_sample": probe.core_ms_per_sample(),
        "window": [s for s, _ in probe.snapshots],
    }


# ------------------------------------------------------------------------------ bare graph


def bare_plan(graph: Graph, sizes: Mapping[str, int], *, period_s: float, samples: int,
              only: Collection[str] | None = None) -> dict[str, dict[str, Any]]:
    """Per service of the (expanded) graph, or of those in `only` (the ones the real run
    started): the keys it subscribes to, those it waits for per seq (what the real service
    waits for), and each output with its recorded size."""
    if only is not None:
        graph = graph.without(s.name for s in graph.services if s.name not in only)
    outputs = {s.name: [resolve_key(p.key) for p in s.outputs] for s in graph.services}
    every_output = [k for ks in outputs.values() for k in ks]
    plan: dict[str, dict[str, Any]] = {}
    for s in graph.services:
        classifier = s.name in graph.methods  # an expanded per-method service
        if classifier:
            inputs = registry.load(s.name).inputs
            waits = [INPUT_KEYS[name][0](keys.DEFAULT_ROBOT) for name in sorted(inputs)]
            subscribe = waits
        else:
            subscribe, waits = [], []
            for port in s.inputs:
                pattern = f"{keys.robot_prefix()}/{port.key}"
                subscribe.append(pattern)
                if not port.optional:
                    waits += [k for k in every_output if _covers(pattern, k)]
        plan[s.name] = {
            "subscribe": subscribe,
            "waits": waits,
            "outputs": {k: int(sizes.get(k, 64)) for k in outputs[s.name]},
            "source": {"period_s": period_s, "samples": samples}
            if not classifier and all(p.optional for p in s.inputs) else None,
        }
    return plan


def _covers(pattern: str, key: str) -> bool:
    p, k = pattern.split("/"), key.split("/")
    return len(p) == len(k) and all(a in ("*", b) for a, b in zip(p, k, strict=True))


def run_bare(plan: Mapping[str, Mapping[str, Any]], samples: int, *, port: int,
             window: tuple[int, int]) -> dict[str, Any]:
    """The bare graph once: a router process, every service, the simulator last."""
    endpoint = f"tcp/127.0.0.1:{port}"
    children: dict[str, subprocess.Popen[bytes]] = {}
    probe = None
    with tempfile.TemporaryDirectory() as tmp:
        plan_file = Path(tmp) / "plan.json"
        plan_file.write_text(json.dumps(plan))

        def start(name: str, *args: str) -> None:
            children[name] = subprocess.Popen([sys.executable, "-m", "bench.bare", *args],
                                              stdout=subprocess.DEVNULL)

        try:
            start(LAUNCHER, "--router", endpoint)
            probe = _Probe(endpoint, keys.cmd_vel(), window,
                           lambda _s: {n: c.pid for n, c in children.items()}, bare=True)
            sources = [n for n, p in plan.items() if p["source"]]
            for name in [n for n in plan if n not in sources]:
                start(name, "--plan", str(plan_file), "--service", name, "--connect", endpoint)
            _wait_alive(probe.session, set(plan) - set(sources))
            for name in sources:
                start(name, "--plan", str(plan_file), "--service", name, "--connect", endpoint)
            probe._marks[1].wait(timeout=samples * 0.2 + 60)
            probe._watch.join(timeout=10)
            last = samples - 1
            deadline = time.monotonic() + 5.0
            while last not in probe.end_at and time.monotonic() < deadline:
                time.sleep(0.05)
        finally:
            if probe is not None:
                probe.close()
            for child in reversed(children.values()):
                child.terminate()
            for child in children.values():
                try:
                    child.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    child.kill()
    return _results(probe) if probe is not None else {}


def _wait_alive(session: Any, names: set[str], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not names <= alive_services(session, keys.DEFAULT_ROBOT, timeout_s=0.5):
        if time.monotonic() > deadline:
            raise RuntimeError(f"bare graph: {sorted(names)} never all came up")
        time.sleep(0.1)


# ---------------------------------------------------------------------------- the sections


def _e2e(got: Mapping[str, Any], samples: int) -> dict[str, Any]:
    stamps, ends = got["scan_stamp"], got["end_at"]
    e2e = np.array([ends[s] - stamps[s] for s in ends if s in stamps and s >= 0]) * 1000.0
    cpu = got["cpu_ms_per_sample"]
    return {
        "e2e_p50_ms": round(float(np.percentile(e2e, 50)), 3) if e2e.size else float("nan"),
        "e2e_p99_ms": round(float(np.percentile(e2e, 99)), 3) if e2e.size else float("nan"),
        "dropped": int(samples - e2e.size),
        "cpu_ms_per_sample": cpu,
        "core_ms_per_sample": got.get("core_ms_per_sample", {}),
        "rss_mb": {k: round(v, 1) for k, v in got["rss_mb"].items()},
        "rss_total_mb": round(sum(got["rss_mb"].values()), 1),
        "window": got["window"],
    }


def _swap_effect(methods: Sequence[str], after_seq: int) -> Callable[[_Probe, str], Any] | None:
    """``dynobs swap r1 A --to B`` (A the first method, B a registered one not running) once
    the scan of `after_seq` is out, timed from the command's start until the fused tracks
    first list B."""
    spare = [m for m in registry.available() if m not in methods]
    if not methods or not spare:
        return None
    old, new = methods[0], spare[0]

    def swap(probe: _Probe, endpoint: str) -> dict[str, Any]:
        deadline = time.monotonic() + 30.0
        while max(probe.scan_stamp, default=-1) < after_seq and time.monotonic() < deadline:
            time.sleep(0.01)
        started = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "deploy", "swap", keys.DEFAULT_ROBOT, old,
                               "--to", new, "--connect", endpoint], capture_output=True,
                              text=True, timeout=30)
        replied = time.monotonic()
        deadline = replied + 5.0
        seen = None
        while seen is None and time.monotonic() < deadline:
            seen = next((t for t, ms in list(probe.tracks_methods)
                         if t >= started and new in ms), None)
            time.sleep(0.01)
        return {"from": old, "to": new, "exit": done.returncode,
                "command_s": round(replied - started, 3),
                "effect_s": round(seen - started, 3) if seen is not None else None}

    return swap


def realtime_section(methods: Sequence[str], *, samples: int, port: int,
                     compute_ms: Mapping[str, float] | None = None,
                     progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    window = (WARMUP, samples - TAIL)
    got = run_graph(samples + SWAP_SAMPLES, realtime=True, port=port, methods=methods,
                    window=window, during=_swap_effect(methods, after_seq=samples))
    graph = _e2e({**got, "end_at": {s: t for s, t in got["end_at"].items() if s < samples}},
                 samples)
    stamps = got["scan_stamp"]
    stages = {}
    for key, by_seq in sorted(got["stamps"].items()):
        lag = [by_seq[q] - stamps[q] for q in by_seq if q in stamps and 0 <= q < samples]
        if lag and key != keys.scan():
            stages[key.removeprefix(keys.robot_prefix() + "/")] = round(
                float(np.percentile(lag, 50)) * 1000.0, 3)
    graph["stage_p50_ms"] = stages
    before_swap = {_process_of(key): [ms for q, ms in v.items() if 0 <= q < samples]
                   for key, v in got["compute_ms"].items()}
    graph["compute_p99_ms"] = {name: round(float(np.percentile(v, 99)), 3)
                               for name, v in before_swap.items() if v}
    compute = dict(compute_ms or {})
    if progress:
        progress("bare graph, same processes, keys and payload sizes")
    g = load_graph().expand(methods)
    ran = set(graph["cpu_ms_per_sample"]) - {LAUNCHER}  # the processes of the real run
    plan = bare_plan(g, got["sizes"], period_s=0.1, samples=samples, only=ran or None)
    bare = _e2e(run_bare(plan, samples, port=port + 2, window=window), samples)
    return {
        "rate_hz": 10,
        "samples": samples,
        "graph": graph,
        "bare": bare,
        "per_process": per_process(graph, bare, compute),
        "swap": got.get("during"),
        "payload_bytes": {k.removeprefix(keys.robot_prefix() + "/"): v
                          for k, v in sorted(got["sizes"].items())},
    }


def _process_of(key: str) -> str:
    """``dynobs/r1/perception/sta/objects`` -> ``sta``; the fused tracks -> ``fusion``."""
    name = key.split("/")[-2]
    return "fusion" if name == "fused" else name


def per_process(graph: Mapping[str, Any], bare: Mapping[str, Any],
                 compute_ms: Mapping[str, float]) -> dict[str, dict[str, Any]]:
    """Per process: CPU ms per sample in both graphs, its compute, the overhead (CPU minus
    compute) and its ratio to the bare graph's same process. The compute is the node's own
    CPU time in its core over the same window (``compute_from: node``), else the in-process
    run's `compute_ms`; both are listed."""
    out: dict[str, dict[str, Any]] = {}
    in_node = graph.get("core_ms_per_sample", {})
    for name, cpu in graph["cpu_ms_per_sample"].items():
        bare_cpu = bare["cpu_ms_per_sample"].get(name)
        compute = in_node.get(name, compute_ms.get(name))
        overhead = cpu - compute if compute is not None else None
        out[name] = {
            "cpu_ms": cpu,
            "bare_cpu_ms": bare_cpu,
            "compute_ms": round(compute, 3) if compute is not None else None,
            "compute_from": "node" if name in in_node else
            "in-process" if name in compute_ms else None,
            "in_process_compute_ms": round(compute_ms[name], 3) if name in compute_ms else None,
            "overhead_ms": round(overhead, 3) if overhead is not None else None,
            # Three decimals: the target (<= 2) is judged on this, and 2.004 is not 2.
            "overhead_vs_bare": round(overhead / bare_cpu, 3)
            if overhead is not None and bare_cpu else None,
            "rss_mb": graph["rss_mb"].get(name),
            "bare_rss_mb": bare["rss_mb"].get(name),
        }
    return out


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
    samples: int | None = None,
    compute_ms: Mapping[str, float] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The ``pipeline`` part of ``dynobs bench``: `samples` of fig27 (default its own 130;
    past them the robot is at its goal and sees nothing, which measures an idle graph)."""
    if samples is None:
        samples = scene_samples()
    if progress:
        progress(f"realtime, {samples} samples at 10 Hz")
    rt = realtime_section(methods, samples=samples, port=port, compute_ms=compute_ms,
                          progress=progress)
    if progress:
        progress("lockstep")
    ls = lockstep_section(methods, samples=samples, port=port + 1)
    return {"realtime": rt, "lockstep": ls}
