"""How the launcher learns that a run is over: the simulator's ``alive/simulator/done`` token
(protocol.keys.done), not a status query per 0.2 s (docs/decisions/perf-lockstep.md)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest
import zenoh

from deploy.launcher import RunOutcome, execute
from deploy.run_plan import RunOptions
from protocol import keys
from tests.deploy.test_run import short_scenario
from tests.transport.helpers import client, endpoint, output, process, router, wait_until
from transport.session import query_json

pytestmark = pytest.mark.timeout(300)

NODE_PORT = 28902
RUN_PORT = 28903


def test_the_simulator_declares_its_done_token_after_its_last_sample(tmp_path: Path) -> None:
    samples = 4
    scenario = short_scenario(tmp_path, samples)
    seen: list[tuple[str, Any]] = []
    with router(NODE_PORT), client(NODE_PORT) as watcher:
        watcher.liveliness().declare_subscriber(
            keys.done("simulator"), lambda s: seen.append((str(s.key_expr), s.kind)),
            history=True)
        with process(["-m", "services.simulator.node", str(scenario), "--linger",
                      "--match-timeout-s", "0", "--connect", endpoint(NODE_PORT)]) as proc:
            got = wait_until(lambda: seen, 60.0, step_s=0.1)
            assert got, output(proc, 1.0)
            assert seen == [(keys.done("simulator"), zenoh.SampleKind.PUT)]
            status = query_json(watcher, keys.admin("simulator", "status"), 2.0)
            assert status[keys.admin("simulator")]["done"] is True
            assert status[keys.admin("simulator")]["published_samples"] == samples
            proc.terminate()
            assert proc.wait(timeout=30) == 0
        # the token goes with the process
        assert wait_until(lambda: len(seen) == 2, 10.0), seen
        assert seen[1] == (keys.done("simulator"), zenoh.SampleKind.DELETE)
    assert keys.done("simulator").endswith("/alive/simulator/done")
    assert not zenoh.KeyExpr(keys.alive("*")).intersects(zenoh.KeyExpr(keys.done("simulator")))


def test_the_launcher_ends_the_run_on_the_token_before_any_status_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """With a status line due only after 600 s, the run can only end early by the token."""
    samples = 5
    opts = RunOptions(scenario=short_scenario(tmp_path, samples), methods=["mba"],
                      listen=endpoint(RUN_PORT), status_interval_s=600.0, score=False,
                      await_timeout_s=20.0)
    result: list[RunOutcome] = []
    runner = threading.Thread(target=lambda: result.append(execute(opts)), daemon=True)
    runner.start()
    runner.join(timeout=240)
    printed = capsys.readouterr()
    assert result, f"the run did not end on the done token:\n{printed.out}{printed.err}"
    outcome = result[0]
    assert outcome.code == 0, printed.out + printed.err
    sim = outcome.statuses[keys.admin("simulator")]
    assert sim["done"] is True and sim["published_samples"] == samples
    assert sim["lockstep_timeouts"] == 0
    assert f"{samples} samples published" in printed.out + printed.err
