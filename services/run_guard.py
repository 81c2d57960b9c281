"""A service takes part in one run only: the router it was started for (issue #16 item 5).

``dynobs run`` and each host of ``dynobs launch`` give their router a fresh Zenoh id, the
*run id* (:func:`transport.config.new_run_id`), and start every service with it in
:data:`transport.config.RUN_ID_ENV`; ``dynobs launch --add`` reads it from the router it
attaches to. :func:`join` is called by :meth:`services.runtime.Node.__enter__` right after the
session opens, before the node declares anything. A node with a run id:

- **refuses to start** when its session's router is not the run's (the port now serves
  another run, or the id is stale): it logs why and exits with :data:`EXIT_OTHER_RUN`,
  having declared nothing, so nobody on that router ever sees it;
- **waits for its router** when the link to it closes (the router died or was restarted: at
  once when the TCP connection closes, after the lease, ``transport/link/tx/lease``, when it
  goes silent). The Zenoh client reconnects by itself (``connect/retry``,
  :data:`transport.config.CLIENT_RECONNECT`) and declares everything again, so a router
  restarted with the same id within :data:`transport.config.ROUTER_GRACE_S` gets the service
  back and the flow resumes;
- **exits when its router stays away**: after the grace it stops the node (a clean stop, as
  after SIGTERM: a recorder still finishes its file) and, if the node has not closed
  :data:`STOP_GRACE_S` later (a loop that ignores stops), ends the process with
  :data:`EXIT_RUN_LOST`;
- **never joins another run**: when its session opens a link to a router with another id
  (the next run on the same port), it stops the node at once, cleanly (the loop ends, the
  node undeclares everything and closes its session, so a recorder still finishes its
  file), and the node's close then ends the process with :data:`EXIT_OTHER_RUN`
  (:meth:`RunGuard.exit_code`); a loop that has not closed :data:`STOP_GRACE_S` later is
  ended with that status by the same backstop as below. Nothing exits from inside the Zenoh
  callback.

The choice of the grace is docs/decisions/run-id-and-router-grace.md. A node without a run id
(started by hand, or in-process in a test) is not guarded: it keeps reconnecting, as before.
The run id is in every guarded node's status (``run``).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from typing import Any, Protocol

import zenoh

from transport.config import ROUTER_GRACE_S, RUN_ID_ENV

log = logging.getLogger("dynobs.run_guard")

EXIT_OTHER_RUN = 3
"""Exit status of a service whose router belongs to another run."""
EXIT_RUN_LOST = 4
"""Exit status of a service that lost its router and did not stop within STOP_GRACE_S."""
STOP_GRACE_S = 5.0
"""After a clean stop was asked for (router gone), how long the node may take to close."""


class GuardedNode(Protocol):
    """What the guard uses of :class:`services.runtime.Node`."""

    service: str
    session: Any

    def stop(self) -> None: ...

    def set_status(self, **fields: Any) -> None: ...


def _hard_exit(code: int) -> None:
    logging.shutdown()  # flush what was logged; nothing else runs after this
    os._exit(code)


class RunGuard:
    """Watches one node's links to routers (Zenoh transport events); see the module doc."""

    def __init__(self, node: GuardedNode, run_id: str, grace_s: float = ROUTER_GRACE_S) -> None:
        self.node = node
        self.run_id = run_id
        self.grace_s = grace_s
        self._lock = threading.Lock()
        self._lost_at: float | None = None
        self._generation = 0
        self.listener: Any = None
        self.left_other_run = False
        """Set when the session linked to another run's router (the node is stopping)."""

    def exit_code(self) -> int | None:
        """The status the process must end with once the node closed (None: its own)."""
        return EXIT_OTHER_RUN if self.left_other_run else None

    def close(self) -> None:
        """Undeclare the transport-events listener (before the session closes)."""
        listener, self.listener = self.listener, None
        if listener is not None:
            try:
                listener.undeclare()
            except Exception as err:  # the session may already be gone; best-effort
                log.debug("undeclare of the transport-events listener failed: %s", err)

    def _on_event(self, event: Any) -> None:
        transport = event.transport
        if transport.whatami != zenoh.WhatAmI.ROUTER:
            return
        zid = str(transport.zid)
        if event.kind == zenoh.SampleKind.PUT:
            if zid != self.run_id:
                log.error("%s: connected to router %s, which is not this service's run %s "
                          "(another run on that port): leaving now", self.node.service, zid,
                          self.run_id)
                with self._lock:
                    first = not self.left_other_run
                    self.left_other_run = True
                if first:
                    self.node.stop()  # only sets an event and wakes the loop: callback-safe
                    self._later(STOP_GRACE_S, lambda: self._kill(EXIT_OTHER_RUN))
                return
            with self._lock:
                if self._lost_at is not None:
                    log.warning("%s: the run's router is back after %.1f s", self.node.service,
                                time.monotonic() - self._lost_at)
                self._lost_at = None
                self._generation += 1
        elif zid == self.run_id:
            with self._lock:
                self._lost_at = time.monotonic()
                self._generation += 1
                generation = self._generation
            log.warning("%s: lost the run's router %s; waiting up to %g s for it",
                        self.node.service, zid, self.grace_s)
            self._later(self.grace_s, lambda: self._expire(generation))

    @staticmethod
    def _later(delay_s: float, action: Any) -> None:
        timer = threading.Timer(delay_s, action)
        timer.daemon = True
        timer.start()

    def _expire(self, generation: int) -> None:
        with self._lock:
            if generation != self._generation or self.node.session is None:
                return  # the router came back, or the node closed meanwhile
        log.error("%s: the run's router %s has been gone for %g s: stopping",
                  self.node.service, self.run_id, self.grace_s)
        self.node.stop()
        self._later(STOP_GRACE_S, lambda: self._kill(EXIT_RUN_LOST))

    def _kill(self, code: int) -> None:
        """The backstop of a clean stop: end a process whose node did not close in time."""
        if self.node.session is None:
            return  # closed: it has no presence on any router any more
        log.error("%s: did not stop within %g s of leaving its run's router: ending the "
                  "process", self.node.service, STOP_GRACE_S)
        _hard_exit(code)


def join(node: GuardedNode, mode: str, connect: tuple[str, ...]) -> RunGuard | None:
    """Guard `node` (whose session just opened) when :data:`RUN_ID_ENV` names its run; exits
    the process with :data:`EXIT_OTHER_RUN` when its router is not that run's."""
    run_id = os.environ.get(RUN_ID_ENV, "").strip()
    if not run_id or mode != "client":
        return None
    routers = sorted(str(z) for z in node.session.info.routers_zid())
    if run_id not in routers:
        log.error("%s: started for run %s, but the router at %s is %s (another run): not "
                  "joining", node.service, run_id, ", ".join(connect),
                  ", ".join(routers) or "not answering")
        raise SystemExit(EXIT_OTHER_RUN)
    guard = RunGuard(node, run_id)
    # history: the link already open is reported too, so a loss right now is not missed.
    guard.listener = node.session.info.declare_transport_events_listener(
        guard._on_event, history=True)
    node.set_status(run=run_id)
    return guard
