"""No orphans (issue #16 item 5): a service takes part only in the run it was started for.

Each run's router has a fresh Zenoh id, the run id, and every service it starts (also with
``dynobs launch --add``) joins only that router (services/run_guard.py):

- a detached ``launch --add`` service whose run's launcher was SIGKILLed does not join the
  next ``dynobs run`` on the same port: it leaves as soon as it reaches the new router, and
  that run ends with none of its messages;
- one whose router stays away exits after the grace (``ROUTER_GRACE_S``), and a foreground
  ``launch --add`` dies with its SIGKILLed launcher (``PR_SET_PDEATHSIG``);
- a service started with another run's id is refused before it declares anything, and one
  whose router is replaced by another run's leaves at once.

Ports 28300-28309 are this file's.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from protocol import keys
from services.run_guard import EXIT_OTHER_RUN
from tests.transport.helpers import REPO, client, endpoint, output, process, wait_until
from transport.config import ROUTER_GRACE_S, RUN_ID_ENV, new_run_id, profile, to_zenoh
from transport.session import alive_services, query_json

FIG18 = REPO / "sim/scenarios/paper/fig18.toml"


def scenario(tmp: Path, samples: int) -> Path:
    text = re.sub(r"(?m)^samples\s*=\s*\d+", f"samples = {samples}", FIG18.read_text())
    path = tmp / f"fig18-{samples}.toml"
    path.write_text(text)
    return path


def run_argv(scene: Path, port: int, *extra: str) -> list[str]:
    return ["-m", "deploy", "run", str(scene), "--methods", "none", "--listen",
            endpoint(port), *extra]


def gone(pid: int) -> bool:
    """Whether `pid` has exited (a zombie nobody reaps yet counts as exited)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


