"""deploy.supervisor on plain processes (no Zenoh): restarts with backoff, the spine's death,
a deliberate exit, the ordered stop and the one SIGTERM setup (design §11).

The run-level test, a SIGKILLed classifier of a live pipeline started again within 2 s and
voted with again, is tests/deploy/test_live_control.py.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest

from deploy.supervisor import (
    NEVER,
    ProcessSpec,
    RestartPolicy,
    ServiceFailed,
    Supervisor,
)


def _python(code: str) -> tuple[str, ...]:
    return (sys.executable, "-c", code)


def _poll_for(sup: Supervisor, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        sup.poll()
        time.sleep(0.02)


FAST = RestartPolicy(restart=True, backoff_s=0.05, max_backoff_s=0.1, max_restarts=2)


def test_backoff_doubles_up_to_its_cap() -> None:
    policy = RestartPolicy(restart=True, backoff_s=0.25, max_backoff_s=4.0)
    assert [policy.delay_s(k) for k in range(6)] == [0.25, 0.5, 1.0, 2.0, 4.0, 4.0]
    with pytest.raises(ValueError, match="backoff_s"):
        RestartPolicy(backoff_s=5.0, max_backoff_s=4.0)


def test_a_crashing_service_is_restarted_then_given_up_on() -> None:
    with Supervisor(set) as sup:
        sup.start(ProcessSpec("flaky", _python("raise SystemExit(3)"), policy=FAST))
        _poll_for(sup, 1.5)
        assert sup.restarts() == {"flaky": 2}
        assert sup.failed == ["flaky"]
        assert len(sup.children) == 3
        assert all(c.proc.returncode == 3 for c in sup.children)


def test_a_restarted_service_that_stays_up_is_not_failed() -> None:
    with Supervisor(set) as sup:
        first = sup.start(ProcessSpec("cls", _python("import time; time.sleep(60)"),
                                      policy=FAST))
        first.proc.send_signal(signal.SIGKILL)
        _poll_for(sup, 0.5)
        assert sup.restarts() == {"cls": 1}
        assert sup.failed == []
        assert sup.children[-1].proc.poll() is None
    assert all(c.proc.poll() is not None for c in sup.children)


def test_the_spine_dying_ends_the_run() -> None:
    with Supervisor(set) as sup:
        sup.start(ProcessSpec("odometry", _python("raise SystemExit(1)"), essential=True))
        sup.start(ProcessSpec("other", _python("import time; time.sleep(60)")))
        with pytest.raises(ServiceFailed, match="odometry"):
            _poll_for(sup, 2.0)
    assert all(c.proc.poll() is not None for c in sup.children)


def test_a_deliberate_exit_is_neither_restarted_nor_failed() -> None:
    with Supervisor(set) as sup:
        sup.start(ProcessSpec("stopped", _python("pass"), policy=FAST))
        sup.start(ProcessSpec("optional-crash", _python("raise SystemExit(2)"), policy=NEVER))
        _poll_for(sup, 0.5)
        assert sup.restarts() == {}
        assert sup.failed == ["optional-crash"]


def test_stop_first_processes_stop_before_the_rest(tmp_path: Path) -> None:
    log = tmp_path / "order"
    code = ("import signal, sys, time\n"
            "def bye(*_):\n"
            f"    open({str(log)!r}, 'a').write(sys.argv[1] + '\\n'); sys.exit(0)\n"
            "signal.signal(signal.SIGINT, bye); signal.signal(signal.SIGTERM, bye)\n"
            "print('ready', flush=True)\n"
            "time.sleep(60)\n")
    with Supervisor(set) as sup:
        sup.start(ProcessSpec("service", (sys.executable, "-c", code, "service")))
        sup.start(ProcessSpec("recorder", (sys.executable, "-c", code, "recorder"),
                              stop_first=True, stop_signal=signal.SIGINT))
        time.sleep(1.0)  # both have installed their handlers
    assert log.read_text().split() == ["recorder", "service"]
    assert all(c.proc.returncode == 0 for c in sup.children)


def test_sigterm_to_the_launcher_is_an_interrupt_and_stops_the_children() -> None:
    before = signal.getsignal(signal.SIGTERM)
    sup = Supervisor(set)
    with pytest.raises(KeyboardInterrupt), sup:
        sup.start(ProcessSpec("svc", _python("import time; time.sleep(60)")))
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5.0)
    assert sup.children[0].proc.poll() is not None
    assert signal.getsignal(signal.SIGTERM) is before


def test_the_spine_is_essential_and_the_classifiers_restart() -> None:
    from deploy.graph import load_graph
    from deploy.run_plan import RunOptions, plan, process_specs
    from sim.scenario import load_scenario
    from tests.transport.helpers import REPO

    opts = RunOptions()
    fig27 = load_scenario(REPO / "sim/scenarios/paper/fig27.toml")
    g, _ = plan(load_graph(), opts, ["mba", "kf"], fig27)
    specs = {s.name: s for s in process_specs(g, opts)}
    assert {n for n, s in specs.items() if s.essential} == {"simulator", "odometry", "features"}
    assert {n for n, s in specs.items() if s.policy.restart} == {"mba", "kf"}
    assert list(specs)[-1] == "simulator"


def test_a_child_that_ignores_sigterm_is_killed_after_its_grace_and_reported() -> None:
    # Issue #16's orphans ignored SIGTERM: the ordered stop must not rely on it. The child
    # ignores SIGTERM; a well-behaved one beside it ends on SIGTERM alone.
    stubborn = ("import signal, time\n"
                "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                "print('ready', flush=True)\n"
                "time.sleep(60)\n")
    with Supervisor(set) as sup:
        sup.start(ProcessSpec("stubborn", _python(stubborn), stop_grace_s=1.0))
        sup.start(ProcessSpec("polite", _python(
            "import signal, sys, time\n"
            "signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))\n"
            "time.sleep(60)\n"), stop_grace_s=1.0))
        time.sleep(1.0)  # the stubborn one has set SIG_IGN
        started = time.monotonic()
    waited_s = time.monotonic() - started
    by = {c.name: c for c in sup.children}
    assert by["stubborn"].killed and by["stubborn"].proc.returncode == -signal.SIGKILL
    assert not by["polite"].killed and by["polite"].proc.returncode == 0
    assert 1.0 <= waited_s < 30.0  # waited for its grace, then SIGKILL, not for its sleep
    sup.report_exits()
    assert sup.failed == ["stubborn"]  # "exited with status -9 after SIGKILL"
