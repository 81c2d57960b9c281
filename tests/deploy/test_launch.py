"""``dynobs launch --add classifier:METHOD``: a classifier process attached to a running
pipeline (here: the test's router and spine feed), stopped by ``dynobs stop`` or Ctrl-C.
Ports 7810-7819 are this file's."""

from __future__ import annotations

import signal
import sys
from pathlib import Path

import pytest

from deploy import cli
from deploy.attach import resolve
from protocol import keys
from tests.transport.helpers import endpoint, output, process, router, wait_until
from tests.transport.test_swap import Feed
from transport.session import alive_services, query_json


def test_resolve_builds_the_graph_command_and_names_bad_requests() -> None:
    req = resolve("classifier:kf", "tcp/127.0.0.1:1", "r2")
    assert req.spec.name == "kf"
    assert req.argv == (sys.executable, "-m", "services.classifiers.node", "--connect",
                        "tcp/127.0.0.1:1", "--robot", "r2", "--method", "kf")
    assert resolve("fusion", "tcp/127.0.0.1:1", "r1").argv[2] == "services.fusion.node"
    with pytest.raises(ValueError, match="unknown classifier 'nope'"):
        resolve("classifier:nope", "tcp/127.0.0.1:1", "r1")
    with pytest.raises(ValueError, match="needs a method"):
        resolve("classifier:", "tcp/127.0.0.1:1", "r1")
    with pytest.raises(ValueError, match="no service 'nothing'"):
        resolve("nothing", "tcp/127.0.0.1:1", "r1")
    with pytest.raises(ValueError, match="need --scenario"):
        resolve("odometry", "tcp/127.0.0.1:1", "r1")
    assert "x.toml" in resolve("odometry", "tcp/127.0.0.1:1", "r1", scenario=Path("x.toml")).argv


def launch(port: int, *extra: str) -> list[str]:
    return ["-m", "deploy", "launch", "--add", "classifier:kf", "--connect", endpoint(port),
            *extra]


def test_launch_add_attaches_a_publishing_classifier_that_dynobs_stop_ends(
    capsys: pytest.CaptureFixture[str],
) -> None:
    port = 7811
    with router(port) as session, process(launch(port)) as proc:
        feed = Feed(session, samples=300)
        got = wait_until(lambda: alive_services(session) == {"kf"} or proc.poll() is not None,
                         60.0, step_s=0.2)
        assert got and proc.poll() is None, output(proc, 1.0)
        feed.start()
        try:
            assert wait_until(lambda: len(feed.seqs("kf")) >= 3, 10.0), output(proc, 1.0)
            # A second kf on the same robot is refused before anything starts.
            assert cli.main(launch(port)[2:]) == 1
            assert "kf is already running" in capsys.readouterr().err
            assert cli.main(["stop", "r1", "kf", "--connect", endpoint(port)]) == 0
            log = output(proc, 15.0)
        finally:
            feed.stop()
    assert proc.returncode == 0, log
    assert "launched kf (pid" in log, log


def test_launch_detach_returns_and_ctrl_c_in_the_foreground_stops_cleanly(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    port = 7812
    with router(port) as session:
        log_file = tmp_path / "kf.log"
        assert cli.main(launch(port, "--detach", "--log", str(log_file))[2:]) == 0
        assert "launched kf" in capsys.readouterr().err
        assert alive_services(session) == {"kf"}
        (status,) = query_json(session, keys.admin("kf", "status")).values()
        assert cli.main(["stop", "r1", "kf", "--connect", endpoint(port)]) == 0
        assert alive_services(session) == set()
        assert str(status["pid"]) in capsys.readouterr().out

        with process(launch(port)) as proc:
            assert wait_until(lambda: alive_services(session) == {"kf"}, 60.0, step_s=0.2), \
                output(proc, 1.0)
            proc.send_signal(signal.SIGINT)
            log = output(proc, 15.0)
        assert proc.returncode == 130, log
        assert "stopping kf" in log, log
        assert alive_services(session) == set()
