"""Issue #17 end to end: ``dynobs run --secure`` with real service processes.

1. A long fig27 in real time with mba and cba2 under ``--secure`` (loopback port 27630):
   while it runs, a classifier identity injects ``control/cmd_vel`` and fakes ``alive/kf``,
   an observer tries to stop and swap, robot r2's identities try to read and stop r1's; none
   of it has any effect, and the operator's swap, ``launch --add`` (not refused by the fake
   token) and stop work.
2. The secured pipeline of a paper scene (fig19) scores exactly as the plain pipeline and as
   the in-process evaluation (ports 27631, 27632).
3. The plain default still runs, and its start line says it is unsecured (port 27633).
"""

from __future__ import annotations

import io
import re
import signal
import threading
import time
from pathlib import Path
from typing import Any

import msgpack

from deploy import cli
from deploy.evaluate import resolve_methods, run_all, run_pipeline
from deploy.results import eval_json
from protocol import keys
from sim.scenario import load_scenario
from tests.deploy.conftest import PlainPipeline
from tests.deploy.test_run import short_scenario
from tests.transport.helpers import REPO, endpoint, output, process, service_status, wait_until
from transport.auth import load_identity
from transport.session import alive_services, client_session, query_json

FIG27 = REPO / "sim/scenarios/paper/fig27.toml"
FIG19 = REPO / "sim/scenarios/paper/fig19.toml"


class Watch:
    """Tracks' method sets and commands' reasons, as an observer receives them."""

    def __init__(self, session: Any, robot: str = "r1") -> None:
        self.lock = threading.Lock()
        self.methods: list[tuple[str, ...]] = []
        self.reasons: list[str] = []
        self.other: list[str] = []
        self.subs = [session.declare_subscriber(keys.tracks(robot), self._on_tracks),
                     session.declare_subscriber(keys.cmd_vel(robot), self._on_cmd)]

    def _on_tracks(self, sample: Any) -> None:
        msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        with self.lock:
            self.methods.append(tuple(msg["methods"]))

    def _on_cmd(self, sample: Any) -> None:
        msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        with self.lock:
            self.reasons.append(msg["reason"])

    def methods_now(self) -> tuple[str, ...] | None:
        with self.lock:
            return self.methods[-1] if self.methods else None


def _injected(seq: int) -> bytes:
    return msgpack.packb({"v": 1, "type": "VelocityCommand", "robot": "r1", "seq": seq,
                          "stamp": time.time(), "speed": 6.0, "omega_rad": 0.5,
                          "reason": "injected"})


def _dynobs(*argv: str, timeout_s: float = 60.0) -> tuple[int, str]:
    with process(["-m", "deploy", *argv]) as proc:
        log = output(proc, timeout_s)
    return proc.returncode, log


