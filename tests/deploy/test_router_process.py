"""The launcher's router never waits on a link inside its own process.

Zenoh routes a message on the thread that read it, and a message sent with congestion
control BLOCK waits there (up to 5 s, ``wait_before_close``) while the queue of a link it goes
to is full. Those threads (the RX runtime, 2 per process) are shared by every session of the
process. The launcher's scoring recorder once had a client session of its own, linked to the
router in the same process: a burst of large BLOCK messages to it filled its queue, the
blocked pushes took the RX threads, the recorder's link was then never read, and the whole
router stopped reading for 5 s. Every service lost the router and the simulator stalled
(tests/deploy/test_budgets_pipeline.py failed so about once in 15 runs). The recorder now
subscribes on the router's own session (docs/decisions/recorder-on-the-router-session.md).

With one RX thread (``ZENOH_RUNTIME``) the old layout stalled on every run: that is what this
test runs. Ports 28110-28119 are this file's.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest
import zenoh

from protocol import keys
from protocol.codec import MAX_MESSAGE_BYTES
from tests.deploy.test_budgets_pipeline import FIG18, _scenario, _Seqs
from tests.deploy.test_run import _open_client
from tests.protocol import hostile
from tests.transport.helpers import endpoint, output, process, wait_until

ONE_RX_THREAD = {"ZENOH_RUNTIME": "(rx: (worker_threads: 1))"}
BURST = 4
"""7.8 MB reports in the burst: together well beyond what loopback sockets buffer."""


@pytest.mark.timeout(120)
def test_a_burst_of_large_blocking_reports_does_not_stall_the_router(tmp_path: Path) -> None:
    port = 28110
    argv = ["-m", "deploy", "run", str(_scenario(tmp_path, FIG18, 3000)), "--realtime",
            "--methods", "kf", "--listen", endpoint(port), "--wait-for", "probe"]
    with process(argv, env=ONE_RX_THREAD) as proc:
        s = wait_until(lambda: _open_client(port), 60.0, step_s=0.2)
        assert s is not None, output(proc, 1.0)
        watcher = _open_client(port)
        assert watcher is not None
        try:
            scans = _Seqs(watcher, keys.scan())
            token = s.liveliness().declare_token(keys.alive("probe"))
            assert wait_until(lambda: len(scans.got) >= 10, 60.0), output(proc, 1.0)
            report = hostile.big_report("madeup", 1, MAX_MESSAGE_BYTES)
            t0 = time.monotonic()
            for _ in range(BURST):  # the recorder and fusion subscribe to perception/*
                s.put(keys.perception("madeup"), report,
                      congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(8.0)
            arrived = [t0, *scans.arrivals_since(t0), time.monotonic()]
            token.undeclare()
            proc.send_signal(signal.SIGINT)
            log = output(proc, 30.0)
        finally:
            watcher.close()
            s.close()
    gaps = [round(b - a, 2) for a, b in zip(arrived, arrived[1:], strict=False) if b - a > 1.5]
    # 10 Hz: a gap of 1.5 s is 15 scans late. The stall was 5 s, with every service losing
    # the router ("lost the run's router").
    assert not gaps, (gaps, log)
    assert "lost the run's router" not in log, log
    assert len(arrived) - 2 >= 50, (len(arrived) - 2, log)
