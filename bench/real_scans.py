"""``dynobs bench``: the 768-beam real scans of leg_tracker's ``positive_1`` (issue #11).

Two figures:

- **compute**: every method's and fusion's per-scan compute (p50, p99 ms) in process
  (``deploy.bag_eval.run_inprocess``, with bag runs' settings: both CBAs at the scan's beam
  stride) over a stretch of ``positive_1`` where the person walks (scans 114–174);
- **realtime**: ``dynobs run --bag --realtime`` over the same stretch played at increasing
  speeds (the recording's ~7.5 Hz times ``node.speed``); at each rate, whether every service
  kept up: no message dropped by any node, and every classifier and fusion answered every
  scan. The highest such rate is reported beside the 15 Hz target. Each method runs in its
  own process on this 2-core machine, so the rate is bounded by the slowest method's compute
  plus the pipeline's own cost.

A missed target is a finding, not a failure (docs/decisions/bench-targets.md).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "leg_tracker" / "positive_1.bag"
STRETCH = (114, 174)
TARGET_HZ = 15.0
SPEEDS = (0.25, 0.5, 1.0, 2.0, 3.0)
"""Playback speeds tried in turn (the recording is ~7.5 Hz: 1.9 to 22.5 Hz) until one does
not keep up."""


def compute_section(methods: Sequence[str], path: Path = DATA) -> dict[str, Any]:
    from deploy.bag_eval import make_fusion, run_inprocess
    from deploy.bag_fusion import make_classifier
    from services.bag.source import BagConfig, load_bag

    playback = load_bag(BagConfig(path=path, start=STRETCH[0], stop=STRETCH[1]))
    run = run_inprocess(playback, [make_classifier(m, playback) for m in methods],
                        make_fusion(playback))
    out: dict[str, Any] = {"scans": len(playback.scans),
                           "beams": int(playback.scans[0].scan.ranges_px.shape[0])}
    for name, ms in run.compute_ms.items():
        a = np.asarray(ms[1:] if len(ms) > 1 else ms)
        out[name] = {"p50_ms": round(float(np.percentile(a, 50)), 3),
                     "p99_ms": round(float(np.percentile(a, 99)), 3)}
    return out


def _kept_up(statuses: dict[str, Any], scans: int, methods: Sequence[str]) -> dict[str, Any]:
    dropped = 0
    answered: dict[str, int] = {}
    for reply in statuses.values():
        if not isinstance(reply, dict):
            continue
        for key, c in reply.get("keys", {}).items():
            dropped += int(c.get("dropped", 0))
            for m in [*methods, "fused"]:
                if key.endswith(f"perception/{m}/objects") or (
                        m == "fused" and key.endswith("perception/fused/tracks")):
                    answered[m] = max(answered.get(m, 0), int(c.get("published", 0)))
    complete = all(answered.get(m, 0) >= scans for m in [*methods, "fused"])
    return {"dropped": dropped, "answered": answered, "ok": dropped == 0 and complete}


def realtime_section(methods: Sequence[str], port: int, path: Path = DATA,
                     speeds: Sequence[float] = SPEEDS,
                     progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    import contextlib
    import sys

    from deploy.launcher import execute
    from deploy.run_plan import RunOptions
    from services.bag.source import BagConfig, load_bag

    config = BagConfig(path=path, start=STRETCH[0], stop=STRETCH[1])
    base_hz = 1.0 / load_bag(config).sample_period_s
    runs = []
    for speed in speeds:
        if progress is not None:
            progress(f"real scans, --realtime at {speed:g}x ({speed * base_hz:.1f} Hz)")
        opts = RunOptions(bag=config, methods=list(methods), realtime=True, score=False,
                          listen=f"tcp/127.0.0.1:{port}", status_interval_s=5.0,
                          params={"simulator": {"node.speed": speed}})
        with contextlib.redirect_stdout(sys.stderr):
            outcome = execute(opts)
        row = {"speed": speed, "rate_hz": round(speed * base_hz, 2), "exit": outcome.code,
               **_kept_up(dict(outcome.statuses), STRETCH[1] - STRETCH[0], methods)}
        runs.append(row)
        if not row["ok"]:
            break
    best = max((r["rate_hz"] for r in runs if r["ok"] and r["exit"] == 0), default=0.0)
    return {"runs": runs, "highest_rate_hz": best, "target_hz": TARGET_HZ}


def real_scans_section(methods: Sequence[str], *, port: int, pipeline: bool = True,
                       progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Both figures (the realtime one only with `pipeline`)."""
    if progress is not None:
        progress("real scans (positive_1, 768 beams): compute in process")
    out: dict[str, Any] = {"compute": compute_section(methods)}
    if pipeline:
        out["realtime"] = realtime_section(methods, port, progress=progress)
    return out
