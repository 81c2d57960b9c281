"""`bench.codec.fig27_run` paced as a 10 Hz graph idles (`pace_s`) computes what it computes
unpaced: only the CPU time per sample may differ (timings are the bench's, not asserted)."""

from __future__ import annotations

import msgspec
import pytest

import bench.codec
from bench.codec import Fig27Run, fig27_run
from protocol import encode


def _without_stamps(run: Fig27Run) -> dict[str, list[bytes]]:
    return {t: [encode(msgspec.structs.replace(m, stamp=0.0)) for m in ms]
            for t, ms in run.messages.items()}


def test_pacing_changes_no_message_and_times_every_service() -> None:
    plain = fig27_run(["kf"], samples=4)
    paced = fig27_run(["kf"], samples=4, pace_s=0.01)
    assert _without_stamps(paced) == _without_stamps(plain)
    assert set(paced.compute_ms) == set(plain.compute_ms) == {
        "simulator", "odometry", "features", "kf", "fusion", "controller"}
    assert all(v > 0 for v in paced.compute_ms.values())


def test_pacing_idles_before_every_sample(monkeypatch: pytest.MonkeyPatch) -> None:
    slept: list[float] = []
    monkeypatch.setattr(bench.codec.time, "sleep", slept.append)
    fig27_run(["kf"], samples=3, pace_s=0.1)
    assert slept == [0.1, 0.1, 0.1]
    slept.clear()
    fig27_run(["kf"], samples=3)
    assert slept == []
