"""Issue #6 on a live closed-loop pipeline: swap, a killed classifier, a restart, a dead fusion.

``dynobs run`` of a long fig27 in real time with mba, cba2 and kf. A client watches
``perception/fused/tracks`` and ``control/cmd_vel`` while the test

1. swaps cba2 to cba1 in place: ``Tracks.methods`` follows within 2 s, no other process
   restarts (same pids) and the tracks have no gap longer than two samples;
2. SIGKILLs the kf process: the supervisor starts a new one within 2 s (design §11), kf
   shows again in ``Tracks.methods``, and tracks keep flowing meanwhile;
3. attaches one more classifier (``dynobs launch --add classifier:sta``, cheap enough to beat
   fusion's real-time deadline on a busy host) and is refused a second kf while the
   supervised one lives;
4. SIGKILLs fusion: the controller's watchdog commands a stop, with its reason.
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from pathlib import Path
from typing import Any

import msgpack

from protocol import keys
from tests.deploy.test_run import _open_client
from tests.transport.helpers import REPO, endpoint, output, process, wait_until
from transport.session import alive_services, query_json

FIG27 = REPO / "sim/scenarios/paper/fig27.toml"


class Watch:
    """Every Tracks (seq, methods, arrival time) and every command reason, as they come."""

    def __init__(self, session: Any) -> None:
        self.lock = threading.Lock()
        self.tracks: list[tuple[int, tuple[str, ...], float]] = []
        self.commands: list[tuple[int, float, str, float]] = []
        session.declare_subscriber(keys.tracks(), self._on_tracks)
        session.declare_subscriber(keys.cmd_vel(), self._on_cmd)

    def _on_tracks(self, sample: Any) -> None:
        msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        with self.lock:
            self.tracks.append((msg["seq"], tuple(msg["methods"]), time.monotonic()))

    def _on_cmd(self, sample: Any) -> None:
        msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        with self.lock:
            self.commands.append((msg["seq"], msg["speed"], msg["reason"], time.monotonic()))

    def methods_now(self) -> tuple[str, ...] | None:
        with self.lock:
            return self.tracks[-1][1] if self.tracks else None

    def seqs_since(self, since: float) -> list[int]:
        with self.lock:
            return [seq for seq, _m, at in self.tracks if at >= since]


def _pids(session: Any) -> dict[str, int]:
    out = {}
    for name in alive_services(session):
        status = query_json(session, keys.admin(name, "status"), 2.0).get(keys.admin(name))
        if status and "pid" in status:
            out[name] = int(status["pid"])
    return out


def _started_at_s(pid: int) -> float:
    """When process `pid` started, in seconds on CLOCK_BOOTTIME (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[19]) / os.sysconf("SC_CLK_TCK")


def _largest_gap(seqs: list[int]) -> int:
    ordered = sorted(set(seqs))
    return max((b - a for a, b in zip(ordered, ordered[1:], strict=False)), default=0)


def test_swap_kill_restart_and_watchdog_on_a_running_pipeline(tmp_path: Path) -> None:
    port = 27480
    scenario = tmp_path / "fig27_long.toml"
    scenario.write_text(re.sub(r"(?m)^samples\s*=\s*\d+", "samples = 600", FIG27.read_text()))
    with process(["-m", "deploy", "run", str(scenario), "--realtime",
                  "--methods", "mba,cba2,kf", "--no-score",
                  "--listen", endpoint(port), "--wait-for", "probe"]) as run:
        s = wait_until(lambda: _open_client(port), 60.0, step_s=0.2)
        assert s is not None, output(run, 1.0)
        try:
            watch = Watch(s)
            token = s.liveliness().declare_token(keys.alive("probe"))
            assert wait_until(lambda: watch.methods_now() == ("cba2", "kf", "mba"), 60.0), (
                watch.methods_now(), output(run, 1.0))
            before = _pids(s)
            assert {"cba2", "kf", "mba", "fusion", "controller"} <= set(before), before

            # 1. In place: cba2 becomes cba1.
            swapped_at = time.monotonic()
            with process(["-m", "deploy", "swap", "r1", "cba2", "--to", "cba1",
                          "--connect", endpoint(port)]) as swap:
                swap_log = output(swap, 30.0)
            assert swap.returncode == 0, swap_log
            assert wait_until(lambda: watch.methods_now() == ("cba1", "kf", "mba"), 2.0), (
                watch.methods_now())
            time.sleep(1.0)
            assert _largest_gap(watch.seqs_since(swapped_at - 0.5)) <= 2
            after = _pids(s)
            for name in ("mba", "kf", "fusion", "controller", "odometry", "features"):
                assert after[name] == before[name], name
            assert after["cba1"] == before["cba2"], "the swap must not restart the process"

            # 2. A classifier dies: the supervisor starts it again, fusion votes with it again.
            os.kill(after["kf"], signal.SIGKILL)
            killed_at = time.monotonic()
            killed_boot_s = time.clock_gettime(time.CLOCK_BOOTTIME)
            new_kf = wait_until(lambda: (_pids(s).get("kf") or after["kf"]) != after["kf"]
                                and _pids(s)["kf"], 30.0, step_s=0.1)
            assert new_kf, output(run, 1.0)
            assert _started_at_s(new_kf) - killed_boot_s <= 2.0
            assert wait_until(lambda: watch.methods_now() == ("cba1", "kf", "mba"), 30.0), (
                watch.methods_now())
            time.sleep(max(0.0, killed_at + 2.0 - time.monotonic()))
            # 10 Hz: about 20 samples in the 2 s since the kill, none of them skipped twice over.
            flowing = watch.seqs_since(killed_at)
            assert len(flowing) >= 14 and _largest_gap(flowing) <= 2, flowing

            # 3. Attached by hand: one more classifier joins; a second kf is refused.
            with process(["-m", "deploy", "launch", "--add", "classifier:kf",
                          "--connect", endpoint(port)]) as twice:
                assert "already running" in output(twice, 30.0)
            assert twice.returncode == 1
            with process(["-m", "deploy", "launch", "--add", "classifier:sta",
                          "--connect", endpoint(port)]) as added:
                assert wait_until(
                    lambda: watch.methods_now() == ("cba1", "kf", "mba", "sta"), 30.0), (
                    watch.methods_now(), added.poll(), output(run, 1.0)[-3000:])

                # 4. Fusion dies: within a few sample periods the controller stops the robot.
                os.kill(_pids(s)["fusion"], signal.SIGKILL)
                fusion_killed_at = time.monotonic()

                def watchdog_stop() -> bool:
                    with watch.lock:
                        return any(
                            reason == "watchdog: stale tracks" and speed == 0.0
                            and at > fusion_killed_at
                            for _seq, speed, reason, at in watch.commands
                        )

                assert wait_until(watchdog_stop, 3.0)
                added.send_signal(signal.SIGINT)
                output(added, 10.0)
            token.undeclare()
        finally:
            s.close()
            # Ctrl-C, so that the launcher stops its services (each in its own process group)
            # even when an assertion failed.
            run.send_signal(signal.SIGINT)
            output(run, 30.0)