def test_a_secured_live_pipeline_refuses_what_its_identities_may_not_do(tmp_path: Path) -> None:
    port = 27630
    secrets = tmp_path / "secrets"
    for robot in ("r1", "r2"):
        assert cli.main(["secrets", "init", str(secrets), "--robot", robot]) == 0
    scenario = tmp_path / "fig27_long.toml"
    scenario.write_text(re.sub(r"(?m)^samples\s*=\s*\d+", "samples = 600", FIG27.read_text()))
    ident = lambda name, robot="r1": load_identity(secrets, robot, name)  # noqa: E731
    e = endpoint(port)
    op = ("--connect", e, "--secure", str(secrets))
    with process(["-m", "deploy", "run", str(scenario), "--realtime", "--methods", "mba,cba2",
                  "--no-score", "--listen", e, "--secure", str(secrets)]) as run:
        observer = wait_until(lambda: _client(e, ident("observer")), 60.0, step_s=0.2)
        assert observer is not None, output(run, 1.0)
        sessions = [observer]
        try:
            watch = Watch(observer)
            assert wait_until(lambda: watch.methods_now() == ("cba2", "mba"), 60.0), (
                watch.methods_now(), output(run, 1.0))
            operator = client_session(e, identity=ident("operator"))
            mba = client_session(e, identity=ident("mba"))
            sessions += [operator, mba]

            # A classifier's commands never reach the robot: the simulator receives no more
            # commands than the controller published, and no observer sees one.
            pub = mba.declare_publisher(keys.cmd_vel())
            for seq in range(100):
                pub.put(_injected(seq))
            fake = mba.liveliness().declare_token(keys.alive("kf"))
            time.sleep(1.0)
            received = service_status(operator, "simulator")["keys"][keys.cmd_vel()]["received"]
            published = service_status(operator, "controller")["keys"][keys.cmd_vel()]["published"]
            assert 0 < received <= published
            assert "injected" not in watch.reasons and watch.reasons

            # The faked kf is seen by nobody: fusion does not wait for it, and kf can be
            # attached (not refused as "already running").
            assert "kf" not in alive_services(operator)
            assert service_status(operator, "fusion")["expected_classifiers"] == ["cba2", "mba"]
            with process(["-m", "deploy", "launch", "--add", "classifier:kf", *op]) as added:
                assert wait_until(lambda: watch.methods_now() == ("cba2", "kf", "mba"), 60.0), (
                    watch.methods_now(), output(added, 1.0) if added.poll() else "")

                # An observer may neither stop nor swap; the operator may do both.
                observer_op = (*op, "--identity", "observer", "--timeout-s", "3")
                assert _dynobs("stop", "r1", "kf", *observer_op)[0] == 1
                assert _dynobs("swap", "r1", "cba2", "--to", "cba1", *observer_op)[0] == 1
                assert {"kf", "cba2"} <= alive_services(operator)
                code, log = _dynobs("swap", "r1", "cba2", "--to", "cba1", *op)
                assert code == 0, log
                assert wait_until(lambda: watch.methods_now() == ("cba1", "kf", "mba"), 10.0)

                # Robot r2's identities reach nothing of r1.
                r2_observer = client_session(e, identity=ident("observer", "r2"))
                r2_operator = client_session(e, identity=ident("operator", "r2"))
                sessions += [r2_observer, r2_operator]
                r2_watch = Watch(r2_observer, "r1")
                assert query_json(r2_operator, keys.admin("mba", "stop")) == {}
                assert query_json(r2_operator, keys.admin("*", "status")) == {}
                assert alive_services(r2_operator, "r1") == set()
                seen_before = len(watch.methods)
                assert wait_until(lambda: len(watch.methods) > seen_before + 10, 10.0)
                assert not r2_watch.methods and not r2_watch.reasons
                assert "mba" in alive_services(operator)

                code, log = _dynobs("stop", "r1", "kf", *op)
                assert code == 0, log
                assert added.wait(timeout=30) == 0
            fake.undeclare()
        finally:
            for s in sessions:
                s.close()
            run.send_signal(signal.SIGINT)
            log = output(run, 30.0)
    assert _start_line(log).endswith(
        f"secured by {secrets} (identities and default-deny access control)"), log[:500]


def _start_line(log: str) -> str:
    return next(line for line in log.splitlines() if line.startswith("dynobs run: "))


def _client(e: str, identity: Any) -> Any:
    try:
        return client_session(e, identity=identity)
    except Exception:  # the router is not up yet
        return None


def test_the_secured_pipeline_scores_as_the_plain_one(
    tmp_path: Path, plain_pipeline: PlainPipeline,
) -> None:
    secrets = tmp_path / "secrets"
    assert cli.main(["secrets", "init", str(secrets)]) == 0
    warnings: list[str] = []
    methods = resolve_methods(None, warnings.append)
    assert len(methods.classifiers) >= 4 and methods.fusion is not None, warnings
    scenes = [load_scenario(FIG19)]
    log = io.StringIO()
    secure = run_pipeline(scenes, methods, listen=endpoint(27631), log=log, secure=secrets,
                          start_timeout_s=90.0, await_timeout_s=20.0)
    # The plain run of the same scene, methods and options: tests/deploy/conftest.py's
    # (also test_pipeline_equality's), made once per session.
    plain = [plain_pipeline.runs[scene.name] for scene in scenes]
    for run in (*secure, *plain):
        assert run.ok, (run.code, run.missing, log.getvalue()[-6000:], plain_pipeline.log[-6000:])
    assert "secured by" in log.getvalue() and "UNSECURED" in plain_pipeline.log
    assert "UNSECURED" not in log.getvalue()
    local = run_all(scenes, methods, show_progress=False)
    names = methods.names
    by_secure = eval_json([r.result for r in secure if r.result is not None], names)
    assert by_secure == eval_json([r.result for r in plain if r.result is not None], names)
    assert by_secure == eval_json(local, names)
    assert any(m["tp"] > 0 for m in by_secure["summary"].values())  # fig19's walkers


def test_the_plain_default_still_runs_and_says_it_is_unsecured(tmp_path: Path) -> None:
    code, log = _dynobs("run", str(short_scenario(tmp_path, 3)), "--methods", "none",
                        "--listen", endpoint(27633), timeout_s=120.0)
    assert code == 0, log
    first = _start_line(log)
    assert first.startswith("dynobs run: short.toml") and "UNSECURED: anyone who reaches" in first
    assert "3 samples published, 0 lockstep timeouts" in log, log
