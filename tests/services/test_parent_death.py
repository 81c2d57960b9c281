"""A child dies with its parent without ``preexec_fn`` (services/parent_death.py).

Real child processes: one told its parent is a pid that is not its parent (the parent died
before it asked) ends itself with SIGTERM at once; one with its real parent keeps running,
and the variable is consumed so its own children are not bound to the wrong parent; a child
whose parent is SIGKILLed gets SIGTERM.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from services.parent_death import PARENT_PID_ENV, child_env
from tests.transport.helpers import REPO, wait_until

pytestmark = pytest.mark.timeout(60)

CHILD = ("from services.parent_death import apply_from_env; import os, sys, time; "
         "print(apply_from_env(), os.environ.get('" + PARENT_PID_ENV + "'), flush=True); "
         "time.sleep(float(sys.argv[1]))")


def _run(env: dict[str, str], sleep_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", CHILD, str(sleep_s)], cwd=REPO, text=True,
                          capture_output=True, timeout=30, env=dict(os.environ, **env))


@pytest.mark.skipif(sys.platform != "linux", reason="PR_SET_PDEATHSIG is Linux only")
def test_a_child_whose_parent_is_already_gone_ends_itself() -> None:
    done = _run({PARENT_PID_ENV: "1"}, 20.0)  # pid 1 is not its parent
    assert done.returncode == -signal.SIGTERM, done


@pytest.mark.skipif(sys.platform != "linux", reason="PR_SET_PDEATHSIG is Linux only")
def test_a_child_of_a_living_parent_runs_and_consumes_the_variable() -> None:
    done = _run(child_env(), 0.0)
    assert done.returncode == 0, done
    assert done.stdout.split() == ["True", "None"]
    plain = _run({}, 0.0)
    assert plain.returncode == 0 and plain.stdout.split() == ["False", "None"]


@pytest.mark.skipif(sys.platform != "linux", reason="PR_SET_PDEATHSIG is Linux only")
def test_a_child_dies_when_its_parent_is_sigkilled() -> None:
    # The middle process starts the child with child_env() and prints its pid, then sleeps.
    middle = (
        "import os, subprocess, sys, time; from services.parent_death import child_env; "
        "p = subprocess.Popen([sys.executable, '-c', " + repr(CHILD) + ", '60'], "
        "env=dict(os.environ, **child_env()), stdout=subprocess.DEVNULL); "
        "print(p.pid, flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", middle], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, start_new_session=True)
    try:
        assert proc.stdout is not None
        child = int(proc.stdout.readline())
        time.sleep(1.0)  # the child has asked for the signal by now (it prints, then sleeps)
        assert _alive(child)
        proc.kill()
        proc.wait(10)
        assert wait_until(lambda: not _alive(child), 20.0)
    finally:
        if proc.poll() is None:
            proc.kill()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