def add_detached(port: int, log: Path, method: str = "mba") -> int:
    """``dynobs launch --add classifier:METHOD --detach``; the service's pid."""
    done = subprocess.run(
        [sys.executable, "-m", "deploy", "launch", "--add", f"classifier:{method}",
         "--detach", "--log", str(log), "--connect", endpoint(port)],
        cwd=REPO, capture_output=True, text=True, timeout=120,
        env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert done.returncode == 0, done.stderr
    m = re.search(r"launched \S+ \(pid (\d+)\) .*, run ([0-9a-f]+)", done.stderr)
    assert m, done.stderr
    return int(m[1])


def wait_up(port: int, names: set[str], timeout_s: float = 90.0) -> None:
    with client_when_up(port) as session:
        assert wait_until(lambda: names <= alive_services(session, timeout_s=0.5), timeout_s,
                          step_s=0.3), f"{names} not up on {port}"


class Heard:
    """Every sample put on `key` that reaches a client of the router at `port`."""

    def __init__(self, session: Any, key: str) -> None:
        self.lock = threading.Lock()
        self.count = 0
        session.declare_subscriber(key, self._on)

    def _on(self, _sample: Any) -> None:
        with self.lock:
            self.count += 1


class client_when_up:  # noqa: N801 - a context manager, used like helpers.client
    """A client of the router at `port` once that router is up (it starts with the run)."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.session: Any = None

    def __enter__(self) -> Any:
        import zenoh

        conf = profile("client", connect=[endpoint(self.port)])
        deadline = time.monotonic() + 30.0
        while self.session is None:
            try:
                self.session = zenoh.open(to_zenoh(conf))
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        return self.session

    def __exit__(self, *_exc: object) -> None:
        self.session.close()


def test_a_detached_service_of_a_killed_run_does_not_join_the_next_run(tmp_path: Path) -> None:
    port = 28301
    log = tmp_path / "mba.log"
    with process(run_argv(scenario(tmp_path, 3000), port, "--realtime", "--no-score")) as run1:
        wait_up(port, {"simulator", "odometry", "features"})
        pid = add_detached(port, log)
        os.kill(run1.pid, signal.SIGKILL)  # the launcher only: its own children die with it
        run1.wait(timeout=10)
    assert not gone(pid), "the detached service should wait for its router (the grace)"
    # The next run on the same port, while the orphan still waits for its old router.
    with process(run_argv(scenario(tmp_path, 40), port)) as run2, \
            client_when_up(port) as session:
        heard = Heard(session, keys.perception("mba"))
        assert wait_until(lambda: gone(pid), ROUTER_GRACE_S + 10.0), log.read_text()
        out = output(run2, 180.0)
        with heard.lock:
            from_orphan = heard.count
    assert run2.returncode == 0, out
    assert from_orphan == 0
    text = log.read_text()
    # It left when it reached run 2's router, or (run 2 slower to start than the grace)
    # when its own router had been gone for the grace; either way before joining.
    assert ("which is not this service's run" in text
            or f"has been gone for {ROUTER_GRACE_S:g} s" in text), text
    assert "mba" not in out, out  # in no status line, no counts table of run 2
    assert "Traceback" not in text, text


def test_a_service_that_lost_its_router_exits_and_a_foreground_add_dies_with_its_launcher(
    tmp_path: Path,
) -> None:
    port = 28302
    log = tmp_path / "mba.log"
    with process(run_argv(scenario(tmp_path, 3000), port, "--realtime", "--no-score")) as run1:
        wait_up(port, {"simulator", "odometry", "features"})
        pid = add_detached(port, log)
        with process(["-m", "deploy", "launch", "--add", "classifier:kf", "--connect",
                      endpoint(port)]) as fg:
            with client(port) as session:
                assert wait_until(lambda: "kf" in alive_services(session, timeout_s=0.5),
                                  90.0, step_s=0.3), output(fg, 1.0)
                (status,) = query_json(session, keys.admin("kf", "status"), 2.0).values()
            kf_pid = int(status["pid"])
            os.kill(fg.pid, signal.SIGKILL)
            fg.wait(timeout=10)
            assert wait_until(lambda: gone(kf_pid), 15.0), "kf outlived its launcher"
        os.kill(run1.pid, signal.SIGKILL)
        run1.wait(timeout=10)
        lost_at = time.monotonic()
        assert wait_until(lambda: gone(pid), ROUTER_GRACE_S + 15.0), log.read_text()
        waited_s = time.monotonic() - lost_at
    text = log.read_text()
    assert "lost the run's router" in text, text
    assert f"has been gone for {ROUTER_GRACE_S:g} s: stopping" in text, text
    assert waited_s >= ROUTER_GRACE_S * 0.9, text  # it waited for its router first
    assert "Traceback" not in text, text


def test_a_service_of_another_run_is_refused_at_start_and_leaves_a_router_of_another_run(
) -> None:
    import zenoh

    port = 28303
    run_id = new_run_id()
    router = zenoh.open(to_zenoh({**profile("router", listen=[endpoint(port)]), "id": run_id}))
    try:
        assert str(router.zid()) == run_id
        other = new_run_id()
        argv = [sys.executable, "-m", "services.classifiers.node", "--connect", endpoint(port),
                "--method", "mba"]
        refused = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=120,
                                 env=dict(os.environ, **{RUN_ID_ENV: other}))
        assert refused.returncode == EXIT_OTHER_RUN, refused.stderr
        assert f"started for run {other}, but the router at {endpoint(port)} is {run_id}" \
            in refused.stderr, refused.stderr
        assert "Traceback" not in refused.stderr, refused.stderr
        assert alive_services(router) == set()
        # The same service with this router's run id joins it, and says so in its status.
        env_run = dict(os.environ, **{RUN_ID_ENV: run_id}, PYTHONUNBUFFERED="1")
        proc = subprocess.Popen(argv, cwd=REPO, env=env_run, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True)
        try:
            assert wait_until(lambda: alive_services(router, timeout_s=0.5) == {"mba"}
                              or proc.poll() is not None, 90.0, step_s=0.3)
            assert proc.poll() is None, output(proc, 1.0)
            (status,) = query_json(router, keys.admin("mba", "status"), 2.0).values()
            assert status["run"] == run_id
            # Its router goes; another run's router takes the port: the service leaves at
            # once, without waiting out the grace.
            router.close()
            router = zenoh.open(to_zenoh({**profile("router", listen=[endpoint(port)]),
                                                  "id": other}))
            assert wait_until(lambda: proc.poll() is not None, ROUTER_GRACE_S + 10.0)
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            out = output(proc, 15.0)
        assert proc.returncode == EXIT_OTHER_RUN, out
        assert f"connected to router {other}, which is not this service's run {run_id}" \
            in out, out
        assert "has been gone" not in out, out
    finally:
        router.close()
