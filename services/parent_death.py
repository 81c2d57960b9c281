"""A child that dies with the process that started it, without ``preexec_fn``.

The launcher (``deploy/supervisor.py``) and a foreground ``dynobs launch --add``
(``deploy/attach.py``) want each service to get SIGTERM when they die, even by SIGKILL, so
no service outlives its run (Linux ``PR_SET_PDEATHSIG``). Setting it in the child between
fork and exec needs ``subprocess.Popen(preexec_fn=...)``, which Python documents as unsafe
while other threads run (the launcher's Zenoh threads do). Instead the parent puts its pid
in :data:`PARENT_PID_ENV` (:func:`child_env`) and the child calls :func:`apply_from_env` at
startup (``services.runtime.Node`` and ``run_main`` do): it sets ``PR_SET_PDEATHSIG`` itself,
then checks that its parent is still the one named: if the parent died before that (the
signal would then never come), it sends itself SIGTERM at once. The variable is removed from
the child's environment, so a process it starts in turn is not bound to the wrong parent.
Not on Linux (no ``prctl``) nothing happens; the run guard (:mod:`services.run_guard`)
still keeps a survivor out of later runs.
"""

from __future__ import annotations

import os
import signal
import sys

PARENT_PID_ENV = "DYNOBS_DIE_WITH_PARENT"
"""Set by a parent to its pid: the child asks for SIGTERM when that process dies."""
_PR_SET_PDEATHSIG = 1


def child_env() -> dict[str, str]:
    """What to add to a child's environment for it to die with this process."""
    return {PARENT_PID_ENV: str(os.getpid())}


def apply_from_env() -> bool:
    """Ask for SIGTERM on the parent's death when :data:`PARENT_PID_ENV` says so; True if
    asked. Idempotent (the variable is consumed)."""
    value = os.environ.pop(PARENT_PID_ENV, None)
    if value is None or sys.platform != "linux":
        return False
    try:
        parent = int(value)
    except ValueError:
        return False
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return False
    prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
    if os.getppid() != parent:  # it died before we asked: no signal will come
        os.kill(os.getpid(), signal.SIGTERM)
    return True
